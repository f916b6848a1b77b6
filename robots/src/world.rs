//! 2-D worlds for the mobile base: wall segments and round pillars (a YAML of polylines), or a
//! map_server map (PGM + YAML) whose occupied cells are square obstacles. One loader,
//! [`World::load`], serves every node that needs the world (base-plant for collisions, lidar-sim
//! for ray casting, tests for the true map).
//!
//! Wall worlds:
//!
//! ```yaml
//! name: house
//! start: [1.0, 1.0, 0.0]          # x, y (m), yaw (rad) of the robot at t = 0
//! walls:                          # polylines of [x, y] points, m
//!   - [[0, 0], [8, 0], [8, 6], [0, 6], [0, 0]]
//! pillars:                        # [x, y, radius], m
//!   - [2.0, 2.0, 0.15]
//! ```
//!
//! Ray casting is exact: the distance to the first segment, circle or grid cell edge the ray
//! meets, in closed form (segments, circles) or by exact cell traversal (grids).

use std::path::Path;

use serde::Deserialize;

use crate::mapfile::{MapFileError, MapGrid, load_map};

/// A planar point or vector, m.
pub type P2 = [f64; 2];

/// A wall segment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    /// One end.
    pub a: P2,
    /// The other end.
    pub b: P2,
}

/// A round pillar.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pillar {
    /// Centre.
    pub c: P2,
    /// Radius, m.
    pub r: f64,
}

/// A world file that could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// Reading failed.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Error.
        source: std::io::Error,
    },
    /// The YAML is not a world.
    #[error("{path}: not a world file: {reason}")]
    Format {
        /// File.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// A map_server world failed to load.
    #[error(transparent)]
    Map(#[from] MapFileError),
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct WallsYaml {
    #[serde(default)]
    name: Option<String>,
    #[serde(default)]
    start: Option<[f64; 3]>,
    #[serde(default)]
    walls: Vec<Vec<P2>>,
    #[serde(default)]
    pillars: Vec<[f64; 3]>,
}

/// A world: walls, pillars and/or an occupancy image, with the robot's start pose.
#[derive(Debug, Clone, Default)]
pub struct World {
    /// Name (file stem unless given).
    pub name: String,
    /// Start pose of the robot: x, y, yaw.
    pub start: [f64; 3],
    /// Wall segments.
    pub walls: Vec<Segment>,
    /// Round pillars.
    pub pillars: Vec<Pillar>,
    /// Occupied cells of a map_server world (occupied = 100).
    pub grid: Option<MapGrid>,
}

impl World {
    /// Loads a wall YAML or a map_server YAML (recognised by its `image` key).
    pub fn load(path: &Path) -> Result<Self, WorldError> {
        let text = std::fs::read_to_string(path).map_err(|source| WorldError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let value: serde_yaml_ng::Value =
            serde_yaml_ng::from_str(&text).map_err(|e| WorldError::Format {
                path: path.display().to_string(),
                reason: e.to_string(),
            })?;
        if value.get("image").is_some() {
            let grid = load_map(path)?;
            return Ok(World {
                name: stem,
                start: [0.0; 3],
                grid: Some(grid),
                ..Default::default()
            });
        }
        let y: WallsYaml = serde_yaml_ng::from_value(value).map_err(|e| WorldError::Format {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        Self::from_walls(
            y.name.unwrap_or(stem),
            y.start.unwrap_or([0.0; 3]),
            &y.walls,
            &y.pillars,
        )
        .map_err(|reason| WorldError::Format {
            path: path.display().to_string(),
            reason,
        })
    }

    /// A world of polylines and pillars.
    pub fn from_walls(
        name: String,
        start: [f64; 3],
        polylines: &[Vec<P2>],
        pillars: &[[f64; 3]],
    ) -> Result<Self, String> {
        let mut walls = Vec::new();
        for (i, line) in polylines.iter().enumerate() {
            if line.len() < 2 {
                return Err(format!("walls[{i}] needs at least two points"));
            }
            if !line.iter().flatten().all(|v| v.is_finite()) {
                return Err(format!("walls[{i}] has a non-finite coordinate"));
            }
            walls.extend(line.windows(2).map(|w| Segment { a: w[0], b: w[1] }));
        }
        let mut out = Vec::new();
        for (i, p) in pillars.iter().enumerate() {
            if !(p.iter().all(|v| v.is_finite()) && p[2] > 0.0) {
                return Err(format!(
                    "pillars[{i}] needs finite x, y and a positive radius"
                ));
            }
            out.push(Pillar {
                c: [p[0], p[1]],
                r: p[2],
            });
        }
        if !start.iter().all(|v| v.is_finite()) {
            return Err("start must be finite".into());
        }
        Ok(World {
            name,
            start,
            walls,
            pillars: out,
            grid: None,
        })
    }

    /// Distance along the ray from `o` in direction `angle` to the first obstacle, if one is
    /// met within `max` m.
    pub fn cast(&self, o: P2, angle: f64, max: f64) -> Option<f64> {
        let d = [angle.cos(), angle.sin()];
        let mut best = f64::INFINITY;
        for s in &self.walls {
            if let Some(t) = ray_segment(o, d, s) {
                best = best.min(t);
            }
        }
        for p in &self.pillars {
            if let Some(t) = ray_circle(o, d, p) {
                best = best.min(t);
            }
        }
        if let Some(g) = &self.grid
            && let Some(t) = ray_grid(o, d, g, best.min(max))
        {
            best = best.min(t);
        }
        (best <= max).then_some(best)
    }

    /// Distance from `p` to the nearest obstacle surface (0 inside an obstacle cell).
    pub fn clearance(&self, p: P2) -> f64 {
        let mut best = f64::INFINITY;
        for s in &self.walls {
            best = best.min(point_segment(p, s));
        }
        for c in &self.pillars {
            best = best.min((norm(sub(p, c.c)) - c.r).max(0.0));
        }
        if let Some(g) = &self.grid {
            best = best.min(grid_clearance(p, g, best));
        }
        best
    }

    /// Axis-aligned bounds of everything in the world: min x, min y, max x, max y.
    pub fn bounds(&self) -> [f64; 4] {
        let mut b = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        let mut add = |p: P2, r: f64| {
            b[0] = b[0].min(p[0] - r);
            b[1] = b[1].min(p[1] - r);
            b[2] = b[2].max(p[0] + r);
            b[3] = b[3].max(p[1] + r);
        };
        for s in &self.walls {
            add(s.a, 0.0);
            add(s.b, 0.0);
        }
        for p in &self.pillars {
            add(p.c, p.r);
        }
        if let Some(g) = &self.grid {
            add([g.origin[0], g.origin[1]], 0.0);
            add(
                [
                    g.origin[0] + g.width as f64 * g.resolution,
                    g.origin[1] + g.height as f64 * g.resolution,
                ],
                0.0,
            );
        }
        b
    }

    /// Whether the square cell with lower-left corner `(x0, y0)` and edge `res` touches an
    /// obstacle: a segment crossing it, a pillar overlapping it, an occupied image cell.
    pub fn cell_occupied(&self, x0: f64, y0: f64, res: f64) -> bool {
        let (x1, y1) = (x0 + res, y0 + res);
        for s in &self.walls {
            if segment_box(s, x0, y0, x1, y1) {
                return true;
            }
        }
        for p in &self.pillars {
            let q = [p.c[0].clamp(x0, x1), p.c[1].clamp(y0, y1)];
            if norm(sub(q, p.c)) <= p.r {
                return true;
            }
        }
        if let Some(g) = &self.grid {
            let c = [x0 + 0.5 * res, y0 + 0.5 * res];
            if let Some((col, row)) = grid_cell(g, c) {
                return g.at(col, row) == 100;
            }
        }
        false
    }
}

fn sub(a: P2, b: P2) -> P2 {
    [a[0] - b[0], a[1] - b[1]]
}
fn dot(a: P2, b: P2) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}
fn cross(a: P2, b: P2) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}
fn norm(a: P2) -> f64 {
    a[0].hypot(a[1])
}

/// Ray `o + t d` (|d| = 1, t ≥ 0) against segment `s`: the t of the crossing.
fn ray_segment(o: P2, d: P2, s: &Segment) -> Option<f64> {
    let e = sub(s.b, s.a);
    let den = cross(d, e);
    if den.abs() < 1e-15 {
        return None; // parallel (a grazing collinear wall is not a return)
    }
    let w = sub(s.a, o);
    let t = cross(w, e) / den;
    let u = cross(w, d) / den;
    (t >= 0.0 && (0.0..=1.0).contains(&u)).then_some(t)
}

/// Ray against a circle: the first t ≥ 0 on its boundary.
fn ray_circle(o: P2, d: P2, p: &Pillar) -> Option<f64> {
    let w = sub(o, p.c);
    let b = dot(w, d);
    let c = dot(w, w) - p.r * p.r;
    let disc = b * b - c;
    if disc < 0.0 {
        return None;
    }
    let s = disc.sqrt();
    let t0 = -b - s;
    if t0 >= 0.0 {
        Some(t0)
    } else if c <= 0.0 {
        Some(0.0) // starts inside
    } else {
        None
    }
}

fn point_segment(p: P2, s: &Segment) -> f64 {
    let e = sub(s.b, s.a);
    let l2 = dot(e, e);
    let t = if l2 > 0.0 {
        (dot(sub(p, s.a), e) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    norm(sub(p, [s.a[0] + t * e[0], s.a[1] + t * e[1]]))
}

/// Whether segment `s` meets the closed box (Liang–Barsky clipping).
fn segment_box(s: &Segment, x0: f64, y0: f64, x1: f64, y1: f64) -> bool {
    let d = sub(s.b, s.a);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [
        (-d[0], s.a[0] - x0),
        (d[0], x1 - s.a[0]),
        (-d[1], s.a[1] - y0),
        (d[1], y1 - s.a[1]),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return false;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
            if t0 > t1 {
                return false;
            }
        }
    }
    true
}

fn grid_cell(g: &MapGrid, p: P2) -> Option<(usize, usize)> {
    let fx = (p[0] - g.origin[0]) / g.resolution;
    let fy = (p[1] - g.origin[1]) / g.resolution;
    (fx >= 0.0 && fy >= 0.0 && (fx as usize) < g.width && (fy as usize) < g.height)
        .then_some((fx as usize, fy as usize))
}

/// Exact traversal of the grid's cells along the ray (Amanatides & Woo, "A fast voxel traversal
/// algorithm for ray tracing", Eurographics 1987); returns the distance to the edge of the first
/// occupied cell. Grid yaw is not supported (map_server ignores it too).
fn ray_grid(o: P2, d: P2, g: &MapGrid, max: f64) -> Option<f64> {
    let res = g.resolution;
    let (gx, gy) = ((o[0] - g.origin[0]) / res, (o[1] - g.origin[1]) / res);
    let (mut cx, mut cy) = (gx.floor() as i64, gy.floor() as i64);
    let step_x = if d[0] > 0.0 { 1 } else { -1 };
    let step_y = if d[1] > 0.0 { 1 } else { -1 };
    let inv = |v: f64| {
        if v == 0.0 {
            f64::INFINITY
        } else {
            res / v.abs()
        }
    };
    let (dtx, dty) = (inv(d[0]), inv(d[1]));
    let next = |c: i64, g0: f64, dir: f64, dt: f64| {
        if dir > 0.0 {
            ((c + 1) as f64 - g0) * dt
        } else if dir < 0.0 {
            (g0 - c as f64) * dt
        } else {
            f64::INFINITY
        }
    };
    let (mut tx, mut ty) = (next(cx, gx, d[0], dtx), next(cy, gy, d[1], dty));
    let mut t = 0.0;
    let (w, h) = (g.width as i64, g.height as i64);
    loop {
        if cx >= 0 && cy >= 0 && cx < w && cy < h && g.at(cx as usize, cy as usize) == 100 {
            return Some(t);
        }
        if t > max {
            return None;
        }
        // Leaving the grid on the far side ends the search.
        if (cx < 0 && step_x < 0)
            || (cx >= w && step_x > 0)
            || (cy < 0 && step_y < 0)
            || (cy >= h && step_y > 0)
        {
            return None;
        }
        if tx < ty {
            t = tx;
            tx += dtx;
            cx += step_x;
        } else {
            t = ty;
            ty += dty;
            cy += step_y;
        }
    }
}

fn grid_clearance(p: P2, g: &MapGrid, limit: f64) -> f64 {
    let res = g.resolution;
    let reach = ((limit.min(1.0) / res).ceil() as i64).max(1);
    let (cx, cy) = (
        ((p[0] - g.origin[0]) / res).floor() as i64,
        ((p[1] - g.origin[1]) / res).floor() as i64,
    );
    let mut best = f64::INFINITY;
    for row in (cy - reach).max(0)..=(cy + reach).min(g.height as i64 - 1) {
        for col in (cx - reach).max(0)..=(cx + reach).min(g.width as i64 - 1) {
            if g.at(col as usize, row as usize) != 100 {
                continue;
            }
            let x0 = g.origin[0] + col as f64 * res;
            let y0 = g.origin[1] + row as f64 * res;
            let q = [p[0].clamp(x0, x0 + res), p[1].clamp(y0, y0 + res)];
            best = best.min(norm(sub(p, q)));
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> World {
        World::from_walls(
            "sq".into(),
            [0.0; 3],
            &[vec![
                [-2.0, -1.0],
                [3.0, -1.0],
                [3.0, 2.0],
                [-2.0, 2.0],
                [-2.0, -1.0],
            ]],
            &[[1.0, 1.0, 0.25]],
        )
        .expect("world")
    }

    #[test]
    fn rays_meet_known_walls_exactly() {
        let w = square();
        let o = [0.0, 0.0];
        assert!((w.cast(o, 0.0, 10.0).expect("east") - 3.0).abs() < 1e-12);
        assert!((w.cast(o, std::f64::consts::PI, 10.0).expect("west") - 2.0).abs() < 1e-12);
        assert!(
            (w.cast(o, -std::f64::consts::FRAC_PI_2, 10.0)
                .expect("south")
                - 1.0)
                .abs()
                < 1e-12
        );
        // Diagonal to the corner region: x = 3 at t = 3/cos(a) if y stays below 2.
        let a = 0.3f64;
        let t = w.cast(o, a, 10.0).expect("diag");
        assert!((t - 3.0 / a.cos()).abs() < 1e-12, "{t}");
        // The pillar at (1, 1), r 0.25, seen along 45°: |c| - r.
        let t = w
            .cast(o, std::f64::consts::FRAC_PI_4, 10.0)
            .expect("pillar");
        assert!((t - (2f64.sqrt() - 0.25)).abs() < 1e-12, "{t}");
        assert!(w.cast(o, 0.0, 2.5).is_none(), "beyond max is no return");
    }

    #[test]
    fn clearance_and_cells() {
        let w = square();
        assert!((w.clearance([0.0, 0.0]) - 1.0).abs() < 1e-12);
        assert!((w.clearance([1.0, 0.5]) - 0.25).abs() < 1e-12);
        assert!(w.cell_occupied(2.98, 0.0, 0.05));
        assert!(!w.cell_occupied(2.9, 0.0, 0.05));
        assert!(w.cell_occupied(0.8, 0.9, 0.05));
        assert_eq!(w.bounds(), [-2.0, -1.0, 3.0, 2.0]);
    }

    #[test]
    fn grid_rays_stop_at_the_first_occupied_cell_edge() {
        // 10×10 cells of 0.1 m, origin (0, 0); a wall of cells at column 7.
        let mut data = vec![0i8; 100];
        for row in 0..10 {
            data[row * 10 + 7] = 100;
        }
        let g = MapGrid {
            resolution: 0.1,
            origin: [0.0, 0.0, 0.0],
            width: 10,
            height: 10,
            data,
        };
        let w = World {
            grid: Some(g),
            ..Default::default()
        };
        let t = w.cast([0.25, 0.55], 0.0, 5.0).expect("hit");
        assert!((t - 0.45).abs() < 1e-9, "{t}");
        let a = 0.4f64;
        let t = w.cast([0.25, 0.05], a, 5.0).expect("hit");
        assert!((t - 0.45 / a.cos()).abs() < 1e-9, "{t}");
        assert!(w.cast([0.25, 0.55], std::f64::consts::PI, 5.0).is_none());
        assert!((w.clearance([0.55, 0.55]) - 0.15).abs() < 1e-12);
    }
}
