//! The ray-trace dose of a beam pose on the grid ([`crate::beam_data`] has the model), and a
//! whole treatment's beam log binned by pose.
//!
//! A treatment delivers thousands of MU from tens of thousands of arm states; the dose is
//! computed per distinct pose, not per state: [`PoseBins`] sums each state's MU into a bin of
//! its cone, source (0.25 mm) and axis (2.5·10⁻⁴, 0.2 mm at 800 mm) in the tumour frame, and
//! keeps the MU-weighted mean pose of the bin, so binning moves no MU and shifts a pose by
//! far less than a voxel. Adding to a bin is a map insert — what the dose node does per state
//! — and the grid is computed from the bins once, at the end.

use std::collections::BTreeMap;

use crate::anatomy::{Medium, V3};
use crate::beam_data::{BeamModel, SIGMA_DEPTH_MAX_MM};
use crate::grid::Grid;

/// A beam in the tumour frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BeamPose {
    /// Source (focal spot), mm.
    pub source_mm: V3,
    /// Beam axis, unit, from the source.
    pub axis: V3,
    /// Cone diameter at 800 mm, mm.
    pub cone_mm: f64,
}

/// Adds `mu` monitor units of `beam` to `grid` through `medium`.
///
/// Only voxels near the beam are visited: along each row of the grid (x varying) the squared
/// distance to the axis is a quadratic in x, so the row's span within the widest radius the
/// beam can reach inside the grid is solved for and the rest of the row skipped.
pub fn add_beam(grid: &mut Grid, model: &BeamModel, medium: &Medium, beam: &BeamPose, mu: f64) {
    let axis = beam.axis.normalize();
    let s = beam.source_mm;
    // The farthest grid corner from the source bounds z, hence the radius in the grid.
    let [nx, ny, nz] = grid.dims;
    let h = grid.spacing_mm;
    let o = V3::from(grid.origin_mm);
    // Per axis, the grid's end farther from the source.
    let farther = |a: usize, n: usize| {
        let (lo, hi) = (o[a], o[a] + h * (n - 1) as f64);
        if (lo - s[a]).abs() > (hi - s[a]).abs() {
            lo
        } else {
            hi
        }
    };
    let far = V3::new(farther(0, nx), farther(1, ny), farther(2, nz));
    let z_far = (far - s).norm();
    let widest = model.cutoff_mm(beam.cone_mm, SIGMA_DEPTH_MAX_MM);
    let reach = widest * z_far / model.sad_mm + h;
    let reach2 = reach * reach;
    let cone = model.cone(beam.cone_mm);
    for k in 0..nz {
        for j in 0..ny {
            // Row point p(x) = (x, y, z); w = p − s = w0 + x·ex; d²(x) = |w|² − (w·a)².
            let w0 = V3::new(-s.x, o.y + h * j as f64 - s.y, o.z + h * k as f64 - s.z);
            let ax = axis.x;
            // d² = A x² + 2 B x + C
            let a2 = 1.0 - ax * ax;
            let b = w0.x - w0.dot(&axis) * ax;
            let c = w0.norm_squared() - w0.dot(&axis).powi(2) - reach2;
            let (lo, hi) = if a2 <= 1e-12 {
                if c > 0.0 {
                    continue;
                }
                (o.x, o.x + h * (nx - 1) as f64)
            } else {
                let disc = b * b - a2 * c;
                if disc < 0.0 {
                    continue;
                }
                let r = disc.sqrt();
                ((-b - r) / a2, (-b + r) / a2)
            };
            let i0 = ((lo - o.x) / h).ceil().max(0.0) as usize;
            let i1 = ((hi - o.x) / h).floor();
            if i1 < 0.0 {
                continue;
            }
            let i1 = (i1 as usize).min(nx - 1);
            for i in i0..=i1 {
                let n = grid.index(i, j, k);
                let p = V3::new(o.x + h * i as f64, w0.y + s.y, w0.z + s.z);
                let v = p - s;
                let z = v.dot(&axis);
                if z <= 0.0 {
                    continue;
                }
                let r = (v - axis * z).norm();
                if r * model.sad_mm > widest * z {
                    continue;
                }
                let depth = medium.radiological_depth(&s, &p);
                let d = cone.dose_per_mu(depth, z, r);
                if d > 0.0 {
                    grid.data[n] += mu * d;
                }
            }
        }
    }
}

/// Binning resolution of a source, mm.
pub const SOURCE_BIN_MM: f64 = 0.25;
/// Binning resolution of an axis (unit vector components).
pub const AXIS_BIN: f64 = 2.5e-4;

type Key = (i64, [i64; 3], [i64; 3]);

#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Bin {
    mu: f64,
    source_mu: [f64; 3],
    axis_mu: [f64; 3],
}

/// Beam-on MU by pose (see the module's text).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PoseBins {
    bins: BTreeMap<Key, Bin>,
    total_mu: f64,
}

fn q(v: f64, step: f64) -> i64 {
    (v / step).round() as i64
}

impl PoseBins {
    /// Adds `mu` at `beam`.
    pub fn add(&mut self, beam: &BeamPose, mu: f64) {
        if !(mu > 0.0) {
            return;
        }
        let s = beam.source_mm;
        let a = beam.axis.normalize();
        let key = (
            q(beam.cone_mm, 0.01),
            [
                q(s.x, SOURCE_BIN_MM),
                q(s.y, SOURCE_BIN_MM),
                q(s.z, SOURCE_BIN_MM),
            ],
            [q(a.x, AXIS_BIN), q(a.y, AXIS_BIN), q(a.z, AXIS_BIN)],
        );
        let b = self.bins.entry(key).or_default();
        b.mu += mu;
        for i in 0..3 {
            b.source_mu[i] += mu * s[i];
            b.axis_mu[i] += mu * a[i];
        }
        self.total_mu += mu;
    }

    /// Distinct poses.
    pub fn len(&self) -> usize {
        self.bins.len()
    }

    /// Whether nothing was added.
    pub fn is_empty(&self) -> bool {
        self.bins.is_empty()
    }

    /// MU added in all.
    pub fn total_mu(&self) -> f64 {
        self.total_mu
    }

    /// Each bin's mean pose and its MU, in a fixed order.
    pub fn poses(&self) -> impl Iterator<Item = (BeamPose, f64)> + '_ {
        self.bins.iter().map(|((cone, _, _), b)| {
            let source = V3::from(b.source_mu) / b.mu;
            let axis = V3::from(b.axis_mu) / b.mu;
            (
                BeamPose {
                    source_mm: source,
                    axis: axis.normalize(),
                    cone_mm: *cone as f64 * 0.01,
                },
                b.mu,
            )
        })
    }

    /// The dose of every bin on `grid` (added to what it holds).
    pub fn compute(&self, grid: &mut Grid, model: &BeamModel, medium: &Medium) {
        for (pose, mu) in self.poses() {
            add_beam(grid, model, medium, &pose, mu);
        }
    }
}
