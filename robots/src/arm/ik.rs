//! Inverse kinematics: a resolved-rate step (damped least squares) and a full position solve.

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

use super::kinematics::{jacobian, tool_pose};
use super::model::{ArmModel, JVec, Jac, Pose};

/// The rotation vector (axis × angle) of a rotation matrix: the SO(3) logarithm, accurate to
/// machine precision near 0 (atan2 of the skew part instead of acos of the trace) and near π
/// (axis from the symmetric part).
pub fn log_so3(r: &Matrix3<f64>) -> Vector3<f64> {
    // w = sin θ · axis
    let w = Vector3::new(
        r[(2, 1)] - r[(1, 2)],
        r[(0, 2)] - r[(2, 0)],
        r[(1, 0)] - r[(0, 1)],
    ) * 0.5;
    let s = w.norm();
    let c = ((r.trace() - 1.0) * 0.5).clamp(-1.0, 1.0);
    let theta = s.atan2(c);
    if s > 1e-6 {
        return w * (theta / s);
    }
    if c > 0.0 {
        // θ ≈ 0: θ / sin θ = 1 + θ²/6 + O(θ⁴).
        return w * (1.0 + theta * theta / 6.0);
    }
    // θ ≈ π: the symmetric part is cos θ·I + (1 − cos θ) a aᵀ; take a aᵀ's largest column,
    // sign from w.
    let aat = ((r + r.transpose()) * 0.5 - Matrix3::identity() * c) / (1.0 - c);
    let k = (0..3)
        .max_by(|&i, &j| aat[(i, i)].total_cmp(&aat[(j, j)]))
        .unwrap_or(0);
    let mut a = aat.column(k).into_owned() / aat[(k, k)].max(f64::MIN_POSITIVE).sqrt();
    a.normalize_mut();
    if a.dot(&w) < 0.0 {
        a = -a;
    }
    a * theta
}

/// Pose error `[p_target − p; log(R_target Rᵀ)]` (m and rad, world frame): the twist that
/// carries `current` to `target` in unit time.
pub fn pose_error(target: &Pose, current: &Pose) -> Vector6<f64> {
    let dp = target.translation - current.translation;
    let w = log_so3(&(target.rotation * current.rotation.transpose()));
    Vector6::new(dp.x, dp.y, dp.z, w.x, w.y, w.z)
}

/// Parameters of the resolved-rate step.
#[derive(Debug, Clone, PartialEq)]
pub struct IkParams {
    /// ε: below this smallest singular value of J the damping rises (KDL's weighted DLS and
    /// Chiaverini 1997 call it the singular region's size).
    pub sigma_threshold: f64,
    /// λ_max: the damping at an exact singularity.
    pub damping_max: f64,
    /// Null-space gain pulling the joints toward `q_rest`, 1/s (redundant arms only).
    pub posture_gain: f64,
    /// Posture the null space pulls toward, rad.
    pub q_rest: JVec,
    /// Joint speeds are scaled to this fraction of each joint's limit (1: the limit itself).
    pub speed_fraction: f64,
    /// Joints are kept this far inside their position limits, rad.
    pub limit_margin_rad: f64,
}

impl IkParams {
    /// Defaults: ε = 0.04, λ_max = 0.04 (singular values of a 1 m arm's Jacobian are O(1)),
    /// posture gain 1 /s, margin 5° (the margin `lbr_fri_ros2_stack` uses before KUKA's own
    /// limits).
    pub fn new(q_rest: JVec) -> Self {
        Self {
            sigma_threshold: 0.04,
            damping_max: 0.04,
            posture_gain: 1.0,
            q_rest,
            limit_margin_rad: 5f64.to_radians(),
            speed_fraction: 1.0,
        }
    }
}

/// What one resolved-rate step decided.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkStep {
    /// Joint velocities, rad/s, after scaling.
    pub qdot: JVec,
    /// Factor (0..=1) all velocities were scaled by to respect the limits.
    pub scale: f64,
    /// Smallest singular value of J (estimate).
    pub sigma_min: f64,
    /// Damping λ used.
    pub damping: f64,
    /// A joint's position margin limited the step.
    pub position_limited: bool,
    /// A joint's speed limit limited the step.
    pub velocity_limited: bool,
}

/// The smallest eigenvalue of a symmetric positive semi-definite 6×6 matrix, by inverse
/// iteration on its Cholesky factor from two fixed start vectors (deterministic; the weak
/// direction near a singularity is well separated, so a few iterations suffice).
fn smallest_eigenvalue(a: &Matrix6<f64>) -> f64 {
    let Some(ch) = (a + Matrix6::identity() * 1e-12).cholesky() else {
        return 0.0;
    };
    let mut best = f64::INFINITY;
    for start in [
        Vector6::new(1.0, 1.0, 1.0, 1.0, 1.0, 1.0),
        Vector6::new(1.0, -2.0, 3.0, -4.0, 5.0, -6.0),
    ] {
        let mut x = start.normalize();
        for _ in 0..5 {
            x = ch.solve(&x);
            let n = x.norm();
            if !(n.is_finite() && n > 0.0) {
                return 0.0;
            }
            x /= n;
        }
        best = best.min(x.dot(&(a * x)));
    }
    best.max(0.0)
}

/// Resolved-rate IK: damped least squares with singularity-dependent damping, null-space
/// posture control and limit-aware scaling.
#[derive(Debug, Clone)]
pub struct RateIk {
    /// Parameters.
    pub params: IkParams,
}

impl RateIk {
    /// A solver with `params`.
    pub fn new(params: IkParams) -> Self {
        Self { params }
    }

    /// Joint velocities that realise the tool `twist` (world frame, m/s and rad/s) at `q`,
    /// given the Jacobian `jac` at `q`, for a step of `dt` s.
    ///
    /// `q̇ = Jᵀ(JJᵀ + λ²I)⁻¹ v + (I − J#J) q̇₀`, with `λ² = λ_max² (1 − (σ_min/ε)²)` inside the
    /// singular region and 0 outside (Chiaverini, IEEE T-RA 13(3), 1997; KDL's
    /// `ChainIkSolverVel_wdls`), and `q̇₀` pulling toward `q_rest` and away from the limits.
    /// All velocities are then scaled by one factor so that no joint exceeds its speed limit or
    /// leaves its position limits minus the margin within `dt`: the direction is kept.
    pub fn step(
        &self,
        model: &ArmModel,
        q: &JVec,
        jac: &Jac,
        twist: &Vector6<f64>,
        dt: f64,
    ) -> IkStep {
        let min = smallest_eigenvalue(&(jac * jac.transpose()));
        self.step_knowing(model, q, jac, twist, dt, min)
    }

    /// [`RateIk::step`] given the smallest eigenvalue of J Jᵀ (σ_min², or a lower bound of it:
    /// the tracker's [`super::eigen::Conditioning::smallest`]), instead of finding it.
    pub fn step_knowing(
        &self,
        model: &ArmModel,
        q: &JVec,
        jac: &Jac,
        twist: &Vector6<f64>,
        dt: f64,
        min_eigenvalue: f64,
    ) -> IkStep {
        let p = &self.params;
        let a = jac * jac.transpose();
        let sigma_min = min_eigenvalue.max(0.0).sqrt();
        let lambda2 = if sigma_min < p.sigma_threshold {
            let r = sigma_min / p.sigma_threshold;
            p.damping_max * p.damping_max * (1.0 - r * r)
        } else {
            0.0
        };
        // Outside the singular region A is positive definite; should the estimate have missed a
        // singularity, the factorisation fails and the full damping is used instead.
        let damped = |l2: f64| (a + Matrix6::identity() * l2).cholesky();
        let (lambda2, ch) = match damped(lambda2) {
            Some(ch) => (lambda2, Some(ch)),
            None => (
                p.damping_max * p.damping_max,
                damped(p.damping_max * p.damping_max),
            ),
        };
        let Some(ch) = ch else {
            return IkStep {
                qdot: JVec::zeros(),
                scale: 0.0,
                sigma_min,
                damping: lambda2.sqrt(),
                position_limited: false,
                velocity_limited: false,
            };
        };
        let mut qdot = jac.transpose() * ch.solve(twist);

        // Null space: posture and limit avoidance, projected so the task is not disturbed.
        let n = model.dof();
        let mut qdot0 = JVec::zeros();
        for i in 0..n {
            let l = &model.joints[i].limits;
            let mut v = p.posture_gain * (p.q_rest[i] - q[i]);
            let soft_hi = l.upper_rad - 2.0 * p.limit_margin_rad;
            let soft_lo = l.lower_rad + 2.0 * p.limit_margin_rad;
            if q[i] > soft_hi {
                v -= 4.0 * p.posture_gain * (q[i] - soft_hi);
            } else if q[i] < soft_lo {
                v += 4.0 * p.posture_gain * (soft_lo - q[i]);
            }
            qdot0[i] = v;
        }
        qdot += qdot0 - jac.transpose() * ch.solve(&(jac * qdot0));

        // One scale for all joints: speed limits and position margins.
        let mut scale: f64 = 1.0;
        let (mut position_limited, mut velocity_limited) = (false, false);
        for i in 0..n {
            let l = &model.joints[i].limits;
            let v = qdot[i];
            if !v.is_finite() {
                scale = 0.0;
                continue;
            }
            let vmax = l.velocity_rad_s * p.speed_fraction;
            if v.abs() > vmax {
                scale = scale.min(vmax / v.abs());
                velocity_limited = true;
            }
            let room = if v > 0.0 {
                (l.upper_rad - p.limit_margin_rad - q[i]).max(0.0)
            } else {
                (q[i] - l.lower_rad - p.limit_margin_rad).max(0.0)
            };
            if v.abs() * dt > room {
                scale = scale.min(room / (v.abs() * dt));
                position_limited = true;
            }
        }
        let qdot = if scale > 0.0 {
            qdot * scale
        } else {
            JVec::zeros()
        };
        IkStep {
            qdot,
            scale,
            sigma_min,
            damping: lambda2.sqrt(),
            position_limited,
            velocity_limited,
        }
    }
}

/// Options of the full position solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveOptions {
    /// Iteration budget.
    pub max_iterations: usize,
    /// Position tolerance, m.
    pub tolerance_m: f64,
    /// Orientation tolerance, rad.
    pub tolerance_rad: f64,
}

impl Default for SolveOptions {
    fn default() -> Self {
        Self {
            max_iterations: 200,
            tolerance_m: 1e-11,
            tolerance_rad: 1e-11,
        }
    }
}

/// A converged position IK solution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    /// Joint positions, rad.
    pub q: JVec,
    /// Iterations used.
    pub iterations: usize,
    /// Remaining position error, m.
    pub residual_m: f64,
    /// Remaining orientation error, rad.
    pub residual_rad: f64,
}

/// Why the position solve failed.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum IkError {
    /// The pose was not reached within the budget (unreachable, or a limit or a local minimum
    /// is in the way from this seed).
    #[error(
        "IK did not converge: residual {residual_m:.3e} m / {residual_rad:.3e} rad after {iterations} iterations"
    )]
    NotConverged {
        /// Position residual, m.
        residual_m: f64,
        /// Orientation residual, rad.
        residual_rad: f64,
        /// Iterations used.
        iterations: usize,
    },
}

fn clamp_to_limits(model: &ArmModel, q: &mut JVec) {
    for (i, j) in model.joints.iter().enumerate() {
        q[i] = q[i].clamp(j.limits.lower_rad, j.limits.upper_rad);
    }
}

/// Full position IK from `seed`: Levenberg–Marquardt on the pose error (Wampler 1986; Sugihara,
/// IEEE T-RO 27(5), 2011 for the adaptive damping), joints clamped to their limits.
pub fn solve_ik(
    model: &ArmModel,
    target: &Pose,
    seed: &JVec,
    options: &SolveOptions,
) -> Result<IkSolution, IkError> {
    let mut q = *seed;
    clamp_to_limits(model, &mut q);
    let mut e = pose_error(target, &tool_pose(model, &q));
    let norms = |e: &Vector6<f64>| (e.fixed_rows::<3>(0).norm(), e.fixed_rows::<3>(3).norm());
    let mut lambda2 = 1e-4;
    for iteration in 0..options.max_iterations {
        let (ep, er) = norms(&e);
        if ep <= options.tolerance_m && er <= options.tolerance_rad {
            return Ok(IkSolution {
                q,
                iterations: iteration,
                residual_m: ep,
                residual_rad: er,
            });
        }
        let (jac, _) = jacobian(model, &q);
        let a = jac * jac.transpose();
        let mut improved = false;
        for _ in 0..12 {
            let Some(ch) = (a + Matrix6::identity() * lambda2).cholesky() else {
                lambda2 *= 10.0;
                continue;
            };
            let mut q_new = q + jac.transpose() * ch.solve(&e);
            clamp_to_limits(model, &mut q_new);
            let e_new = pose_error(target, &tool_pose(model, &q_new));
            if e_new.norm() < e.norm() {
                q = q_new;
                e = e_new;
                lambda2 = (lambda2 * 0.1).max(1e-14);
                improved = true;
                break;
            }
            lambda2 *= 10.0;
        }
        if !improved {
            let (ep, er) = norms(&e);
            return Err(IkError::NotConverged {
                residual_m: ep,
                residual_rad: er,
                iterations: iteration,
            });
        }
    }
    let (ep, er) = norms(&e);
    if ep <= options.tolerance_m && er <= options.tolerance_rad {
        return Ok(IkSolution {
            q,
            iterations: options.max_iterations,
            residual_m: ep,
            residual_rad: er,
        });
    }
    Err(IkError::NotConverged {
        residual_m: ep,
        residual_rad: er,
        iterations: options.max_iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_so3_is_exact_near_zero_and_near_pi() {
        for angle in [
            0.0,
            1e-12,
            2e-8,
            1e-3,
            1.0,
            3.0,
            std::f64::consts::PI - 1e-9,
            std::f64::consts::PI,
        ] {
            let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
            let r =
                *nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_unchecked(axis), angle)
                    .matrix();
            let w = log_so3(&r);
            assert!(
                (w - axis * angle).norm() < 1e-12 * angle.max(1.0),
                "{angle}: {w:?}"
            );
        }
    }
}
