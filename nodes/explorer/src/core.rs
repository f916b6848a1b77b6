//! The explorer's core ([`beamflow_kit::Step`]): each `odom` tick of the base's clock answered
//! with a `cmd_vel` stamped like it, and the mapper's poses and maps, the scans and goals
//! applied at ticks fixed by stamps, not by arrival.
//!
//! The base's lockstep waits for the answer to tick k before it steps; the lidar's scan, the
//! mapper's pose and the mapper's map of tick k come over other links, and could reach the
//! explorer before or after tick k + 1 does. So, as the tracker does with its targets
//! (`beamflow_kit::Scheduled`), a sample stamped k is applied at the tick after k, and in
//! lockstep tick k + 1 waits (at most `wait`) for what is owed by k:
//! - a scan, when the lidar's last one said its next goes out at or before k
//!   (`LaserScan::next_ns`);
//! - a pose, when the mapper's last one said so (`Pose2D::next_ns`, its lidar's schedule);
//! - a map, when the mapper's pose stamped k is at or after the time its last map said the
//!   next goes out with (`OccupancyGrid::next_ns`): the mapper sends a map on a scan, with
//!   that scan's pose.
//!
//! A wait that runs out gives the owing stream up (counted, one warning) until it sends again,
//! so a dead mapper costs one wait, not one a tick. A stream with no schedule (a real lidar's
//! driver, an older mapper) is applied when it comes, and never waited for. Goals (from a
//! user) are applied at the tick after they arrive.

use std::time::Duration;

use beamflow_kit::{Outbox, Scheduled, StateQueue, Step};
use beamflow_messages::{Header, LaserScan, OccupancyGrid, Odometry, Pose2D, Twist};
use beamflow_robots::base::Pose2;

use crate::Explorer;

/// An input of the explorer.
#[derive(Debug, Clone)]
pub enum ExplorerIn {
    /// A tick of the base's clock.
    Odom(Odometry),
    /// The mapper's pose estimate.
    Pose(Pose2D),
    /// The mapper's map.
    Map(OccupancyGrid),
    /// A scan (the obstacle guard).
    Scan(LaserScan),
    /// A goal from a user.
    Goal(Pose2D),
}

/// An output of the explorer.
#[derive(Debug, Clone)]
pub enum ExplorerOut {
    /// The answer to a tick.
    CmdVel(Twist),
    /// The map is complete (once): why, for the log and the launcher.
    Done(String),
}

/// Times a tick stopped waiting for a stream, by stream.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct WaitsGivenUp {
    /// The lidar's scans.
    pub scan: u64,
    /// The mapper's poses.
    pub pose: u64,
    /// The mapper's maps.
    pub map: u64,
}

/// The explorer, its scheduled inputs and the ticks not yet answered.
pub struct ExplorerCore {
    /// The explorer.
    pub explorer: Explorer,
    last_tick_ns: Option<u64>,
    scans: Scheduled<LaserScan>,
    poses: Scheduled<Pose2D>,
    maps: Scheduled<OccupancyGrid>,
    goals: Scheduled<Pose2D>,
    /// The mapper's next map goes out with its first pose at or after this.
    map_after_ns: Option<u64>,
    ticks: StateQueue<Odometry>,
    /// The map is complete: why. The tick after the last answered announces it.
    done_why: Option<String>,
    announced: bool,
}

impl ExplorerCore {
    /// A core around `explorer`; `scan_wired` when the `scan` port is wired, `wait` how long a
    /// lockstep tick waits for an owed sample (`None`: never, as in a realtime run).
    pub fn new(explorer: Explorer, scan_wired: bool, wait: Option<Duration>) -> Self {
        Self {
            explorer,
            last_tick_ns: None,
            // The lidar and the mapper publish with the clock's first tick.
            scans: if scan_wired {
                Scheduled::new()
            } else {
                Scheduled::unscheduled()
            },
            poses: Scheduled::unscheduled(),
            maps: Scheduled::unscheduled(),
            goals: Scheduled::unscheduled(),
            map_after_ns: Some(0),
            ticks: StateQueue::new(wait),
            done_why: None,
            announced: false,
        }
    }

    /// The mapper's pose is wired: the first tick's pose is owed by the tick after it.
    pub fn expect_pose(mut self) -> Self {
        self.poses = Scheduled::new();
        self
    }

    /// Times a tick stopped waiting, by stream.
    pub fn waits_given_up(&self) -> WaitsGivenUp {
        WaitsGivenUp {
            scan: self.scans.given_up(),
            pose: self.poses.given_up(),
            map: self.maps.given_up(),
        }
    }

    /// The stamp of the last tick answered.
    pub fn last_tick_ns(&self) -> Option<u64> {
        self.last_tick_ns
    }

    fn owed(&self) -> bool {
        let p = self.last_tick_ns;
        self.scans.owed(p) || self.poses.owed(p) || self.maps.owed(p)
    }

    fn answer(&mut self, o: &Odometry, out: &mut Outbox<ExplorerOut>) {
        let t = o.header.stamp_ns;
        // Done: the last tick's answer has gone out. The next tick is not answered; it
        // announces done, and the base, told, stops there. The base sends that tick only
        // after stepping on the last answer, so the announcement cannot overtake the answer
        // (they travel on different keys, by different paths): every run ends at the same
        // tick. Announced with the last answer instead, it could come first, and the base
        // would stop one tick early.
        if self.last_tick_ns != Some(t)
            && let Some(why) = &self.done_why
        {
            if !self.announced {
                self.announced = true;
                out.emit(ExplorerOut::Done(why.clone()));
            }
            return;
        }
        // A repeat of the last tick (the base offers tick 0 until answered) applies nothing.
        if self.last_tick_ns != Some(t) {
            let prev = self.last_tick_ns;
            let ex = &mut self.explorer;
            for s in self.scans.due(prev) {
                ex.on_scan(&s);
            }
            for m in self.poses.due(prev) {
                ex.on_pose(m.header.stamp_ns, Pose2::new(m.x, m.y, m.theta));
            }
            for m in self.maps.due(prev) {
                ex.on_map(&m);
            }
            for g in self.goals.due(prev) {
                tracing::info!("goal ({:.2}, {:.2}, {:.2} rad)", g.x, g.y, g.theta);
                ex.on_goal(Pose2::new(g.x, g.y, g.theta));
            }
            self.last_tick_ns = Some(t);
        }
        let (v, w) = self.explorer.on_odom(t, Pose2::new(o.x, o.y, o.theta));
        out.emit(ExplorerOut::CmdVel(Twist {
            header: Header::new(t, "base"),
            linear: [v, 0.0, 0.0],
            angular: [0.0, 0.0, w],
        }));
        if self.explorer.done() && self.done_why.is_none() {
            let c = &self.explorer.counts;
            self.done_why = Some(format!(
                "map complete after {:.1} s of simulated time: no reachable frontier left ({} places visited, {} given up)",
                t as f64 * 1e-9,
                c.reached,
                c.given_up
            ));
        }
    }

    fn drain(&mut self, now: Duration, out: &mut Outbox<ExplorerOut>) {
        loop {
            let owed = self.owed();
            let Some(o) = self.ticks.pop(now, owed, self.last_tick_ns) else {
                break;
            };
            self.answer(&o, out);
        }
    }
}

impl Step for ExplorerCore {
    type In = ExplorerIn;
    type Out = ExplorerOut;

    fn on_input(&mut self, now: Duration, input: ExplorerIn, out: &mut Outbox<ExplorerOut>) {
        let prev = self.last_tick_ns;
        match input {
            ExplorerIn::Odom(o) => self.ticks.push(o.header.stamp_ns, o),
            ExplorerIn::Scan(s) => {
                let (at, next) = (s.header.stamp_ns, s.next_ns);
                self.scans.push(s, Some(at), next, prev);
            }
            ExplorerIn::Pose(m) => {
                let (at, next) = (m.header.stamp_ns, m.next_ns);
                // The map goes with the first pose at or after its time: owed from this one.
                if self.map_after_ns.is_some_and(|a| at >= a) {
                    self.maps.expect(at);
                }
                self.poses.push(m, Some(at), next, prev);
            }
            ExplorerIn::Map(m) => {
                let at = m.header.stamp_ns;
                self.map_after_ns = m.next_ns;
                self.maps.push(m, Some(at), None, prev);
            }
            ExplorerIn::Goal(g) => self.goals.push(g, None, None, prev),
        }
        self.drain(now, out);
    }

    fn next_timer(&self) -> Option<Duration> {
        self.ticks.timer()
    }

    /// The wait ran out: the streams still owing are given up, and the ticks go on without.
    fn on_timer(&mut self, now: Duration, out: &mut Outbox<ExplorerOut>) {
        let prev = self.last_tick_ns;
        self.scans
            .give_up_if_owed(prev, "no scan by the lidar's schedule: going on without");
        self.poses.give_up_if_owed(
            prev,
            "no pose by the mapper's schedule: going on with the last",
        );
        self.maps.give_up_if_owed(
            prev,
            "no map by the mapper's schedule: going on with the last",
        );
        self.ticks.expire();
        self.drain(now, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ExplorerConfig;
    use crate::plan::PlanConfig;
    use beamflow_kit::Harness;

    const MS: u64 = 1_000_000;

    fn core(wait: Option<Duration>) -> Harness<ExplorerCore> {
        let ex = Explorer::new(ExplorerConfig::default(), PlanConfig::default());
        Harness::new(ExplorerCore::new(ex, true, wait).expect_pose())
    }

    fn lockstep() -> Harness<ExplorerCore> {
        core(Some(Duration::from_millis(100)))
    }

    fn tick(t: u64) -> ExplorerIn {
        ExplorerIn::Odom(Odometry {
            header: Header::new(t * MS, "odom"),
            ..Default::default()
        })
    }

    fn scan(t: u64) -> ExplorerIn {
        ExplorerIn::Scan(LaserScan {
            header: Header::new(t * MS, "laser"),
            next_ns: Some((t + 200) * MS),
            ..Default::default()
        })
    }

    fn pose(t: u64, x: f64) -> ExplorerIn {
        ExplorerIn::Pose(Pose2D {
            header: Header::new(t * MS, "map"),
            x,
            next_ns: Some((t + 200) * MS),
            ..Default::default()
        })
    }

    fn map(t: u64) -> ExplorerIn {
        ExplorerIn::Map(OccupancyGrid {
            header: Header::new(t * MS, "map"),
            resolution: 0.05,
            width: 10,
            height: 10,
            data: vec![0; 100],
            next_ns: Some((t + 1000) * MS),
            ..Default::default()
        })
    }

    fn answers(out: &[ExplorerOut]) -> Vec<u64> {
        out.iter()
            .filter_map(|o| match o {
                ExplorerOut::CmdVel(c) => Some(c.header.stamp_ns / MS),
                ExplorerOut::Done(_) => None,
            })
            .collect()
    }

    #[test]
    fn a_tick_waits_for_the_scan_pose_and_map_of_the_tick_before_in_any_order_of_arrival() {
        let mut h = lockstep();
        assert_eq!(
            answers(&h.input(tick(0))),
            [0],
            "nothing is owed before tick 0"
        );
        // The base offers tick 0 again until it has the answer: answered again, at once.
        assert_eq!(answers(&h.input(tick(0))), [0]);
        // The lidar and the mapper publish with tick 0: tick 20 waits for all three.
        assert!(h.input(tick(20)).is_empty());
        assert!(
            h.input(pose(0, 0.5)).is_empty(),
            "the pose came: the map is owed with it"
        );
        assert!(h.input(scan(0)).is_empty());
        assert_eq!(answers(&h.input(map(0))), [20]);
        // Applied at tick 20: the mapper's x, carried by odometry (at rest at 0).
        assert!((h.core.explorer.pose.x - 0.5).abs() < 1e-12);
        // The next scan and pose go out at 200 ms, the next map at 1 s: until the tick after
        // 200 ms nothing waits, and a pose of 200 ms needs no map.
        for t in (40..=200).step_by(20) {
            assert_eq!(answers(&h.input(tick(t))), [t]);
        }
        assert!(h.input(tick(220)).is_empty());
        h.input(scan(200));
        assert_eq!(answers(&h.input(pose(200, 0.6))), [220]);
        assert_eq!(h.core.waits_given_up(), WaitsGivenUp::default());
    }

    #[test]
    fn a_sample_that_came_early_is_still_applied_at_the_tick_after_its_stamp() {
        let mut a = lockstep();
        let mut b = lockstep();
        for h in [&mut a, &mut b] {
            h.input(tick(0));
        }
        // a: the mapper's pose of tick 0 reaches the explorer before tick 0 is answered... b:
        // after tick 20 came. Both apply it at tick 20, not before.
        a.input(pose(0, 0.5));
        a.input(scan(0));
        a.input(map(0));
        assert!(
            (a.core.explorer.pose.x - 0.0).abs() < 1e-12,
            "not yet applied"
        );
        assert_eq!(answers(&a.input(tick(20))), [20]);
        assert!(b.input(tick(20)).is_empty());
        b.input(map(0));
        b.input(scan(0));
        assert_eq!(answers(&b.input(pose(0, 0.5))), [20]);
        assert_eq!(a.core.explorer.pose, b.core.explorer.pose);
    }

    #[test]
    fn a_silent_mapper_costs_one_counted_wait_then_ticks_go_on_until_it_is_back() {
        let mut h = lockstep();
        h.input(tick(0));
        h.input(scan(0));
        assert!(h.input(tick(20)).is_empty());
        assert!(
            h.advance(Duration::from_millis(99)).is_empty(),
            "not before the wait"
        );
        assert_eq!(answers(&h.advance(Duration::from_millis(1))), [20]);
        assert_eq!(
            h.core.waits_given_up(),
            WaitsGivenUp {
                scan: 0,
                pose: 1,
                map: 0
            }
        );
        // Given up: later ticks do not wait for the pose (the scans still keep theirs).
        for t in (40..=200).step_by(20) {
            assert_eq!(answers(&h.input(tick(t))), [t]);
        }
        // Back: its schedule is kept again, and its map is owed with it.
        h.input(scan(200));
        h.input(pose(200, 0.7));
        assert!(h.input(tick(220)).is_empty(), "the map with the pose");
        assert_eq!(answers(&h.input(map(200))), [220]);
    }

    #[test]
    fn in_realtime_no_tick_waits_and_a_late_sample_is_applied_at_the_next_tick() {
        let mut h = core(None);
        assert_eq!(answers(&h.input(tick(0))), [0]);
        assert_eq!(answers(&h.input(tick(20))), [20]);
        h.input(pose(0, 0.5));
        assert_eq!(answers(&h.input(tick(40))), [40]);
        assert!((h.core.explorer.pose.x - 0.5).abs() < 1e-12);
        assert_eq!(h.core.next_timer(), None);
    }

    /// Done is announced by the tick after the last answered, never with the last answer:
    /// the base steps to that tick only on the answer, so the announcement cannot pass it.
    #[test]
    fn done_is_announced_by_the_tick_after_the_last_answer_and_that_tick_is_not_answered() {
        let mut h = core(None);
        assert_eq!(answers(&h.input(tick(0))), [0]);
        h.core.explorer.mode = crate::Mode::Done;
        let last = h.input(tick(20));
        assert_eq!(answers(&last), [20], "the last tick is answered");
        assert!(!last.iter().any(|o| matches!(o, ExplorerOut::Done(_))));
        // A repeat of the last tick is answered again, and still announces nothing.
        let again = h.input(tick(20));
        assert_eq!(answers(&again), [20]);
        assert!(!again.iter().any(|o| matches!(o, ExplorerOut::Done(_))));
        let next = h.input(tick(40));
        assert!(answers(&next).is_empty(), "no answer after the last");
        let dones = next
            .iter()
            .filter(|o| matches!(o, ExplorerOut::Done(w) if w.contains("after 0.0 s")))
            .count();
        assert_eq!(dones, 1, "{next:?}");
        assert!(h.input(tick(60)).is_empty(), "announced once");
    }
}
