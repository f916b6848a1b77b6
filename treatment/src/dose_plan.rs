//! A plan's beams as the dose engine takes them (`beamflow-dose`): each beam's node in the
//! tumour frame — the source relative to the plan's target, in mm — with its cone and MU. This
//! is the planned dose: no motion, every beam aimed exactly; `beamflow plan` normalises the
//! MU with it and the dose node compares a run against it.

use beamflow_dose::anatomy::V3;
use beamflow_dose::{BeamPose, Grid, Medium, PoseBins};

use crate::plan_file::Plan;

/// The plan's beams in the tumour frame, with their MU.
pub fn planned_poses(plan: &Plan) -> Vec<(BeamPose, f64)> {
    plan.beams
        .iter()
        .filter_map(|b| {
            let node = plan.node(b.node)?;
            let s = V3::from(node.source_m) - V3::from(plan.target_m);
            Some((
                BeamPose {
                    source_mm: s * 1000.0,
                    axis: V3::from(node.direction).normalize(),
                    cone_mm: b.collimator_mm,
                },
                b.mu,
            ))
        })
        .collect()
}

/// The planned dose on a grid like `grid`.
pub fn planned_dose(plan: &Plan, grid: &Grid, medium: &Medium) -> Grid {
    let mut bins = PoseBins::default();
    for (pose, mu) in planned_poses(plan) {
        bins.add(&pose, mu);
    }
    let mut g = grid.zeros_like();
    bins.compute(&mut g, &beamflow_dose::BeamModel::default(), medium);
    g
}

/// Scales the plan's MU (rounded to 0.1 MU, as a console shows them) so its planned dose
/// covers 95 % of the PTV with the prescription per fraction — the normalisation a planning
/// system applies to a forward plan. Returns the scale.
pub fn normalise(plan: &mut Plan, anatomy: &beamflow_dose::Anatomy, grid: &Grid) -> f64 {
    let rx = plan.prescription.dose_gy / f64::from(plan.prescription.fractions.max(1));
    let medium = Medium::Patient(*anatomy);
    let ptv = beamflow_dose::summary::doses(
        &planned_dose(plan, grid, &medium),
        anatomy,
        beamflow_dose::Structure::Ptv,
    );
    let d95 = ptv.d(95.0);
    if !(d95 > 0.0) {
        return 1.0;
    }
    let scale = rx / d95;
    for b in &mut plan.beams {
        b.mu = (b.mu * scale * 10.0).round() / 10.0;
    }
    scale
}
