//! Pure robot models: target trajectories now; arm kinematics and dynamics, the diff-drive base,
//! lidar ray casting and worlds as the issues that need them land.
//!
//! No I/O, no Zenoh, no Rerun, no wall clock: every function takes time and state explicitly.

pub mod arm;
pub mod motion;
pub mod predict;
