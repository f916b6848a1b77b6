use super::*;
use approx::assert_relative_eq;
use beamflow_messages::Header;
use beamflow_robots::arm::load_model;

fn model() -> ArmModel {
    let p =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/lbr-iiwa-report.yaml");
    load_model(&p).expect("model")
}

fn state(seq: u64, t_ns: u64, q: &[f64]) -> JointState {
    let mut h = Header::new(t_ns, "world");
    h.seq = seq;
    JointState {
        header: h,
        position: q.to_vec(),
        velocity: vec![0.0; q.len()],
        effort: vec![0.0; q.len()],
        safety: None,
    }
}

fn truth(t_ns: u64, p: Vector3<f64>, v: Vector3<f64>) -> Target {
    Target {
        header: Header::new(t_ns, "world"),
        position: p.into(),
        velocity: v.into(),
        ..Default::default()
    }
}

const CFG: Config = Config {
    sad_m: 0.8,
    score_after_s: 0.0,
};

#[test]
fn a_target_on_the_beam_point_moved_off_axis_scores_its_offsets() {
    let m = model();
    let q = vec![0.1, 0.4, -0.3, 0.2, 0.5, -0.1];
    let tool = forward(&m, &m.jvec(&q).expect("q")).world_from_tool;
    let z: Vector3<f64> = tool.rotation.column(2).into_owned();
    let x: Vector3<f64> = tool.rotation.column(0).into_owned();
    let beam_point = tool.translation + z * 0.8;
    let mut e = Evaluator::new(m, CFG);
    // 1 mm across the beam and 3 mm along it, at the state's time between two truths that
    // move along the beam (interpolated halfway).
    let p0 = beam_point + x * 1e-3 + z * 2e-3;
    let p1 = beam_point + x * 1e-3 + z * 4e-3;
    e.on_truth(&truth(0, p0, Vector3::zeros()));
    e.on_state(&state(1, 5_000_000, &q));
    assert_eq!(e.pending_states(), 1, "waits for the truth after it");
    e.on_truth(&truth(10_000_000, p1, Vector3::zeros()));
    let out = e.finish();
    assert_eq!((out.scored, out.scored_by_extrapolation), (1, 0));
    let err = out.beam_point_error_mm.expect("scored");
    assert_relative_eq!(err.rms, (1.0f64 + 9.0).sqrt(), epsilon = 1e-9);
    assert_relative_eq!(out.off_axis_mm.expect("off").max, 1.0, epsilon = 1e-9);
}

#[test]
fn a_state_late_behind_two_truths_is_scored_as_if_it_had_come_first() {
    let q = vec![0.1, 0.4, -0.3, 0.2, 0.5, -0.1];
    // The truth moves, and its velocity does not match its motion: a state scored from the
    // wrong sample (extrapolated back from the one after it) would show.
    let p = |t: f64| Vector3::new(1.0, 0.01 * t * t, 0.0);
    let v = Vector3::new(0.0, 0.5, 0.0);
    let score = |late: bool| {
        let mut e = Evaluator::new(model(), CFG);
        e.on_truth(&truth(0, p(0.0), v));
        e.on_state(&state(0, 1_000_000, &q));
        e.on_truth(&truth(10_000_000, p(0.01), v));
        if late {
            e.on_truth(&truth(20_000_000, p(0.02), v));
            e.on_truth(&truth(30_000_000, p(0.03), v));
            e.on_state(&state(1, 15_000_000, &q));
        } else {
            e.on_state(&state(1, 15_000_000, &q));
            e.on_truth(&truth(20_000_000, p(0.02), v));
            e.on_truth(&truth(30_000_000, p(0.03), v));
        }
        e.finish().beam_point_error_mm.expect("scored").rms
    };
    assert_eq!(score(true).to_bits(), score(false).to_bits());
}

#[test]
fn states_after_the_last_truth_are_extrapolated_and_gaps_are_counted() {
    let m = model();
    let q = m.home_rad.clone().unwrap_or_else(|| vec![0.0; m.dof()]);
    let tool = forward(&m, &m.jvec(&q).expect("q")).world_from_tool;
    let bp = tool.translation + tool.rotation.column(2).into_owned() * 0.8;
    let mut e = Evaluator::new(m, CFG);
    // The target moves 10 mm/s along x; the arm stands still: 0.4 mm off after 40 ms.
    e.on_truth(&truth(0, bp, Vector3::new(0.01, 0.0, 0.0)));
    e.on_state(&state(1, 40_000_000, &q));
    e.on_state(&state(4, 40_000_000, &q));
    // 100 ms past the last truth (the target's node gone): no truth near, not scored.
    e.on_state(&state(5, 100_000_000, &q));
    let out = e.finish();
    assert_eq!((out.scored, out.scored_by_extrapolation), (2, 2));
    assert_eq!(out.unscored_truth_gap, 1);
    assert_eq!(out.states_missing, 2);
    assert_relative_eq!(out.beam_point_error_mm.expect("e").max, 0.4, epsilon = 1e-9);
}

#[test]
fn a_seq_at_the_end_of_its_range_is_a_counted_gap_not_an_overflow() {
    let m = model();
    let q = vec![0.0; m.dof()];
    let mut e = Evaluator::new(m, CFG);
    e.on_state(&state(u64::MAX, 0, &q));
    e.on_state(&state(u64::MAX, 1_000_000, &q));
    e.on_state(&state(0, 2_000_000, &q));
    assert_eq!(e.finish().states, 3);
    let mut e = Evaluator::new(model(), CFG);
    e.on_state(&state(0, 0, &q));
    e.on_state(&state(u64::MAX, 1_000_000, &q));
    assert_eq!(e.finish().states_missing, u64::MAX - 1);
}

#[test]
fn a_torque_the_plant_would_clamp_is_caught_on_the_command() {
    let m = model();
    let limit = m.joints[2].limits.effort_nm;
    let mut e = Evaluator::new(m, CFG);
    let mut tau = vec![0.0; 6];
    e.on_effort(&JointEffort {
        header: Header::new(0, "world"),
        effort: tau.clone(),
    });
    tau[2] = -1.5 * limit;
    e.on_effort(&JointEffort {
        header: Header::new(1_000_000, "world"),
        effort: tau.clone(),
    });
    tau[2] = f64::NAN;
    e.on_effort(&JointEffort {
        header: Header::new(2_000_000, "world"),
        effort: tau,
    });
    e.on_effort(&JointEffort {
        header: Header::new(3_000_000, "world"),
        effort: vec![0.0; 5],
    });
    let out = e.finish();
    let c = &out.commanded_effort;
    assert_eq!((c.samples, c.violations, out.malformed), (3, 2, 1));
    assert_relative_eq!(c.max_fraction_of_limit, 1.5, epsilon = 1e-12);
    assert!(
        c.first.as_deref().is_some_and(|f| f.contains("0.001 s")),
        "{c:?}"
    );
}

#[test]
fn setpoints_past_a_position_or_speed_limit_are_counted() {
    let m = model();
    let l = m.joints[0].limits;
    let mut e = Evaluator::new(m, CFG);
    let mut sp = JointSetpoint {
        header: Header::new(0, "world"),
        position: vec![0.0; 6],
        velocity: vec![0.0; 6],
    };
    e.on_setpoint(&sp);
    sp.position[0] = l.upper_rad + 0.01;
    sp.velocity[0] = 2.0 * l.velocity_rad_s;
    e.on_setpoint(&sp);
    let out = e.finish();
    assert_eq!(out.setpoint_position.violations, 1);
    assert_eq!(out.setpoint_velocity.violations, 1);
    assert_relative_eq!(out.setpoint_velocity.max_fraction_of_limit, 2.0);
    assert!(out.setpoint_position.max_fraction_of_limit > 0.0);
}
