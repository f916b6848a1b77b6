use super::*;
use beamflow_robots::arm::{gravity_torques, tool_pose};

const SAFETY: SafetyParams = SafetyParams {
    timeout_ticks: 10,
    resume_ticks: 20,
    takeover_fraction: 0.1,
    speed_fraction: 1.0,
};

mod speed;

fn plant() -> ArmPlant {
    plant_with(SAFETY)
}

fn plant_with(safety: SafetyParams) -> ArmPlant {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/lbr-iiwa-report.yaml");
    let m = load_model(&path).expect("model");
    let q0 = m.jvec(&[0.0, 0.5, -0.8, 0.0, 1.3, 0.0]).expect("q0");
    ArmPlant::new(m, q0, 0.1, 1e-3, 1.5, safety)
}

fn effort(p: &ArmPlant, tau: &JVec) -> JointEffort {
    JointEffort {
        header: Header::new(p.counters.ticks * 1_000_000, "world"),
        effort: p.model().slice(tau).to_vec(),
    }
}

fn gravity(p: &ArmPlant) -> JointEffort {
    effort(p, &gravity_torques(p.model(), &p.state.q))
}

/// A velocity loop on top of gravity toward `fraction` of every joint's speed limit (a
/// transit), its torques clamped to the limits.
fn transit(p: &ArmPlant, fraction: f64) -> JointEffort {
    let m = p.model();
    let (v_des, limits) = (m.velocity_limits() * fraction, m.effort_limits());
    let mut tau =
        gravity_torques(m, &p.state.q) + (limits * 0.05).component_mul(&(v_des - p.state.qd));
    for i in 0..m.dof() {
        tau[i] = tau[i].clamp(-limits[i], limits[i]);
    }
    effort(p, &tau)
}

/// A plant a holding controller has taken over (the brakes released).
fn taken_over() -> ArmPlant {
    taken_over_with(SAFETY)
}

fn taken_over_with(safety: SafetyParams) -> ArmPlant {
    let mut p = plant_with(safety);
    assert_eq!(p.safety.code(), SafetyCode::Braked, "the arm starts braked");
    for _ in 0..SAFETY.resume_ticks {
        let g = gravity(&p);
        assert!(p.command(&g));
        p.step();
    }
    assert_eq!(p.safety.code(), SafetyCode::Ok);
    assert_eq!(p.safety.stops, 0, "the start is not a stop");
    p
}

#[test]
fn gravity_compensation_holds_the_arm_still() {
    let mut p = taken_over();
    let q0 = p.state.q;
    for _ in 0..1000 {
        let g = gravity(&p);
        p.command(&g);
        p.step();
    }
    assert!((p.state.q - q0).norm() < 1e-9);
    assert_eq!(p.state_message(0).safety, None, "ok is not written");
}

#[test]
fn bad_efforts_are_rejected_and_the_last_valid_one_kept() {
    let mut p = taken_over();
    let before = p.effort;
    let wrong_len = JointEffort {
        header: Header::default(),
        effort: vec![0.0; 3],
    };
    let huge = JointEffort {
        header: Header::default(),
        effort: vec![1e6; 6],
    };
    assert!(!p.command(&wrong_len));
    assert!(!p.command(&huge));
    assert_eq!(p.effort, before);
    assert_eq!(p.counters.rejected, 2);
    let over = JointEffort {
        header: Header::default(),
        effort: vec![0.0, 200.0, 0.0, 0.0, 0.0, 0.0],
    };
    assert!(p.command(&over));
    assert_eq!(p.effort[1], 176.0, "saturated at the limit");
    assert_eq!(p.counters.saturated, 1);
}

/// What lies behind the speed monitor: with it off, the hard stops still hold.
#[test]
fn hard_stops_hold_whatever_the_torque() {
    let mut p = taken_over_with(SafetyParams {
        speed_fraction: f64::INFINITY,
        ..SAFETY
    });
    let limits = p.model().effort_limits();
    for _ in 0..5000 {
        let max = effort(&p, &limits);
        p.command(&max);
        p.step();
        for (i, j) in p.model().joints.iter().enumerate() {
            assert!(p.state.q[i] >= j.limits.lower_rad && p.state.q[i] <= j.limits.upper_rad);
        }
    }
    assert!(p.counters.stop_hits > 0);
    assert_eq!(p.safety.stops, 0, "commanded every tick: never stopped");
}

#[test]
fn a_braked_arm_ignores_efforts_that_would_move_it() {
    let mut p = plant();
    let q0 = p.state.q;
    let limits = p.model().effort_limits();
    for _ in 0..200 {
        let max = effort(&p, &limits);
        assert!(p.command(&max), "valid, so not rejected");
        p.step();
    }
    assert_eq!(p.state.q, q0);
    assert_eq!(p.safety.code(), SafetyCode::Braked);
    assert_eq!(p.safety.refused, 200);
    let m = p.state_message(p.counters.ticks);
    assert_eq!(m.safety, Some(SafetyCode::Braked));
}

/// The controller dies while the arm moves fast: after the timeout on the last effort the arm
/// brakes within the torque limits, every joint together (its velocity keeps its direction),
/// stops, and is held; the tool moves a bounded distance, no hard stop is hit.
#[test]
fn controller_loss_brakes_on_the_path_and_holds() {
    let mut p = taken_over();
    // A transit at half of every joint's speed limit.
    for _ in 0..300 {
        let e = transit(&p, 0.5);
        p.command(&e);
        p.step();
    }
    let qd0 = p.state.qd;
    assert!(qd0.norm() > 1.0, "moving fast: {qd0}");
    let q_kill = p.state.q;
    let tool_kill = tool_pose(p.model(), &q_kill).translation;
    let t_kill = p.counters.ticks;
    // Silence.
    let mut braked_at = None;
    // The joint velocity when the braking began: the joints keep its direction to rest.
    let mut brake_from: Option<JVec> = None;
    for _ in 0..2000 {
        let before = p.state.qd;
        p.step();
        let qd = p.state.qd;
        if p.safety.code() == SafetyCode::Braking {
            let from = *brake_from.get_or_insert(before);
            if qd.norm() > 1e-3 {
                let cos = qd.dot(&from) / (qd.norm() * from.norm());
                assert!(cos > 0.999, "braking off its path: cos {cos}");
            }
        }
        for i in 0..p.model().dof() {
            assert!(p.effort[i].abs() <= p.model().effort_limits()[i] + 1e-9);
        }
        if braked_at.is_none() && p.safety.code() == SafetyCode::Braked {
            braked_at = Some(p.counters.ticks);
        }
    }
    let braked_at = braked_at.expect("braked");
    let m = p.safety.message(p.counters.ticks);
    assert_eq!(m.stops, 1);
    assert_eq!(m.state, SafetyCode::Braked);
    assert!(
        m.cause.starts_with("no valid effort for 10 ms"),
        "{}",
        m.cause
    );
    assert_eq!(p.counters.stop_hits, 0);
    let drift = (tool_pose(p.model(), &p.state.q).translation - tool_kill).norm();
    println!(
        "from {:.2} rad/s: braked {} ms after the last effort, the tool moved {:.1} mm",
        qd0.norm(),
        braked_at - t_kill,
        drift * 1e3
    );
    assert!(braked_at - t_kill < 200, "{} ticks", braked_at - t_kill);
    // Held: nothing moves any more.
    let q_held = p.state.q;
    for _ in 0..500 {
        p.step();
    }
    assert_eq!(p.state.q, q_held);
}

#[test]
fn a_holding_controller_takes_over_and_the_arm_goes_on_without_a_jump() {
    let mut p = taken_over();
    for _ in 0..50 {
        p.step(); // silence: stopped and braked
    }
    assert_eq!(p.safety.code(), SafetyCode::Braked);
    let q_held = p.state.q;
    for _ in 0..SAFETY.resume_ticks {
        let g = gravity(&p);
        p.command(&g);
        p.step();
    }
    assert_eq!(p.safety.code(), SafetyCode::Ok);
    for _ in 0..100 {
        let g = gravity(&p);
        p.command(&g);
        p.step();
    }
    assert!(
        (p.state.q - q_held).norm() < 1e-9,
        "released without a jump"
    );
    assert_eq!(p.safety.stops, 1);
}
