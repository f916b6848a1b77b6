//! The internal arm model every description kind loads into.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// Most moving joints a model may have.
pub const MAX_DOF: usize = 7;
/// A joint-space vector (rad, rad/s, N·m); entries past the model's DOF are zero.
pub type JVec = SVector<f64, MAX_DOF>;
/// A 6 × [`MAX_DOF`] Jacobian: rows vx, vy, vz, wx, wy, wz (world frame).
pub type Jac = SMatrix<f64, 6, MAX_DOF>;

/// A rigid transform `a_from_b`: `p_a = rotation * p_b + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Rotation matrix.
    pub rotation: Matrix3<f64>,
    /// Translation, m.
    pub translation: Vector3<f64>,
}

impl Default for Pose {
    fn default() -> Self {
        Self::identity()
    }
}

impl Pose {
    /// The identity.
    pub fn identity() -> Self {
        Self {
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// From a translation and URDF roll-pitch-yaw (fixed axes: R = Rz(y) Ry(p) Rx(r)).
    pub fn from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Self {
        let rotation = *nalgebra::Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]).matrix();
        Self {
            rotation,
            translation: Vector3::from(xyz),
        }
    }

    /// A pure rotation about z.
    pub fn rot_z(angle: f64) -> Self {
        let (s, c) = angle.sin_cos();
        Self {
            rotation: Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0),
            translation: Vector3::zeros(),
        }
    }

    /// The standard Denavit–Hartenberg transform after the joint rotation:
    /// `Trans_z(d) Trans_x(a) Rot_x(alpha)` (Spong, Hutchinson & Vidyasagar, *Robot Modeling
    /// and Control*, eq. 3.10, without its leading `Rot_z(theta)`).
    pub fn dh_tail(d: f64, a: f64, alpha: f64) -> Self {
        let (s, c) = alpha.sin_cos();
        Self {
            rotation: Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c),
            translation: Vector3::new(a, 0.0, d),
        }
    }

    /// `self * other`.
    #[inline]
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose {
            rotation: self.rotation * other.rotation,
            translation: self.rotation * other.translation + self.translation,
        }
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Pose {
        let rt = self.rotation.transpose();
        Pose {
            rotation: rt,
            translation: -(rt * self.translation),
        }
    }

    /// A point of frame b expressed in frame a.
    #[inline]
    pub fn transform_point(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p + self.translation
    }
}

/// Rotation matrix about a unit `axis` by `angle` (Rodrigues' formula), with a fast path for
/// the z axis that every model here uses.
#[inline]
pub(crate) fn axis_rotation(axis: &Vector3<f64>, angle: f64) -> Matrix3<f64> {
    let (s, c) = angle.sin_cos();
    if axis.x == 0.0 && axis.y == 0.0 {
        let s = s * axis.z.signum();
        return Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0);
    }
    let k = axis.cross_matrix();
    Matrix3::identity() + k * s + k * k * (1.0 - c)
}

/// Mass properties of one body, expressed in its joint's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inertial {
    /// Mass, kg.
    pub mass_kg: f64,
    /// Centre of mass, m.
    pub com_m: Vector3<f64>,
    /// Inertia tensor about the centre of mass, kg·m².
    pub inertia_kgm2: Matrix3<f64>,
}

impl Inertial {
    /// No mass.
    pub fn zero() -> Self {
        Self {
            mass_kg: 0.0,
            com_m: Vector3::zeros(),
            inertia_kgm2: Matrix3::zeros(),
        }
    }

    /// The same body expressed in another frame: `pose` is `other_from_this`.
    pub fn transformed(&self, pose: &Pose) -> Self {
        Self {
            mass_kg: self.mass_kg,
            com_m: pose.transform_point(&self.com_m),
            inertia_kgm2: pose.rotation * self.inertia_kgm2 * pose.rotation.transpose(),
        }
    }

    /// Two bodies in one frame lumped into one (parallel-axis theorem).
    pub fn combined(&self, other: &Inertial) -> Self {
        let m = self.mass_kg + other.mass_kg;
        if m <= 0.0 {
            return Self::zero();
        }
        let com = (self.com_m * self.mass_kg + other.com_m * other.mass_kg) / m;
        let shift = |b: &Inertial| {
            let d = b.com_m - com;
            b.inertia_kgm2
                + (Matrix3::identity() * d.norm_squared() - d * d.transpose()) * b.mass_kg
        };
        Self {
            mass_kg: m,
            com_m: com,
            inertia_kgm2: shift(self) + shift(other),
        }
    }
}

/// Limits of one joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    /// Lower position limit, rad.
    pub lower_rad: f64,
    /// Upper position limit, rad.
    pub upper_rad: f64,
    /// Speed limit, rad/s.
    pub velocity_rad_s: f64,
    /// Torque limit, N·m.
    pub effort_nm: f64,
}

/// One moving (revolute) joint and the body it moves.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    /// Name, from the description.
    pub name: String,
    /// Transform from the previous joint's frame (or the base) to this joint's frame at q = 0.
    pub parent_from_joint: Pose,
    /// Unit rotation axis in this joint's frame.
    pub axis: Vector3<f64>,
    /// Limits.
    pub limits: JointLimits,
    /// Viscous friction coefficient, N·m·s/rad (τ_friction = −damping · q̇).
    pub damping_nms_rad: f64,
    /// The body this joint moves (with every body fixed to it lumped in), in this joint's frame.
    pub body: Inertial,
}

/// A serial arm.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmModel {
    /// Name.
    pub name: String,
    /// Where the numbers come from.
    pub source: String,
    /// The moving joints, base to tip.
    pub joints: Vec<Joint>,
    /// Transform from the last joint's frame to the tool (beam source) frame.
    pub last_from_tool: Pose,
    /// Gravity in the world frame, m/s².
    pub gravity_m_s2: Vector3<f64>,
    /// The start ("home") pose the description suggests, rad, if it gives one.
    pub home_rad: Option<Vec<f64>>,
}

/// A description that cannot be loaded: names the file, the joint and the problem.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {}{problem}", joint.as_ref().map(|j| format!("joint `{j}`: ")).unwrap_or_default())]
pub struct ModelError {
    /// The description file.
    pub file: String,
    /// The joint concerned, if any.
    pub joint: Option<String>,
    /// What is wrong.
    pub problem: String,
}

impl ArmModel {
    /// Number of moving joints.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// A joint vector from a slice of exactly `dof()` values.
    pub fn jvec(&self, values: &[f64]) -> Option<JVec> {
        if values.len() != self.dof() {
            return None;
        }
        let mut v = JVec::zeros();
        v.as_mut_slice()[..values.len()].copy_from_slice(values);
        Some(v)
    }

    /// The first `dof()` entries of a joint vector.
    pub fn slice<'a>(&self, v: &'a JVec) -> &'a [f64] {
        &v.as_slice()[..self.dof()]
    }

    /// Lower limits (zero past the DOF).
    pub fn lower(&self) -> JVec {
        self.per_joint(|j| j.limits.lower_rad)
    }

    /// Upper limits (zero past the DOF).
    pub fn upper(&self) -> JVec {
        self.per_joint(|j| j.limits.upper_rad)
    }

    /// Speed limits (zero past the DOF).
    pub fn velocity_limits(&self) -> JVec {
        self.per_joint(|j| j.limits.velocity_rad_s)
    }

    /// Torque limits (zero past the DOF).
    pub fn effort_limits(&self) -> JVec {
        self.per_joint(|j| j.limits.effort_nm)
    }

    /// A value per joint.
    pub fn per_joint(&self, f: impl Fn(&Joint) -> f64) -> JVec {
        let mut v = JVec::zeros();
        for (i, j) in self.joints.iter().enumerate() {
            v[i] = f(j);
        }
        v
    }

    /// Total moving mass, kg.
    pub fn moving_mass_kg(&self) -> f64 {
        self.joints.iter().map(|j| j.body.mass_kg).sum()
    }

    /// Checks what the math relies on: 1..=MAX_DOF joints, unit axes, ordered finite limits,
    /// positive speed and torque limits, non-negative masses, symmetric positive semi-definite
    /// inertias, finite everything.
    pub fn validate(&self, file: &str) -> Result<(), ModelError> {
        let err = |joint: Option<&str>, problem: String| ModelError {
            file: file.to_owned(),
            joint: joint.map(str::to_owned),
            problem,
        };
        if self.joints.is_empty() || self.joints.len() > MAX_DOF {
            return Err(err(
                None,
                format!(
                    "{} moving joints; 1 to {MAX_DOF} are supported",
                    self.joints.len()
                ),
            ));
        }
        if let Some(home) = &self.home_rad {
            if home.len() != self.joints.len() {
                return Err(err(
                    None,
                    format!(
                        "home has {} values for {} moving joints",
                        home.len(),
                        self.joints.len()
                    ),
                ));
            }
            for (j, q) in self.joints.iter().zip(home) {
                if !(q.is_finite() && *q >= j.limits.lower_rad && *q <= j.limits.upper_rad) {
                    return Err(err(
                        Some(&j.name),
                        format!("home {q} rad is outside the limits"),
                    ));
                }
            }
        }
        for j in &self.joints {
            let n = Some(j.name.as_str());
            let l = &j.limits;
            if !(l.lower_rad.is_finite() && l.upper_rad.is_finite() && l.lower_rad < l.upper_rad) {
                return Err(err(
                    n,
                    format!(
                        "position limits [{}, {}] rad are not an interval",
                        l.lower_rad, l.upper_rad
                    ),
                ));
            }
            if !(l.velocity_rad_s.is_finite() && l.velocity_rad_s > 0.0) {
                return Err(err(
                    n,
                    format!("velocity limit {} rad/s must be positive", l.velocity_rad_s),
                ));
            }
            if !(l.effort_nm.is_finite() && l.effort_nm > 0.0) {
                return Err(err(
                    n,
                    format!("effort limit {} N·m must be positive", l.effort_nm),
                ));
            }
            if (j.axis.norm() - 1.0).abs() > 1e-9 {
                return Err(err(
                    n,
                    format!("axis {:?} is not a unit vector", j.axis.as_slice()),
                ));
            }
            if !(j.damping_nms_rad.is_finite() && j.damping_nms_rad >= 0.0) {
                return Err(err(n, format!("damping {} must be ≥ 0", j.damping_nms_rad)));
            }
            let b = &j.body;
            if !(b.mass_kg.is_finite() && b.mass_kg >= 0.0) {
                return Err(err(n, format!("mass {} kg must be ≥ 0", b.mass_kg)));
            }
            let i = &b.inertia_kgm2;
            if (i - i.transpose()).abs().max() > 1e-9 || i.iter().any(|v| !v.is_finite()) {
                return Err(err(n, "inertia tensor is not symmetric and finite".into()));
            }
            let eig = i.symmetric_eigenvalues();
            if eig.iter().any(|&e| e < -1e-12) {
                return Err(err(
                    n,
                    format!(
                        "inertia tensor is not positive semi-definite (eigenvalues {:?})",
                        eig.as_slice()
                    ),
                ));
            }
            let p = &j.parent_from_joint;
            if p.rotation
                .iter()
                .chain(p.translation.iter())
                .any(|v| !v.is_finite())
            {
                return Err(err(n, "origin is not finite".into()));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compose_and_inverse() {
        let a = Pose::from_xyz_rpy([0.1, -0.2, 0.3], [0.3, -0.7, 1.1]);
        let i = a.compose(&a.inverse());
        assert!((i.rotation - Matrix3::identity()).norm() < 1e-12);
        assert!(i.translation.norm() < 1e-12);
    }

    #[test]
    fn z_fast_path_equals_rodrigues() {
        let z = Vector3::z();
        let k = z.cross_matrix();
        for q in [-2.0, -0.3, 0.0, 0.7, 3.0] {
            let general = Matrix3::identity() + k * f64::sin(q) + k * k * (1.0 - f64::cos(q));
            assert!((axis_rotation(&z, q) - general).norm() < 1e-14);
            let minus = axis_rotation(&-z, q);
            assert!((minus - axis_rotation(&z, -q)).norm() < 1e-14);
        }
    }

    #[test]
    fn parallel_axis() {
        let point = |x: f64| Inertial {
            mass_kg: 1.0,
            com_m: Vector3::new(x, 0.0, 0.0),
            inertia_kgm2: Matrix3::zeros(),
        };
        let c = point(1.0).combined(&point(-1.0));
        assert_eq!(c.mass_kg, 2.0);
        assert!(c.com_m.norm() < 1e-15);
        // Two unit masses at ±1 m on x: Iyy = Izz = 2, Ixx = 0.
        assert!(
            (c.inertia_kgm2 - Matrix3::from_diagonal(&Vector3::new(0.0, 2.0, 2.0))).norm() < 1e-12
        );
    }
}
