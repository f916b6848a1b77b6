//! Rigid-body dynamics of the arm.
//!
//! Equation of motion: `M(q) q̈ + C(q, q̇) q̇ + g(q) = τ − D q̇ + Jᵀ F_ext`, where `g(q) = ∂V/∂q`
//! is the gradient of the potential energy, `D` the viscous friction and `F_ext` a wrench applied
//! *by the environment on the tool* (world frame, force then moment about the tool point).
//!
//! Correction of the report: its "torque" is the potential-energy vector itself minus `Jᵀ F`
//! (section 9, `Torque = PP − Jᵀ`), which mixes joules with newton-metres. The holding torque is
//! the *gradient* of the potential energy: `τ = g(q) − Jᵀ F_ext` ([`static_torques`]).

use nalgebra::{Matrix3, SMatrix, Vector3, Vector6};

use super::kinematics::{forward, jacobian};
use super::model::{ArmModel, JVec, MAX_DOF, axis_rotation};

/// Joint positions and velocities.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmState {
    /// Positions, rad.
    pub q: JVec,
    /// Velocities, rad/s.
    pub qd: JVec,
}

/// Inverse dynamics by the recursive Newton–Euler algorithm (Luh, Walker & Paul 1980, in the
/// form of Craig, *Introduction to Robotics*, 3rd ed., §6.5): the joint torques that produce
/// `qdd` at `(q, qd)`. Gravity is included through a base acceleration of −g when `gravity` is
/// set. Friction is not part of it.
pub fn rnea(model: &ArmModel, q: &JVec, qd: &JVec, qdd: &JVec, gravity: bool) -> JVec {
    let n = model.dof();
    let mut rot = [Matrix3::identity(); MAX_DOF];
    let mut force = [Vector3::zeros(); MAX_DOF];
    let mut moment = [Vector3::zeros(); MAX_DOF];
    let mut w = Vector3::zeros();
    let mut wd = Vector3::zeros();
    let mut vd = if gravity {
        -model.gravity_m_s2
    } else {
        Vector3::zeros()
    };
    for i in 0..n {
        let j = &model.joints[i];
        let r = j.parent_from_joint.rotation * axis_rotation(&j.axis, q[i]);
        let p = j.parent_from_joint.translation;
        let rt = r.transpose();
        let a = j.axis;
        let w_in = rt * w;
        let w_i = w_in + a * qd[i];
        let wd_i = rt * wd + a * qdd[i] + w_in.cross(&(a * qd[i]));
        let vd_i = rt * (vd + wd.cross(&p) + w.cross(&w.cross(&p)));
        let b = &j.body;
        let c = b.com_m;
        let vdc = vd_i + wd_i.cross(&c) + w_i.cross(&w_i.cross(&c));
        force[i] = vdc * b.mass_kg;
        moment[i] = b.inertia_kgm2 * wd_i + w_i.cross(&(b.inertia_kgm2 * w_i));
        rot[i] = r;
        w = w_i;
        wd = wd_i;
        vd = vd_i;
    }
    let mut tau = JVec::zeros();
    let mut f_next = Vector3::zeros();
    let mut n_next = Vector3::zeros();
    for i in (0..n).rev() {
        let (r_next, p_next) = if i + 1 < n {
            (
                rot[i + 1],
                model.joints[i + 1].parent_from_joint.translation,
            )
        } else {
            (Matrix3::identity(), Vector3::zeros())
        };
        let f_child = r_next * f_next;
        let f_i = f_child + force[i];
        let c = model.joints[i].body.com_m;
        let n_i = moment[i] + r_next * n_next + c.cross(&force[i]) + p_next.cross(&f_child);
        tau[i] = n_i.dot(&model.joints[i].axis);
        f_next = f_i;
        n_next = n_i;
    }
    tau
}

/// Gravity torques `g(q) = ∂V/∂q`: what holds the arm still.
pub fn gravity_torques(model: &ArmModel, q: &JVec) -> JVec {
    rnea(model, q, &JVec::zeros(), &JVec::zeros(), true)
}

/// Coriolis and centrifugal torques `C(q, q̇) q̇`.
pub fn coriolis_times_qdot(model: &ArmModel, q: &JVec, qd: &JVec) -> JVec {
    rnea(model, q, qd, &JVec::zeros(), false)
}

/// Static joint torques that hold the arm at `q` against gravity and a wrench `wrench_ext`
/// applied by the environment on the tool: `τ = g(q) − Jᵀ F_ext`. A tool pushing on the
/// environment with wrench W sees `F_ext = −W`.
pub fn static_torques(model: &ArmModel, q: &JVec, wrench_ext: &Vector6<f64>) -> JVec {
    let (jac, _) = jacobian(model, q);
    gravity_torques(model, q) - jac.transpose() * wrench_ext
}

/// The joint-space mass matrix, by composite rigid bodies in the world frame (Walker & Orin
/// 1982, method 3): column i is the wrench the bodies beyond joint i need for a unit q̈_i,
/// projected on each joint axis j ≤ i. Symmetric positive definite; entries past the DOF are
/// the identity.
pub fn mass_matrix(model: &ArmModel, q: &JVec) -> SMatrix<f64, MAX_DOF, MAX_DOF> {
    let n = model.dof();
    let frames = forward(model, q);
    let mut m = SMatrix::<f64, MAX_DOF, MAX_DOF>::identity();
    // Composite of bodies i..n-1, in the world frame.
    let mut mass = 0.0;
    let mut com = Vector3::zeros();
    let mut inertia = Matrix3::zeros();
    for i in (0..n).rev() {
        let t = &frames.world_from_joint[i];
        let b = &model.joints[i].body;
        let bc = t.transform_point(&b.com_m);
        let bi = t.rotation * b.inertia_kgm2 * t.rotation.transpose();
        let total = mass + b.mass_kg;
        if total > 0.0 {
            let new_com = (com * mass + bc * b.mass_kg) / total;
            let shift = |d: Vector3<f64>, m: f64| {
                (Matrix3::identity() * d.norm_squared() - d * d.transpose()) * m
            };
            inertia = inertia + shift(com - new_com, mass) + bi + shift(bc - new_com, b.mass_kg);
            com = new_com;
            mass = total;
        }
        let z_i = frames.axis(model, i);
        let p_i = t.translation;
        let f = z_i.cross(&(com - p_i)) * mass;
        let n_c = inertia * z_i;
        for j in 0..=i {
            let p_j = frames.world_from_joint[j].translation;
            let z_j = frames.axis(model, j);
            let v = z_j.dot(&(n_c + (com - p_j).cross(&f)));
            m[(j, i)] = v;
            m[(i, j)] = v;
        }
    }
    m
}

/// Forward dynamics by the mass matrix: `q̈ = M⁻¹ (τ − D q̇ − C q̇ − g)` with M from
/// [`mass_matrix`], the bias from [`rnea`] and a Cholesky solve. The reference the
/// articulated-body algorithm is tested against.
pub fn forward_dynamics_crba(model: &ArmModel, state: &ArmState, tau: &JVec) -> JVec {
    let n = model.dof();
    let bias = rnea(model, &state.q, &state.qd, &JVec::zeros(), true);
    let mut rhs = JVec::zeros();
    for i in 0..n {
        rhs[i] = tau[i] - model.joints[i].damping_nms_rad * state.qd[i] - bias[i];
    }
    match mass_matrix(model, &state.q).cholesky() {
        Some(ch) => ch.solve(&rhs),
        // M is positive definite for any physical model; never reached with validated models.
        None => JVec::zeros(),
    }
}

/// A spatial vector, angular part first (Featherstone's `[ω; v]` for motion, `[n; f]` for
/// force), in world coordinates at the world origin.
#[derive(Clone, Copy)]
struct Spatial {
    ang: Vector3<f64>,
    lin: Vector3<f64>,
}

impl Spatial {
    fn zero() -> Self {
        Self {
            ang: Vector3::zeros(),
            lin: Vector3::zeros(),
        }
    }
    fn add(&self, o: &Spatial) -> Spatial {
        Spatial {
            ang: self.ang + o.ang,
            lin: self.lin + o.lin,
        }
    }
    fn scale(&self, k: f64) -> Spatial {
        Spatial {
            ang: self.ang * k,
            lin: self.lin * k,
        }
    }
    /// `self · o` (a force on a motion: power).
    fn dot(&self, o: &Spatial) -> f64 {
        self.ang.dot(&o.ang) + self.lin.dot(&o.lin)
    }
    /// Motion cross motion, `self ×m o`.
    fn cross_motion(&self, o: &Spatial) -> Spatial {
        Spatial {
            ang: self.ang.cross(&o.ang),
            lin: self.ang.cross(&o.lin) + self.lin.cross(&o.ang),
        }
    }
    /// Motion cross force, `self ×* f`.
    fn cross_force(&self, f: &Spatial) -> Spatial {
        Spatial {
            ang: self.ang.cross(&f.ang) + self.lin.cross(&f.lin),
            lin: self.ang.cross(&f.lin),
        }
    }
}

/// A symmetric spatial inertia `[A B; Bᵀ C]` (articulated or rigid), mapping a motion
/// `[ω; v]` to the force `[A ω + B v; Bᵀ ω + C v]`.
#[derive(Clone, Copy)]
struct Inertia6 {
    a: Matrix3<f64>,
    b: Matrix3<f64>,
    c: Matrix3<f64>,
}

impl Inertia6 {
    /// A rigid body of `mass`, centre of mass `com` and rotational inertia `ic` about it, all
    /// in world coordinates: `[Ic + m c̃ c̃ᵀ, m c̃; m c̃ᵀ, m 1]` (Featherstone 2008, eq. 2.63).
    fn rigid(mass: f64, com: &Vector3<f64>, ic: &Matrix3<f64>) -> Self {
        let cx = com.cross_matrix();
        Self {
            a: ic - cx * cx * mass,
            b: cx * mass,
            c: Matrix3::identity() * mass,
        }
    }
    fn apply(&self, m: &Spatial) -> Spatial {
        Spatial {
            ang: self.a * m.ang + self.b * m.lin,
            lin: self.b.transpose() * m.ang + self.c * m.lin,
        }
    }
    fn add(&mut self, o: &Inertia6) {
        self.a += o.a;
        self.b += o.b;
        self.c += o.c;
    }
    /// `self − u uᵀ / d`, for `u` a force (`inv_d` = 1 / d).
    fn minus_outer(&self, u: &Spatial, inv_d: f64) -> Self {
        let ua = u.ang * inv_d;
        let ul = u.lin * inv_d;
        Self {
            a: self.a - ua * u.ang.transpose(),
            b: self.b - ua * u.lin.transpose(),
            c: self.c - ul * u.lin.transpose(),
        }
    }
}

/// Forward dynamics `q̈ = M⁻¹ (τ − D q̇ − C q̇ − g)` by the articulated-body algorithm
/// (Featherstone, *Rigid Body Dynamics Algorithms*, 2008, Table 7.1), with every spatial quantity in world coordinates at the world
/// origin (as Pinocchio 3's `Convention::WORLD`), so that no transform between links is needed:
/// a revolute joint's motion subspace is `S = [z; p × z]` (axis z through p), and `Ṡ q̇ = v ×m S q̇`.
/// O(n), without the mass matrix. The base accelerates at −g (gravity), friction is `−D q̇`.
/// The same as [`forward_dynamics_crba`] to rounding, in about 0.7 of its time
/// (`cargo bench -p beamflow-robots --bench arm`).
pub fn forward_dynamics(model: &ArmModel, state: &ArmState, tau: &JVec) -> JVec {
    let n = model.dof();
    let frames = forward(model, &state.q);
    let mut s = [Spatial::zero(); MAX_DOF];
    let mut c = [Spatial::zero(); MAX_DOF];
    let mut ia = [Inertia6 {
        a: Matrix3::zeros(),
        b: Matrix3::zeros(),
        c: Matrix3::zeros(),
    }; MAX_DOF];
    let mut pa = [Spatial::zero(); MAX_DOF];
    // Outward: velocities, velocity-product accelerations, rigid inertias and bias forces.
    let mut v = Spatial::zero();
    for i in 0..n {
        let t = &frames.world_from_joint[i];
        let z = t.rotation * model.joints[i].axis;
        s[i] = Spatial {
            ang: z,
            lin: t.translation.cross(&z),
        };
        let vj = s[i].scale(state.qd[i]);
        c[i] = v.cross_motion(&vj);
        v = v.add(&vj);
        let b = &model.joints[i].body;
        let ic = t.rotation * b.inertia_kgm2 * t.rotation.transpose();
        ia[i] = Inertia6::rigid(b.mass_kg, &t.transform_point(&b.com_m), &ic);
        pa[i] = v.cross_force(&ia[i].apply(&v));
    }
    // Inward: articulated inertias and bias forces.
    let mut u = [Spatial::zero(); MAX_DOF];
    let mut d = [0.0; MAX_DOF];
    let mut uu = [0.0; MAX_DOF];
    for i in (0..n).rev() {
        u[i] = ia[i].apply(&s[i]);
        d[i] = s[i].dot(&u[i]);
        uu[i] = tau[i] - model.joints[i].damping_nms_rad * state.qd[i] - s[i].dot(&pa[i]);
        if i > 0 {
            let i_a = ia[i].minus_outer(&u[i], 1.0 / d[i]);
            let p = pa[i].add(&i_a.apply(&c[i])).add(&u[i].scale(uu[i] / d[i]));
            ia[i - 1].add(&i_a);
            pa[i - 1] = pa[i - 1].add(&p);
        }
    }
    // Outward: accelerations.
    let mut qdd = JVec::zeros();
    let mut a = Spatial {
        ang: Vector3::zeros(),
        lin: -model.gravity_m_s2,
    };
    for i in 0..n {
        let a_in = a.add(&c[i]);
        qdd[i] = (uu[i] - u[i].dot(&a_in)) / d[i];
        a = a_in.add(&s[i].scale(qdd[i]));
    }
    qdd
}

/// One classical Runge–Kutta (RK4) step of `dt` with `tau` held constant.
pub fn rk4_step(model: &ArmModel, state: &ArmState, tau: &JVec, dt: f64) -> ArmState {
    let f = |s: &ArmState| (s.qd, forward_dynamics(model, s, tau));
    let add = |s: &ArmState, k: &(JVec, JVec), h: f64| ArmState {
        q: s.q + k.0 * h,
        qd: s.qd + k.1 * h,
    };
    let k1 = f(state);
    let k2 = f(&add(state, &k1, dt / 2.0));
    let k3 = f(&add(state, &k2, dt / 2.0));
    let k4 = f(&add(state, &k3, dt));
    ArmState {
        q: state.q + (k1.0 + (k2.0 + k3.0) * 2.0 + k4.0) * (dt / 6.0),
        qd: state.qd + (k1.1 + (k2.1 + k3.1) * 2.0 + k4.1) * (dt / 6.0),
    }
}

/// Kinetic energy `½ q̇ᵀ M q̇`, J.
pub fn kinetic_energy(model: &ArmModel, state: &ArmState) -> f64 {
    0.5 * state.qd.dot(&(mass_matrix(model, &state.q) * state.qd))
}

/// Potential energy `V = −Σ mᵢ g·cᵢ` (zero at the base height), J.
pub fn potential_energy(model: &ArmModel, q: &JVec) -> f64 {
    let frames = forward(model, q);
    model
        .joints
        .iter()
        .enumerate()
        .map(|(i, j)| {
            let c = frames.world_from_joint[i].transform_point(&j.body.com_m);
            -j.body.mass_kg * model.gravity_m_s2.dot(&c)
        })
        .sum()
}
