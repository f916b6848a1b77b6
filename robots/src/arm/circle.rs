//! The report's validation: the tool draws a circle in the XZ plane (section 9, "Inverse
//! Kinematics and Plotting the Circle"), by open-loop integration as the report does it, and
//! closed loop with the pose error fed back.

use nalgebra::{Matrix6, Vector3, Vector6};

use super::dynamics::static_torques;
use super::ik::pose_error;
use super::kinematics::{jacobian, tool_pose};
use super::model::{ArmModel, JVec, Pose};
use crate::motion::Circle;

/// How joint positions follow the circle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CircleMethod {
    /// The report's scheme: `q += J⁻¹ ẋ Δt` with the circle's velocity only. Integration error
    /// accumulates (the drift the report never measured).
    OpenLoop,
    /// Resolved-rate with feedback: `q += J⁻¹ (x_d(t + Δt) − x(q))`, the feed-forward plus
    /// the full position and orientation error, so errors do not accumulate.
    ClosedLoop,
}

/// One sample of a circle run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CircleSample {
    /// Time, s.
    pub t_s: f64,
    /// Joint positions, rad.
    pub q: JVec,
    /// Tool position, m.
    pub tool_m: Vector3<f64>,
    /// Static joint torques for the wrench, N·m.
    pub tau_nm: JVec,
    /// In-plane distance from the circle, m (ρ − r).
    pub radius_error_m: f64,
    /// Out-of-plane deviation (y), m.
    pub plane_error_m: f64,
}

/// A whole run and its accuracy.
#[derive(Debug, Clone, PartialEq)]
pub struct CircleRun {
    /// The method.
    pub method: CircleMethod,
    /// The circle drawn (centre below the start point by its radius).
    pub circle: Circle,
    /// Samples after each step.
    pub samples: Vec<CircleSample>,
}

impl CircleRun {
    /// RMS of the radius error, m.
    pub fn radius_error_rms_m(&self) -> f64 {
        let n = self.samples.len().max(1) as f64;
        (self
            .samples
            .iter()
            .map(|s| s.radius_error_m.powi(2))
            .sum::<f64>()
            / n)
            .sqrt()
    }

    /// Largest absolute radius error, m.
    pub fn radius_error_max_m(&self) -> f64 {
        self.samples
            .iter()
            .map(|s| s.radius_error_m.abs())
            .fold(0.0, f64::max)
    }

    /// Largest absolute out-of-plane error, m.
    pub fn plane_error_max_m(&self) -> f64 {
        self.samples
            .iter()
            .map(|s| s.plane_error_m.abs())
            .fold(0.0, f64::max)
    }

    /// Distance between the last and the first tool point, m (a closed circle ends where it
    /// started).
    pub fn closure_error_m(&self, start: &Vector3<f64>) -> f64 {
        self.samples
            .last()
            .map(|s| (s.tool_m - start).norm())
            .unwrap_or(0.0)
    }
}

/// `J⁺ v` with `J⁺ = Jᵀ (J Jᵀ)⁻¹` (the inverse for a 6-joint arm, the minimum-norm solution for
/// a redundant one); `None` at a singularity.
fn solve_rate(jac: &super::model::Jac, v: &Vector6<f64>) -> Option<JVec> {
    let a: Matrix6<f64> = jac * jac.transpose();
    a.cholesky().map(|ch| jac.transpose() * ch.solve(v))
}

/// Draws `circle` from `q0` in `steps` steps over one period, as `method` says, recording the
/// static torques for the external tool wrench `wrench_ext` (τ = g − Jᵀ F_ext). The circle's
/// start (θ = phase) must be the tool point at `q0`. Orientation is held at its start value.
pub fn draw_circle(
    model: &ArmModel,
    q0: &JVec,
    circle: &Circle,
    steps: usize,
    wrench_ext: &Vector6<f64>,
    method: CircleMethod,
) -> Option<CircleRun> {
    let dt = circle.period_s / steps as f64;
    let start: Pose = tool_pose(model, q0);
    let mut q = *q0;
    let mut samples = Vec::with_capacity(steps);
    for i in 0..steps {
        let t = i as f64 * dt;
        let (jac, frames) = jacobian(model, &q);
        let dq = match method {
            CircleMethod::OpenLoop => {
                let (_, v) = circle.sample(t);
                solve_rate(&jac, &Vector6::new(v.x, v.y, v.z, 0.0, 0.0, 0.0))? * dt
            }
            CircleMethod::ClosedLoop => {
                let (p_next, _) = circle.sample(t + dt);
                let desired = Pose {
                    rotation: start.rotation,
                    translation: p_next,
                };
                solve_rate(&jac, &pose_error(&desired, &frames.world_from_tool))?
            }
        };
        q += dq;
        let p = tool_pose(model, &q).translation;
        let d = p - circle.center_m;
        samples.push(CircleSample {
            t_s: t + dt,
            q,
            tool_m: p,
            tau_nm: static_torques(model, &q, wrench_ext),
            radius_error_m: (d.x * d.x + d.z * d.z).sqrt() - circle.radius_m,
            plane_error_m: d.y,
        });
    }
    Some(CircleRun {
        method,
        circle: *circle,
        samples,
    })
}

/// The report's circle for `model` at `q0`: radius 100 mm, 5 s, XZ plane, starting at the top
/// (θ = π/2) at the tool point of `q0`, so its centre is 100 mm below that point.
pub fn report_circle(model: &ArmModel, q0: &JVec) -> Circle {
    let start = tool_pose(model, q0).translation;
    Circle::report(start - Vector3::new(0.0, 0.0, 0.1))
}
