//! The mapper: pairs each scan with the odometry pose at its stamp, predicts, matches it to
//! the map (its `matchers` module) and integrates it into the grid pyramid.

use beamflow_robots::base::Pose2;

use crate::grid::{HitStats, LogOddsGrid};

mod matchers;

pub use matchers::Fit;

/// A scan ready for the mapper: beam angles and ranges in the laser frame.
#[derive(Debug, Clone, Default)]
pub struct ScanIn {
    /// Angle of beam 0, rad.
    pub angle_min: f64,
    /// Angle step, rad.
    pub angle_increment: f64,
    /// Valid range bounds, m.
    pub range_min: f64,
    /// Valid range bounds, m.
    pub range_max: f64,
    /// Ranges, m (invalid or no return: outside the bounds, inf or NaN).
    pub ranges: Vec<f32>,
}

/// Mapper parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MapperConfig {
    /// Cell edge, m.
    pub resolution_m: f64,
    /// Initial size of the square grid, m (it grows).
    pub initial_size_m: f64,
    /// Laser pose in the base frame: x, y (m), yaw (rad).
    pub laser_pose: [f64; 3],
    /// Beams longer than this are not integrated or matched (m).
    pub max_range_m: f64,
    /// No-return beams clear the map up to this distance (0: they clear nothing).
    pub no_return_free_m: f64,
    /// Whether to correct odometry by scan matching.
    pub matching: bool,
    /// `icp`: point-to-line Gauss–Newton on local wall lines fitted to the hits of a block of
    /// cells around each point (sub-cell accurate); `hector`: Gauss–Newton on the interpolated
    /// map.
    pub matcher: MatcherKind,
    /// Half-width of `icp`'s block, cells: 1 is 3 × 3 (15 cm on a 5 cm grid), 2 is 5 × 5. A
    /// line needs several of a wall's hits in its block, and a wall's hits lie `range ×
    /// angle_increment` apart: 2.6 cm at 1.5 m for the LDS-01 (1°), but 8.7 cm at 5 m for the
    /// SICK LMS of the Radish logs, where the 3 × 3 block often holds one or two.
    pub line_cells: usize,
    /// Levels of the map pyramid (`hector` matches coarse to fine over them).
    pub levels: usize,
    /// Gauss–Newton iterations per level.
    pub iterations: usize,
    /// σ of the odometry prediction as a prior of the match, m: in a corridor, where the scan
    /// says nothing along the walls, the prediction holds.
    pub prior_m: f64,
    /// σ of the prediction's heading, rad.
    pub prior_rad: f64,
    /// σ of a scan point's distance to its line, m (the LDS-01 Gazebo noise).
    pub residual_m: f64,
    /// A match moving the pose more than this from the odometry prediction is rejected, m.
    pub max_correction_m: f64,
    /// ... or turning it more than this, rad.
    pub max_correction_rad: f64,
    /// Cells within this radius of the base are marked free with each integrated scan: the
    /// robot stands there, inside the lidar's minimum range (costmap_2d's footprint clearing).
    pub footprint_m: f64,
    /// Integrate a scan only after moving this far since the last integrated one, m.
    pub update_min_m: f64,
    /// ... or turning this much, rad.
    pub update_min_rad: f64,
}

impl Default for MapperConfig {
    fn default() -> Self {
        Self {
            resolution_m: 0.05,
            initial_size_m: 20.0,
            laser_pose: [-0.032, 0.0, 0.0],
            max_range_m: 3.5,
            no_return_free_m: 0.0,
            matching: true,
            matcher: MatcherKind::Icp,
            line_cells: 1,
            levels: 1,
            iterations: 10,
            prior_m: 0.01,
            prior_rad: 0.01,
            residual_m: 0.01,
            max_correction_m: 0.3,
            max_correction_rad: 0.35,
            footprint_m: 0.105,
            update_min_m: 0.02,
            update_min_rad: 0.02,
        }
    }
}

/// The scan matcher.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MatcherKind {
    /// Point-to-line on fitted local lines.
    #[default]
    Icp,
    /// Hector SLAM's map-gradient Gauss–Newton.
    Hector,
}

/// What one scan did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ScanOutcome {
    /// The base's estimated pose in `map`.
    pub pose: Pose2,
    /// Matching ran and was kept.
    pub matched: bool,
    /// Matching ran and was rejected (odometry kept).
    pub rejected: bool,
    /// The scan went into the map.
    pub integrated: bool,
}

/// Counters of the mapper's life.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct MapperCounts {
    /// Scans seen.
    pub scans: u64,
    /// Scans integrated into the map.
    pub integrated: u64,
    /// Matches kept.
    pub matched: u64,
    /// Matches rejected (too far from odometry, too few points, degenerate).
    pub rejected: u64,
    /// Scans not integrated because the map would have grown past `MAX_MAP_M` (a pose far off
    /// the map: bad odometry or a bad sample from the network).
    pub out_of_bounds: u64,
}

/// The largest map edge the mapper grows to, m (a building; the ACES map is ~70 m).
pub const MAX_MAP_M: f64 = 1000.0;

/// The mapper: pyramid of grids, pose estimate, odometry bookkeeping.
#[derive(Debug, Clone)]
pub struct Mapper {
    /// Parameters.
    pub cfg: MapperConfig,
    /// Grids, finest first.
    pub levels: Vec<LogOddsGrid>,
    /// Estimated base pose in `map`.
    pub pose: Pose2,
    /// The odometry of the last scan.
    last_odom: Option<Pose2>,
    /// Pose at the last integrated scan.
    last_integrated: Option<Pose2>,
    /// Counters.
    pub counts: MapperCounts,
    points: Vec<[f64; 2]>,
}

impl Mapper {
    /// A mapper whose map frame puts the base's first pose at `initial`.
    pub fn new(cfg: MapperConfig, initial: Pose2) -> Self {
        let levels = (0..cfg.levels.max(1))
            .map(|k| {
                LogOddsGrid::new(
                    cfg.resolution_m * (1 << k) as f64,
                    initial.x,
                    initial.y,
                    cfg.initial_size_m,
                )
            })
            .collect::<Vec<LogOddsGrid>>();
        let mut levels = levels;
        levels[0].hits = vec![HitStats::default(); levels[0].cells.len()];
        Self {
            cfg,
            levels,
            pose: initial,
            last_odom: None,
            last_integrated: None,
            counts: MapperCounts::default(),
            points: Vec::with_capacity(1024),
        }
    }

    /// A mapper that goes on from `pose` (frame `map`) seen at odometry `odom`, with a new map:
    /// a restarted node's. Its first scan is placed by the odometry since `odom`.
    pub fn resumed(cfg: MapperConfig, pose: Pose2, odom: Pose2) -> Self {
        let mut m = Self::new(cfg, pose);
        m.last_odom = Some(odom);
        m
    }

    /// The finest grid: the map.
    pub fn map(&self) -> &LogOddsGrid {
        &self.levels[0]
    }

    /// Beam end points in the base frame, valid hits only.
    fn base_points(&mut self, scan: &ScanIn) {
        let laser = Pose2::from_array(self.cfg.laser_pose);
        self.points.clear();
        let max = scan.range_max.min(self.cfg.max_range_m);
        for (i, &r) in scan.ranges.iter().enumerate() {
            let r = r as f64;
            if !(r >= scan.range_min && r <= max) || r >= scan.range_max {
                continue;
            }
            let a = scan.angle_min + i as f64 * scan.angle_increment;
            let (s, c) = a.sin_cos();
            self.points.push(laser.apply([r * c, r * s]));
        }
    }

    /// One scan with the odometry pose at its stamp: predict, match, integrate.
    pub fn on_scan(&mut self, scan: &ScanIn, odom: Pose2) -> ScanOutcome {
        self.counts.scans += 1;
        let predicted = match self.last_odom {
            Some(prev) => self.pose.compose(&prev.between(&odom)),
            None => self.pose,
        };
        self.last_odom = Some(odom);
        self.base_points(scan);
        let mut out = ScanOutcome {
            pose: predicted,
            ..Default::default()
        };
        if self.cfg.matching && self.counts.integrated > 0 {
            match self.match_scan(predicted) {
                Some(p) => {
                    out.pose = p;
                    out.matched = true;
                    self.counts.matched += 1;
                }
                None => {
                    out.rejected = true;
                    self.counts.rejected += 1;
                }
            }
        }
        self.pose = out.pose;
        let due = match self.last_integrated {
            None => true,
            Some(last) => {
                let d = last.between(&out.pose);
                d.x.hypot(d.y) >= self.cfg.update_min_m || d.theta.abs() >= self.cfg.update_min_rad
            }
        };
        if due && self.integrate(scan, &out.pose) {
            self.last_integrated = Some(out.pose);
            self.counts.integrated += 1;
            out.integrated = true;
        }
        out
    }

    /// The scan points (base frame, valid hits) of the last scan matched.
    pub fn points(&self) -> &[[f64; 2]] {
        &self.points
    }

    /// Predicts and matches a scan without integrating it (benchmarks, diagnostics).
    pub fn on_scan_no_integrate(&mut self, scan: &ScanIn, guess: Pose2) -> Option<Pose2> {
        self.base_points(scan);
        self.match_scan(guess)
    }

    /// Integrates a scan taken from base pose `pose` into every level; `false` (counted) if
    /// the map would grow past [`MAX_MAP_M`].
    pub fn integrate(&mut self, scan: &ScanIn, pose: &Pose2) -> bool {
        let laser = pose.compose(&Pose2::from_array(self.cfg.laser_pose));
        let o = [laser.x, laser.y];
        let max = scan.range_max.min(self.cfg.max_range_m);
        let free_len = self.cfg.no_return_free_m.min(max);
        let mut ends: Vec<([f64; 2], bool)> = Vec::with_capacity(scan.ranges.len());
        let (mut x0, mut y0, mut x1, mut y1) = (o[0], o[1], o[0], o[1]);
        for (i, &r) in scan.ranges.iter().enumerate() {
            let r = r as f64;
            let (len, hit) = if r >= scan.range_min && r <= max && r < scan.range_max {
                (r, true)
            } else if free_len > 0.0 && !(r < scan.range_min) {
                // No return (or beyond the range we trust): free up to free_len.
                (free_len, false)
            } else {
                continue;
            };
            let a = laser.theta + scan.angle_min + i as f64 * scan.angle_increment;
            let e = [o[0] + len * a.cos(), o[1] + len * a.sin()];
            x0 = x0.min(e[0]);
            y0 = y0.min(e[1]);
            x1 = x1.max(e[0]);
            y1 = y1.max(e[1]);
            ends.push((e, hit));
        }
        let fr = self.cfg.footprint_m;
        let g0 = &self.levels[0];
        let span =
            |lo: f64, hi: f64, o: f64, n: usize| hi.max(o + n as f64 * g0.resolution) - lo.min(o);
        if span(x0 - fr, x1 + fr, g0.origin_x, g0.width) > MAX_MAP_M
            || span(y0 - fr, y1 + fr, g0.origin_y, g0.height) > MAX_MAP_M
        {
            self.counts.out_of_bounds += 1;
            return false;
        }
        for g in &mut self.levels {
            g.ensure(
                x0.min(pose.x - fr),
                y0.min(pose.y - fr),
                x1.max(pose.x + fr),
                y1.max(pose.y + fr),
            );
            for &(e, hit) in &ends {
                g.integrate_beam(o, e, hit);
            }
            if fr > 0.0 {
                g.clear_disc(pose.x, pose.y, fr);
            }
        }
        true
    }
}
