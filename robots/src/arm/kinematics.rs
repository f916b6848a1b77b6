//! Forward kinematics and the geometric Jacobian.

use nalgebra::Vector3;

use super::model::{ArmModel, JVec, Jac, MAX_DOF, Pose, axis_rotation};

/// World poses of every joint frame (after its rotation) and of the tool.
#[derive(Debug, Clone, Copy)]
pub struct Frames {
    /// `world_from_joint[i]`, for i < dof.
    pub world_from_joint: [Pose; MAX_DOF],
    /// `world_from_tool`.
    pub world_from_tool: Pose,
    /// Number of valid entries.
    pub dof: usize,
}

impl Frames {
    /// World axis of joint `i`.
    #[inline]
    pub fn axis(&self, model: &ArmModel, i: usize) -> Vector3<f64> {
        self.world_from_joint[i].rotation * model.joints[i].axis
    }
}

/// Forward kinematics of every frame at joint positions `q` (rad).
pub fn forward(model: &ArmModel, q: &JVec) -> Frames {
    let mut frames = Frames {
        world_from_joint: [Pose::identity(); MAX_DOF],
        world_from_tool: Pose::identity(),
        dof: model.joints.len(),
    };
    let mut t = Pose::identity();
    for (i, joint) in model.joints.iter().enumerate() {
        let at_zero = t.compose(&joint.parent_from_joint);
        t = Pose {
            rotation: at_zero.rotation * axis_rotation(&joint.axis, q[i]),
            translation: at_zero.translation,
        };
        frames.world_from_joint[i] = t;
    }
    frames.world_from_tool = t.compose(&model.last_from_tool);
    frames
}

/// The tool pose at `q`.
pub fn tool_pose(model: &ArmModel, q: &JVec) -> Pose {
    forward(model, q).world_from_tool
}

/// The geometric Jacobian at the tool point, world frame (rows vx vy vz wx wy wz), and the frames
/// it was computed from: column i is `[z_i × (p_tool − p_i); z_i]` (Siciliano et al., *Robotics:
/// Modelling, Planning and Control*, eq. 3.30). Columns past the DOF are zero.
pub fn jacobian(model: &ArmModel, q: &JVec) -> (Jac, Frames) {
    let frames = forward(model, q);
    let p_tool = frames.world_from_tool.translation;
    let mut j = Jac::zeros();
    for i in 0..frames.dof {
        let z = frames.axis(model, i);
        let v = z.cross(&(p_tool - frames.world_from_joint[i].translation));
        j.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
        j.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
    }
    (j, frames)
}
