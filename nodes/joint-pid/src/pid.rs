//! The pure controller: PID per joint, gravity and dynamics feed-forward, anti-windup, speed
//! protection and the sampled-loop stability scale (the maths of the crate doc), lowered when
//! the plant applies answers late ([`late`]).

pub mod late;

use beamflow_messages::{Header, JointEffort, JointSetpoint, JointState};
use beamflow_robots::arm::eigen::TopEigen;
use beamflow_robots::arm::{ArmModel, JVec, MAX_DOF, gravity_torques, mass_matrix, rnea};
use nalgebra::SMatrix;

use crate::Params;
use late::Lateness;

type Matrix7 = SMatrix<f64, MAX_DOF, MAX_DOF>;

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
    /// Ticks the arm reported a safety stop (braking, braked): answered with the holding
    /// torque of the measured state, the integral reset.
    pub safety_ticks: u64,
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
    /// The stability eigenvalue, tracked tick to tick.
    top: TopEigen<MAX_DOF>,
    /// How often the plant applied the answers late.
    pub lateness: Lateness,
    /// Tests only: keep the stability limit whatever the lateness.
    #[cfg(test)]
    unadapted: bool,
    /// The lowest stability limit used so far.
    pub min_stability_limit: f64,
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
            safety_ticks: 0,
            speed_guard_ticks: 0,
            damping_scaled_ticks: 0,
            min_damping_scale: 1.0,
            unscaled: false,
            period_s: 1e-3,
            top: TopEigen::default(),
            lateness: Lateness::default(),
            #[cfg(test)]
            unadapted: false,
            min_stability_limit: STABILITY_LIMIT,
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
    ///
    /// λ is tracked from tick to tick ([`TopEigen`]: power iteration on dt·Kd^½ M⁻¹ Kd^½ by
    /// the Cholesky factor of M, certified by a second factorisation, of M − (dt/μ) Kd, which
    /// exists only if every eigenvalue is ≤ μ), at most a part in a million above the exact
    /// value (the scale as much below it); a full decomposition where the certificate fails.
    pub fn damping_scale(&mut self, q: &JVec, dt: f64) -> f64 {
        let n = self.model.dof();
        let m = mass_matrix(&self.model, q);
        let Some(chol) = m.cholesky() else {
            return 1.0;
        };
        let mut k = JVec::zeros();
        let mut k_half = JVec::zeros();
        for i in 0..n {
            k[i] = self.kd[i];
            k_half[i] = self.kd[i].sqrt();
        }
        let apply = |x: &JVec| chol.solve(&k_half.component_mul(x)).component_mul(&k_half) * dt;
        let certify = |mu: f64| {
            (m - Matrix7::from_diagonal(&k) * (dt / mu))
                .cholesky()
                .is_some()
        };
        let exact = || {
            let mut a = chol.inverse();
            for i in 0..MAX_DOF {
                for j in 0..MAX_DOF {
                    a[(i, j)] *= k_half[i] * k_half[j] * dt;
                }
            }
            let e = a.symmetric_eigen();
            let top = e.eigenvalues.imax();
            (e.eigenvalues[top], e.eigenvectors.column(top).into_owned())
        };
        let lambda = self.top.largest(apply, certify, exact);
        let limit = self.stability_limit();
        self.min_stability_limit = self.min_stability_limit.min(limit);
        if lambda > limit { limit / lambda } else { 1.0 }
    }

    /// The largest eigenvalue of dt·M⁻¹Kd allowed now: [`STABILITY_LIMIT`], lowered while the
    /// plant applies answers late ([`late`]).
    pub fn stability_limit(&self) -> f64 {
        #[cfg(test)]
        if self.unadapted {
            return STABILITY_LIMIT;
        }
        self.lateness.limit(STABILITY_LIMIT)
    }

    /// Tests only: keep the stability limit whatever the lateness (the oscillation it
    /// prevents).
    #[cfg(test)]
    fn unadapted(mut self) -> Self {
        self.unadapted = true;
        self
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
        // Which answer the plant integrated the last step with (before the state resets).
        let period_ns = (self.period_s * 1.5e9) as u64;
        self.lateness.on_state(state, n, period_ns);
        self.interlock_ticks += u64::from(self.interlocked);
        // The arm stopped on its own (its controller lost us): restart from the measured
        // state, so that the takeover is bumpless: hold where it is, nothing integrated.
        let arm_stopped = state.safety.is_some();
        if arm_stopped {
            self.safety_ticks += 1;
            self.integral = JVec::zeros();
            self.hold = Some(q);
        }
        let fresh = setpoint.filter(|s| {
            !self.interlocked
                && !arm_stopped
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
        let answer = self.model.jvec(&tau).unwrap_or_default();
        self.lateness.answered(t, answer);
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
mod tests;
