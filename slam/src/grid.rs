//! The occupancy grid: a growing log-odds grid and the inverse sensor model with exact ray
//! traversal. The mapper that matches scans against it and its matchers are in [`crate::mapper`]
//! (the matchers' sources are cited here, with the grid's).
//!
//! - Log-odds occupancy (Thrun, Burgard & Fox, *Probabilistic Robotics*, 2005, §9.2, table 9.1):
//!   each beam adds `l_occ` to the cell of its end point and `l_free` to every cell it crosses
//!   before it. The values are OctoMap's (Hornung et al., "OctoMap: an efficient probabilistic
//!   3D mapping framework based on octrees", Autonomous Robots 2013, §V-A): hit probability 0.7
//!   (`l_occ` = 0.847), miss 0.4 (`l_free` = -0.405), clamped to probabilities [0.12, 0.97]
//!   (log-odds [-1.992, 3.476]) so the map stays able to change.
//! - The cells a beam crosses come from the exact voxel traversal of Amanatides & Woo ("A fast
//!   voxel traversal algorithm for ray tracing", Eurographics 1987): every cell the segment
//!   touches, in order, none skipped.
//! - Scan matching, by default (`MatcherKind::Icp`): point-to-line Gauss–Newton (Censi, "An ICP
//!   variant using a point-to-line metric", ICRA 2008) against lines fitted to the hit points
//!   kept per cell, Huber-weighted, with the odometry prediction as a Gaussian prior.
//! - The other matcher (`MatcherKind::Hector`) is Hector SLAM's (Kohlbrecher et al., "A flexible
//!   and scalable SLAM system with full 3D motion estimation", SSRR 2011, §IV-B): Gauss–Newton
//!   on Σ (1 - M(Sᵢ(ξ)))² with M the bilinearly interpolated map value, coarse to fine over
//!   grids of 4×, 2× and 1× the cell size, each updated with every integrated scan. M here is
//!   the clamped log-odds scaled to [0, 1] (monotone in the occupancy probability, no exp per
//!   lookup). On the 5 cm grid it biased the pose by several cm, so it is not the default.
//!
//! Unknown cells are NaN: a cell no beam has touched is unknown (-1 on the wire), not 50 %.

/// Log-odds of a hit (p = 0.7).
pub const L_OCC: f32 = 0.847_298;
/// Log-odds of a miss (p = 0.4).
pub const L_FREE: f32 = -0.405_465;
/// Lower clamp (p = 0.12).
pub const L_MIN: f32 = -1.992_43;
/// Upper clamp (p = 0.97).
pub const L_MAX: f32 = 3.476_099;

/// A growing log-odds grid.
#[derive(Debug, Clone)]
pub struct LogOddsGrid {
    /// Cell edge, m.
    pub resolution: f64,
    /// World x of cell (0, 0)'s lower-left corner.
    pub origin_x: f64,
    /// World y of cell (0, 0)'s lower-left corner.
    pub origin_y: f64,
    /// Cells along x.
    pub width: usize,
    /// Cells along y.
    pub height: usize,
    /// Row-major log-odds, NaN unknown.
    pub cells: Vec<f32>,
    /// Per cell, the hits that ended in it (offsets from the cell's corner): what the
    /// point-to-line matcher fits local wall lines to. Empty when not kept.
    pub hits: Vec<HitStats>,
}

/// Sums of the hit points that ended in one cell, relative to its lower-left corner (m).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct HitStats {
    /// Count.
    pub n: f32,
    /// Σx.
    pub sx: f32,
    /// Σy.
    pub sy: f32,
    /// Σx².
    pub sxx: f32,
    /// Σxy.
    pub sxy: f32,
    /// Σy².
    pub syy: f32,
}

/// How much to grow the grid past a point outside it, m, at the least.
const GROW_MARGIN_M: f64 = 2.0;
/// ... and at the most, m.
const GROW_MAX_M: f64 = 25.0;
/// A side grows by this share of the grid's size along it (within the two above): each growth
/// copies every cell, so a grid that grew by a fixed 2 m copied itself at every 2 m of new
/// ground (a fifth of the whole ACES log's SLAM time, in `ensure`'s copies; `perf`, 2026-12-25).
/// Growing by a share of its size makes the copies a geometric series, as `Vec`'s doubling
/// does. The cells outside the scans stay unknown (NaN).
const GROW_SHARE: f64 = 0.25;

impl LogOddsGrid {
    /// An empty grid of `size_m` × `size_m` centred on (`cx`, `cy`).
    pub fn new(resolution: f64, cx: f64, cy: f64, size_m: f64) -> Self {
        let n = ((size_m / resolution).ceil() as usize).max(1);
        Self {
            resolution,
            origin_x: cx - 0.5 * n as f64 * resolution,
            origin_y: cy - 0.5 * n as f64 * resolution,
            width: n,
            height: n,
            cells: vec![f32::NAN; n * n],
            hits: Vec::new(),
        }
    }

    /// Grows the grid (keeping its cells) so that the box `[x0, x1] × [y0, y1]` is inside it.
    pub fn ensure(&mut self, x0: f64, y0: f64, x1: f64, y1: f64) {
        let r = self.resolution;
        let (gx0, gy0) = (self.origin_x, self.origin_y);
        let (gx1, gy1) = (gx0 + self.width as f64 * r, gy0 + self.height as f64 * r);
        if x0 >= gx0 && y0 >= gy0 && x1 < gx1 && y1 < gy1 {
            return;
        }
        let add = |need: bool, d: f64, size: usize| {
            if need {
                let margin = (GROW_SHARE * size as f64 * r).clamp(GROW_MARGIN_M, GROW_MAX_M);
                ((d + margin) / r).ceil() as usize
            } else {
                0
            }
        };
        let left = add(x0 < gx0, gx0 - x0, self.width);
        let down = add(y0 < gy0, gy0 - y0, self.height);
        let right = add(x1 >= gx1, x1 - gx1, self.width);
        let up = add(y1 >= gy1, y1 - gy1, self.height);
        let (w, h) = (self.width + left + right, self.height + down + up);
        let mut cells = vec![f32::NAN; w * h];
        for row in 0..self.height {
            let src = row * self.width;
            let dst = (row + down) * w + left;
            cells[dst..dst + self.width].copy_from_slice(&self.cells[src..src + self.width]);
        }
        self.cells = cells;
        if !self.hits.is_empty() {
            let mut hits = vec![HitStats::default(); w * h];
            for row in 0..self.height {
                let src = row * self.width;
                let dst = (row + down) * w + left;
                hits[dst..dst + self.width].copy_from_slice(&self.hits[src..src + self.width]);
            }
            self.hits = hits;
        }
        self.width = w;
        self.height = h;
        self.origin_x -= left as f64 * r;
        self.origin_y -= down as f64 * r;
    }

    /// Crops the grid to the cells it knows (not NaN), its lower-left corner moved down to a
    /// multiple of `align` cells (so blocks of `align` × `align` cells stay where they were).
    /// A submap's grid starts `initial_size_m` wide around its first pose and grows; once
    /// finished, most of it may be unknown (on ACES, a 40 m square for a corridor).
    pub fn crop_to_known(&mut self, align: usize) {
        let align = align.max(1);
        let (mut c0, mut c1, mut r0, mut r1) = (usize::MAX, 0, usize::MAX, 0);
        for row in 0..self.height {
            let cells = &self.cells[row * self.width..(row + 1) * self.width];
            let Some(first) = cells.iter().position(|v| !v.is_nan()) else {
                continue;
            };
            let last = cells.iter().rposition(|v| !v.is_nan()).unwrap_or(first);
            (c0, c1) = (c0.min(first), c1.max(last + 1));
            (r0, r1) = (r0.min(row), row + 1);
        }
        if c0 == usize::MAX {
            return;
        }
        let (c0, r0) = (c0 - c0 % align, r0 - r0 % align);
        let (w, h) = (c1 - c0, r1 - r0);
        let crop = |v: &[f32]| -> Vec<f32> {
            (r0..r1)
                .flat_map(|row| &v[row * self.width + c0..row * self.width + c1])
                .copied()
                .collect()
        };
        let cells = crop(&self.cells);
        if !self.hits.is_empty() {
            self.hits = (r0..r1)
                .flat_map(|row| &self.hits[row * self.width + c0..row * self.width + c1])
                .copied()
                .collect();
        }
        self.cells = cells;
        self.origin_x += c0 as f64 * self.resolution;
        self.origin_y += r0 as f64 * self.resolution;
        (self.width, self.height) = (w, h);
    }

    /// The cell containing world point (x, y), if inside.
    pub fn cell_of(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        let fx = (x - self.origin_x) / self.resolution;
        let fy = (y - self.origin_y) / self.resolution;
        (fx >= 0.0 && fy >= 0.0 && (fx as usize) < self.width && (fy as usize) < self.height)
            .then_some((fx as usize, fy as usize))
    }

    /// Log-odds of a cell (NaN unknown).
    pub fn at(&self, col: usize, row: usize) -> f32 {
        self.cells[row * self.width + col]
    }

    #[inline]
    fn add(&mut self, idx: usize, delta: f32) {
        let c = &mut self.cells[idx];
        let l = if c.is_nan() { 0.0 } else { *c };
        *c = (l + delta).clamp(L_MIN, L_MAX);
    }

    /// Integrates one beam from `o` to `e` (world, m): free along the way, `hit` at the end.
    /// Both must be inside the grid ([`Self::ensure`] first).
    pub fn integrate_beam(&mut self, o: [f64; 2], e: [f64; 2], hit: bool) {
        let r = self.resolution;
        let (gx, gy) = ((o[0] - self.origin_x) / r, (o[1] - self.origin_y) / r);
        let (ex, ey) = ((e[0] - self.origin_x) / r, (e[1] - self.origin_y) / r);
        let (mut cx, mut cy) = (floor_i64(gx), floor_i64(gy));
        let (tx_end, ty_end) = (floor_i64(ex), floor_i64(ey));
        let (dx, dy) = (ex - gx, ey - gy);
        let sx: i64 = if dx > 0.0 { 1 } else { -1 };
        let sy: i64 = if dy > 0.0 { 1 } else { -1 };
        let dtx = if dx == 0.0 {
            f64::INFINITY
        } else {
            1.0 / dx.abs()
        };
        let dty = if dy == 0.0 {
            f64::INFINITY
        } else {
            1.0 / dy.abs()
        };
        let mut tx = if dx > 0.0 {
            (cx as f64 + 1.0 - gx) * dtx
        } else if dx < 0.0 {
            (gx - cx as f64) * dtx
        } else {
            f64::INFINITY
        };
        let mut ty = if dy > 0.0 {
            (cy as f64 + 1.0 - gy) * dty
        } else if dy < 0.0 {
            (gy - cy as f64) * dty
        } else {
            f64::INFINITY
        };
        let w = self.width as i64;
        // At most |Δcol| + |Δrow| steps.
        let steps = (tx_end - cx).abs() + (ty_end - cy).abs();
        for _ in 0..steps {
            self.add((cy * w + cx) as usize, L_FREE);
            if tx < ty {
                tx += dtx;
                cx += sx;
            } else {
                ty += dty;
                cy += sy;
            }
        }
        let end = (cy * w + cx) as usize;
        if hit {
            self.add(end, L_OCC);
            if !self.hits.is_empty() {
                let x = (e[0] - self.origin_x - cx as f64 * r) as f32;
                let y = (e[1] - self.origin_y - cy as f64 * r) as f32;
                let h = &mut self.hits[end];
                h.n += 1.0;
                h.sx += x;
                h.sy += y;
                h.sxx += x * x;
                h.sxy += x * y;
                h.syy += y * y;
            }
        } else {
            self.add(end, L_FREE);
        }
    }

    /// Marks every cell whose centre is within `r` of (x, y) at least as free as one miss.
    pub fn clear_disc(&mut self, x: f64, y: f64, r: f64) {
        let res = self.resolution;
        let n = (r / res).ceil() as i64 + 1;
        let (cx, cy) = (
            ((x - self.origin_x) / res).floor() as i64,
            ((y - self.origin_y) / res).floor() as i64,
        );
        for row in (cy - n).max(0)..=(cy + n).min(self.height as i64 - 1) {
            for col in (cx - n).max(0)..=(cx + n).min(self.width as i64 - 1) {
                let px = self.origin_x + (col as f64 + 0.5) * res;
                let py = self.origin_y + (row as f64 + 0.5) * res;
                if (px - x).hypot(py - y) <= r {
                    let c = &mut self.cells[row as usize * self.width + col as usize];
                    if c.is_nan() || *c > L_FREE {
                        *c = L_FREE;
                    }
                }
            }
        }
    }

    /// The map value M in [0, 1] used for matching, bilinearly interpolated at world (x, y),
    /// with its gradient (per m). Unknown cells count as log-odds 0.
    #[inline]
    pub fn value_grad(&self, x: f64, y: f64) -> (f64, f64, f64) {
        let u = (x - self.origin_x) / self.resolution - 0.5;
        let v = (y - self.origin_y) / self.resolution - 0.5;
        let (i, j) = (u.floor(), v.floor());
        let (fu, fv) = (u - i, v - j);
        let (i, j) = (i as i64, j as i64);
        if i < 0 || j < 0 || i + 1 >= self.width as i64 || j + 1 >= self.height as i64 {
            return (0.0, 0.0, 0.0);
        }
        let base = j as usize * self.width + i as usize;
        let m = |idx: usize| {
            let l = self.cells[idx];
            let l = if l.is_nan() { 0.0 } else { l };
            ((l - L_MIN) / (L_MAX - L_MIN)) as f64
        };
        let (m00, m10) = (m(base), m(base + 1));
        let (m01, m11) = (m(base + self.width), m(base + self.width + 1));
        let val = (1.0 - fv) * ((1.0 - fu) * m00 + fu * m10) + fv * ((1.0 - fu) * m01 + fu * m11);
        let du = (1.0 - fv) * (m10 - m00) + fv * (m11 - m01);
        let dv = (1.0 - fu) * (m01 - m00) + fu * (m11 - m10);
        (val, du / self.resolution, dv / self.resolution)
    }

    /// The grid as ROS occupancy values: -1 unknown, else round(100 p) with p = 1 - 1/(1+eˡ)
    /// (a 256-entry table over the clamped range: no exp per cell).
    pub fn to_ros(&self) -> Vec<u8> {
        let table: Vec<u8> = (0..256)
            .map(|k| {
                let l = L_MIN + (L_MAX - L_MIN) * k as f32 / 255.0;
                (100.0 * (1.0 - 1.0 / (1.0 + l.exp()))).round() as u8
            })
            .collect();
        let scale = 255.0 / (L_MAX - L_MIN);
        self.cells
            .iter()
            .map(|&l| {
                if l.is_nan() {
                    0xFF
                } else {
                    table[(((l - L_MIN) * scale) + 0.5) as usize & 0xFF]
                }
            })
            .collect()
    }
}

/// `v.floor() as i64` (the same for every `f64`, NaN and saturation included), without the
/// library call `floor` is on x86-64 without SSE 4.1 (6 % of a scan match, 5 % of a scan's
/// integration): truncate, then step down where that rounded up.
#[inline]
pub(crate) fn floor_i64(v: f64) -> i64 {
    let t = v as i64;
    if (t as f64) > v {
        t.saturating_sub(1)
    } else {
        t
    }
}

impl LogOddsGrid {
    /// The line fitted to the hits of the occupied cells in the block of `2 half + 1` cells
    /// square around world (x, y) (`half` 1: 3 × 3): unit normal and a point on it; `None` if
    /// too few hits or not line-like.
    #[inline]
    pub fn local_line(&self, x: f64, y: f64, half: usize) -> Option<([f64; 2], [f64; 2])> {
        let (cx, cy) = self.cell_at(x, y);
        self.line_at(cx, cy, half)
    }

    /// The cell (column, row) that world (x, y) falls in, inside the grid or not.
    #[inline]
    pub fn cell_at(&self, x: f64, y: f64) -> (i64, i64) {
        let r = self.resolution;
        (
            floor_i64((x - self.origin_x) / r),
            floor_i64((y - self.origin_y) / r),
        )
    }

    /// [`LogOddsGrid::local_line`] of the block around cell (`cx`, `cy`): the line depends on
    /// the cell alone, so a caller may keep it while a point stays in its cell.
    #[inline]
    pub fn line_at(&self, cx: i64, cy: i64, half: usize) -> Option<([f64; 2], [f64; 2])> {
        let r = self.resolution;
        let h = half as i64;
        if cx < h || cy < h || cx + h >= self.width as i64 || cy + h >= self.height as i64 {
            return None;
        }
        let (mut n, mut sx, mut sy, mut sxx, mut sxy, mut syy) = (0.0f64, 0.0, 0.0, 0.0, 0.0, 0.0);
        // (Half-open ranges: an inclusive one's end check costs a third of this loop.)
        for dr in -h..h + 1 {
            for dc in -h..h + 1 {
                let (col, row) = (cx + dc, cy + dr);
                let i = row as usize * self.width + col as usize;
                let hs = self.hits[i];
                if hs.n < 1.0 || !(self.cells[i] > 0.0) {
                    continue;
                }
                // Shift the cell's sums to the block's frame (corner of the centre cell).
                let (ox, oy) = (dc as f64 * r, dr as f64 * r);
                let m = hs.n as f64;
                let (hx, hy) = (hs.sx as f64, hs.sy as f64);
                n += m;
                sx += hx + m * ox;
                sy += hy + m * oy;
                sxx += hs.sxx as f64 + 2.0 * ox * hx + m * ox * ox;
                syy += hs.syy as f64 + 2.0 * oy * hy + m * oy * oy;
                sxy += hs.sxy as f64 + ox * hy + oy * hx + m * ox * oy;
            }
        }
        if n < 3.0 {
            return None;
        }
        let (mx, my) = (sx / n, sy / n);
        let (cxx, cxy, cyy) = (sxx / n - mx * mx, sxy / n - mx * my, syy / n - my * my);
        // Eigenvalues of the 2×2 covariance.
        let tr = cxx + cyy;
        let det = cxx * cyy - cxy * cxy;
        let disc = (0.25 * tr * tr - det).max(0.0).sqrt();
        let (l1, l2) = (0.5 * tr + disc, 0.5 * tr - disc);
        if !(l1 > 0.0) || l2 > 0.2 * l1 {
            return None; // a corner or a blob: no line
        }
        // Normal: eigenvector of the smaller eigenvalue.
        let (nx, ny) = if cxy.abs() > 1e-12 {
            (cxy, l2 - cxx)
        } else if cxx < cyy {
            (1.0, 0.0)
        } else {
            (0.0, 1.0)
        };
        // (Not `hypot`: its care for overflow costs a tenth of a match here.)
        let len = (nx * nx + ny * ny).sqrt();
        let base_x = self.origin_x + cx as f64 * r;
        let base_y = self.origin_y + cy as f64 * r;
        Some(([nx / len, ny / len], [base_x + mx, base_y + my]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_i64_is_floor_as_i64_for_every_kind_of_value() {
        let mut v = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            -1.0000001,
            2.9999999,
            1e300,
            -1e300,
            9.3e18,
            -9.3e18,
            f64::MAX,
            f64::MIN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            f64::EPSILON,
            -f64::EPSILON,
        ];
        v.extend((-2000..2000).map(|k| k as f64 * 0.0137));
        for x in v {
            assert_eq!(floor_i64(x), x.floor() as i64, "{x}");
        }
    }
    use crate::mapper::{Mapper, MapperConfig, ScanIn};
    use beamflow_robots::base::Pose2;

    #[test]
    fn a_grid_cropped_to_what_it_knows_keeps_every_known_cell_where_it_was() {
        let mut g = LogOddsGrid::new(0.05, 0.0, 0.0, 10.0);
        g.hits = vec![HitStats::default(); g.cells.len()];
        g.integrate_beam([0.31, 0.42], [2.03, 1.17], true);
        g.integrate_beam([0.31, 0.42], [-0.77, 1.91], true);
        let known: Vec<(f64, f64, f32, HitStats)> = (0..g.height)
            .flat_map(|r| (0..g.width).map(move |c| (c, r)))
            .filter(|&(c, r)| !g.at(c, r).is_nan())
            .map(|(c, r)| {
                let (x, y) = (
                    g.origin_x + (c as f64 + 0.5) * g.resolution,
                    g.origin_y + (r as f64 + 0.5) * g.resolution,
                );
                (x, y, g.at(c, r), g.hits[r * g.width + c])
            })
            .collect();
        let (w, h, ox, oy) = (g.width, g.height, g.origin_x, g.origin_y);
        g.crop_to_known(2);
        assert!(
            g.width * g.height < w * h / 10,
            "{}×{} of {w}×{h}",
            g.width,
            g.height
        );
        assert_eq!(g.cells.len(), g.width * g.height);
        assert_eq!(g.hits.len(), g.cells.len());
        // Its corner moved by a whole number of 2 × 2 blocks.
        for (o, o0) in [(g.origin_x, ox), (g.origin_y, oy)] {
            let blocks = (o - o0) / (2.0 * g.resolution);
            assert!((blocks - blocks.round()).abs() < 1e-9, "{blocks}");
        }
        for (x, y, v, hit) in &known {
            let (c, r) = g.cell_of(*x, *y).expect("still on the grid");
            assert_eq!(g.at(c, r), *v);
            assert_eq!(g.hits[r * g.width + c], *hit);
        }
        let now = g.cells.iter().filter(|v| !v.is_nan()).count();
        assert_eq!(now, known.len());
        // Nothing known: nothing to crop.
        let mut empty = LogOddsGrid::new(0.05, 0.0, 0.0, 1.0);
        empty.crop_to_known(2);
        assert_eq!((empty.width, empty.height), (20, 20));
    }

    #[test]
    fn a_beam_clears_every_cell_it_crosses_and_marks_its_end() {
        let mut g = LogOddsGrid::new(0.1, 0.0, 0.0, 2.0);
        g.integrate_beam([0.05, 0.05], [0.55, 0.33], true);
        let hit = g.cell_of(0.55, 0.33).expect("end");
        assert!((g.at(hit.0, hit.1) - L_OCC).abs() < 1e-6);
        let start = g.cell_of(0.05, 0.05).expect("start");
        assert!((g.at(start.0, start.1) - L_FREE).abs() < 1e-6);
        // Cells touched: |Δcol| + |Δrow| + 1 = (15 - 10) + (13 - 10) + 1.
        let touched = g.cells.iter().filter(|c| !c.is_nan()).count();
        assert_eq!(touched, 9);
        // Clamping.
        for _ in 0..100 {
            g.integrate_beam([0.05, 0.05], [0.55, 0.33], true);
        }
        assert_eq!(g.at(hit.0, hit.1), L_MAX);
        assert_eq!(g.at(start.0, start.1), L_MIN);
    }

    #[test]
    fn a_pose_far_off_the_map_is_refused_not_allocated() {
        let mut m = Mapper::new(MapperConfig::default(), Pose2::default());
        let scan = ScanIn {
            angle_min: 0.0,
            angle_increment: 0.1,
            range_min: 0.1,
            range_max: 3.5,
            ranges: vec![1.0; 60],
        };
        assert!(m.on_scan(&scan, Pose2::default()).integrated);
        let (w, h) = (m.map().width, m.map().height);
        // Odometry (from the network) that jumps a million metres: the scan is counted, not
        // integrated, and the grid is untouched.
        let out = m.on_scan(&scan, Pose2::new(1e6, -1e6, 0.0));
        assert!(!out.integrated);
        assert_eq!(m.counts.out_of_bounds, 1);
        assert_eq!((m.map().width, m.map().height), (w, h));
    }

    #[test]
    fn growing_keeps_cells_in_place() {
        let mut g = LogOddsGrid::new(0.05, 0.0, 0.0, 1.0);
        g.integrate_beam([0.0, 0.0], [0.31, 0.21], true);
        let before = g.cell_of(0.31, 0.21).map(|(c, r)| g.at(c, r));
        assert_eq!(before, Some(L_OCC));
        g.ensure(-5.0, -1.0, 0.2, 7.0);
        assert!(g.origin_x <= -5.0 && g.origin_y <= -1.0);
        assert!(g.origin_y + g.height as f64 * g.resolution > 7.0);
        let after = g.cell_of(0.31, 0.21).map(|(c, r)| g.at(c, r));
        assert_eq!(before, after);
    }

    /// A map explored 0.5 m at a time along 200 m grows a few times, not at every 2 m (the
    /// fixed margin grew it 96 times, each a copy of every cell).
    #[test]
    fn a_grid_grows_by_a_share_of_its_size() {
        let mut g = LogOddsGrid::new(0.05, 0.0, 0.0, 20.0);
        let mut growths = 0;
        for k in 1..=400 {
            let w = g.width;
            g.ensure(-1.0, -1.0, k as f64 * 0.5, 1.0);
            growths += usize::from(g.width != w);
            assert!(g.origin_x + g.width as f64 * g.resolution > k as f64 * 0.5);
        }
        assert!((8..=14).contains(&growths), "{growths} growths");
        // Never more than 25 m beyond what was asked for.
        assert!(g.origin_x + g.width as f64 * g.resolution <= 200.0 + 25.0 + 0.05);
    }

    #[test]
    fn the_ros_view_has_unknown_and_percent() {
        let mut g = LogOddsGrid::new(0.1, 0.0, 0.0, 1.0);
        g.integrate_beam([0.05, 0.05], [0.35, 0.05], true);
        let ros = g.to_ros();
        let (c, r) = g.cell_of(0.35, 0.05).expect("end");
        assert_eq!(ros[r * g.width + c], 70);
        let (c, r) = g.cell_of(0.05, 0.05).expect("start");
        assert_eq!(ros[r * g.width + c], 40);
        assert_eq!(ros[0], 0xFF);
    }
}
