//! `beamflow-treatment`: the treatment side of the CyberKnife system (issue 13), below the
//! nodes and with no I/O of its own.
//!
//! - [`geometry`]: spheres, capsules and oriented boxes and their signed distances;
//! - [`room`]: a treatment room file (floor, walls, pedestal, couch, imaging system, patient),
//!   the arm's links as capsules, and the minimum-distance query with its closest pair;
//! - [`couch`]: the RoboCouch (lift, SCARA shoulder and elbow, a 3-axis intersecting wrist),
//!   its closed-form kinematics and the correction of a patient shift;
//! - [`dose_plan`]: a plan's beams for the dose engine, its planned dose and its MU normalised;
//! - [`plan`]: candidate nodes on the SAD sphere around the target, each checked for reach,
//!   joint limits and clearance, grouped into paths;
//! - [`transit`]: time-optimal synchronised joint moves between nodes within speed and
//!   acceleration limits, collision-checked along their length.
//!
//! It depends only on `beamflow-robots` and `beamflow-dose` among our crates.

#![warn(missing_docs)]

pub mod couch;
pub mod dose_plan;
pub mod geometry;
pub mod plan;
pub mod plan_file;
pub mod room;
pub mod transit;

pub use geometry::{Shape, ShapeSpec, distance};
pub use plan::{NodeSet, PlanNode, PlanSettings, Rejection, check_node, generate};
pub use plan_file::{CONES_MM, Plan, PlanBeam, PlanError, Prescription};
pub use room::{Closest, Group, Room, RoomError, Scene};
