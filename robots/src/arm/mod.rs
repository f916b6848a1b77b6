//! Serial-arm model: descriptions (standard DH YAML or URDF) loaded into one internal model,
//! forward kinematics, the geometric Jacobian, resolved-rate and full IK, and rigid-body dynamics.
//!
//! Everything is sized for at most [`MAX_DOF`] moving joints with fixed-size nalgebra types, so
//! nothing allocates on the 1 kHz path. A 6-joint arm leaves the last column of every joint
//! vector and Jacobian at zero.
//!
//! Frames (REP-103): `world` at the robot base, z up; each joint frame rotates about its own
//! axis; the tool frame is the linac's beam source with z along the beam.

pub mod circle;
mod dynamics;
pub mod eigen;
mod ik;
mod kinematics;
mod load;
mod model;

pub use dynamics::{
    ArmState, coriolis_times_qdot, forward_dynamics, forward_dynamics_crba, gravity_torques,
    kinetic_energy, mass_matrix, potential_energy, rk4_step, rnea, static_torques,
};
pub use ik::{
    IkError, IkParams, IkSolution, IkStep, RateIk, SolveOptions, log_so3, pose_error, solve_ik,
};
pub use kinematics::{Frames, forward, jacobian, tool_pose};
pub use load::{load_model, parse_dh_yaml, parse_urdf};
pub use model::{ArmModel, Inertial, JVec, Jac, Joint, JointLimits, MAX_DOF, ModelError, Pose};
