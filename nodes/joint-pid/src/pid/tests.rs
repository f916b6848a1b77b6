use super::*;
use beamflow_robots::arm::load_model;

fn model() -> ArmModel {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/lbr-iiwa-report.yaml");
    load_model(&path).expect("model")
}

fn params(kp: f64, ki: f64, kd: f64) -> Params {
    Params {
        model: String::new(),
        kp: vec![kp; 6],
        ki: vec![ki; 6],
        kd: vec![kd; 6],
        integral_limit_fraction: 0.2,
        gravity_feedforward: true,
        dynamics_feedforward: false,
        setpoint_timeout_s: 0.1,
        proximity_stale_s: 0.05,
        lockstep_wait_ms: 100.0,
        lockstep: true,
        omega_rad_s: 100.0,
        integral_zero_rad_s: 2.0,
    }
}

fn state(t_ns: u64, q: &[f64], qd: &[f64]) -> JointState {
    JointState {
        header: Header::new(t_ns, "world"),
        position: q.to_vec(),
        velocity: qd.to_vec(),
        effort: vec![0.0; q.len()],
        safety: None,
    }
}

fn setpoint(t_ns: u64, q: &[f64]) -> JointSetpoint {
    JointSetpoint {
        header: Header::new(t_ns, "world"),
        position: q.to_vec(),
        velocity: vec![0.0; q.len()],
    }
}

/// Step response of PID + the report arm (RK4, 1 kHz, gravity feed-forward), one joint at a
/// time while the others hold: a 5 mrad step (inside the linear range: no torque
/// saturates) overshoots less than 10 % and settles within 2 % in under 2 s on every joint.
/// The stability scale (×0.57 at this pose) slows the loop and keeps its damping ratio; the
/// slow integrator (zero at 2 rad/s, "small integral" as the report tuned it) leaves a
/// tail: figures in the node's README. (Stepping all joints at once, the light θ5 is pushed by the heavy joints through
/// M's off-diagonal terms and overshoots ~30 %: a setpoint generator must not send steps.)
#[test]
fn step_response_overshoot_and_settling_time() {
    const STEP: f64 = 0.005;
    let m = model();
    let q0 = m.jvec(&[0.0, 0.5, -0.8, 0.0, 1.3, 0.0]).expect("q0");
    for j in 0..6 {
        let mut plant = beamflow_node_arm_plant_like::Plant::new(m.clone(), q0);
        let mut pid = JointPid::new(
            m.clone(),
            &Params {
                // Gains tuned at ω_n = 40 rad/s, ζ = 1 on the diagonal of M at the start pose
                // (kp = Iω², kd = 2ζIω), integral zero at 2 rad/s: an earlier tuning of
                // dataflows/tracking.yaml, which now uses ω_n = 100 rad/s.
                kp: vec![6228.3, 9928.8, 2630.2, 110.9, 105.1, 11.5],
                ki: vec![12456.6, 19857.6, 5260.4, 221.9, 210.1, 23.0],
                kd: vec![311.415, 496.441, 131.509, 5.547, 5.253, 0.576],
                ..params(0.0, 0.0, 0.0)
            },
        )
        .expect("pid");
        let mut target = m.slice(&q0).to_vec();
        target[j] += STEP;
        let (mut overshoot, mut settled_at) = (0.0f64, None::<f64>);
        for k in 0..2000u64 {
            let s = state(k * 1_000_000, m.slice(&plant.q), m.slice(&plant.qd));
            let (e, _) = pid
                .step(&s, Some(&setpoint(k * 1_000_000, &target)))
                .expect("effort");
            plant.step(&e.effort);
            let rel = (plant.q[j] - target[j]) / STEP;
            overshoot = overshoot.max(rel);
            if rel.abs() > 0.02 {
                settled_at = None;
            } else if settled_at.is_none() {
                settled_at = Some(k as f64 * 1e-3);
            }
        }
        let settled = settled_at.expect("settles");
        println!(
            "PID step 5 mrad, joint {}: overshoot {:.1} %, 2 % settling {settled:.3} s \
             (stability scale ×{:.3})",
            m.joints[j].name,
            overshoot * 100.0,
            pid.min_damping_scale
        );
        assert!(overshoot < 0.10, "joint {j}: overshoot {overshoot}");
        assert!(settled < 2.0, "joint {j}: settling {settled} s");
    }
}

/// A setpoint jump of 0.5 rad on one joint at a time, with the stiff gains of the tracking
/// dataflow: each joint is driven into the speed band and never exceeds its limit (peaks
/// 0.60–0.79 of it). Known limit: with a 1 rad jump θ4 overspeeds (1.0–1.17 of its limit),
/// because braking it while the links above swing under gravity needs more than its
/// 110 N·m. No controller can do better against a torque limit; the tracker's velocity
/// scaling never sends such jumps.
#[test]
fn speed_protection_holds_each_joint_to_its_speed_limit() {
    let m = model();
    let q0 = m.jvec(&[0.0, 0.5, -0.8, 0.0, 1.3, 0.0]).expect("q0");
    let vmax = m.velocity_limits();
    for j in 0..6 {
        let mut plant = beamflow_node_arm_plant_like::Plant::new(m.clone(), q0);
        let mut pid = JointPid::new(
            m.clone(),
            &Params {
                kp: vec![38926.9, 62055.1, 16438.6, 693.4, 656.7, 72.0],
                ki: vec![77853.8, 124110.2, 32877.2, 1386.8, 1313.4, 144.0],
                kd: vec![778.538, 1241.102, 328.773, 13.867, 13.133, 1.44],
                ..params(0.0, 0.0, 0.0)
            },
        )
        .expect("pid");
        let mut far = m.slice(&q0).to_vec();
        far[j] += if far[j] > 0.0 { -0.5 } else { 0.5 };
        let mut peak = 0.0f64;
        for k in 0..3000u64 {
            let s = state(k * 1_000_000, m.slice(&plant.q), m.slice(&plant.qd));
            let (e, _) = pid
                .step(&s, Some(&setpoint(k * 1_000_000, &far)))
                .expect("effort");
            plant.step(&e.effort);
            peak = peak.max(plant.qd[j].abs() / vmax[j]);
        }
        println!(
            "joint {j}: peak speed {peak:.3} of the limit, protection active {} ticks",
            pid.speed_guard_ticks
        );
        assert!(
            pid.speed_guard_ticks > 0,
            "joint {j}: the test must reach the speed limit"
        );
        assert!(peak <= 1.0, "joint {j}: peak speed {peak} of the limit");
    }
}

#[test]
fn anti_windup_bounds_the_integral_when_the_output_saturates() {
    let m = model();
    let mut pid = JointPid::new(m.clone(), &params(100.0, 1000.0, 0.0)).expect("pid");
    let q = [0.0, 0.5, -0.8, 0.0, 1.3, 0.0];
    // An unreachable setpoint for 5 s: the output saturates and the integral must stop.
    let far: Vec<f64> = q.iter().map(|v| v + 2.0).collect();
    for k in 0..5000u64 {
        pid.step(
            &state(k * 1_000_000, &q, &[0.0; 6]),
            Some(&setpoint(k * 1_000_000, &far)),
        );
    }
    let limits = m.effort_limits();
    for i in 0..6 {
        assert!(
            pid.ki[i] * pid.integral[i].abs() <= 0.2 * limits[i] + 1e-9,
            "joint {i}"
        );
    }
    // Back on target: the effort is not pinned at the limit by a wound-up integral.
    let (e, _) = pid
        .step(
            &state(5_000_000_000, &q, &[0.0; 6]),
            Some(&setpoint(5_000_000_000, &q)),
        )
        .expect("e");
    let g = gravity_torques(&m, &m.jvec(&q).expect("q"));
    for i in 0..6 {
        assert!(
            (e.effort[i] - g[i]).abs() <= 0.2 * limits[i] + 1e-9,
            "joint {i}: {}",
            e.effort[i]
        );
    }
}

#[test]
fn stale_setpoint_holds_the_last_commanded_position_and_invalid_state_gives_nothing() {
    let m = model();
    let mut pid = JointPid::new(m, &params(100.0, 0.0, 10.0)).expect("pid");
    let q = [0.0, 0.5, -0.8, 0.0, 1.3, 0.0];
    let sp: Vec<f64> = q.iter().map(|v| v + 0.01).collect();
    let (_, mode) = pid
        .step(&state(0, &q, &[0.0; 6]), Some(&setpoint(0, &sp)))
        .expect("e");
    assert_eq!(mode, PidMode::Tracking);
    let (e, mode) = pid
        .step(&state(200_000_000, &q, &[0.0; 6]), Some(&setpoint(0, &q)))
        .expect("e");
    assert_eq!(mode, PidMode::Holding);
    // Still pulling toward the last fresh setpoint (q + 0.01), not toward the stale one.
    // kp·e = 1 N·m, times the stability scale squared (the P gain scales as s²).
    let qv = pid_model().jvec(&q).expect("q");
    let g = gravity_torques(pid_model(), &qv);
    let s = pid.damping_scale(&qv, 1e-3);
    assert!(
        (e.effort[0] - g[0] - s * s).abs() < 1e-9,
        "{} vs {}",
        e.effort[0] - g[0],
        s * s
    );
    assert!(
        pid.step(&state(300_000_000, &q[..3], &[0.0; 3]), None)
            .is_none()
    );
}

/// The report arm's start pose in the tracking dataflows (its `home`), rad.
fn start_pose(m: &ArmModel) -> JVec {
    let deg = [0.0f64, 30.0, -45.0, 0.0, 75.0, 0.0];
    m.jvec(&deg.map(f64::to_radians)).expect("q0")
}

fn pid_model() -> &'static ArmModel {
    static M: std::sync::OnceLock<ArmModel> = std::sync::OnceLock::new();
    M.get_or_init(model)
}

/// A minimal plant for the unit tests (the real node is `arm-plant`).
/// The gains of the tracking dataflows (ω = 100 rad/s on M's diagonal) make the coupled
/// arm's sampled velocity loop unstable as they stand: λ(dt·M⁻¹Kd) ≈ 2.2 at the start pose.
/// Unscaled, the arm holding a pose after a 2 mrad nudge chatters (torque flips sign at its
/// limit every tick); with the stability scale it settles, torques far from the limits.
#[test]
fn the_dataflow_gains_are_scaled_to_a_stable_sampled_loop() {
    let m = model();
    let q0 = start_pose(&m);
    let p = Params {
        kp: vec![38926.9, 62055.1, 16438.6, 693.4, 656.7, 72.0],
        ki: vec![77853.8, 124110.2, 32877.2, 1386.8, 1313.4, 144.0],
        kd: vec![778.538, 1241.102, 328.773, 13.867, 13.133, 1.44],
        ..params(0.0, 0.0, 0.0)
    };
    let limits = m.effort_limits();
    // (flips at a torque limit in the last 0.5 s, peak torque fraction there, final speed)
    let run = |stable: bool| {
        let mut pid = JointPid::new(m.clone(), &p).expect("pid");
        let scale = pid.damping_scale(&q0, 1e-3);
        let mut plant = beamflow_node_arm_plant_like::Plant::new(m.clone(), q0);
        let mut target = m.slice(&q0).to_vec();
        target[1] += 0.002;
        target[2] -= 0.002;
        let (mut flips, mut peak, mut last) = (0u32, 0.0f64, vec![0.0f64; 6]);
        for k in 0..1500u64 {
            let s = state(k * 1_000_000, m.slice(&plant.q), m.slice(&plant.qd));
            let mut e = if stable {
                pid.step(&s, Some(&setpoint(k * 1_000_000, &target)))
                    .expect("effort")
                    .0
            } else {
                pid.step_unscaled(&s, Some(&setpoint(k * 1_000_000, &target)))
            };
            for (i, tau) in e.effort.iter_mut().enumerate() {
                if k >= 1000 {
                    let f = tau.abs() / limits[i];
                    peak = peak.max(f);
                    if f > 0.99 && tau.signum() != last[i].signum() {
                        flips += 1;
                    }
                }
                last[i] = *tau;
            }
            plant.step(&e.effort);
        }
        (
            scale,
            flips,
            peak,
            m.slice(&plant.qd)
                .iter()
                .map(|v| v.abs())
                .fold(0.0, f64::max),
        )
    };
    let (scale, flips, peak, speed) = run(true);
    println!(
        "scaled ×{scale:.3}: {flips} flips at a limit, peak {peak:.3} of the limit, final speed {speed:.2e} rad/s"
    );
    assert!(
        scale < 0.6,
        "the dataflow gains should need scaling: ×{scale}"
    );
    assert_eq!(flips, 0);
    assert!(peak < 0.6, "peak torque {peak} of the limit while holding");
    assert!(speed < 1e-3, "still moving at {speed} rad/s");
    let (_, flips, peak, _) = run(false);
    println!("unscaled: {flips} flips at a limit, peak {peak:.3} of the limit");
    assert!(
        flips > 100,
        "unscaled gains did not chatter ({flips} flips)"
    );
}

/// Tuned from the model at its home pose, the gains are the ones the dataflows used to list
/// (computed the same way by hand): ω = 100 rad/s, integral zero at 2 rad/s.
#[test]
fn tuned_gains_follow_the_mass_matrix_at_home() {
    let m = model();
    assert_eq!(m.home_rad.as_ref().map(Vec::len), Some(6));
    let (kp, ki, kd) = JointPid::tuned_gains(&m, 100.0, 2.0);
    let listed_kp = [38926.9, 62055.1, 16438.6, 693.4, 656.7, 72.0];
    let listed_kd = [778.538, 1241.102, 328.773, 13.867, 13.133, 1.44];
    for i in 0..6 {
        assert!((kp[i] - listed_kp[i]).abs() < 0.1, "kp[{i}] {}", kp[i]);
        assert!((kd[i] - listed_kd[i]).abs() < 0.01, "kd[{i}] {}", kd[i]);
        assert!((ki[i] - 2.0 * kp[i]).abs() < 1e-9);
    }
}

mod beamflow_node_arm_plant_like {
    use beamflow_robots::arm::{ArmModel, ArmState, JVec, rk4_step};
    pub struct Plant {
        m: ArmModel,
        pub q: JVec,
        pub qd: JVec,
    }
    impl Plant {
        pub fn new(m: ArmModel, q: JVec) -> Self {
            Self {
                m,
                q,
                qd: JVec::zeros(),
            }
        }
        pub fn step(&mut self, tau: &[f64]) {
            let t = self.m.jvec(tau).unwrap_or_default();
            let s = rk4_step(
                &self.m,
                &ArmState {
                    q: self.q,
                    qd: self.qd,
                },
                &t,
                1e-3,
            );
            self.q = s.q;
            self.qd = s.qd;
        }
    }
}

/// The stability eigenvalue tracked tick to tick (certified power iteration) against a full
/// decomposition at every pose of a 10 s sweep at 1 kHz through the whole arm, every joint
/// up to 1.2 rad/s (the report arm's slowest joint limit is 1.71 rad/s): never below it
/// (the scale is never too permissive), at most a part in a million above it.
#[test]
fn the_tracked_stability_scale_is_the_exact_one_within_a_part_in_a_million() {
    let m = model();
    let p = Params {
        kd: vec![778.538, 1241.102, 328.773, 13.867, 13.133, 1.44],
        ..params(0.0, 0.0, 0.0)
    };
    let mut tracked = JointPid::new(m.clone(), &p).expect("pid");
    let (mut worst, mut scaled) = (0.0_f64, 0);
    for k in 0..10_000 {
        let t = k as f64 * 1e-3;
        let q: Vec<f64> = (0..6)
            .map(|i| {
                let w = 0.3 + 0.1 * i as f64;
                1.2 * (w * t + i as f64).sin() + 0.3 * (2.0 * w * t).cos()
            })
            .collect();
        let q = m.jvec(&q).expect("q");
        let got = tracked.damping_scale(&q, 1e-3);
        let exact = JointPid::new(m.clone(), &p)
            .expect("pid")
            .damping_scale(&q, 1e-3);
        assert!(
            got <= exact,
            "tick {k}: scale {got} above the exact {exact}"
        );
        worst = worst.max((exact - got) / exact);
        scaled += usize::from(exact < 1.0);
    }
    let fallbacks = tracked.top.fallbacks;
    println!("worst {worst:e}, {fallbacks} fallbacks in 10 000 ticks, {scaled} scaled");
    assert!(scaled > 5000, "the sweep must exercise the scale: {scaled}");
    assert!(worst < 2e-6, "worst relative difference {worst:e}");
    assert!(
        fallbacks < 100,
        "{fallbacks} of 10 000 ticks needed the full decomposition"
    );
}

mod late;
