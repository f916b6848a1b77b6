//! Planning on the occupancy grid: obstacle distances, the inflated cost map, frontier detection
//! and graph search.
//!
//! - Obstacle distance: a brushfire (multi-source Dijkstra from every occupied cell, 8-connected,
//!   octile steps), the cost-map inflation of ROS `costmap_2d`'s `InflationLayer`.
//! - Cells nearer to an obstacle than the robot's radius (plus `clearance_m`) are lethal; up to
//!   `inflation_m` they cost more the nearer they are, so paths keep to the middle of free space.
//! - Frontiers (Yamauchi, "A frontier-based approach for autonomous exploration", CIRA 1997):
//!   free cells next to unknown ones, grouped 8-connected; groups smaller than
//!   `min_frontier_cells` are ignored, and so are cells touching a wall cell (a gap in a wall
//!   seen at a grazing angle: its other side cannot be seen from here) and unknown regions
//!   smaller than `min_unknown_cells` (the inside of a pillar).
//! - Search: Dijkstra from the robot over non-lethal known-free cells until the first cell within
//!   `view_m` of a frontier (the nearest place from which to see it), and A* (octile heuristic,
//!   admissible since every step costs at least its length) to a given goal.

use std::cmp::Ordering;
use std::collections::{BinaryHeap, VecDeque};

/// A grid for planning, from an OccupancyGrid.
#[derive(Debug, Clone)]
pub struct PlanGrid {
    /// Cell edge, m.
    pub resolution: f64,
    /// Origin x, y of cell (0, 0)'s corner.
    pub origin: [f64; 2],
    /// Cells along x.
    pub width: usize,
    /// Cells along y.
    pub height: usize,
    /// Per cell: -1 unknown, 0..=100.
    pub cells: Vec<i8>,
    /// Distance to the nearest occupied cell, m (capped).
    pub dist: Vec<f32>,
}

/// Planner settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlanConfig {
    /// Robot radius, m.
    pub robot_radius_m: f64,
    /// Extra clearance that is still lethal, m.
    pub clearance_m: f64,
    /// Distance over which cost decays to zero, m.
    pub inflation_m: f64,
    /// Cost weight of nearness to obstacles.
    pub cost_weight: f64,
    /// Known cells at or above this occupancy are obstacles for inflation (50: anything not
    /// free; a wall seen only at grazing angles may stay under `map_saver`'s 65).
    pub occupied_min: i8,
    /// Cells below this (and known) are free.
    pub free_max: i8,
    /// Smallest frontier group kept, cells.
    pub min_frontier_cells: usize,
    /// A frontier is seen from this close, m.
    pub view_m: f64,
    /// Goals nearer than this to the robot are taken as reached, m.
    pub min_goal_m: f64,
    /// Unknown regions smaller than this many cells (the inside of a pillar, a speck behind a
    /// chair leg) do not make frontiers.
    pub min_unknown_cells: usize,
}

impl Default for PlanConfig {
    fn default() -> Self {
        Self {
            robot_radius_m: 0.105,
            clearance_m: 0.06,
            inflation_m: 0.45,
            cost_weight: 6.0,
            occupied_min: 50,
            free_max: 50,
            min_frontier_cells: 5,
            view_m: 0.25,
            min_goal_m: 0.3,
            min_unknown_cells: 60,
        }
    }
}

#[derive(Clone, Copy, PartialEq)]
struct Entry(f64, usize);
impl Eq for Entry {}
impl Ord for Entry {
    fn cmp(&self, o: &Self) -> Ordering {
        o.0.partial_cmp(&self.0).unwrap_or(Ordering::Equal)
    }
}
impl PartialOrd for Entry {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}

const NEIGH: [(i64, i64, f64); 8] = [
    (1, 0, 1.0),
    (-1, 0, 1.0),
    (0, 1, 1.0),
    (0, -1, 1.0),
    (1, 1, std::f64::consts::SQRT_2),
    (1, -1, std::f64::consts::SQRT_2),
    (-1, 1, std::f64::consts::SQRT_2),
    (-1, -1, std::f64::consts::SQRT_2),
];

impl PlanGrid {
    /// A planning grid from ROS cells; computes the obstacle distances up to `cap_m`.
    pub fn new(
        resolution: f64,
        origin: [f64; 2],
        width: usize,
        height: usize,
        cells: Vec<i8>,
        cfg: &PlanConfig,
    ) -> Self {
        let mut g = Self {
            resolution,
            origin,
            width,
            height,
            cells,
            dist: Vec::new(),
        };
        g.dist = g.brushfire(
            cfg.occupied_min,
            cfg.inflation_m.max(cfg.robot_radius_m + cfg.clearance_m) + resolution,
        );
        g
    }

    fn brushfire(&self, occ: i8, cap: f64) -> Vec<f32> {
        let n = self.width * self.height;
        let mut d = vec![f32::INFINITY; n];
        let mut heap = BinaryHeap::new();
        for (i, &c) in self.cells.iter().enumerate() {
            if c >= occ {
                d[i] = 0.0;
                heap.push(Entry(0.0, i));
            }
        }
        let cap_cells = cap / self.resolution;
        while let Some(Entry(c, i)) = heap.pop() {
            if c > d[i] as f64 || c > cap_cells {
                continue;
            }
            for (j, w) in self.neighbours(i) {
                let nc = c + w;
                if nc < d[j] as f64 {
                    d[j] = nc as f32;
                    heap.push(Entry(nc, j));
                }
            }
        }
        d.iter()
            .map(|&v| (v as f64 * self.resolution) as f32)
            .collect()
    }

    /// The 8 neighbours of cell `i` inside the grid, with their step lengths (cells).
    fn neighbours(&self, i: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let (x, y) = ((i % self.width) as i64, (i / self.width) as i64);
        NEIGH.iter().filter_map(move |&(dx, dy, w)| {
            let (nx, ny) = (x + dx, y + dy);
            (nx >= 0 && ny >= 0 && nx < self.width as i64 && ny < self.height as i64)
                .then(|| (ny as usize * self.width + nx as usize, w))
        })
    }

    /// The cell containing world point `p`.
    pub fn cell_of(&self, p: [f64; 2]) -> Option<usize> {
        let fx = (p[0] - self.origin[0]) / self.resolution;
        let fy = (p[1] - self.origin[1]) / self.resolution;
        (fx >= 0.0 && fy >= 0.0 && (fx as usize) < self.width && (fy as usize) < self.height)
            .then(|| fy as usize * self.width + fx as usize)
    }

    /// The centre of cell `i`.
    pub fn center(&self, i: usize) -> [f64; 2] {
        [
            self.origin[0] + ((i % self.width) as f64 + 0.5) * self.resolution,
            self.origin[1] + ((i / self.width) as f64 + 0.5) * self.resolution,
        ]
    }

    /// Whether cell `i` is known free.
    pub fn free(&self, i: usize, cfg: &PlanConfig) -> bool {
        let c = self.cells[i];
        c >= 0 && c < cfg.free_max
    }

    /// Cost of entering cell `i` (per cell length), or `None` if it may not be entered.
    fn step_cost(&self, i: usize, cfg: &PlanConfig) -> Option<f64> {
        if !self.free(i, cfg) {
            return None;
        }
        let d = self.dist[i] as f64;
        let lethal = cfg.robot_radius_m + cfg.clearance_m;
        if d < lethal {
            return None;
        }
        let extra = if d < cfg.inflation_m {
            cfg.cost_weight * (cfg.inflation_m - d) / (cfg.inflation_m - lethal).max(1e-6)
        } else {
            0.0
        };
        Some(1.0 + extra)
    }

    /// Frontier cells in groups of at least `min_frontier_cells`, minus those within
    /// `blacklist_m` of a blacklisted point.
    pub fn frontiers(
        &self,
        cfg: &PlanConfig,
        blacklist: &[[f64; 2]],
        blacklist_m: f64,
    ) -> Vec<usize> {
        let (w, h) = (self.width, self.height);
        // Sizes of the 4-connected unknown regions.
        let mut region = vec![u32::MAX; w * h];
        let mut sizes: Vec<usize> = Vec::new();
        for s0 in 0..w * h {
            if self.cells[s0] >= 0 || region[s0] != u32::MAX {
                continue;
            }
            let id = sizes.len() as u32;
            let mut stack = vec![s0];
            region[s0] = id;
            let mut n = 0;
            while let Some(i) = stack.pop() {
                n += 1;
                let (x, y) = (i % w, i / w);
                let mut visit = |j: usize| {
                    if self.cells[j] < 0 && region[j] == u32::MAX {
                        region[j] = id;
                        stack.push(j);
                    }
                };
                if x + 1 < w {
                    visit(i + 1);
                }
                if x > 0 {
                    visit(i - 1);
                }
                if y + 1 < h {
                    visit(i + w);
                }
                if y > 0 {
                    visit(i - w);
                }
            }
            sizes.push(n);
        }
        let big =
            |j: usize| region[j] != u32::MAX && sizes[region[j] as usize] >= cfg.min_unknown_cells;
        let mut is_f = vec![false; w * h];
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if !self.free(i, cfg) {
                    continue;
                }
                let unknown = |nx: i64, ny: i64| {
                    nx >= 0
                        && ny >= 0
                        && nx < w as i64
                        && ny < h as i64
                        && big(ny as usize * w + nx as usize)
                };
                let (xi, yi) = (x as i64, y as i64);
                // A free cell next to a wall cell is a gap in a wall seen at a grazing angle,
                // not open unknown space: the wall's other side cannot be seen from here.
                let by_wall = NEIGH.iter().any(|(dx, dy, _)| {
                    let (nx, ny) = (xi + dx, yi + dy);
                    nx >= 0
                        && ny >= 0
                        && nx < w as i64
                        && ny < h as i64
                        && self.cells[ny as usize * w + nx as usize] >= cfg.occupied_min
                });
                if !by_wall
                    && (unknown(xi + 1, yi)
                        || unknown(xi - 1, yi)
                        || unknown(xi, yi + 1)
                        || unknown(xi, yi - 1))
                {
                    let c = self.center(i);
                    if !blacklist
                        .iter()
                        .any(|b| (b[0] - c[0]).hypot(b[1] - c[1]) < blacklist_m)
                    {
                        is_f[i] = true;
                    }
                }
            }
        }
        let mut seen = vec![false; w * h];
        let mut out = Vec::new();
        for s in 0..w * h {
            if !is_f[s] || seen[s] {
                continue;
            }
            let mut group = vec![s];
            seen[s] = true;
            let mut k = 0;
            while k < group.len() {
                let i = group[k];
                k += 1;
                let (x, y) = ((i % w) as i64, (i / w) as i64);
                for (dx, dy, _) in NEIGH {
                    let (nx, ny) = (x + dx, y + dy);
                    if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                        continue;
                    }
                    let j = ny as usize * w + nx as usize;
                    if is_f[j] && !seen[j] {
                        seen[j] = true;
                        group.push(j);
                    }
                }
            }
            if group.len() >= cfg.min_frontier_cells {
                out.extend(group);
            }
        }
        out
    }

    /// Cells within `r_m` of any of `seeds` (breadth-first, 8-connected, through any cell).
    fn dilate(&self, seeds: &[usize], r_m: f64) -> Vec<bool> {
        let mut m = vec![false; self.width * self.height];
        let steps = (r_m / self.resolution).ceil() as usize;
        let mut q: VecDeque<(usize, usize)> = seeds.iter().map(|&s| (s, 0)).collect();
        for &s in seeds {
            m[s] = true;
        }
        while let Some((i, d)) = q.pop_front() {
            if d >= steps {
                continue;
            }
            for (j, _) in self.neighbours(i) {
                if !m[j] {
                    m[j] = true;
                    q.push_back((j, d + 1));
                }
            }
        }
        m
    }

    /// Graph search from `start` (world) until `is_goal`; returns the path of cell centres.
    /// `heuristic_to` makes it A*. A start in a lethal cell may leave it by its cheapest exit.
    fn search(
        &self,
        start: [f64; 2],
        cfg: &PlanConfig,
        is_goal: &dyn Fn(usize) -> bool,
        heuristic_to: Option<[f64; 2]>,
    ) -> Option<Vec<[f64; 2]>> {
        let s = self.cell_of(start)?;
        let n = self.width * self.height;
        let mut g = vec![f64::INFINITY; n];
        let mut parent = vec![usize::MAX; n];
        let mut heap = BinaryHeap::new();
        g[s] = 0.0;
        let h = |i: usize| match heuristic_to {
            Some(t) => {
                let c = self.center(i);
                let (dx, dy) = (
                    ((c[0] - t[0]) / self.resolution).abs(),
                    ((c[1] - t[1]) / self.resolution).abs(),
                );
                dx.max(dy) + (std::f64::consts::SQRT_2 - 1.0) * dx.min(dy)
            }
            None => 0.0,
        };
        heap.push(Entry(h(s), s));
        let start_dist = self.dist[s];
        let min_goal = if heuristic_to.is_some() {
            0.0
        } else {
            cfg.min_goal_m
        };
        while let Some(Entry(f, i)) = heap.pop() {
            if f - h(i) > g[i] + 1e-9 {
                continue;
            }
            if is_goal(i) && i != s && {
                let c = self.center(i);
                (c[0] - start[0]).hypot(c[1] - start[1]) >= min_goal
            } {
                let mut path = vec![self.center(i)];
                let mut k = i;
                while parent[k] != usize::MAX {
                    k = parent[k];
                    path.push(self.center(k));
                }
                path.reverse();
                return Some(path);
            }
            for (j, w) in self.neighbours(i) {
                let c = match self.step_cost(j, cfg) {
                    Some(c) => c,
                    // Leaving a lethal start: allowed while the distance to obstacles grows.
                    None if self.free(j, cfg)
                        && self.dist[j] > self.dist[i]
                        && self.dist[j] > 0.5 * cfg.robot_radius_m as f32
                        && start_dist < (cfg.robot_radius_m + cfg.clearance_m) as f32
                        && g[i] < 10.0 =>
                    {
                        20.0
                    }
                    None => continue,
                };
                let ng = g[i] + w * c;
                if ng < g[j] {
                    g[j] = ng;
                    parent[j] = i;
                    heap.push(Entry(ng + h(j), j));
                }
            }
        }
        None
    }

    /// The path to the nearest place within `view_m` of a frontier, with that frontier cell.
    pub fn plan_to_frontier(
        &self,
        start: [f64; 2],
        cfg: &PlanConfig,
        blacklist: &[[f64; 2]],
        blacklist_m: f64,
    ) -> Option<Vec<[f64; 2]>> {
        let f = self.frontiers(cfg, blacklist, blacklist_m);
        if f.is_empty() {
            return None;
        }
        let near = self.dilate(&f, cfg.view_m);
        self.search(start, cfg, &|i| near[i], None)
    }

    /// A* to `goal` (world).
    pub fn plan_to(
        &self,
        start: [f64; 2],
        goal: [f64; 2],
        cfg: &PlanConfig,
    ) -> Option<Vec<[f64; 2]>> {
        let t = self.cell_of(goal)?;
        self.step_cost(t, cfg)?;
        self.search(start, cfg, &|i| i == t, Some(goal))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 4 × 3 m room at 5 cm, walls on the border, a wall with a door at x = 2 m; the right
    /// half unknown except the door cells.
    fn room(known_right: bool) -> PlanGrid {
        let (w, h) = (80, 60);
        let mut cells = vec![0i8; w * h];
        for y in 0..h {
            for x in 0..w {
                let border = x == 0 || y == 0 || x == w - 1 || y == h - 1;
                let wall = x == 40 && !(25..35).contains(&y);
                if border || wall {
                    cells[y * w + x] = 100;
                } else if x > 40 && !known_right {
                    cells[y * w + x] = -1;
                }
            }
        }
        PlanGrid::new(0.05, [0.0, 0.0], w, h, cells, &PlanConfig::default())
    }

    #[test]
    fn the_nearest_frontier_is_through_the_door() {
        let g = room(false);
        let cfg = PlanConfig::default();
        let path = g
            .plan_to_frontier([0.5, 0.5], &cfg, &[], 0.5)
            .expect("a frontier");
        let end = path.last().expect("end");
        assert!(end[0] > 1.3 && end[0] < 2.0, "ends near the door: {end:?}");
        // Every cell on the path keeps the robot clear.
        for p in &path[3..] {
            let i = g.cell_of(*p).expect("inside");
            assert!(
                g.dist[i] as f64 >= cfg.robot_radius_m + cfg.clearance_m,
                "{p:?}"
            );
        }
    }

    #[test]
    fn a_star_goes_through_the_door_and_a_known_map_has_no_frontier() {
        let g = room(true);
        let cfg = PlanConfig::default();
        assert!(g.plan_to_frontier([0.5, 0.5], &cfg, &[], 0.5).is_none());
        let path = g.plan_to([0.5, 0.5], [3.5, 0.5], &cfg).expect("path");
        assert!(
            path.iter()
                .any(|p| (p[0] - 2.0).abs() < 0.05 && (1.25..1.75).contains(&p[1]))
        );
        let len: f64 = path
            .windows(2)
            .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
            .sum();
        assert!(len > 3.0 && len < 5.5, "{len}");
        // A goal inside a wall is refused.
        assert!(g.plan_to([0.5, 0.5], [2.0, 0.3], &cfg).is_none());
    }
}
