//! The RoboCouch: the report's "6-DOF SCARA-based couch: a vertical axis to provide Z motion, two
//! subsequent axes providing planar X/Y motion, followed by a three-axis intersecting wrist"
//! (section 5), its forward kinematics and its closed-form inverse, and the correction of a
//! patient shift: the couch pose that brings the target, where imaging sees it, back onto the
//! machine centre with the patient's planned orientation.
//!
//! Joints, base to top: `lift` (prismatic along world z), `shoulder` and `elbow` (revolute about
//! z, SCARA links `link1_m`, `link2_m`), then `yaw`, `pitch`, `roll` about z, y, x intersecting
//! at the wrist centre, which is the couch top's frame origin. Accuray publishes no joint
//! ranges or link lengths for the RoboCouch; those of [`CouchModel::default`] are assumptions
//! sized for `rooms/cyberknife.yaml` (a ±0.15 m lift, ±5° of pitch and roll as a couch
//! correction needs, 20 mm/s and 3°/s as a patient would tolerate).

use nalgebra::{Matrix3, Rotation3, Vector3};

use crate::geometry::P3;

/// Number of couch joints.
pub const COUCH_DOF: usize = 6;

/// Joint positions: lift in m, the rest in rad.
pub type CouchQ = [f64; COUCH_DOF];

/// Names of the couch joints.
pub const COUCH_JOINTS: [&str; COUCH_DOF] = ["lift", "shoulder", "elbow", "yaw", "pitch", "roll"];

/// The couch's home joints (lift m, the rest rad): the pose at which `rooms/cyberknife.yaml`
/// places the couch top and the patient. The couch plant starts there, and the proximity
/// monitor moves the room's couch and patient by the couch's motion from there.
pub const HOME: CouchQ = [0.25, -2.0, 1.6, 0.4, 0.0, 0.0];

/// A SCARA couch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CouchModel {
    /// The lift axis's foot (lift = 0), robot world frame, m.
    pub base_m: P3,
    /// Shoulder-to-elbow length, m.
    pub link1_m: f64,
    /// Elbow-to-wrist length, m.
    pub link2_m: f64,
    /// Lower joint limits (m, rad).
    pub lower: CouchQ,
    /// Upper joint limits (m, rad).
    pub upper: CouchQ,
    /// Speed limits (m/s, rad/s).
    pub speed: CouchQ,
}

impl Default for CouchModel {
    fn default() -> Self {
        let d = f64::to_radians;
        Self {
            base_m: P3::new(1.10, 1.10, -0.412),
            link1_m: 0.50,
            link2_m: 0.50,
            lower: [0.05, d(-170.0), d(-150.0), d(-180.0), d(-5.0), d(-5.0)],
            upper: [0.40, d(170.0), d(150.0), d(180.0), d(5.0), d(5.0)],
            speed: [0.02, d(3.0), d(3.0), d(3.0), d(3.0), d(3.0)],
        }
    }
}

/// A rigid pose of the couch top (or of the patient), robot world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TopPose {
    /// Rotation, world from top.
    pub rotation: Matrix3<f64>,
    /// Origin, m.
    pub translation: Vector3<f64>,
}

impl TopPose {
    /// Composes `self · other`.
    pub fn compose(&self, other: &TopPose) -> TopPose {
        TopPose {
            rotation: self.rotation * other.rotation,
            translation: self.rotation * other.translation + self.translation,
        }
    }

    /// The inverse transform.
    pub fn inverse(&self) -> TopPose {
        let rt = self.rotation.transpose();
        TopPose {
            rotation: rt,
            translation: -(rt * self.translation),
        }
    }

    /// Maps a point of this frame into the world.
    pub fn transform(&self, p: &P3) -> P3 {
        self.rotation * p + self.translation
    }

    /// The rigid motion of the room that turns `centre` by roll, pitch, yaw `rpy` (fixed x, y,
    /// z) about itself and then moves it by `translation`: `x ↦ R (x − c) + c + t`, the form in
    /// which imaging reports a patient's offset (`beamflow_messages::Imaging`).
    pub fn about(centre: &P3, translation: [f64; 3], rpy: [f64; 3]) -> TopPose {
        let r = *Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]).matrix();
        TopPose {
            rotation: r,
            translation: centre - r * centre + Vector3::from(translation),
        }
    }

    /// Roll, pitch, yaw (fixed x, y, z) of the rotation, rad.
    pub fn rpy(&self) -> [f64; 3] {
        let (r, p, y) = Rotation3::from_matrix_unchecked(self.rotation).euler_angles();
        [r, p, y]
    }

    /// The rotation's angle, rad.
    pub fn angle(&self) -> f64 {
        Rotation3::from_matrix_unchecked(self.rotation).angle()
    }

    /// From a translation (m) and roll, pitch, yaw (rad, fixed x, y, z).
    pub fn from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> TopPose {
        TopPose {
            rotation: *Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]).matrix(),
            translation: Vector3::from(xyz),
        }
    }
}

/// Why a couch pose cannot be reached.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CouchError {
    /// The wrist centre is out of the SCARA arm's planar reach.
    #[error("the couch top at ({x:.3}, {y:.3}) m is out of the arm's reach")]
    OutOfReach {
        /// Where it was asked to be, m.
        x: f64,
        /// Where it was asked to be, m.
        y: f64,
    },
    /// A joint would pass its limit.
    #[error("couch joint `{joint}` would be at {value:.4}, outside [{lower:.4}, {upper:.4}]")]
    Limit {
        /// The joint.
        joint: &'static str,
        /// The value it would need.
        value: f64,
        /// Its lower limit.
        lower: f64,
        /// Its upper limit.
        upper: f64,
    },
}

impl CouchModel {
    /// The couch top's pose at `q`.
    pub fn forward(&self, q: &CouchQ) -> TopPose {
        let [lift, s, e, yaw, pitch, roll] = *q;
        let x = self.link1_m * s.cos() + self.link2_m * (s + e).cos();
        let y = self.link1_m * s.sin() + self.link2_m * (s + e).sin();
        let rz = |a: f64| *Rotation3::from_axis_angle(&Vector3::z_axis(), a).matrix();
        let ry = |a: f64| *Rotation3::from_axis_angle(&Vector3::y_axis(), a).matrix();
        let rx = |a: f64| *Rotation3::from_axis_angle(&Vector3::x_axis(), a).matrix();
        TopPose {
            rotation: rz(s + e + yaw) * ry(pitch) * rx(roll),
            translation: self.base_m + Vector3::new(x, y, lift),
        }
    }

    /// The joint positions that put the top at `pose`, the elbow on the side of `elbow_sign`
    /// (+1 or −1): closed form (the planar two-link solution, then Z-Y-X Euler angles of the
    /// wrist). Checks every limit.
    pub fn inverse(&self, pose: &TopPose, elbow_sign: f64) -> Result<CouchQ, CouchError> {
        let p = pose.translation - self.base_m;
        let (l1, l2) = (self.link1_m, self.link2_m);
        let r2 = p.x * p.x + p.y * p.y;
        let c = (r2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2);
        if !(-1.0..=1.0).contains(&c) {
            return Err(CouchError::OutOfReach {
                x: pose.translation.x,
                y: pose.translation.y,
            });
        }
        let e = elbow_sign.signum() * c.clamp(-1.0, 1.0).acos();
        let s = p.y.atan2(p.x) - (l2 * e.sin()).atan2(l1 + l2 * e.cos());
        // R = Rz(ψ) Ry(pitch) Rx(roll): pitch = −asin(R20), roll = atan2(R21, R22),
        // ψ = atan2(R10, R00) (Z-Y-X Euler angles; the pitch range keeps clear of ±90°).
        let r = &pose.rotation;
        let pitch = (-r[(2, 0)]).clamp(-1.0, 1.0).asin();
        let roll = r[(2, 1)].atan2(r[(2, 2)]);
        let psi = r[(1, 0)].atan2(r[(0, 0)]);
        let wrap = |a: f64| {
            (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
        };
        let q = [p.z, wrap(s), wrap(e), wrap(psi - s - e), pitch, roll];
        for (i, v) in q.iter().enumerate() {
            if *v < self.lower[i] || *v > self.upper[i] {
                return Err(CouchError::Limit {
                    joint: COUCH_JOINTS[i],
                    value: *v,
                    lower: self.lower[i],
                    upper: self.upper[i],
                });
            }
        }
        Ok(q)
    }

    /// The joints that undo a patient's offset seen by imaging: `offset` is the rigid motion of
    /// the room that took the patient from the planned position to where it is (couch motion
    /// and shift on the top together, [`TopPose::about`]), with the couch at `q`. The patient
    /// rides on the top, so moving the top by `offset⁻¹` puts it back: `top' = offset⁻¹ · top(q)`,
    /// exact whatever the couch's pose, then the closed-form inverse on the elbow's side.
    pub fn realign(&self, q: &CouchQ, offset: &TopPose) -> Result<CouchQ, CouchError> {
        let top = offset.inverse().compose(&self.forward(q));
        self.inverse(&top, if q[2] >= 0.0 { 1.0 } else { -1.0 })
    }

    /// The couch's rigid motion from `from` to `to` (joints): the motion of everything it
    /// carries, `top(to) · top(from)⁻¹`; exactly the identity when the joints are equal (the
    /// product rounds to within 1e-16 of it, and a patient who has not moved must not move).
    pub fn motion(&self, from: &CouchQ, to: &CouchQ) -> TopPose {
        if from == to {
            return TopPose {
                rotation: Matrix3::identity(),
                translation: P3::zeros(),
            };
        }
        self.forward(to).compose(&self.forward(from).inverse())
    }

    /// The couch pose that corrects a patient shift. `planned` is the top's pose at which the
    /// target (at `target_in_top`, the top's frame, as planned) sits on the machine centre;
    /// `shift` is the patient's measured displacement on the top (the actual target frame in
    /// the planned one, imaging's 6-D correction). The new top pose puts the actual target
    /// frame where the planned one was: `top' = planned · T_tp · shift⁻¹ · T_tp⁻¹`.
    pub fn correct(&self, planned: &TopPose, target_in_top: &P3, shift: &TopPose) -> TopPose {
        let tp = TopPose {
            rotation: Matrix3::identity(),
            translation: *target_in_top,
        };
        planned
            .compose(&tp)
            .compose(&shift.inverse())
            .compose(&tp.inverse())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn home_pose(m: &CouchModel) -> (CouchQ, TopPose) {
        let q = [0.25, -2.0, 1.6, 0.4, 0.0, 0.0];
        (q, m.forward(&q))
    }

    #[test]
    fn inverse_kinematics_returns_the_joints_forward_kinematics_came_from() {
        let m = CouchModel::default();
        for k in 0..200 {
            let f = |i: usize| ((k * 11 + i * 7) as f64 * 0.618_034).fract();
            let q: CouchQ = std::array::from_fn(|i| {
                let lo = m.lower[i] * 0.9;
                let hi = m.upper[i] * 0.9;
                if i == 0 {
                    m.lower[0] + (0.05 + 0.9 * f(i)) * (m.upper[0] - m.lower[0])
                } else {
                    lo + f(i) * (hi - lo)
                }
            });
            let pose = m.forward(&q);
            let sign = if q[2] >= 0.0 { 1.0 } else { -1.0 };
            let back = m.inverse(&pose, sign).expect("reachable");
            let again = m.forward(&back);
            assert!((again.translation - pose.translation).norm() < 1e-12, "{k}");
            assert!((again.rotation - pose.rotation).norm() < 1e-12, "{k}");
        }
    }

    #[test]
    fn a_patient_shift_is_corrected_to_a_tenth_of_a_millimetre_and_degree() {
        let m = CouchModel::default();
        let (_, planned) = home_pose(&m);
        let target_in_top = P3::new(0.02, -0.35, 0.12);
        let centre = planned.transform(&target_in_top);
        // The patient moved on the top by (50, 30, 20) mm and (2°, 1°, 3°).
        let shift = TopPose::from_xyz_rpy(
            [0.050, 0.030, 0.020],
            [2f64.to_radians(), 1f64.to_radians(), 3f64.to_radians()],
        );
        let new_top = m.correct(&planned, &target_in_top, &shift);
        let q = m.inverse(&new_top, 1.0).expect("within the couch's range");
        let reached = m.forward(&q);
        // Where the patient's target frame is now: top · T_tp · shift.
        let tp = TopPose {
            rotation: Matrix3::identity(),
            translation: target_in_top,
        };
        let actual = reached.compose(&tp).compose(&shift);
        let planned_target = planned.compose(&tp);
        let err_mm = (actual.translation - centre).norm() * 1e3;
        let r = actual.rotation.transpose() * planned_target.rotation;
        let err_deg = Rotation3::from_matrix_unchecked(r).angle().to_degrees();
        assert!(err_mm < 0.1, "target {err_mm} mm from the machine centre");
        assert!(
            err_deg < 0.1,
            "patient {err_deg}° off its planned orientation"
        );
        // And the shift was real: uncorrected, the target is tens of mm off.
        let uncorrected = planned.compose(&tp).compose(&shift);
        assert!((uncorrected.translation - centre).norm() > 0.05);
    }

    #[test]
    fn an_offset_seen_by_imaging_is_undone_from_any_couch_pose() {
        let m = CouchModel::default();
        let centre = P3::new(1.0986, 0.0, -0.0437);
        // The couch already moved from home, then the patient shifted 5 mm on it.
        let q0 = [0.27, -1.98, 1.59, 0.41, 0.01, -0.01];
        let couch = m.motion(&HOME, &q0);
        let shift = TopPose::from_xyz_rpy([0.005, 0.0, 0.0], [0.0; 3]);
        let patient = couch.compose(&shift);
        // Imaging reports the offset about the planned target.
        let t = patient.transform(&centre) - centre;
        let offset = TopPose::about(&centre, t.into(), patient.rpy());
        assert!((offset.transform(&centre) - patient.transform(&centre)).norm() < 1e-12);
        let q1 = m.realign(&q0, &offset).expect("within range");
        let after = m.motion(&q0, &q1).compose(&patient);
        let err_mm = (after.transform(&centre) - centre).norm() * 1e3;
        assert!(err_mm < 1e-6, "{err_mm} mm");
        assert!(after.angle() < 1e-9, "{}", after.angle());
    }

    #[test]
    fn poses_out_of_reach_or_past_a_limit_are_refused_by_name() {
        let m = CouchModel::default();
        let far = TopPose::from_xyz_rpy([5.0, 5.0, 0.0], [0.0; 3]);
        assert!(matches!(
            m.inverse(&far, 1.0),
            Err(CouchError::OutOfReach { .. })
        ));
        let (_, planned) = home_pose(&m);
        let tilted = planned.compose(&TopPose::from_xyz_rpy([0.0; 3], [0.2, 0.0, 0.0]));
        match m.inverse(&tilted, 1.0) {
            Err(CouchError::Limit { joint, .. }) => assert_eq!(joint, "roll"),
            other => panic!("expected the roll limit, got {other:?}"),
        }
    }
}
