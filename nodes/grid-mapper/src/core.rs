//! The mapper's core ([`beamflow_kit::Step`]): scans paired with the odometry at their
//! stamps, mapped in stamp order, and the map's schedule.
//!
//! - A scan waits for the odometry that covers its stamp (interpolated), at most `odom_wait`
//!   of kit-clock time; then it is mapped with the newest odometry there is, and counted.
//!   Without an odometry input the increment is taken as zero.
//! - A scan stamped at or before one already mapped (out of order, or offered again) is
//!   dropped, and counted.
//! - The map goes out with the first scan, then with the first scan `map_period` of simulated
//!   time after the last map, and once more when the node stops. Each map says when the next
//!   goes out (`next_ns`) and each pose when the next pose does (the scan's `next_ns`), and a
//!   map goes out before the pose of its scan: a lockstep reader (the explorer) can tell what
//!   it is owed. (Maps were skipped while the map did not change; a reader could not tell a
//!   skipped map from a late one.)

use std::collections::VecDeque;
use std::time::Duration;

use beamflow_kit::{Outbox, Step};
use beamflow_messages::{
    GraphClosure, Header, LaserScan, OccupancyGrid, Odometry, Pose2D, PoseGraph,
};
use beamflow_robots::base::{Pose2, tum_line, wrap};
use beamflow_slam::{LogOddsGrid, Mapper, Slam, grid_message_of, scan_in};

/// An input of the mapper.
#[derive(Debug, Clone)]
pub enum MapperIn {
    /// A lidar scan.
    Scan(LaserScan),
    /// Wheel odometry.
    Odom(Odometry),
}

/// An output of the mapper.
#[derive(Debug, Clone)]
pub enum MapperOut {
    /// The estimated base pose of a scan, frame `map`.
    Pose(Pose2D),
    /// The map.
    Map(OccupancyGrid),
    /// A line of the estimated trajectory's TUM file.
    Tum(String),
    /// The pose graph, after each optimisation (with loop closure only).
    Graph(PoseGraph),
    /// To keep for a restart: the scan's pose (frame `map`) and its odometry.
    Keep {
        /// The pose, x, y (m), θ (rad).
        pose: [f64; 3],
        /// The odometry it was seen at.
        odom: [f64; 3],
    },
}

/// Counters of the pairing.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct PairingCounts {
    /// Scans mapped with the newest odometry after waiting `odom_wait` for theirs.
    pub scans_without_odometry: u64,
    /// Scans dropped for a stamp at or before one already mapped.
    pub scans_out_of_order: u64,
    /// Maps sent.
    pub maps: u64,
}

/// What maps: the front end alone, or the SLAM that closes its loops.
#[derive(Debug)]
pub enum Engine {
    /// Scan-to-map matching, never revisiting the past ([`Mapper`]).
    Scan(Box<Mapper>),
    /// The mapper as a front end on submaps, a pose graph and loop closures ([`Slam`]).
    Graph(Box<Slam>),
}

impl Engine {
    /// One scan with the odometry pose at its stamp: the base's pose in `map`, and whether
    /// the graph was optimised after it.
    pub fn on_scan(&mut self, scan: &LaserScan, odom: Pose2) -> (Pose2, bool) {
        match self {
            Engine::Scan(m) => (m.on_scan(&scan_in(scan), odom).pose, false),
            Engine::Graph(s) => {
                let o = s.on_scan(&scan_in(scan), odom, scan.header.stamp_ns);
                (o.pose, o.optimized)
            }
        }
    }

    /// The pose graph as a message at `stamp_ns` (`None` without loop closure).
    pub fn graph(&self, stamp_ns: u64) -> Option<PoseGraph> {
        let Engine::Graph(s) = self else {
            return None;
        };
        let poses = &s.graph().poses;
        Some(PoseGraph {
            header: Header::new(stamp_ns, "map"),
            x: poses.iter().map(|p| p.x).collect(),
            y: poses.iter().map(|p| p.y).collect(),
            theta: poses.iter().map(|p| p.theta).collect(),
            closures: s
                .closures()
                .iter()
                .map(|c| GraphClosure {
                    from: c.from as u32,
                    to: c.to as u32,
                    score: c.score,
                    outlier: c.outlier,
                    heading_only: c.heading_only,
                })
                .collect(),
        })
    }

    /// The map as it stands (the graph's submaps laid in at their optimised places).
    pub fn grid(&self) -> std::borrow::Cow<'_, LogOddsGrid> {
        match self {
            Engine::Scan(m) => std::borrow::Cow::Borrowed(m.map()),
            Engine::Graph(s) => std::borrow::Cow::Owned(s.map()),
        }
    }

    /// Scans seen.
    pub fn scans(&self) -> u64 {
        match self {
            Engine::Scan(m) => m.counts.scans,
            Engine::Graph(s) => s.counts.scans,
        }
    }
}

/// The mapper, its odometry buffer and its schedule.
pub struct MapperCore {
    /// What maps.
    pub engine: Engine,
    has_odom: bool,
    odom_wait: Duration,
    map_period_ns: u64,
    odom: OdomBuffer,
    pending: VecDeque<(LaserScan, Duration)>,
    last_map_ns: Option<u64>,
    last_stamp: Option<u64>,
    /// Known cells of the first map sent.
    pub first_map_known_cells: Option<usize>,
    /// Counters.
    pub counts: PairingCounts,
}

/// Cells of the map that are known (free or occupied).
pub fn known_cells(grid: &LogOddsGrid) -> usize {
    grid.cells.iter().filter(|c| !c.is_nan()).count()
}

impl MapperCore {
    /// A core around `engine`; `has_odom` when the odometry input is wired.
    pub fn new(engine: Engine, has_odom: bool, odom_wait: Duration, map_period: Duration) -> Self {
        Self {
            engine,
            has_odom,
            odom_wait,
            map_period_ns: map_period.as_nanos().min(u128::from(u64::MAX)) as u64,
            odom: OdomBuffer::default(),
            pending: VecDeque::new(),
            last_map_ns: None,
            last_stamp: None,
            first_map_known_cells: None,
            counts: PairingCounts::default(),
        }
    }

    /// The stamp of the last scan mapped.
    pub fn last_stamp(&self) -> Option<u64> {
        self.last_stamp
    }

    /// Maps every pending scan whose odometry is in (or has waited long enough).
    fn drain(&mut self, now: Duration, out: &mut Outbox<MapperOut>) {
        while let Some((scan, since)) = self.pending.front() {
            let t = scan.header.stamp_ns;
            let o = if !self.has_odom {
                Pose2::default()
            } else {
                match self.odom.at(t) {
                    Some(o) => o,
                    None if now >= *since + self.odom_wait => {
                        self.counts.scans_without_odometry += 1;
                        self.odom.latest().unwrap_or_default()
                    }
                    None => break,
                }
            };
            let Some((scan, _)) = self.pending.pop_front() else {
                break;
            };
            if let Some(last) = self.last_stamp.filter(|&last| t <= last) {
                self.counts.scans_out_of_order += 1;
                tracing::debug!("scan at {t} ns dropped: not after {last} ns");
                continue;
            }
            self.map_scan(&scan, o, out);
        }
    }

    fn map_scan(&mut self, scan: &LaserScan, odom: Pose2, out: &mut Outbox<MapperOut>) {
        let t = scan.header.stamp_ns;
        self.last_stamp = Some(t);
        let (pose, optimized) = self.engine.on_scan(scan, odom);
        self.odom.trim(t);
        if optimized && let Some(g) = self.engine.graph(t) {
            out.emit(MapperOut::Graph(g));
        }
        // The map before the pose it goes with: a reader that has the pose expects the map.
        if self.last_map_ns.is_none_or(|m| t >= m + self.map_period_ns) {
            if self.last_map_ns.is_none() {
                self.first_map_known_cells = Some(known_cells(&self.engine.grid()));
            }
            let next = t + self.map_period_ns;
            self.send_map(t, Some(next), out);
        }
        out.emit(MapperOut::Pose(Pose2D {
            // The next pose goes out with the lidar's next scan.
            next_ns: scan.next_ns,
            header: Header::new(t, "map"),
            x: pose.x,
            y: pose.y,
            theta: pose.theta,
        }));
        out.emit(MapperOut::Keep {
            pose: pose.to_array(),
            odom: odom.to_array(),
        });
        // The graph's trajectory is written once optimised, at the end (`Slam::trajectory`).
        if matches!(self.engine, Engine::Scan(_)) {
            out.emit(MapperOut::Tum(tum_line(t as f64 * 1e-9, &pose)));
        }
    }

    fn send_map(&mut self, t: u64, next_ns: Option<u64>, out: &mut Outbox<MapperOut>) {
        let mut map = grid_message_of(&self.engine.grid(), t);
        map.next_ns = next_ns;
        out.emit(MapperOut::Map(map));
        self.counts.maps += 1;
        self.last_map_ns = Some(t);
    }
}

impl Step for MapperCore {
    type In = MapperIn;
    type Out = MapperOut;

    fn on_input(&mut self, now: Duration, input: MapperIn, out: &mut Outbox<MapperOut>) {
        match input {
            MapperIn::Scan(s) => self.pending.push_back((s, now)),
            MapperIn::Odom(o) => self
                .odom
                .push(o.header.stamp_ns, Pose2::new(o.x, o.y, o.theta)),
        }
        self.drain(now, out);
    }

    fn next_timer(&self) -> Option<Duration> {
        self.pending
            .front()
            .map(|(_, since)| *since + self.odom_wait)
    }

    fn on_timer(&mut self, now: Duration, out: &mut Outbox<MapperOut>) {
        self.drain(now, out);
    }

    /// The final map: every mapped scan went through it.
    fn stop(&mut self, _now: Duration, out: &mut Outbox<MapperOut>) {
        if let Engine::Graph(s) = &mut self.engine {
            s.finish();
        }
        if let Some(t) = self.last_stamp {
            if let Some(g) = self.engine.graph(t) {
                out.emit(MapperOut::Graph(g));
            }
            self.send_map(t, None, out);
        }
    }
}

/// Odometry poses by stamp, for pairing each scan with the odometry at its time.
#[derive(Debug, Default)]
pub struct OdomBuffer {
    samples: VecDeque<(u64, Pose2)>,
}

impl OdomBuffer {
    /// Adds a sample (out-of-order ones are dropped).
    pub fn push(&mut self, stamp_ns: u64, pose: Pose2) {
        if self.samples.back().is_some_and(|(t, _)| *t >= stamp_ns) {
            return;
        }
        self.samples.push_back((stamp_ns, pose));
        while self.samples.len() > 4096 {
            self.samples.pop_front();
        }
    }

    /// The pose at `t` if the buffer covers it (linear interpolation; yaw along the short way).
    pub fn at(&self, t: u64) -> Option<Pose2> {
        let last = self.samples.back()?;
        if last.0 < t {
            return None;
        }
        let i = self.samples.partition_point(|(s, _)| *s < t);
        let (t1, p1) = self.samples[i];
        if t1 == t || i == 0 {
            return Some(p1);
        }
        let (t0, p0) = self.samples[i - 1];
        let f = (t - t0) as f64 / (t1 - t0) as f64;
        Some(Pose2::new(
            p0.x + f * (p1.x - p0.x),
            p0.y + f * (p1.y - p0.y),
            wrap(p0.theta + f * wrap(p1.theta - p0.theta)),
        ))
    }

    /// The newest pose.
    pub fn latest(&self) -> Option<Pose2> {
        self.samples.back().map(|s| s.1)
    }

    /// Drops samples older than `t` except the one just before it.
    pub fn trim(&mut self, t: u64) {
        while self.samples.len() > 2 && self.samples[1].0 < t {
            self.samples.pop_front();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use beamflow_kit::Harness;
    use beamflow_slam::MapperConfig;

    const MS: Duration = Duration::from_millis(1);
    const S: u64 = 1_000_000_000;

    fn core(has_odom: bool) -> Harness<MapperCore> {
        let mapper = Mapper::new(MapperConfig::default(), Pose2::default());
        Harness::new(MapperCore::new(
            Engine::Scan(Box::new(mapper)),
            has_odom,
            500 * MS,
            Duration::from_secs(1),
        ))
    }

    /// A scan in a round room of radius 2 m around the origin, seen from `x` along the x axis.
    fn scan(t_ns: u64, x: f64) -> MapperIn {
        let n = 360;
        let inc = std::f64::consts::TAU / n as f64;
        let ranges = (0..n)
            .map(|i| {
                // Distance from (x, 0) along angle a to the circle of radius 2.
                let a = i as f64 * inc;
                let b = x * a.cos();
                (-b + (b * b - (x * x - 4.0)).sqrt()) as f32
            })
            .collect();
        MapperIn::Scan(LaserScan {
            next_ns: None,
            header: Header::new(t_ns, "laser"),
            angle_min: 0.0,
            angle_increment: inc,
            time_increment: 0.0,
            scan_time: 0.2,
            range_min: 0.12,
            range_max: 3.5,
            ranges,
            intensities: Vec::new(),
        })
    }

    fn odom(t_ns: u64, x: f64) -> MapperIn {
        MapperIn::Odom(Odometry {
            header: Header::new(t_ns, "odom"),
            x,
            ..Default::default()
        })
    }

    fn poses(out: &[MapperOut]) -> Vec<(u64, f64)> {
        out.iter()
            .filter_map(|o| match o {
                MapperOut::Pose(p) => Some((p.header.stamp_ns / 1_000_000, p.x)),
                _ => None,
            })
            .collect()
    }

    fn maps(out: &[MapperOut]) -> usize {
        out.iter()
            .filter(|o| matches!(o, MapperOut::Map(_)))
            .count()
    }

    #[test]
    fn with_loop_closure_the_graph_goes_out_after_an_optimisation_and_at_the_end() {
        use beamflow_messages::Message;
        let slam = Slam::new(beamflow_slam::SlamConfig::default(), Pose2::default());
        let mut h = Harness::new(MapperCore::new(
            Engine::Graph(Box::new(slam)),
            true,
            500 * MS,
            Duration::from_secs(1),
        ));
        let graphs = |out: &[MapperOut]| -> Vec<PoseGraph> {
            out.iter()
                .filter_map(|o| match o {
                    MapperOut::Graph(g) => Some(g.clone()),
                    _ => None,
                })
                .collect()
        };
        // 1.35 m across the round room: a node per scan, no closure, so no optimisation.
        for k in 0..10u64 {
            let (t, x) = (k * S / 5, k as f64 * 0.15);
            h.input(odom(t, x));
            assert!(graphs(&h.input(scan(t, x))).is_empty(), "scan {k}");
        }
        let Engine::Graph(s) = &mut h.core.engine else {
            unreachable!()
        };
        let n = s.graph().poses.len();
        assert!(n >= 5, "{n} nodes");
        // A closure (a wrong one: 0.3 m off), then the end: the last optimisation's graph.
        s.inject_closure(0, n - 1, Pose2::new(0.3, 0.0, 0.0));
        let out = h.stop();
        let g = graphs(&out);
        assert_eq!(g.len(), 1, "one graph at the end");
        let g = &g[0];
        g.check().expect("a valid message");
        assert_eq!((g.x.len(), g.header.stamp_ns), (n, 9 * S / 5));
        assert_eq!(g.closures.len(), 1);
        let c = &g.closures[0];
        assert_eq!((c.from, c.to), (0, n as u32 - 1));
        let Engine::Graph(s) = &h.core.engine else {
            unreachable!()
        };
        for (i, p) in s.graph().poses.iter().enumerate() {
            assert_eq!(
                [g.x[i], g.y[i], g.theta[i]],
                [p.x, p.y, p.theta],
                "node {i}"
            );
        }
        assert_eq!(c.outlier, s.closures()[0].outlier);
        let at = |f: fn(&MapperOut) -> bool| out.iter().position(f).expect("in the output");
        assert!(
            at(|o| matches!(o, MapperOut::Graph(_))) < at(|o| matches!(o, MapperOut::Map(_))),
            "the graph before the final map"
        );
    }

    #[test]
    fn a_scan_waits_for_the_odometry_that_covers_it_and_gets_it_interpolated() {
        let mut h = core(true);
        assert!(h.input(odom(0, 0.0)).is_empty());
        let first = h.input(scan(0, 0.0));
        assert_eq!(poses(&first), [(0, 0.0)]);
        assert_eq!(maps(&first), 1, "the first scan sends the map");
        assert!(
            h.input(scan(S / 10, 0.05)).is_empty(),
            "odometry at 0.1 s not in yet"
        );
        let out = h.input(odom(S / 5, 0.1));
        // Odometry from 0 to 0.1 m over 0.2 s: 0.05 m at the scan's 0.1 s.
        assert_eq!(poses(&out).len(), 1);
        assert!((poses(&out)[0].1 - 0.05).abs() < 0.01, "{:?}", poses(&out));
        assert_eq!(h.core.counts.scans_without_odometry, 0);
    }

    #[test]
    fn a_scan_whose_odometry_never_comes_is_mapped_after_the_wait_and_counted() {
        let mut h = core(true);
        h.input(odom(0, 0.0));
        h.input(scan(S, 0.0));
        assert!(h.advance(499 * MS).is_empty());
        let out = h.advance(MS);
        assert_eq!(poses(&out).len(), 1);
        assert_eq!(h.core.counts.scans_without_odometry, 1);
        assert_eq!(h.core.next_timer(), None);
    }

    #[test]
    fn scans_out_of_order_or_repeated_are_dropped_and_counted() {
        let mut h = core(false);
        assert_eq!(poses(&h.input(scan(2 * S, 0.0))).len(), 1);
        assert!(
            poses(&h.input(scan(2 * S, 0.0))).is_empty(),
            "the same scan again"
        );
        assert!(poses(&h.input(scan(S, 0.0))).is_empty(), "an older one");
        assert_eq!(poses(&h.input(scan(3 * S, 0.0))).len(), 1);
        assert_eq!(h.core.counts.scans_out_of_order, 2);
    }

    #[test]
    fn the_map_goes_out_every_period_before_its_pose_and_each_says_when_the_next_goes() {
        let mut h = core(true);
        let mut sent = Vec::new();
        // Standing still for 3 s, then driving 0.1 m/s for 2 s, at 5 Hz with the lidar's
        // schedule: a map each second whether it changed or not (a reader cannot tell a
        // skipped map from a late one), always before the pose of its scan.
        for k in 0..25u64 {
            let (t, x) = (k * S / 5, k.saturating_sub(15) as f64 * 0.02);
            h.input(odom(t, x));
            let MapperIn::Scan(mut sc) = scan(t, x) else {
                unreachable!()
            };
            sc.next_ns = Some(t + S / 5);
            let out = h.input(MapperIn::Scan(sc));
            let pose = out
                .iter()
                .position(|o| matches!(o, MapperOut::Pose(_)))
                .expect("a pose per scan");
            match &out[pose] {
                MapperOut::Pose(p) => assert_eq!(p.next_ns, Some(t + S / 5), "the lidar's next"),
                _ => unreachable!(),
            }
            for (i, o) in out.iter().enumerate() {
                if let MapperOut::Map(m) = o {
                    assert!(i < pose, "the map goes out before its pose");
                    assert_eq!(m.next_ns, Some(t + S));
                    sent.push(t / 1_000_000);
                }
            }
        }
        assert_eq!(sent, [0, 1_000, 2_000, 3_000, 4_000]);
        // Stopping sends the last map, stamped at the last scan, with no next.
        let last = h.stop();
        assert_eq!(maps(&last), 1);
        assert_eq!(h.core.last_stamp(), Some(24 * S / 5));
    }
}
