//! The pure controller: PID per joint, gravity and dynamics feed-forward, anti-windup, speed
//! protection and the sampled-loop stability scale (the maths of the crate doc).

use beamflow_messages::{Header, JointEffort, JointSetpoint, JointState};
use beamflow_robots::arm::{ArmModel, JVec, MAX_DOF, gravity_torques, mass_matrix, rnea};

use crate::Params;

/// Why an effort was computed the way it was.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PidMode {
    /// Following a fresh setpoint.
    Tracking,
    /// Holding the last commanded position (stale or no setpoint).
    Holding,
}

/// The pure controller.
pub struct JointPid {
    model: ArmModel,
    kp: JVec,
    ki: JVec,
    kd: JVec,
    i_limit: JVec,
    gravity_ff: bool,
    dynamics_ff: bool,
    last_setpoint_velocity: Option<(u64, JVec)>,
    qdd_d_filtered: JVec,
    timeout_ns: u64,
    integral: JVec,
    last_stamp: Option<u64>,
    hold: Option<JVec>,
    /// The proximity interlock holds the arm where it was when it rose.
    interlocked: bool,
    /// Ticks answered under the interlock.
    pub interlock_ticks: u64,
    /// Joint-ticks where the speed protection acted.
    pub speed_guard_ticks: u64,
    /// Ticks where the PD gains were scaled down for sampled-loop stability.
    pub damping_scaled_ticks: u64,
    /// The smallest such scale so far.
    pub min_damping_scale: f64,
    /// Tests only: skip the stability scale.
    unscaled: bool,
    /// The control period, s (the shortest state-to-state step seen; 1 ms before any).
    period_s: f64,
}

/// The largest eigenvalue of dt·M⁻¹Kd the PD may reach (see [`JointPid::damping_scale`]):
/// the bound beyond which the velocity loop overshoots every tick (2 is the edge of
/// instability). 0.5 was measured too: no better for stability, and the slower loop lagged the
/// report's circle by 0.18 mm instead of 0.06 mm.
pub const STABILITY_LIMIT: f64 = 1.0;

/// Time constant of the low-pass on the desired acceleration (differenced setpoint
/// velocities), s.
pub const ACCEL_FILTER_S: f64 = 0.005;

/// Fraction of a joint's speed limit the controller's velocity command is saturated at.
pub const SPEED_GUARD: f64 = 0.6;

impl JointPid {
    /// A controller for `model` with `params` (gains must have one value per joint).
    pub fn new(model: ArmModel, params: &Params) -> Result<Self, String> {
        let n = model.dof();
        let (kp, ki, kd) = if params.kp.is_empty() {
            Self::tuned_gains(&model, params.omega_rad_s, params.integral_zero_rad_s)
        } else {
            if params.kp.len() != n {
                return Err(format!(
                    "{} gains per term for a {n}-joint model",
                    params.kp.len()
                ));
            }
            let g = |v: &[f64]| model.jvec(v).unwrap_or_default();
            (g(&params.kp), g(&params.ki), g(&params.kd))
        };
        Ok(Self {
            kp,
            ki,
            kd,
            i_limit: model.effort_limits() * params.integral_limit_fraction,
            gravity_ff: params.gravity_feedforward,
            dynamics_ff: params.dynamics_feedforward,
            last_setpoint_velocity: None,
            qdd_d_filtered: JVec::zeros(),
            timeout_ns: (params.setpoint_timeout_s * 1e9) as u64,
            integral: JVec::zeros(),
            last_stamp: None,
            hold: None,
            interlocked: false,
            interlock_ticks: 0,
            speed_guard_ticks: 0,
            damping_scaled_ticks: 0,
            min_damping_scale: 1.0,
            unscaled: false,
            period_s: 1e-3,
            model,
        })
    }

    /// Gains tuned on the diagonal of M at the model's home pose (zeros if it has none):
    /// kp = M_ii ω², kd = 2 M_ii ω, ki = kp · z. The stability scale then bounds them on the coupled
    /// arm (see [`JointPid::damping_scale`]).
    pub fn tuned_gains(model: &ArmModel, omega: f64, z: f64) -> (JVec, JVec, JVec) {
        let home = model
            .home_rad
            .as_deref()
            .and_then(|h| model.jvec(h))
            .unwrap_or_else(JVec::zeros);
        let m = mass_matrix(model, &home);
        let (mut kp, mut ki, mut kd) = (JVec::zeros(), JVec::zeros(), JVec::zeros());
        for i in 0..model.dof() {
            kp[i] = m[(i, i)] * omega * omega;
            kd[i] = 2.0 * m[(i, i)] * omega;
            ki[i] = kp[i] * z;
        }
        (kp, ki, kd)
    }

    /// The factor (≤ 1) on the PD gains that keeps the sampled velocity loop stable at `q`.
    ///
    /// Per joint, a gain kd on a sampled loop of period dt is stable while kd·dt/I < 2 (it
    /// flips sign every tick beyond 1). With the joints coupled, I is not M's diagonal but
    /// the arm's inertia along its least inert direction: the largest eigenvalue λ of
    /// dt·Kd^½ M⁻¹(q) Kd^½ (the same as dt·M⁻¹Kd's) must stay below 1. Gains tuned on
    /// the diagonal at the start pose (kd = 2 M_ii ω) can break this elsewhere: on the report
    /// arm's circle, the shoulder and elbow chattered bang-bang between their torque limits
    /// every tick. Above [`STABILITY_LIMIT`] the gains are scaled down to it (kd by the factor s,
    /// kp by s², ki by s³: the loop slows by s and keeps its damping ratio).
    pub fn damping_scale(&self, q: &JVec, dt: f64) -> f64 {
        let n = self.model.dof();
        let m = mass_matrix(&self.model, q);
        let Some(chol) = m.cholesky() else {
            return 1.0;
        };
        let m_inv = chol.inverse();
        let mut a = m_inv;
        for i in 0..MAX_DOF {
            for j in 0..MAX_DOF {
                let (ki, kj) = if i < n && j < n {
                    (self.kd[i], self.kd[j])
                } else {
                    (0.0, 0.0)
                };
                a[(i, j)] = m_inv[(i, j)] * (ki * kj).sqrt() * dt;
            }
        }
        let lambda = a.symmetric_eigenvalues().max();
        if lambda > STABILITY_LIMIT {
            STABILITY_LIMIT / lambda
        } else {
            1.0
        }
    }

    /// [`JointPid::step`] with the stability scale forced to 1 (tests: the chatter it prevents).
    #[cfg(test)]
    fn step_unscaled(
        &mut self,
        state: &JointState,
        setpoint: Option<&JointSetpoint>,
    ) -> JointEffort {
        self.unscaled = true;
        let e = self.step(state, setpoint).expect("effort").0;
        self.unscaled = false;
        e
    }

    /// The proximity monitor's interlock: while it is raised every setpoint is ignored and the
    /// arm held where it was measured on the first tick of the interlock.
    pub fn set_interlock(&mut self, on: bool) {
        if on && !self.interlocked {
            // The hold position is taken from the next state.
            self.hold = None;
        }
        self.interlocked = on;
    }

    /// The effort for `state`, following `setpoint` if it is fresh. An invalid state (wrong
    /// length) gives `None`: no effort is better than a wild one (the plant reuses its last).
    pub fn step(
        &mut self,
        state: &JointState,
        setpoint: Option<&JointSetpoint>,
    ) -> Option<(JointEffort, PidMode)> {
        let n = self.model.dof();
        if state.position.len() != n || state.velocity.len() != n {
            return None;
        }
        let q = self.model.jvec(&state.position)?;
        let qd = self.model.jvec(&state.velocity)?;
        let t = state.header.stamp_ns;
        let dt = self
            .last_stamp
            .map(|l| t.saturating_sub(l) as f64 * 1e-9)
            .unwrap_or(0.0);
        self.last_stamp = Some(t);
        self.interlock_ticks += u64::from(self.interlocked);
        let fresh = setpoint.filter(|s| {
            !self.interlocked
                && s.position.len() == n
                && s.velocity.len() == n
                && t.saturating_sub(s.header.stamp_ns) <= self.timeout_ns
        });
        let (q_d, qd_d, mode) = match fresh {
            Some(s) => {
                let q_d = self.model.jvec(&s.position)?;
                self.hold = Some(q_d);
                (q_d, self.model.jvec(&s.velocity)?, PidMode::Tracking)
            }
            None => (*self.hold.get_or_insert(q), JVec::zeros(), PidMode::Holding),
        };
        // The desired acceleration, from successive setpoint velocities (new setpoints only).
        let qdd_d = match fresh {
            Some(s) if self.dynamics_ff => {
                let stamp = s.header.stamp_ns;
                if let Some((t_prev, v_prev)) = self.last_setpoint_velocity
                    && stamp > t_prev
                {
                    let raw = (qd_d - v_prev) / ((stamp - t_prev) as f64 * 1e-9);
                    let a = (dt / (ACCEL_FILTER_S + dt)).clamp(0.0, 1.0);
                    self.qdd_d_filtered += (raw - self.qdd_d_filtered) * a;
                }
                if self
                    .last_setpoint_velocity
                    .is_none_or(|(t_prev, _)| stamp > t_prev)
                {
                    self.last_setpoint_velocity = Some((stamp, qd_d));
                }
                self.qdd_d_filtered
            }
            _ => {
                self.last_setpoint_velocity = None;
                self.qdd_d_filtered = JVec::zeros();
                JVec::zeros()
            }
        };
        // Feed-forward from the arm model: gravity, and with `dynamics_feedforward` the whole
        // inverse dynamics of the desired motion at the measured configuration,
        // τ_ff = M(q) q̈_d + C(q, q̇_d) q̇_d + g(q) (Siciliano et al., Robotics, 2009, §8.5:
        // PD control with feed-forward compensation), so the feedback only corrects the model's
        // error and the disturbances.
        let g = if self.dynamics_ff && mode == PidMode::Tracking {
            rnea(&self.model, &q, &qd_d, &qdd_d, self.gravity_ff)
        } else if self.gravity_ff {
            gravity_torques(&self.model, &q)
        } else {
            JVec::zeros()
        };
        // The loop's period: the shortest step seen (a stalled tick must not retune it).
        if dt > 0.0 {
            self.period_s = self.period_s.min(dt);
        }
        let damping = if self.unscaled {
            1.0
        } else {
            self.damping_scale(&q, self.period_s)
        };
        self.min_damping_scale = self.min_damping_scale.min(damping);
        self.damping_scaled_ticks += u64::from(damping < 1.0);
        let limits = self.model.effort_limits();
        let mut tau = vec![0.0; n];
        // Scaled as a whole loop: kd·s, kp·s², ki·s³ slow it by s and keep its damping ratio
        // and the integrator's place relative to the PD's corner.
        let (s1, s2, s3) = (damping, damping * damping, damping * damping * damping);
        for i in 0..n {
            let (kp, ki, kd) = (self.kp[i] * s2, self.ki[i] * s3, self.kd[i] * s1);
            let e = q_d[i] - q[i];
            let unsat = kp * e + ki * self.integral[i] + kd * (qd_d[i] - qd[i]) + g[i];
            // Conditional integration: not while the torque is saturated in the error's
            // direction, nor while the velocity command is (the speed protection below).
            let vmax = SPEED_GUARD * self.model.joints[i].limits.velocity_rad_s;
            let speed_saturated = kd > 0.0 && (qd_d[i] + kp / kd * e).abs() > vmax;
            let saturated_same_way = unsat.abs() >= limits[i] && unsat.signum() == e.signum();
            if !saturated_same_way && !speed_saturated && ki > 0.0 {
                let bound = self.i_limit[i] / ki;
                self.integral[i] = (self.integral[i] + e * dt).clamp(-bound, bound);
            }
            // PD as a velocity loop: kp·e + kd·(q̇_d − q̇) = kd·(v_cmd − q̇) with
            // v_cmd = q̇_d + (kp/kd)·e. Saturating v_cmd at SPEED_GUARD of the speed limit
            // changes nothing in the linear range and bounds the speed outside it (a
            // first-order velocity loop does not overshoot): speed protection whatever the
            // setpoint does.
            let pd = if kd > 0.0 {
                let raw = qd_d[i] + kp / kd * e;
                let v = raw.clamp(-vmax, vmax);
                self.speed_guard_ticks += u64::from(v != raw);
                kd * (v - qd[i])
            } else {
                kp * e
            };
            let i_term = (ki * self.integral[i]).clamp(-self.i_limit[i], self.i_limit[i]);
            let u = pd + i_term + g[i];
            tau[i] = u.clamp(-limits[i], limits[i]);
        }
        Some((
            JointEffort {
                header: Header::new(t, "world"),
                effort: tau,
            },
            mode,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use beamflow_robots::arm::load_model;

    fn model() -> ArmModel {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../models/lbr-iiwa-report.yaml");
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
        let q0 = m
            .jvec(&[
                0.0,
                30f64.to_radians(),
                -45f64.to_radians(),
                0.0,
                75f64.to_radians(),
                0.0,
            ])
            .expect("q0");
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
}
