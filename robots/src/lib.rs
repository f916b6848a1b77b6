//! Pure robot models: target trajectories, arm kinematics and dynamics, the TurtleBot3 Burger
//! diff-drive base, the LDS-01 lidar, 2-D worlds with exact ray casting, map_server map files.
//!
//! No Zenoh, no Rerun, no wall clock: every function takes time and state explicitly; the only
//! I/O is reading description files (arm models, worlds, maps) and writing map files.

#![warn(missing_docs)]

pub mod arm;
pub mod base;
pub mod lds01_wire;
pub mod lidar;
pub mod mapfile;
pub mod motion;
pub mod predict;
pub mod world;
