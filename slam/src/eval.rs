//! Scoring a map against the true world, and the wall-thickness measure for real data.
//!
//! - Occupied cells: precision, recall and F1 of the map's occupied cells (trinary 100) against
//!   the cells the world's walls pass through, with a one-cell tolerance (a map cell counts if a
//!   true wall cell is within one cell, Chebyshev distance, and the other way round).
//! - Free cells: intersection over union of the map's free cells (trinary 0) and the true free
//!   cells, leaving out the one-cell band around the true walls (that band is the tolerance of
//!   the occupied score).
//! - Both are counted only over the cells the lidar could see: every cell a noise-free beam
//!   from the true trajectory crosses or ends in ([`visibility`]).

use beamflow_robots::base::Pose2;
use beamflow_robots::lidar::Lds01;
use beamflow_robots::mapfile::{MapGrid, trinary};
use beamflow_robots::world::World;

/// Scores of a map against the truth.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct MapScore {
    /// Occupied precision.
    pub precision: f64,
    /// Occupied recall.
    pub recall: f64,
    /// Occupied F1.
    pub f1: f64,
    /// Free-space intersection over union.
    pub free_iou: f64,
    /// True wall cells scored.
    pub wall_cells: usize,
    /// True free cells scored.
    pub free_cells: usize,
}

/// Cells of `like`'s geometry that walls of `world` pass through.
pub fn truth_occupied(world: &World, like: &MapGrid) -> Vec<bool> {
    let mut out = vec![false; like.width * like.height];
    for row in 0..like.height {
        for col in 0..like.width {
            let x0 = like.origin[0] + col as f64 * like.resolution;
            let y0 = like.origin[1] + row as f64 * like.resolution;
            out[row * like.width + col] = world.cell_occupied(x0, y0, like.resolution);
        }
    }
    out
}

/// Cells of `like`'s geometry a noise-free `lidar` sees from the base poses `poses` (world
/// frame, the mapper's map frame must coincide with it): every cell a beam crosses or ends in,
/// by [`cells_crossed`].
pub fn visibility(world: &World, lidar: &Lds01, poses: &[Pose2], like: &MapGrid) -> Vec<bool> {
    let mut seen = vec![false; like.width * like.height];
    let inc = lidar.increment();
    for p in poses {
        let laser = p.compose(&Pose2::from_array(lidar.mount));
        let o = [laser.x, laser.y];
        for i in 0..lidar.beams {
            let a = laser.theta + i as f64 * inc;
            let Some(r) = world.cast(o, a, lidar.range_max) else {
                continue;
            };
            if r < lidar.range_min {
                continue;
            }
            // End a hair inside the wall so the hit cell is the one the wall passes through.
            let r = r + 1e-6;
            let e = [o[0] + r * a.cos(), o[1] + r * a.sin()];
            cells_crossed(like, o, e, |col, row| seen[row * like.width + col] = true);
        }
    }
    seen
}

/// Calls `visit(col, row)` for every cell of `like`'s geometry that the segment `o` → `e`
/// passes through, in order from `o`'s cell to `e`'s (cells outside the grid are skipped).
///
/// The exact grid traversal of Amanatides and Woo ("A Fast Voxel Traversal Algorithm for Ray
/// Tracing", Eurographics 1987): at each step the ray crosses whichever cell boundary, x or
/// y, it reaches first. The scorer's own code path, written apart from the mapper's beam
/// integration (`LogOddsGrid::integrate_beam`), so a flaw there cannot hide in the score.
pub fn cells_crossed(
    like: &MapGrid,
    o: [f64; 2],
    e: [f64; 2],
    mut visit: impl FnMut(usize, usize),
) {
    let res = like.resolution;
    let cell = |v: f64, origin: f64| ((v - origin) / res).floor() as i64;
    let (mut cx, mut cy) = (cell(o[0], like.origin[0]), cell(o[1], like.origin[1]));
    let (ex, ey) = (cell(e[0], like.origin[0]), cell(e[1], like.origin[1]));
    let d = [e[0] - o[0], e[1] - o[1]];
    // Per axis: the step, the ray parameter t (0 at o, 1 at e) of the next boundary, and the
    // t one cell takes.
    let axis = |c: i64, o: f64, d: f64, origin: f64| -> (i64, f64, f64) {
        if d > 0.0 {
            (1, (origin + (c + 1) as f64 * res - o) / d, res / d)
        } else if d < 0.0 {
            (-1, (origin + c as f64 * res - o) / d, -res / d)
        } else {
            (0, f64::INFINITY, f64::INFINITY)
        }
    };
    let (sx, mut tx, dtx) = axis(cx, o[0], d[0], like.origin[0]);
    let (sy, mut ty, dty) = axis(cy, o[1], d[1], like.origin[1]);
    let steps = (ex - cx).abs() + (ey - cy).abs();
    for _ in 0..=steps {
        if cx >= 0 && cy >= 0 && (cx as usize) < like.width && (cy as usize) < like.height {
            visit(cx as usize, cy as usize);
        }
        if cx == ex && cy == ey {
            break;
        }
        if tx < ty {
            cx += sx;
            tx += dtx;
        } else {
            cy += sy;
            ty += dty;
        }
    }
}

fn near(mask: &[bool], w: usize, h: usize, col: usize, row: usize) -> bool {
    for r in row.saturating_sub(1)..=(row + 1).min(h - 1) {
        for c in col.saturating_sub(1)..=(col + 1).min(w - 1) {
            if mask[r * w + c] {
                return true;
            }
        }
    }
    false
}

/// Scores `map` (any 0..100 / -1 grid; classified as `map_saver` does) against the truth.
pub fn score(map: &MapGrid, truth_occ: &[bool], seen: &[bool]) -> MapScore {
    let (w, h) = (map.width, map.height);
    let est: Vec<i8> = map.data.iter().map(|&v| trinary(v)).collect();
    let est_occ: Vec<bool> = est.iter().map(|&v| v == 100).collect();
    let (mut p_all, mut p_ok, mut t_all, mut t_ok) = (0usize, 0usize, 0usize, 0usize);
    let (mut inter, mut union, mut free_cells) = (0usize, 0usize, 0usize);
    for row in 0..h {
        for col in 0..w {
            let i = row * w + col;
            if !seen[i] {
                continue;
            }
            if est_occ[i] {
                p_all += 1;
                p_ok += near(truth_occ, w, h, col, row) as usize;
            }
            if truth_occ[i] {
                t_all += 1;
                t_ok += near(&est_occ, w, h, col, row) as usize;
            }
            if near(truth_occ, w, h, col, row) {
                continue; // the tolerance band
            }
            free_cells += 1;
            let e = est[i] == 0;
            // Outside the band every true cell is free.
            inter += e as usize;
            union += 1;
        }
    }
    let precision = if p_all > 0 {
        p_ok as f64 / p_all as f64
    } else {
        0.0
    };
    let recall = if t_all > 0 {
        t_ok as f64 / t_all as f64
    } else {
        0.0
    };
    let f1 = if precision + recall > 0.0 {
        2.0 * precision * recall / (precision + recall)
    } else {
        0.0
    };
    MapScore {
        precision,
        recall,
        f1,
        free_iou: if union > 0 {
            inter as f64 / union as f64
        } else {
            0.0
        },
        wall_cells: t_all,
        free_cells,
    }
}

/// Wall thickness of a map: for every occupied cell, the shorter of the two runs of occupied
/// cells through it along x and along y. A wall drawn one cell thick gives 1 (2 where it
/// straddles a cell boundary); a smeared wall gives more.
pub fn wall_thickness(map: &MapGrid) -> Vec<usize> {
    let (w, h) = (map.width, map.height);
    let occ: Vec<bool> = map.data.iter().map(|&v| trinary(v) == 100).collect();
    let mut out = Vec::new();
    for row in 0..h {
        for col in 0..w {
            if !occ[row * w + col] {
                continue;
            }
            let run = |dc: i64, dr: i64| {
                let mut n = 1;
                for sign in [-1i64, 1] {
                    let (mut c, mut r) = (col as i64, row as i64);
                    loop {
                        c += sign * dc;
                        r += sign * dr;
                        if c < 0
                            || r < 0
                            || c >= w as i64
                            || r >= h as i64
                            || !occ[r as usize * w + c as usize]
                        {
                            break;
                        }
                        n += 1;
                    }
                }
                n
            };
            out.push(run(1, 0).min(run(0, 1)));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The cells a segment passes through, by sampling it densely (the slow reference).
    fn sampled(
        like: &MapGrid,
        o: [f64; 2],
        e: [f64; 2],
    ) -> std::collections::BTreeSet<(usize, usize)> {
        let n = 200_000;
        (0..=n)
            .filter_map(|i| {
                let f = i as f64 / n as f64;
                let (x, y) = (o[0] + f * (e[0] - o[0]), o[1] + f * (e[1] - o[1]));
                let c = ((x - like.origin[0]) / like.resolution).floor();
                let r = ((y - like.origin[1]) / like.resolution).floor();
                (c >= 0.0 && r >= 0.0 && (c as usize) < like.width && (r as usize) < like.height)
                    .then_some((c as usize, r as usize))
            })
            .collect()
    }

    #[test]
    fn the_traversal_visits_exactly_the_cells_a_segment_crosses_in_order() {
        use rand::{Rng, SeedableRng};
        let like = MapGrid {
            resolution: 0.05,
            origin: [-1.0, -0.5, 0.0],
            width: 40,
            height: 30,
            data: vec![-1; 1200],
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for _ in 0..300 {
            // Segments partly outside the grid too.
            let mut p = || [rng.gen_range(-1.3..1.3), rng.gen_range(-0.8..1.3)];
            let (o, e) = (p(), p());
            let mut visited = Vec::new();
            cells_crossed(&like, o, e, |c, r| visited.push((c, r)));
            let set: std::collections::BTreeSet<_> = visited.iter().copied().collect();
            assert_eq!(set.len(), visited.len(), "no cell twice");
            // Each step moves to a 4-neighbour (inside the grid).
            for w in visited.windows(2) {
                let (a, b) = (w[0], w[1]);
                let dist = a.0.abs_diff(b.0) + a.1.abs_diff(b.1);
                assert_eq!(dist, 1, "{a:?} → {b:?}");
            }
            let reference = sampled(&like, o, e);
            // Dense sampling can miss a corner clipped by less than its step: every sampled
            // cell is visited, and at most a sliver more.
            assert!(
                reference.is_subset(&set),
                "{o:?} → {e:?}: missed {:?}",
                reference.difference(&set).collect::<Vec<_>>()
            );
            assert!(
                set.len() <= reference.len() + 2,
                "{o:?} → {e:?}: {} vs {}",
                set.len(),
                reference.len()
            );
        }
    }
}
