//! Scan-to-map matching: Hector's Gauss–Newton on the interpolated map, coarse to fine, and
//! point-to-line Gauss–Newton against lines fitted to the map's hits (the default).

use beamflow_robots::base::Pose2;

use super::{Mapper, MatcherKind};

impl Mapper {
    /// Gauss–Newton over the pyramid from `guess`; `None` if rejected.
    pub(super) fn match_scan(&self, guess: Pose2) -> Option<Pose2> {
        if self.points.len() < 20 {
            return None;
        }
        if self.cfg.matcher == MatcherKind::Icp {
            return self.match_icp(guess);
        }
        let mut xi = guess;
        for g in self.levels.iter().rev() {
            for _ in 0..self.cfg.iterations {
                let (s, c) = xi.theta.sin_cos();
                let mut h = [[0.0f64; 3]; 3];
                let mut b = [0.0f64; 3];
                for p in &self.points {
                    let wx = xi.x + c * p[0] - s * p[1];
                    let wy = xi.y + s * p[0] + c * p[1];
                    let (m, gx, gy) = g.value_grad(wx, wy);
                    let dth = gx * (-s * p[0] - c * p[1]) + gy * (c * p[0] - s * p[1]);
                    let j = [gx, gy, dth];
                    let r = 1.0 - m;
                    for a in 0..3 {
                        b[a] += j[a] * r;
                        for k in 0..3 {
                            h[a][k] += j[a] * j[k];
                        }
                    }
                }
                let d = solve3(h, b)?;
                xi = Pose2::new(
                    xi.x + d[0],
                    xi.y + d[1],
                    beamflow_robots::base::wrap(xi.theta + d[2]),
                );
                if d[0].abs() < 1e-5 && d[1].abs() < 1e-5 && d[2].abs() < 1e-5 {
                    break;
                }
            }
        }
        let d = guess.between(&xi);
        (d.x.hypot(d.y) <= self.cfg.max_correction_m
            && d.theta.abs() <= self.cfg.max_correction_rad
            && xi.x.is_finite()
            && xi.y.is_finite()
            && xi.theta.is_finite())
        .then_some(xi)
    }
}

impl Mapper {
    /// Point-to-line Gauss–Newton (Censi, "An ICP variant using a point-to-line metric", ICRA
    /// 2008, with the lines fitted to the map instead of to the previous scan): each scan point
    /// is paired with the line fitted (principal axis) to the hits in the block of cells
    /// around it (`line_cells`); residual = distance to that line, Huber-weighted; corners and sparse blocks
    /// are skipped.
    pub(super) fn match_icp(&self, guess: Pose2) -> Option<Pose2> {
        let g = &self.levels[0];
        let res = g.resolution;
        let huber = 0.5 * res;
        let mut xi = guess;
        let mut used = 0;
        // Each point's cell and its line: between iterations most points stay in their cell,
        // and the line depends on the cell alone (the same lines, fewer fits).
        let mut lines = vec![((i64::MIN, i64::MIN), None); self.points.len()];
        for _ in 0..self.cfg.iterations {
            let (s, c) = xi.theta.sin_cos();
            let mut h = [[0.0f64; 3]; 3];
            let mut b = [0.0f64; 3];
            used = 0;
            for (p, kept) in self.points.iter().zip(&mut lines) {
                let wx = xi.x + c * p[0] - s * p[1];
                let wy = xi.y + s * p[0] + c * p[1];
                let cell = g.cell_at(wx, wy);
                if kept.0 != cell {
                    *kept = (cell, g.line_at(cell.0, cell.1, self.cfg.line_cells));
                }
                let Some((n, mu)) = kept.1 else {
                    continue;
                };
                let e = n[0] * (wx - mu[0]) + n[1] * (wy - mu[1]);
                let dth = n[0] * (-s * p[0] - c * p[1]) + n[1] * (c * p[0] - s * p[1]);
                let j = [n[0], n[1], dth];
                let w = if e.abs() > huber {
                    huber / e.abs()
                } else {
                    1.0
                };
                used += 1;
                // h is symmetric: its upper triangle here, the rest below.
                for a in 0..3 {
                    let wj = w * j[a];
                    b[a] -= wj * e;
                    for k in a..3 {
                        h[a][k] += wj * j[k];
                    }
                }
            }
            if used < 20 {
                return None;
            }
            (h[1][0], h[2][0], h[2][1]) = (h[0][1], h[0][2], h[1][2]);
            // The prediction as a Gaussian prior, in the same units as the residuals.
            let wt = (self.cfg.residual_m / self.cfg.prior_m).powi(2);
            let wr = (self.cfg.residual_m / self.cfg.prior_rad).powi(2);
            let off = [
                guess.x - xi.x,
                guess.y - xi.y,
                beamflow_robots::base::wrap(guess.theta - xi.theta),
            ];
            for (a, w) in [wt, wt, wr].into_iter().enumerate() {
                h[a][a] += w;
                b[a] += w * off[a];
            }
            let d = solve3(h, b)?;
            xi = Pose2::new(
                xi.x + d[0],
                xi.y + d[1],
                beamflow_robots::base::wrap(xi.theta + d[2]),
            );
            if d[0].abs() < 1e-5 && d[1].abs() < 1e-5 && d[2].abs() < 1e-6 {
                break;
            }
        }
        let d = guess.between(&xi);
        (used >= 20
            && d.x.hypot(d.y) <= self.cfg.max_correction_m
            && d.theta.abs() <= self.cfg.max_correction_rad
            && xi.x.is_finite()
            && xi.y.is_finite()
            && xi.theta.is_finite())
        .then_some(xi)
    }
}

/// How well the last scan's points fit the map at a pose ([`Mapper::fit_at`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Fit {
    /// Points that found a wall line within two cells.
    pub inliers: usize,
    /// Their share of the scan's points.
    pub inlier_share: f64,
    /// The smallest eigenvalue of `Σ n nᵀ / inliers` over the inliers' line normals `n`, 0–0.5:
    /// near 0 the scan slides along a corridor without a cost (the degeneracy measure of
    /// Zhang, Kaess & Singh, "On degeneracy of optimization-based state estimation problems",
    /// ICRA 2016, on the translation block); ½ when walls face every way.
    pub constraint: f64,
}

impl Mapper {
    /// The fit of the last scan's points (as [`Mapper::on_scan_no_integrate`] left them) to
    /// the map at `pose`.
    pub fn fit_at(&self, pose: Pose2) -> Fit {
        let g = &self.levels[0];
        let gate = 2.0 * g.resolution;
        let (s, c) = pose.theta.sin_cos();
        let (mut n, mut a, mut b, mut d) = (0usize, 0.0, 0.0, 0.0);
        for p in &self.points {
            let wx = pose.x + c * p[0] - s * p[1];
            let wy = pose.y + s * p[0] + c * p[1];
            let Some((nv, mu)) = g.local_line(wx, wy, self.cfg.line_cells) else {
                continue;
            };
            if (nv[0] * (wx - mu[0]) + nv[1] * (wy - mu[1])).abs() > gate {
                continue;
            }
            n += 1;
            a += nv[0] * nv[0];
            b += nv[0] * nv[1];
            d += nv[1] * nv[1];
        }
        if n == 0 {
            return Fit::default();
        }
        let (a, b, d) = (a / n as f64, b / n as f64, d / n as f64);
        let tr = a + d;
        let det = a * d - b * b;
        let lmin = 0.5 * tr - (0.25 * tr * tr - det).max(0.0).sqrt();
        Fit {
            inliers: n,
            inlier_share: n as f64 / self.points.len().max(1) as f64,
            constraint: lmin.max(0.0),
        }
    }
}

/// Solves the 3×3 system `h d = b` (Cramer); `None` when degenerate.
fn solve3(h: [[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let det = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(h);
    let scale = h[0][0].abs() + h[1][1].abs() + h[2][2].abs();
    if !(d.abs() > 1e-12 * scale.powi(3)) || scale == 0.0 {
        return None;
    }
    let mut out = [0.0; 3];
    for (k, o) in out.iter_mut().enumerate() {
        let mut m = h;
        for r in 0..3 {
            m[r][k] = b[r];
        }
        *o = det(m) / d;
    }
    Some(out)
}
