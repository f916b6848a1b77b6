//! One dose grid scored as `out/treatment/dose-summary.json` holds it: the figures of GTV and
//! PTV, the normal-tissue ring, conformity, and the tumour's response ([`crate::metrics`] has
//! the definitions and their sources).

use serde::Serialize;

use crate::anatomy::{Anatomy, Structure};
use crate::grid::Grid;
use crate::metrics::{Doses, Lq, Response, TargetFigures, gradient_index, paddick_ci, response};

/// How a grid is scored.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Scoring {
    /// Prescription per fraction, Gy (the plan's dose over its fractions).
    pub rx_gy: f64,
    /// Fractions of the plan (one run is one).
    pub fractions: u32,
    /// Cell survival.
    pub lq: Lq,
    /// Clonogen density, cm⁻³ (Webb & Nahum 1993: 10⁷).
    pub clonogens_per_cc: f64,
}

/// Normal-tissue figures.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct TissueFigures {
    /// Mean dose, Gy.
    pub mean_gy: f64,
    /// V50: fraction of the volume at ≥ 50 % of the prescription.
    pub v50: f64,
    /// Volume, cm³.
    pub volume_cc: f64,
}

/// A scored dose.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DoseFigures {
    /// Prescription per fraction, Gy.
    pub rx_gy: f64,
    /// GTV.
    pub gtv: TargetFigures,
    /// PTV.
    pub ptv: TargetFigures,
    /// The normal-tissue ring.
    pub normal_tissue: TissueFigures,
    /// Paddick conformity index of the prescription isodose to the PTV.
    pub paddick_ci: f64,
    /// Gradient index (PIV₅₀ / PIV).
    pub gradient_index: f64,
    /// The largest dose on the grid, Gy.
    pub max_gy: f64,
    /// The GTV's response to the whole course (this fraction's dose, every fraction).
    pub tumour: Response,
}

/// The voxels of `s` in `grid`.
pub fn voxels(grid: &Grid, anatomy: &Anatomy, s: Structure) -> Vec<usize> {
    (0..grid.len())
        .filter(|&n| anatomy.contains(s, &grid.centre(n)))
        .collect()
}

/// The doses of `s`.
pub fn doses(grid: &Grid, anatomy: &Anatomy, s: Structure) -> Doses {
    let v = voxels(grid, anatomy, s);
    Doses::new(v.iter().map(|&n| grid.data[n]).collect(), grid.voxel_cc())
}

/// Scores `grid`.
pub fn figures(grid: &Grid, anatomy: &Anatomy, scoring: &Scoring) -> DoseFigures {
    let rx = scoring.rx_gy;
    let gtv = doses(grid, anatomy, Structure::Gtv);
    let ptv = doses(grid, anatomy, Structure::Ptv);
    let ring = doses(grid, anatomy, Structure::Ring);
    let all = Doses::new(grid.data.clone(), grid.voxel_cc());
    DoseFigures {
        rx_gy: rx,
        gtv: TargetFigures::of(&gtv, rx),
        ptv: TargetFigures::of(&ptv, rx),
        normal_tissue: TissueFigures {
            mean_gy: ring.mean(),
            v50: ring.v(0.5 * rx),
            volume_cc: ring.volume_cc(),
        },
        paddick_ci: paddick_ci(&ptv, &all, rx),
        gradient_index: gradient_index(&all, rx),
        max_gy: grid.max(),
        tumour: response(
            &gtv,
            scoring.fractions,
            &scoring.lq,
            scoring.clonogens_per_cc,
        ),
    }
}
