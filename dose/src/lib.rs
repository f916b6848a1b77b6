//! `beamflow-dose`: the dose a CyberKnife plan puts into a moving tumour (issue 14), below the
//! nodes and with no I/O of its own but the grid writer.
//!
//! - [`beam_data`]: the 6 MV beam model — output factor, tissue–phantom ratio and off-axis
//!   ratio of the fixed cones, the calibration (1 cGy/MU at 800 mm, 15 mm deep, 60 mm cone);
//! - [`anatomy`]: the patient model in the tumour's frame — GTV, PTV, a ring of normal tissue,
//!   a water-equivalent body and lung around the tumour — and the radiological depth along a
//!   ray through its densities;
//! - [`grid`]: the voxel grid (geometry, NRRD file);
//! - [`engine`]: the ray-trace dose of one beam pose on the grid, and beam poses binned by
//!   pose so a whole treatment's log is computed once per distinct pose;
//! - [`metrics`]: dose–volume figures (Dx, Vx, mean, DVH), Paddick conformity and gradient
//!   index, linear–quadratic cell survival and the Poisson tumour control probability;
//! - [`summary`]: one grid scored (GTV, PTV, ring, conformity, response);
//! - [`gamma`]: the gamma index of one dose against another (Low et al. 1998).
//!
//! Frames and units: metres and seconds at the boundary (REP-103), millimetres inside the beam
//! model where the beam data are tabulated; the tumour frame has the world's axes and its
//! origin at the true target.

#![warn(missing_docs)]

pub mod anatomy;
pub mod beam_data;
pub mod engine;
pub mod gamma;
pub mod grid;
pub mod metrics;
pub mod summary;

pub use anatomy::{Anatomy, Medium, Structure};
pub use beam_data::BeamModel;
pub use engine::{BeamPose, PoseBins};
pub use grid::Grid;
