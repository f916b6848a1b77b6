//! Moves between nodes: the time-optimal synchronised joint-space move along the straight line
//! from one node's joints to the next, within every joint's speed and acceleration limits, and
//! collision-checked along its length (the report's "along the desired trajectory with an
//! enhanced speed").
//!
//! On the straight joint-space path q(s) = q₀ + s Δ, s ∈ [0, 1], the limits are
//! |Δᵢ| ṡ ≤ vᵢ and |Δᵢ| s̈ ≤ aᵢ, so ṡ ≤ min vᵢ/|Δᵢ| and |s̈| ≤ min aᵢ/|Δᵢ|; with constant bounds
//! the time-optimal profile in s is bang–coast–bang (a trapezoid, or a triangle when the
//! speed bound is not reached): Pontryagin's principle for a double integrator (e.g. Lynch &
//! Park, *Modern Robotics*, 2017, §9.2.2, the trapezoidal time scaling, and §9.4 for
//! time-optimal scaling along a path). Every joint starts and stops together.
//!
//! KUKA publishes no joint accelerations for the LBR iiwa: `accel_rad_s2` is an assumption, a
//! parameter of the move.

use beamflow_robots::arm::{JVec, MAX_DOF};

use crate::room::Scene;

/// The limits of a move.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MoveLimits {
    /// Per joint speed, rad/s.
    pub speed_rad_s: JVec,
    /// Per joint acceleration, rad/s².
    pub accel_rad_s2: JVec,
}

impl MoveLimits {
    /// The arm's own speed limits scaled by `speed_fraction`, and one acceleration for every
    /// joint.
    pub fn of(scene: &Scene, speed_fraction: f64, accel_rad_s2: f64) -> MoveLimits {
        let mut speed = JVec::zeros();
        let mut accel = JVec::zeros();
        for (i, j) in scene.model.joints.iter().enumerate() {
            speed[i] = j.limits.velocity_rad_s * speed_fraction;
            accel[i] = accel_rad_s2;
        }
        MoveLimits {
            speed_rad_s: speed,
            accel_rad_s2: accel,
        }
    }
}

/// A synchronised straight-line move in joint space.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Move {
    /// Start, rad.
    pub from: JVec,
    /// End, rad.
    pub to: JVec,
    /// Path speed bound, 1/s.
    s_dot: f64,
    /// Path acceleration bound, 1/s².
    s_ddot: f64,
    /// Time spent accelerating (and braking), s.
    ramp_s: f64,
    /// Total duration, s.
    pub duration_s: f64,
}

impl Move {
    /// The time-optimal move from `from` to `to` within `limits` (dof joints).
    pub fn new(from: JVec, to: JVec, dof: usize, limits: &MoveLimits) -> Move {
        let mut s_dot = f64::INFINITY;
        let mut s_ddot = f64::INFINITY;
        for i in 0..dof.min(MAX_DOF) {
            let d = (to[i] - from[i]).abs();
            if d > 0.0 {
                s_dot = s_dot.min(limits.speed_rad_s[i] / d);
                s_ddot = s_ddot.min(limits.accel_rad_s2[i] / d);
            }
        }
        if !s_dot.is_finite() || !s_ddot.is_finite() {
            return Move {
                from,
                to,
                s_dot: 0.0,
                s_ddot: 0.0,
                ramp_s: 0.0,
                duration_s: 0.0,
            };
        }
        // Triangle when the speed bound is not reached before half way.
        let (ramp_s, duration_s, top) = if s_dot * s_dot / s_ddot >= 1.0 {
            let ramp = (1.0 / s_ddot).sqrt();
            (ramp, 2.0 * ramp, s_ddot * ramp)
        } else {
            let ramp = s_dot / s_ddot;
            (ramp, ramp + 1.0 / s_dot, s_dot)
        };
        Move {
            from,
            to,
            s_dot: top,
            s_ddot,
            ramp_s,
            duration_s,
        }
    }

    /// Path position and speed at time `t` (clamped to the move).
    fn path(&self, t: f64) -> (f64, f64) {
        if self.duration_s <= 0.0 {
            return (1.0, 0.0);
        }
        let t = t.clamp(0.0, self.duration_s);
        let (a, v, ramp, total) = (self.s_ddot, self.s_dot, self.ramp_s, self.duration_s);
        if t < ramp {
            (0.5 * a * t * t, a * t)
        } else if t <= total - ramp {
            (0.5 * a * ramp * ramp + v * (t - ramp), v)
        } else {
            let left = total - t;
            (1.0 - 0.5 * a * left * left, a * left)
        }
    }

    /// Joint positions and velocities at time `t`.
    pub fn sample(&self, t: f64) -> (JVec, JVec) {
        let (s, s_dot) = self.path(t);
        let delta = self.to - self.from;
        (self.from + delta * s, delta * s_dot)
    }

    /// The same move at a constant joint speed `speed_rad_s` for the joint that moves most,
    /// with no acceleration phase (the naive move this one is compared to), s.
    pub fn naive_duration_s(&self, dof: usize, speed_rad_s: f64) -> f64 {
        (0..dof.min(MAX_DOF))
            .map(|i| (self.to[i] - self.from[i]).abs())
            .fold(0.0, f64::max)
            / speed_rad_s
    }
}

/// The closest the arm comes to anything along a move, sampled every `step_rad` of the joint
/// that moves most: the clearance, m, and the pair.
pub fn move_clearance(scene: &Scene, mv: &Move, step_rad: f64) -> (f64, String, String) {
    let dof = scene.model.joints.len();
    let span = (0..dof)
        .map(|i| (mv.to[i] - mv.from[i]).abs())
        .fold(0.0, f64::max);
    let steps = ((span / step_rad).ceil() as usize).max(1);
    let mut best = (f64::INFINITY, String::new(), String::new());
    for k in 0..=steps {
        let q = mv.from + (mv.to - mv.from) * (k as f64 / steps as f64);
        let c = scene.closest(&q, &[]);
        if c.distance_m < best.0 {
            best = (c.distance_m, c.a.to_owned(), c.b.to_owned());
        }
    }
    best
}
