//! `beamflow-slam`: 2-D SLAM below the nodes, with no I/O of its own.
//!
//! - [`grid`]: a growing log-odds occupancy grid and the inverse sensor model with exact ray
//!   traversal ([`LogOddsGrid`]);
//! - [`mapper`]: the mapper ([`Mapper`]) that predicts each scan from odometry, matches it to
//!   the map (point-to-line or Hector's Gauss–Newton, in `mapper/matchers.rs`) and integrates it;
//! - [`eval`]: scoring a map against the true world, and wall thickness on real data (its
//!   visibility uses its own traversal, [`eval::cells_crossed`], not the grid's);
//! - [`carmen`]: CARMEN log files (the Radish data sets);
//! - [`wire`]: the grid and scans as messages and map_server maps.
//!
//! The `grid-mapper` and `explorer` nodes (and the tests) use it; it knows nothing of Zenoh or
//! Rerun, and depends only on `beamflow-messages` and `beamflow-robots` among our crates.

#![warn(missing_docs)]

pub mod carmen;
pub mod eval;
pub mod grid;
pub mod mapper;
pub mod wire;

pub use grid::*;
pub use mapper::*;
pub use wire::{grid_message, map_grid, scan_in};
