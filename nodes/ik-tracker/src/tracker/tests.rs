use super::*;
use crate::{condition_number, condition_of};
use beamflow_robots::arm::load_model;

fn model() -> ArmModel {
    load_model(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/lbr-iiwa-report.yaml"),
    )
    .expect("model")
}

fn tracker() -> Tracker {
    let p = Params::parse(&serde_json::json!({"model": "x", "sad_m": 0.0})).expect("params");
    Tracker::new(model(), p)
}

fn state(m: &ArmModel, t_ns: u64, q_deg: &[f64]) -> JointState {
    let q: Vec<f64> = q_deg.iter().map(|d| d.to_radians()).collect();
    JointState {
        header: Header::new(t_ns, "world"),
        velocity: vec![0.0; m.dof()],
        effort: vec![0.0; m.dof()],
        position: q,
        safety: None,
    }
}

fn target(t_ns: u64, p: Vector3<f64>) -> Target {
    Target {
        header: Header::new(t_ns, "world"),
        position: p.into(),
        velocity: [0.0; 3],
        ..Default::default()
    }
}

/// The plant offers state 0 until it is answered: each offer gets the same answer, and the
/// tracker's counts and clock do not move, so start-up leaves no trace in the run.
#[test]
fn a_repeated_state_gets_the_same_answer_and_changes_nothing() {
    let m = model();
    let q0 = [0.0, 30.0, -45.0, 0.0, 75.0, 0.0];
    let (mut once, mut thrice) = (tracker(), tracker());
    let first = once.step(&state(&m, 0, &q0)).expect("step");
    for _ in 0..3 {
        let again = thrice.step(&state(&m, 0, &q0)).expect("step");
        assert_eq!(again.0.position, first.0.position);
        assert_eq!(again.1.status, first.1.status);
    }
    for t in [&mut once, &mut thrice] {
        t.step(&state(&m, 1_000_000, &q0)).expect("step");
    }
    assert_eq!(once.summary(), thrice.summary());
}

#[test]
fn without_a_fresh_target_the_setpoint_holds_still() {
    let m = model();
    let mut tr = tracker();
    let q0 = [0.0, 30.0, -45.0, 0.0, 75.0, 0.0];
    let (sp, st) = tr.step(&state(&m, 0, &q0)).expect("step");
    assert_eq!(st.status, TrackingCode::Stale, "no target yet");
    assert!(sp.velocity.iter().all(|v| *v == 0.0));
    let tool = forward(&m, &m.jvec(&q0.map(f64::to_radians)).expect("q"))
        .world_from_tool
        .translation;
    // A target 5 mm away: tracking moves the command toward it.
    tr.observe(&target(0, tool + Vector3::new(0.0, 0.005, 0.0)), 1_000_000);
    let (sp1, st1) = tr.step(&state(&m, 1_000_000, &q0)).expect("step");
    assert_eq!(st1.status, TrackingCode::Tracking);
    assert!(sp1.velocity.iter().any(|v| v.abs() > 1e-6));
    // 200 ms without an observation: stale, and the command stops where it is.
    let (sp2, st2) = tr.step(&state(&m, 201_000_000, &q0)).expect("step");
    assert_eq!(st2.status, TrackingCode::Stale);
    assert!(sp2.velocity.iter().all(|v| *v == 0.0));
    let (sp3, _) = tr.step(&state(&m, 202_000_000, &q0)).expect("step");
    assert_eq!(sp3.position, sp2.position, "holds still");
}

#[test]
fn near_a_singularity_it_halts_toward_it_and_may_move_away() {
    let m = model();
    // Elbow 2° from straight: condition number well above the halt threshold.
    let q = [0.0, 30.0, -2.0, 0.0, 75.0, 0.0];
    let qv = m.jvec(&q.map(f64::to_radians)).expect("q");
    assert!(condition_number(&m, &qv) > 100.0);
    let tool = forward(&m, &qv).world_from_tool.translation;
    let shoulder = Vector3::new(0.0, 0.0, 0.36);
    let outward = (tool - shoulder).normalize();
    for (dir, expect_halt) in [(outward, true), (-outward, false)] {
        let mut tr = tracker();
        tr.observe(&target(0, tool + dir * 0.05), 0);
        tr.step(&state(&m, 0, &q)).expect("step");
        let (sp, st) = tr.step(&state(&m, 1_000_000, &q)).expect("step");
        if expect_halt {
            assert_eq!(
                st.status,
                TrackingCode::Halted,
                "stretching further: halted"
            );
            assert!(sp.velocity.iter().all(|v| *v == 0.0));
        } else {
            assert_ne!(st.status, TrackingCode::Halted, "bending back: allowed");
            assert!(sp.velocity.iter().any(|v| v.abs() > 1e-6));
        }
    }
}

#[test]
fn an_aim_moves_the_command_to_the_node_then_tracks_and_an_interlock_holds_it() {
    let m = model();
    let q0 = [0.0, 30.0, -45.0, 0.0, 75.0, 0.0];
    let q1 = [10.0, 35.0, -40.0, 0.0, 70.0, 5.0];
    let q1r: Vec<f64> = q1.iter().map(|d: &f64| d.to_radians()).collect();
    let mut tr = tracker();
    tr.expect_proximity();
    let clear = |ms: u64, interlock: bool| Proximity {
        header: Header::new(ms * 1_000_000, "world"),
        distance_m: 0.2,
        interlock,
        ..Default::default()
    };
    tr.proximity(&clear(0, false));
    let tool = forward(&m, &m.jvec(&q1r).expect("q")).world_from_tool;
    tr.aim(Aim {
        header: Header::new(0, "world"),
        aim_seq: 1,
        mode: AimMode::Node,
        node: 7,
        q_to: q1r.clone(),
        direction: tool.rotation.column(2).into_owned().into(),
        speed_fraction: 0.5,
        accel_rad_s2: 1.0,
        next_ns: None,
    });
    let (_, st) = tr.step(&state(&m, 0, &q0)).expect("step");
    assert_eq!((st.status, st.aim_seq), (TrackingCode::Moving, Some(1)));
    // Interlocked mid-move: the command stops where it is.
    let mut t = 0;
    let mut before = Vec::new();
    for _ in 0..300 {
        t += 1;
        tr.proximity(&clear(t, false));
        before = tr
            .step(&state(&m, t * 1_000_000, &q0))
            .expect("step")
            .0
            .position;
    }
    tr.proximity(&clear(t + 1, true));
    for _ in 0..50 {
        t += 1;
        let (sp, st) = tr.step(&state(&m, t * 1_000_000, &q0)).expect("step");
        assert_eq!(st.status, TrackingCode::Holding);
        assert!(sp.velocity.iter().all(|v| *v == 0.0));
        for (a, b) in sp.position.iter().zip(&before) {
            assert!((a - b).abs() < 2e-3, "holds: {a} vs {b}");
        }
    }
    // Released: the move resumes and ends on the node's joints, then tracks from there.
    let on_tool = tool.translation; // sad_m 0: the tool point is the beam point
    let mut last = None;
    for _ in 0..5_000 {
        t += 1;
        tr.proximity(&clear(t, false));
        tr.observe(&target(t * 1_000_000, on_tool), t * 1_000_000);
        last = tr.step(&state(&m, t * 1_000_000, &q0));
    }
    let (sp, st) = last.expect("step");
    assert_eq!(st.status, TrackingCode::Tracking, "arrived and tracking");
    for (a, b) in sp.position.iter().zip(&q1r) {
        assert!((a - b).abs() < 1e-3, "at the node: {a} vs {b}");
    }
    // Silence from the monitor holds the arm too.
    let (_, st) = tr
        .step(&state(&m, (t + 60) * 1_000_000, &q0))
        .expect("step");
    assert_eq!(st.status, TrackingCode::Holding, "monitor silent for 60 ms");
}

#[test]
fn an_aim_at_joints_past_their_limits_is_refused_and_the_arm_holds() {
    let m = model();
    let q0 = [0.0, 30.0, -45.0, 0.0, 75.0, 0.0];
    let mut tr = tracker();
    let (first, _) = tr.step(&state(&m, 0, &q0)).expect("step");
    let mut q_to: Vec<f64> = q0.iter().map(|d: &f64| d.to_radians()).collect();
    q_to[0] = m.joints[0].limits.upper_rad; // at the limit: inside it by less than the margin
    tr.aim(Aim {
        aim_seq: 1,
        mode: AimMode::Node,
        q_to,
        direction: [0.0, 0.0, 1.0],
        speed_fraction: 0.5,
        accel_rad_s2: 1.0,
        ..Default::default()
    });
    for k in 1..100 {
        let (sp, st) = tr.step(&state(&m, k * 1_000_000, &q0)).expect("step");
        assert_eq!(st.status, TrackingCode::Holding);
        assert_eq!(sp.position, first.position, "holds");
    }
}

#[test]
fn the_condition_number_from_j_jt_is_the_svd_s() {
    let m = model();
    for q_deg in [
        [10.0, -30.0, 60.0, 20.0, -45.0, 15.0],
        [0.0, 0.0, 2.0, 0.0, 5.0, 0.0],
    ] {
        let qv = JVec::from_iterator(q_deg.iter().map(|d: &f64| d.to_radians()).chain([0.0]));
        let jac = jacobian(&m, &qv).0;
        let sv = jac.svd(false, false).singular_values;
        let svd = sv.max() / sv.min();
        let ours = condition_of(&jac);
        assert!((ours - svd).abs() <= 1e-6 * svd, "{ours} against {svd}");
    }
}
