//! `beamflow-slam`: 2-D SLAM below the nodes, with no I/O of its own.
//!
//! - [`grid`]: a growing log-odds occupancy grid, the inverse sensor model with exact ray
//!   traversal, and scan-to-map matching (point-to-line and Hector's), the mapper that pairs
//!   them ([`Mapper`]);
//! - [`eval`]: scoring a map against the true world, and wall thickness on real data (its
//!   visibility still uses the grid's own ray traversal, [`LogOddsGrid`]; an independent one
//!   is still to be written);
//! - [`carmen`]: CARMEN log files (the Radish data sets);
//! - [`wire`]: the grid and scans as messages and map_server maps.
//!
//! The `grid-mapper` and `explorer` nodes (and the tests) use it; it knows nothing of Zenoh or
//! Rerun, and depends only on `beamflow-messages` and `beamflow-robots` among our crates.

#![warn(missing_docs)]

pub mod carmen;
pub mod eval;
pub mod grid;
pub mod wire;

pub use grid::*;
pub use wire::{grid_message, map_grid, scan_in};
