//! The loop against answers the plant applies late (`pid/late.rs`).

use super::*;

/// The report arm following a small motion (0.02 rad on every joint, 4 s period, and a 2 mrad
/// step up at 1 s and 5 s, down at 3 s: a tracker's correction) for 6 s at 1 kHz with the
/// dataflows' gains, the plant applying a fraction of the answers late: after a late answer it
/// integrates with the last one it had, as `arm-plant` does in real time. A run of `len` late
/// answers starts on an on-time tick with probability `p` (seeded), from 0.1 s on (the plant is
/// taken over on time, as `arm-plant` requires). Returns the peak speed as a fraction of each
/// joint's limit, over all joints, and the controller.
fn with_late_answers(p: f64, len: u32, adapted: bool) -> (f64, JointPid) {
    let amp = 0.02;
    let m = pid_model();
    let q0 = start_pose(m);
    let (kp, ki, kd) = JointPid::tuned_gains(m, 100.0, 2.0);
    let params = Params {
        kp: m.slice(&kp).to_vec(),
        ki: m.slice(&ki).to_vec(),
        kd: m.slice(&kd).to_vec(),
        dynamics_feedforward: true,
        ..params(0.0, 0.0, 0.0)
    };
    let mut pid = JointPid::new(m.clone(), &params).expect("pid");
    if !adapted {
        pid = pid.unadapted();
    }
    let mut plant = beamflow_node_arm_plant_like::Plant::new(m.clone(), q0);
    let mut rng: u64 = 12345;
    let mut applied = vec![0.0; 6];
    let mut left = 0u32;
    let mut peak = 0.0f64;
    let w = 2.0 * std::f64::consts::PI / 4.0;
    let step = |k: u64| 0.002 * f64::from(k % 2000 >= 1000);
    for k in 0..6000u64 {
        let t = k as f64 * 1e-3;
        let phase = |j: usize| w * t + j as f64;
        let sp = JointSetpoint {
            header: Header::new(k * 1_000_000, "world"),
            position: (0..6)
                .map(|j| q0[j] + amp * (phase(j).sin() - (j as f64).sin()) + step(k))
                .collect(),
            velocity: (0..6).map(|j| amp * w * phase(j).cos()).collect(),
        };
        // The state says which effort the step that ended at it was integrated with.
        let s = JointState {
            effort: applied.clone(),
            ..state(k * 1_000_000, m.slice(&plant.q), m.slice(&plant.qd))
        };
        let e = pid.step(&s, Some(&sp)).expect("effort").0;
        rng = rng
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let u = (rng >> 11) as f64 / (1u64 << 53) as f64;
        if left == 0 && k >= 100 && u < p {
            left = len;
        }
        if left > 0 {
            left -= 1;
        } else {
            applied = e.effort;
        }
        plant.step(&applied);
        for j in 0..6 {
            peak = peak.max(plant.qd[j].abs() / m.joints[j].limits.velocity_rad_s);
        }
    }
    (peak, pid)
}

/// Answers the plant applies late are dead time in the velocity loop (`pid/late.rs`). Run at
/// the tuned limit whatever the delay, the loop oscillates and the light wrist overspeeds, as
/// it did in real time under load; with the limit lowered by the measured lateness, no joint
/// passes its speed limit in any of these cases, and an arm answered on time runs exactly as
/// tuned (the limit stays 1: lockstep is unchanged, bit for bit).
#[test]
fn late_answers_slow_the_loop_so_that_no_joint_overspeeds() {
    // (chance that a run of late answers starts on an on-time tick, its length)
    let mut overspeeds = 0;
    for (p, len) in [0.1, 0.3, 0.4, 0.6]
        .into_iter()
        .flat_map(|p| [1, 3, 5].map(|len| (p, len)))
    {
        let (unadapted, _) = with_late_answers(p, len, false);
        let (peak, pid) = with_late_answers(p, len, true);
        println!(
            "runs of {len} late from {p} of the ticks: peak speed {unadapted:.3} of \
             the limit as tuned, {peak:.3} adapted (limit down to {:.3}, {} of {} answers late)",
            pid.min_stability_limit,
            pid.lateness.late_answers,
            pid.lateness.late_answers + pid.lateness.on_time_answers,
        );
        overspeeds += u32::from(unadapted > 1.0);
        assert!(
            peak < 0.2,
            "runs of {len} late from {p}: {peak} of the speed limit"
        );
    }
    assert!(
        overspeeds >= 4,
        "as tuned only {overspeeds} cases overspeed"
    );
    let (peak, pid) = with_late_answers(0.0, 1, true);
    assert_eq!(pid.lateness.late_answers, 0);
    assert!(
        pid.lateness.on_time_answers > 5900,
        "{}",
        pid.lateness.on_time_answers
    );
    assert_eq!(pid.min_stability_limit, STABILITY_LIMIT);
    assert!(peak < 0.3, "{peak}");
}
