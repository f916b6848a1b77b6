//! `explorer`: drives the base unattended until no reachable frontier is left, or to a `goal`.
//!
//! Every `odom` tick is answered with a `cmd_vel` stamped with the tick's time (the base's
//! lockstep clock). The pose used is the mapper's latest `pose` carried forward by odometry
//! (`map ← odom` from the pose's stamp, as a ROS `map → odom` transform is used). On each `map`
//! it plans ([`plan`]): the nearest place from which to see a frontier (or the `goal`, by A*),
//! on the inflated grid. A pure-pursuit controller follows the path; the newest `scan` is the
//! last guard — it slows near obstacles ahead and stops before one, whatever the map says.
//!
//! When two maps in a row leave no reachable frontier the explorer stops the base, prints that
//! the map is complete, and tells the launcher it is done (the run ends once every clock is
//! released or at its duration).

mod config;
mod core;
mod node;
pub mod plan;
pub mod sim;

pub use config::{ExplorerConfig, ExplorerCounts};
pub use core::{ExplorerCore, ExplorerIn, ExplorerOut, WaitsGivenUp};
pub use node::{Params, SPEC};

use std::collections::VecDeque;

use beamflow_messages::{LaserScan, OccupancyGrid};
use beamflow_robots::base::{Pose2, wrap};

use crate::plan::{PlanConfig, PlanGrid};

/// What the explorer is doing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mode {
    /// Waiting for a map.
    Waiting,
    /// Following a path to a frontier.
    Frontier,
    /// Following a path to the user's goal.
    Goal(Pose2),
    /// At the user's goal, turning to its heading, then holding.
    AtGoal(Pose2),
    /// No reachable frontier left.
    Done,
}

/// The explorer's state (pure: time comes with the messages).
#[derive(Debug, Clone)]
pub struct Explorer {
    /// Behaviour settings.
    pub cfg: ExplorerConfig,
    /// Planner settings.
    pub plan_cfg: PlanConfig,
    grid: Option<PlanGrid>,
    map_odom: Pose2,
    odoms: VecDeque<(u64, Pose2)>,
    /// The newest scan's returns, odometry frame.
    scan_pts: Vec<[f64; 2]>,
    /// The newest scan's stamp, once a scan is expected (`needs_scans`).
    last_scan_ns: Option<Option<u64>>,
    path: Vec<[f64; 2]>,
    path_idx: usize,
    /// Current mode.
    pub mode: Mode,
    blacklist: Vec<[f64; 2]>,
    /// Stuck give-ups not yet tried again (a subset of `blacklist`).
    retry: Vec<[f64; 2]>,
    /// Places already tried again: a give-up near one is final.
    retried: Vec<[f64; 2]>,
    reached_at: Option<[f64; 2]>,
    no_frontier_maps: u32,
    progress: (u64, f64),
    blocked_since: Option<u64>,
    /// Where a guard stop's turn ended: drive straight on from there before pursuing.
    escape: Option<Pose2>,
    /// Counters.
    pub counts: ExplorerCounts,
    /// Newest pose estimate (map frame).
    pub pose: Pose2,
}

impl Explorer {
    /// A new explorer.
    pub fn new(cfg: ExplorerConfig, plan_cfg: PlanConfig) -> Self {
        Self {
            cfg,
            plan_cfg,
            grid: None,
            map_odom: Pose2::from_array(cfg.initial_pose),
            odoms: VecDeque::new(),
            scan_pts: Vec::new(),
            last_scan_ns: None,
            path: Vec::new(),
            path_idx: 0,
            mode: Mode::Waiting,
            blacklist: Vec::new(),
            retry: Vec::new(),
            retried: Vec::new(),
            reached_at: None,
            no_frontier_maps: 0,
            progress: (0, f64::INFINITY),
            blocked_since: None,
            escape: None,
            counts: ExplorerCounts::default(),
            pose: Pose2::from_array(cfg.initial_pose),
        }
    }

    /// The path being followed (map frame).
    pub fn path(&self) -> &[[f64; 2]] {
        &self.path
    }

    /// The newest odometry at or before `stamp_ns`.
    fn odom_at(&self, stamp_ns: u64) -> Option<Pose2> {
        self.odoms
            .iter()
            .rev()
            .find(|(t, _)| *t <= stamp_ns)
            .map(|(_, p)| *p)
    }

    /// The mapper's pose at `stamp_ns`: re-anchors `map ← odom`.
    pub fn on_pose(&mut self, stamp_ns: u64, pose: Pose2) {
        if let Some(o) = self.odom_at(stamp_ns) {
            self.map_odom = pose.compose(&o.inverse());
        }
    }

    /// Scans are wired: without a recent one the base stops (`scan_timeout_s`).
    pub fn needs_scans(mut self) -> Self {
        self.last_scan_ns = Some(None);
        self
    }

    /// The newest scan (laser frame). Its points are kept in the odometry frame, at the
    /// odometry of the scan's stamp, so that the guard sees them where they are after the
    /// base has moved or turned since (a scan is 0.2 s old when the next comes).
    pub fn on_scan(&mut self, scan: &LaserScan) {
        if let Some(last) = self.last_scan_ns.as_mut() {
            *last = Some(last.unwrap_or(0).max(scan.header.stamp_ns));
        }
        let laser = Pose2::from_array(self.cfg.laser_pose);
        let at = self.odom_at(scan.header.stamp_ns).unwrap_or_default();
        let to_odom = at.compose(&laser);
        self.scan_pts.clear();
        for (i, &r) in scan.ranges.iter().enumerate() {
            let r = r as f64;
            if !(r >= scan.range_min && r <= scan.range_max) {
                continue;
            }
            let a = scan.angle(i);
            self.scan_pts
                .push(to_odom.apply([r * a.cos(), r * a.sin()]));
        }
    }

    /// A goal from the user: drive there (A*), turn to its heading, hold.
    pub fn on_goal(&mut self, goal: Pose2) {
        self.mode = Mode::Goal(goal);
        self.replan();
    }

    /// A new map (ROS cells).
    pub fn on_map(&mut self, map: &OccupancyGrid) {
        let cells = map.data.iter().map(|&b| b as i8).collect();
        self.grid = Some(PlanGrid::new(
            map.resolution,
            [map.origin.x, map.origin.y],
            map.width as usize,
            map.height as usize,
            cells,
            &self.plan_cfg,
        ));
        match self.mode {
            Mode::Waiting | Mode::Frontier if self.cfg.explore => self.replan(),
            Mode::Goal(_) => self.replan(),
            _ => {}
        }
    }

    fn replan(&mut self) {
        let Some(g) = &self.grid else { return };
        let start = [self.pose.x, self.pose.y];
        self.counts.plans += 1;
        match self.mode {
            Mode::Goal(goal) => {
                if let Some(p) = g.plan_to(start, [goal.x, goal.y], &self.plan_cfg) {
                    self.set_path(p);
                }
            }
            Mode::Waiting | Mode::Frontier => {
                let mut path = g.plan_to_frontier(
                    start,
                    &self.plan_cfg,
                    &self.blacklist,
                    self.cfg.blacklist_m,
                );
                // Just reached a place and the nearest frontier is still there: it cannot be
                // seen from here; give it up.
                if let (Some(r), Some(p)) = (self.reached_at, path.as_ref()) {
                    let end = p.last().copied().unwrap_or(start);
                    if (end[0] - r[0]).hypot(end[1] - r[1]) < 0.3 {
                        self.blacklist.push(end);
                        self.counts.given_up += 1;
                        path = g.plan_to_frontier(
                            start,
                            &self.plan_cfg,
                            &self.blacklist,
                            self.cfg.blacklist_m,
                        );
                    }
                }
                self.reached_at = None;
                match path {
                    Some(p) => {
                        self.no_frontier_maps = 0;
                        self.mode = Mode::Frontier;
                        self.set_path(p);
                    }
                    // Nothing left but goals given up when stuck (a slow map, a scan that
                    // caught a door jamb): try each of them once more before calling the
                    // map complete, or a doorway given up once hides the rooms behind it.
                    None if !self.retry.is_empty() => {
                        let retry = std::mem::take(&mut self.retry);
                        self.blacklist.retain(|b| !retry.contains(b));
                        self.counts.retried += retry.len() as u64;
                        self.retried.extend(retry);
                        self.replan();
                    }
                    None => {
                        self.path.clear();
                        self.no_frontier_maps += 1;
                        if self.no_frontier_maps >= 2 {
                            self.mode = Mode::Done;
                        }
                    }
                }
            }
            _ => {}
        }
    }

    fn set_path(&mut self, p: Vec<[f64; 2]>) {
        let end = p.last().copied().unwrap_or([0.0; 2]);
        let d = (end[0] - self.pose.x).hypot(end[1] - self.pose.y);
        // A new goal resets the progress watch.
        let old_end = self.path.last().copied();
        if old_end.is_none_or(|o| (o[0] - end[0]).hypot(o[1] - end[1]) > 0.3) {
            self.progress = (u64::MAX, d);
        }
        self.path = p;
        self.path_idx = 0;
    }

    /// Whether exploration is over.
    pub fn done(&self) -> bool {
        self.mode == Mode::Done
    }

    /// The answer to odometry tick `stamp_ns`: (v, ω).
    pub fn on_odom(&mut self, stamp_ns: u64, odom: Pose2) -> (f64, f64) {
        self.odoms.push_back((stamp_ns, odom));
        while self.odoms.len() > 2000 {
            self.odoms.pop_front();
        }
        self.pose = self.map_odom.compose(&odom);
        match self.mode {
            Mode::Waiting | Mode::Done => (0.0, 0.0),
            Mode::AtGoal(g) => {
                let e = wrap(g.theta - self.pose.theta);
                if e.abs() < 0.02 {
                    (0.0, 0.0)
                } else {
                    (
                        0.0,
                        (2.0 * e).clamp(-self.cfg.max_omega, self.cfg.max_omega),
                    )
                }
            }
            Mode::Frontier | Mode::Goal(_) => self.follow(stamp_ns),
        }
    }

    fn follow(&mut self, t: u64) -> (f64, f64) {
        let Some(&end) = self.path.last() else {
            return (0.0, 0.0);
        };
        if let Some(last) = self.last_scan_ns
            && last.is_none_or(|s| t.saturating_sub(s) as f64 * 1e-9 > self.cfg.scan_timeout_s)
        {
            self.counts.blind_stops += 1;
            return (0.0, 0.0);
        }
        let p = [self.pose.x, self.pose.y];
        let dist = |a: [f64; 2]| (a[0] - p[0]).hypot(a[1] - p[1]);
        let d_end = dist(end);
        // Progress watch.
        if self.progress.0 == u64::MAX || d_end < self.progress.1 - 0.1 {
            self.progress = (t, d_end);
        } else if t.saturating_sub(self.progress.0) as f64 * 1e-9 > self.cfg.stuck_s {
            self.give_up(end);
            return (0.0, 0.0);
        }
        if d_end < self.cfg.reached_m {
            self.path.clear();
            match self.mode {
                Mode::Goal(g) => self.mode = Mode::AtGoal(g),
                _ => {
                    self.counts.reached += 1;
                    self.reached_at = Some(end);
                    self.replan();
                }
            }
            return (0.0, 0.0);
        }
        // Closest waypoint ahead, then the look-ahead point.
        let window = (self.path_idx + 40).min(self.path.len());
        let mut best = self.path_idx;
        for i in self.path_idx..window {
            if dist(self.path[i]) < dist(self.path[best]) {
                best = i;
            }
        }
        self.path_idx = best;
        // The look-ahead point, pulled in while the straight line to it would graze an
        // obstacle (pure pursuit cuts corners; at a door jamb that is a collision course).
        let mut target = self.path[(best + 1).min(self.path.len() - 1)];
        for q in &self.path[best..] {
            if !self.line_clear(p, *q) {
                break;
            }
            target = *q;
            if dist(*q) >= self.cfg.lookahead_m {
                break;
            }
        }
        let local = self.pose.inverse().apply(target);
        let alpha = local[1].atan2(local[0]);
        let c = self.cfg;
        // The scan guard: the nearest return in the corridor ahead, and its side, from the
        // newest scan's points seen from where the base is now.
        let r = self.plan_cfg.robot_radius_m;
        let from_odom = self
            .odoms
            .back()
            .map(|(_, o)| o.inverse())
            .unwrap_or_default();
        let pts: Vec<[f64; 2]> = self.scan_pts.iter().map(|q| from_odom.apply(*q)).collect();
        let (gap, side) = pts
            .iter()
            .filter(|q| q[0] > 0.0 && q[1].abs() < r + 0.03)
            .map(|q| (q[0] - r, q[1]))
            .fold((f64::INFINITY, 0.0), |a, b| if b.0 < a.0 { b } else { a });
        if gap >= c.stop_gap_m
            && let Some(from) = self.escape
        {
            // Escaping a stop: straight ahead, away from what blocked, before pursuing again
            // (pursuit would curve straight back onto a door jamb).
            if (self.pose.x - from.x).hypot(self.pose.y - from.y) < 0.12 {
                return (0.5 * c.max_v, 0.0);
            }
            self.escape = None;
        }
        if gap >= c.stop_gap_m && alpha.abs() > c.turn_in_place_rad {
            self.blocked_since = None;
            return (0.0, (2.0 * alpha).clamp(-c.max_omega, c.max_omega));
        }
        let l = local[0].hypot(local[1]).max(1e-3);
        let mut v = c.max_v * (1.0 - 0.5 * alpha.abs() / c.turn_in_place_rad);
        if gap < c.slow_gap_m {
            v *= ((gap - c.stop_gap_m) / (c.slow_gap_m - c.stop_gap_m))
                .clamp(0.0, 1.0)
                .max(0.15);
        }
        if gap < c.stop_gap_m {
            self.counts.guard_stops += 1;
            let since = *self.blocked_since.get_or_insert(t);
            let blocked_s = (t - since) as f64 * 1e-9;
            if blocked_s > 4.0 {
                self.blocked_since = None;
                self.escape = None;
                self.give_up(end);
                return (0.0, 0.0);
            }
            // Recovery, as move_base's: first turn in place (the footprint is round) away
            // from the side the blocking return is on, then, once the way ahead is clear,
            // drive straight on for 12 cm (`escape`). (Turning toward the path, as this did,
            // left the base pressed against a door jamb for good.) After 2 s, back off slowly
            // if nothing is behind, and plan again from there.
            let behind_clear = pts
                .iter()
                .filter(|q| q[0] < 0.0 && q[1].abs() < r + 0.03)
                .all(|q| -q[0] - r > 0.1);
            if blocked_s > 2.0 && behind_clear {
                self.escape = None;
                if blocked_s > 3.0 {
                    self.replan();
                }
                return (-0.05, 0.0);
            }
            self.escape = Some(self.pose);
            let away = if side > 0.0 { -1.0 } else { 1.0 };
            return (0.0, away * 0.8f64.min(c.max_omega));
        }
        self.blocked_since = None;
        let omega = (2.0 * v * alpha.sin() / l).clamp(-c.max_omega, c.max_omega);
        (v, omega)
    }

    /// Whether the straight line from `a` to `b` keeps the footprint clear on the map.
    fn line_clear(&self, a: [f64; 2], b: [f64; 2]) -> bool {
        let Some(g) = &self.grid else { return true };
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        let n = (len / (0.5 * g.resolution)).ceil().max(1.0) as usize;
        let need = (self.plan_cfg.robot_radius_m + 0.02) as f32;
        (1..=n).all(|k| {
            let f = k as f64 / n as f64;
            let q = [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])];
            g.cell_of(q).is_none_or(|i| g.dist[i] >= need)
        })
    }

    fn give_up(&mut self, end: [f64; 2]) {
        self.counts.given_up += 1;
        self.path.clear();
        match self.mode {
            // A user's goal is not dropped: plan again (the map may have changed).
            Mode::Goal(_) => self.replan(),
            _ => {
                self.blacklist.push(end);
                let m = self.cfg.blacklist_m;
                if !self
                    .retried
                    .iter()
                    .any(|r| (r[0] - end[0]).hypot(r[1] - end[1]) < m)
                {
                    self.retry.push(end);
                }
                self.replan();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use beamflow_messages::{Header, Origin2D};

    /// A 4 × 3 m room at 5 cm with a door at x = 2 m into an unknown right half.
    fn room() -> OccupancyGrid {
        let (w, h) = (80u32, 60u32);
        let mut data = vec![0u8; (w * h) as usize];
        for y in 0..h {
            for x in 0..w {
                let border = x == 0 || y == 0 || x == w - 1 || y == h - 1;
                let wall = x == 40 && !(25..35).contains(&y);
                let i = (y * w + x) as usize;
                if border || wall {
                    data[i] = 100;
                } else if x > 40 {
                    data[i] = (-1i8) as u8;
                }
            }
        }
        OccupancyGrid {
            next_ns: None,
            header: Header::new(0, "map"),
            resolution: 0.05,
            width: w,
            height: h,
            origin: Origin2D::default(),
            data,
        }
    }

    #[test]
    fn a_doorway_given_up_when_stuck_is_tried_once_more_then_the_map_is_complete() {
        let cfg = ExplorerConfig {
            initial_pose: [0.5, 0.5, 0.0],
            ..ExplorerConfig::default()
        };
        let mut ex = Explorer::new(cfg, PlanConfig::default());
        let map = room();
        ex.on_odom(0, Pose2::new(0.0, 0.0, 0.0));
        ex.on_map(&map);
        assert_eq!(ex.mode, Mode::Frontier);
        let end = *ex.path().last().expect("a path to the door");
        assert!(end[0] > 1.3 && end[0] < 2.0, "toward the door: {end:?}");
        // Stuck on the way: the door is the only frontier, so it comes straight back.
        ex.give_up(end);
        assert_eq!((ex.counts.given_up, ex.counts.retried), (1, 1));
        assert_eq!(ex.mode, Mode::Frontier);
        assert!(!ex.path().is_empty(), "the door is tried again");
        // Stuck there again: now it is final, and two maps without a frontier end the run.
        let end = *ex.path().last().expect("end");
        ex.give_up(end);
        assert_eq!((ex.counts.given_up, ex.counts.retried), (2, 1));
        assert!(ex.path().is_empty());
        ex.on_map(&map);
        assert!(ex.done(), "{:?}", ex.mode);
    }
}
