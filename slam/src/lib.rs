//! `beamflow-slam`: 2-D SLAM below the nodes, with no I/O of its own.
//!
//! - [`grid`]: a growing log-odds occupancy grid and the inverse sensor model with exact ray
//!   traversal ([`LogOddsGrid`]);
//! - [`mapper`]: the mapper ([`Mapper`]) that predicts each scan from odometry, matches it to
//!   the map (point-to-line or Hector's Gauss–Newton, in `mapper/matchers.rs`) and integrates it;
//! - [`eval`]: scoring a map against the true world, and wall thickness on real data (its
//!   visibility uses its own traversal, [`eval::cells_crossed`], not the grid's);
//! - [`carmen`]: CARMEN log files (the Radish data sets);
//! - [`backend`]: SLAM that closes its loops ([`Slam`]): the mapper as a front end on submaps, a
//!   pose graph of the scans, closures searched against older submaps, the map re-placed;
//! - [`closure`]: loop-closure search, a branch-and-bound correlative matcher on submaps;
//! - [`graph`]: a 2-D pose graph optimised by Levenberg–Marquardt (sparse Cholesky), robust loop closures;
//! - [`noise`]: a seeded drifting odometry, to score any log with the same bad wheels;
//! - [`traj`]: ATE and RPE of a trajectory (as `evo` computes them);
//! - [`wire`]: the grid and scans as messages and map_server maps.
//!
//! The `grid-mapper` and `explorer` nodes (and the tests) use it; it knows nothing of Zenoh or
//! Rerun, and depends only on `beamflow-messages` and `beamflow-robots` among our crates.

#![warn(missing_docs)]

pub mod backend;
pub mod carmen;
pub mod closure;
pub mod eval;
pub mod graph;
pub mod grid;
pub mod mapper;
pub mod noise;
pub mod traj;
pub mod wire;

pub use backend::{Slam, SlamConfig};
pub use grid::*;
pub use mapper::*;
pub use wire::{grid_message, grid_message_of, map_grid, map_grid_of, scan_in};
