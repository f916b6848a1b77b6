//! Loop-closure search: a correlative scan matcher over a window of poses, made exhaustive and
//! fast by branch and bound (Hess, Kohler, Rapp & Andor, "Real-time loop closure in 2D LIDAR
//! SLAM", ICRA 2016, §V: Algorithm 3 and the precomputed grids of eq. 14–15; Olson,
//! "Real-time correlative scan matching", ICRA 2009, for the correlative score).
//!
//! A finished submap's occupancy is turned into probabilities (unknown = 0, so a scan cannot
//! score by lying in unexplored space) at `resolution_m`, and into `depth` grids where cell `c`
//! of grid `h` holds the maximum over the `2ʰ × 2ʰ` cells from `c`: the score of a scan placed
//! anywhere in a `2ʰ`-cell square of offsets is bounded by its score on grid `h`. The search
//! visits the rotations `δθ` apart (Hess eq. 7: `δθ = acos(1 − r²/2d²)`, `d` the longest beam)
//! and, for each, the offsets in squares of `2ᴴ` cells, best first, splitting a square only
//! while its bound beats the best score found; what it returns is the best pose of the whole
//! window (to the grid's resolution), if its score reaches `min_score`.

use beamflow_robots::base::Pose2;

use crate::grid::{LogOddsGrid, floor_i64};

/// Search settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClosureConfig {
    /// Half-width of the square window of positions around the estimate, m.
    pub window_m: f64,
    /// Half-width of the window of headings, rad.
    pub window_rad: f64,
    /// The least score (mean probability of occupancy under the scan's points) of a closure.
    pub min_score: f64,
    /// Cell edge of the search grids, m (a multiple of the map's).
    pub resolution_m: f64,
    /// Levels of the precomputed grids (the coarsest squares are `2^(depth−1)` cells).
    pub depth: usize,
    /// The scan's points are thinned to one per square of this edge before the search, m.
    pub voxel_m: f64,
    /// The rotation step is the one that moves a point this far away by one cell (Hess eq. 7
    /// with `d` this, not the longest beam), m: the refinement takes the rest.
    pub angle_step_range_m: f64,
    /// The refined match must put this share of the scan's points on the submap's walls.
    pub min_inliers: f64,
    /// ... and pin it down in every direction ([`crate::mapper::Fit::constraint`], 0–0.5):
    /// a scan of a bare corridor matches anywhere along it.
    pub min_constraint: f64,
}

impl Default for ClosureConfig {
    fn default() -> Self {
        Self {
            window_m: 6.0,
            window_rad: 0.5,
            min_score: 0.55,
            resolution_m: 0.1,
            depth: 7,
            voxel_m: 0.2,
            angle_step_range_m: 10.0,
            min_inliers: 0.6,
            min_constraint: 0.1,
        }
    }
}

struct Level {
    w: i32,
    h: i32,
    /// Cells below index 0 that the level also holds (blocks reaching into the grid).
    pad: i32,
    data: Vec<u8>,
}

impl Level {
    #[inline]
    fn at(&self, x: i32, y: i32) -> u32 {
        let (xi, yi) = (x + self.pad, y + self.pad);
        if xi < 0 || yi < 0 || xi >= self.w || yi >= self.h {
            0
        } else {
            self.data[(yi * self.w + xi) as usize] as u32
        }
    }
}

/// A submap made ready for closure searches.
pub struct ClosureGrid {
    resolution: f64,
    origin: [f64; 2],
    levels: Vec<Level>,
}

impl std::fmt::Debug for ClosureGrid {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ClosureGrid")
            .field("resolution", &self.resolution)
            .field("levels", &self.levels.len())
            .finish()
    }
}

/// The best placement found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Found {
    /// The scan's pose in the submap's frame.
    pub pose: Pose2,
    /// Its score, 0–1.
    pub score: f64,
}

/// What a search cost.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SearchCost {
    /// Candidates scored (all levels).
    pub scored: u64,
}

impl ClosureGrid {
    /// Precomputes the search grids of `map` (a submap) at `cfg.resolution_m`.
    pub fn new(map: &LogOddsGrid, cfg: &ClosureConfig) -> Self {
        let k = ((cfg.resolution_m / map.resolution).round() as usize).max(1);
        let res = map.resolution * k as f64;
        let (w, h) = (map.width.div_ceil(k), map.height.div_ceil(k));
        // Level 0: the probability of occupancy, the most of each k × k block (0 unknown).
        let mut base = vec![0u8; w * h];
        // A map's log-odds are sums of a few increments, clamped: a cell's value was most
        // likely seen before (the same bits, so the same probability).
        let mut seen = [(f32::NAN.to_bits(), 0u8); 64];
        for row in 0..map.height {
            let cells = &map.cells[row * map.width..(row + 1) * map.width];
            let out = &mut base[(row / k) * w..(row / k + 1) * w];
            for (col, &l) in cells.iter().enumerate() {
                if l.is_nan() {
                    continue;
                }
                let slot = &mut seen[(l.to_bits() ^ (l.to_bits() >> 16)) as usize % 64];
                if slot.0 != l.to_bits() {
                    let p = 1.0 / (1.0 + (-l).exp());
                    *slot = (l.to_bits(), (p * 255.0).round() as u8);
                }
                let c = &mut out[col / k];
                *c = (*c).max(slot.1);
            }
        }
        let mut levels = vec![Level {
            w: w as i32,
            h: h as i32,
            pad: 0,
            data: base,
        }];
        for lev in 1..cfg.depth.max(1) {
            let s = 1i32 << (lev - 1);
            let prev = &levels[lev - 1];
            let pad = (1i32 << lev) - 1;
            let (lw, lh) = (w as i32 + pad, h as i32 + pad);
            // The most of the 2 × 2 cells s apart: cell (x, y) of this level is the most of
            // the previous level's (x, y), (x + s, y), (x, y + s), (x + s, y + s). With this
            // level's `pad` s more than the previous one's, index i here is index i − s and i
            // there. Along x, then along y (the same max), a row at a time.
            let (s, pw, ph) = (s as usize, prev.w as usize, prev.h as usize);
            let (lw, lh) = (lw as usize, lh as usize);
            let mut along_x = vec![0u8; lw * ph];
            for (src, out) in prev.data.chunks_exact(pw).zip(along_x.chunks_exact_mut(lw)) {
                out[..pw].copy_from_slice(src);
                for (o, &v) in out[s..s + pw].iter_mut().zip(src) {
                    *o = (*o).max(v);
                }
            }
            let mut data = vec![0u8; lw * lh];
            for (yp, src) in along_x.chunks_exact(lw).enumerate() {
                for yi in [yp, yp + s] {
                    let out = &mut data[yi * lw..(yi + 1) * lw];
                    for (o, &v) in out.iter_mut().zip(src) {
                        *o = (*o).max(v);
                    }
                }
            }
            let (lw, lh) = (lw as i32, lh as i32);
            levels.push(Level {
                w: lw,
                h: lh,
                pad,
                data,
            });
        }
        Self {
            resolution: res,
            origin: [map.origin_x, map.origin_y],
            levels,
        }
    }

    /// Whether the point (submap frame) lies on the grid.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        let l = &self.levels[0];
        let (fx, fy) = (
            (x - self.origin[0]) / self.resolution,
            (y - self.origin[1]) / self.resolution,
        );
        fx >= 0.0 && fy >= 0.0 && fx < l.w as f64 && fy < l.h as f64
    }

    /// The best pose of the scan (`points` in the base frame) within the window around `guess`
    /// (the submap's frame), if it scores at least `min_score`.
    pub fn search(
        &self,
        points: &[[f64; 2]],
        guess: Pose2,
        cfg: &ClosureConfig,
        cost: &mut SearchCost,
    ) -> Option<Found> {
        if points.is_empty() {
            return None;
        }
        let r = self.resolution;
        let d_max = points
            .iter()
            .map(|p| p[0].hypot(p[1]))
            .fold(r, f64::max)
            .min(cfg.angle_step_range_m.max(r));
        let dth = (1.0 - r * r / (2.0 * d_max * d_max)).acos().max(1e-4);
        let n_th = (cfg.window_rad / dth).ceil() as i32;
        let wc = (cfg.window_m / r).ceil() as i32;
        let top = self.levels.len() - 1;
        let step = 1i32 << top;
        let n = points.len() as f64;
        // Each rotation's points as cells (at the guess's position).
        let scans: Vec<Vec<[i32; 2]>> = (-n_th..=n_th)
            .map(|k| {
                let th = guess.theta + k as f64 * dth;
                let (s, c) = th.sin_cos();
                points
                    .iter()
                    .map(|p| {
                        let x = guess.x + c * p[0] - s * p[1];
                        let y = guess.y + s * p[0] + c * p[1];
                        [
                            floor_i64((x - self.origin[0]) / r) as i32,
                            floor_i64((y - self.origin[1]) / r) as i32,
                        ]
                    })
                    .collect()
            })
            .collect();
        // Each rotation's box of cells: a placement whose box lies on the level needs no
        // check per point.
        let boxes: Vec<[i32; 4]> = scans
            .iter()
            .map(|cells| {
                cells
                    .iter()
                    .fold([i32::MAX, i32::MAX, i32::MIN, i32::MIN], |b, c| {
                        [
                            b[0].min(c[0]),
                            b[1].min(c[1]),
                            b[2].max(c[0]),
                            b[3].max(c[1]),
                        ]
                    })
            })
            .collect();
        let score = |a: usize, dx: i32, dy: i32, lev: usize| -> f64 {
            let l = &self.levels[lev];
            let (ox, oy, b) = (dx + l.pad, dy + l.pad, boxes[a]);
            let s: u32 = if b[0] + ox >= 0 && b[1] + oy >= 0 && b[2] + ox < l.w && b[3] + oy < l.h {
                let off = oy * l.w + ox;
                scans[a]
                    .iter()
                    .map(|c| l.data[(c[1] * l.w + c[0] + off) as usize] as u32)
                    .sum()
            } else {
                scans[a].iter().map(|c| l.at(c[0] + dx, c[1] + dy)).sum()
            };
            s as f64 / (255.0 * n)
        };
        // (score, angle, dx, dy, level)
        let mut top_cands = Vec::new();
        for a in 0..scans.len() {
            let mut dx = -wc;
            while dx <= wc {
                let mut dy = -wc;
                while dy <= wc {
                    top_cands.push((score(a, dx, dy, top), a, dx, dy, top));
                    dy += step;
                }
                dx += step;
            }
        }
        cost.scored += top_cands.len() as u64;
        top_cands.sort_by(|x, y| y.0.total_cmp(&x.0));
        let mut best = (cfg.min_score, None::<(usize, i32, i32)>);
        // Depth-first, best child first (Hess et al. 2016, Algorithm 3).
        let mut stack: Vec<(f64, usize, i32, i32, usize)> = top_cands.into_iter().rev().collect();
        while let Some((bound, a, dx, dy, lev)) = stack.pop() {
            if bound <= best.0 {
                continue;
            }
            if lev == 0 {
                best = (bound, Some((a, dx, dy)));
                continue;
            }
            let half = 1i32 << (lev - 1);
            let mut kids = [(0.0, 0, 0, 0, 0); 4];
            let mut len = 0;
            for (ox, oy) in [(0, 0), (half, 0), (0, half), (half, half)] {
                let (cx, cy) = (dx + ox, dy + oy);
                if cx > wc || cy > wc {
                    continue;
                }
                kids[len] = (score(a, cx, cy, lev - 1), a, cx, cy, lev - 1);
                len += 1;
            }
            let kids = &mut kids[..len];
            cost.scored += len as u64;
            kids.sort_by(|x, y| x.0.total_cmp(&y.0));
            stack.extend_from_slice(kids);
        }
        let (score, Some((a, dx, dy))) = best else {
            return None;
        };
        let k = a as i32 - n_th;
        Some(Found {
            pose: Pose2::new(
                guess.x + dx as f64 * r,
                guess.y + dy as f64 * r,
                beamflow_robots::base::wrap(guess.theta + k as f64 * dth),
            ),
            score,
        })
    }
}

/// One point per `edge`-sided square (the first), in order.
pub fn thin(points: &[[f64; 2]], edge: f64) -> Vec<[f64; 2]> {
    if !(edge > 0.0) {
        return points.to_vec();
    }
    let mut seen = std::collections::HashSet::with_capacity(points.len());
    points
        .iter()
        .filter(|p| seen.insert(((p[0] / edge).floor() as i64, (p[1] / edge).floor() as i64)))
        .copied()
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A room with an L-shaped wall inside, mapped from one pose; the scan is taken from
    /// another pose and searched for from a guess 1 m and 0.2 rad off.
    #[test]
    fn the_search_finds_a_scan_placed_far_from_its_guess() {
        let mut g = LogOddsGrid::new(0.05, 0.0, 0.0, 16.0);
        // Walls: a 12 × 8 m box and an L inside.
        let mut walls: Vec<[f64; 2]> = Vec::new();
        let mut seg = |a: [f64; 2], b: [f64; 2]| {
            let n = ((b[0] - a[0]).hypot(b[1] - a[1]) / 0.02) as usize;
            for k in 0..=n {
                let t = k as f64 / n as f64;
                walls.push([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]);
            }
        };
        seg([-6.0, -4.0], [6.0, -4.0]);
        seg([6.0, -4.0], [6.0, 4.0]);
        seg([6.0, 4.0], [-6.0, 4.0]);
        seg([-6.0, 4.0], [-6.0, -4.0]);
        seg([1.0, -1.0], [3.0, -1.0]);
        seg([1.0, -1.0], [1.0, 2.0]);
        for w in &walls {
            g.integrate_beam([0.0, 0.0], *w, true);
        }
        let cfg = ClosureConfig::default();
        let cg = ClosureGrid::new(&g, &cfg);
        // The scan: the walls seen from the true pose, in its frame, every 10th point.
        let truth = Pose2::new(-2.0, 0.5, 0.4);
        let inv = truth.inverse();
        let points: Vec<[f64; 2]> = walls.iter().step_by(10).map(|w| inv.apply(*w)).collect();
        let guess = truth.compose(&Pose2::new(0.8, -0.6, -0.2));
        let mut cost = SearchCost::default();
        let f = cg.search(&points, guess, &cfg, &mut cost).expect("found");
        assert!(
            (f.pose.x - truth.x).hypot(f.pose.y - truth.y) < 0.15,
            "{f:?} against {truth:?}"
        );
        assert!((f.pose.theta - truth.theta).abs() < 0.02, "{f:?}");
        assert!(f.score > 0.8, "{f:?}");
        // Far fewer candidates than the whole window (61 × 61 offsets × the rotations).
        let n_th = 2 * (0.35f64 / 0.0034).ceil() as u64 + 1;
        assert!(cost.scored < 61 * 61 * n_th / 5, "{cost:?}");
        // A scan of somewhere else does not reach the threshold.
        let elsewhere: Vec<[f64; 2]> = (0..100)
            .map(|k| {
                let a = k as f64 * 0.0628;
                [2.5 * a.cos(), 1.0 * a.sin()]
            })
            .collect();
        assert!(cg.search(&elsewhere, guess, &cfg, &mut cost).is_none());
    }

    /// Each level's cell is the most of the finest level's cells in the `2^lev`-sided block
    /// at it (Hess et al. 2016, eq. 14), cell by cell, and the finest level is each
    /// `k × k` block's most probable cell, from its log-odds.
    #[test]
    fn every_level_holds_the_most_of_its_block_of_finest_cells() {
        // A 5 cm grid, 3.1 × 1.7 m (not a multiple of the 10 cm search cells), cells of
        // many values and some unknown.
        let mut g = LogOddsGrid::new(0.05, 0.0, 0.0, 1.0);
        g.ensure(-1.5, -0.8, 1.55, 0.85);
        for (i, c) in g.cells.iter_mut().enumerate() {
            *c = if i % 7 == 3 {
                f32::NAN
            } else {
                ((i * 37 % 101) as f32 - 50.0) * 0.1
            };
        }
        let cfg = ClosureConfig {
            depth: 5,
            ..ClosureConfig::default()
        };
        let cg = ClosureGrid::new(&g, &cfg);
        let base = &cg.levels[0];
        assert_eq!(base.w as usize, g.width.div_ceil(2));
        assert_eq!(base.h as usize, g.height.div_ceil(2));
        for y in 0..base.h {
            for x in 0..base.w {
                let mut most = 0u32;
                for (r, c) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                    let (row, col) = (2 * y as usize + r, 2 * x as usize + c);
                    if row < g.height && col < g.width {
                        let l = g.cells[row * g.width + col];
                        if !l.is_nan() {
                            let p = 1.0 / (1.0 + (-l).exp());
                            most = most.max((p * 255.0).round() as u32);
                        }
                    }
                }
                assert_eq!(base.at(x, y), most, "level 0 at ({x}, {y})");
            }
        }
        for (lev, l) in cg.levels.iter().enumerate().skip(1) {
            let side = 1i32 << lev;
            assert_eq!(l.pad, side - 1);
            for y in -l.pad..base.h + 1 {
                for x in -l.pad..base.w + 1 {
                    let mut most = 0;
                    for dy in 0..side {
                        for dx in 0..side {
                            most = most.max(base.at(x + dx, y + dy));
                        }
                    }
                    assert_eq!(l.at(x, y), most, "level {lev} at ({x}, {y})");
                }
            }
        }
    }
}
