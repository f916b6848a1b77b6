//! The replay's core ([`Step`]): which record of the log goes out when, and, in lockstep, what
//! each scan waits for. No network and no wall clock: the kit passes the time in.
//!
//! - **Paced** (`speed` > 0): record k goes out at `start + settle + (t_k − t_0) / speed`.
//! - **Lockstep** (`speed: 0` and `pose` wired): each scan waits for the mapper's pose stamped
//!   at or after it, then the next goes out at once. The first scan is offered again every
//!   100 ms until it is answered (the mapper may still be starting), for up to
//!   `startup_timeout`; a later scan unanswered within `answer_timeout` is counted and the
//!   replay goes on.
//! - **Burst** (`speed: 0`, `pose` not wired): every record at once.
//!
//! Stamps are the log's (`read_log` chose the better clock), in ns from the first record,
//! strictly increasing even where two records round to one ns. At the end of the log the core
//! says so ([`ReplayOut::Done`]) and goes quiet; the node stops when the launcher ends the run.

use std::time::Duration;

use beamflow_kit::{Offer, OfferDue, Outbox, Step};
use beamflow_messages::{Header, LaserScan, Odometry, Pose2D};
use beamflow_robots::base::{Pose2, tum_line};
use beamflow_slam::carmen::{Log, odom_at, scan_of};
use beamflow_slam::noise::Drift;

use crate::OdometrySource;

/// How long the subscribers get to appear before the first sample.
pub const SETTLE: Duration = Duration::from_millis(300);
/// How often the first scan is offered again until it is answered, in lockstep.
pub const REOFFER: Duration = Duration::from_millis(100);

/// When records go out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pacing {
    /// `speed` × recorded time.
    Paced { speed: f64 },
    /// Each scan waits for its answer: the first up to `startup`, the others up to `answer`.
    Lockstep { startup: Duration, answer: Duration },
    /// Everything at once.
    Burst,
}

/// What the core hears: the mapper's pose (lockstep's answer).
#[derive(Debug, Clone)]
pub enum ReplayIn {
    /// A pose from the mapper.
    Pose(Pose2D),
}

/// What the core sends.
#[derive(Debug, Clone)]
pub enum ReplayOut {
    /// A scan's odometry (before the scan: a mapper pairs the scan with it).
    Odom(Odometry),
    /// A scan.
    Scan(LaserScan),
    /// The TUM line of the laser line's own pose (the reference, `reference_path`).
    Reference(String),
    /// The log is over: why, for the launcher.
    Done(String),
}

/// The scan a lockstep replay waits on.
#[derive(Debug, Clone)]
struct Waiting {
    stamp_ns: u64,
    deadline: Duration,
    /// The first scan's offer, with what it offers.
    offer: Option<(Offer, Odometry, LaserScan)>,
}

/// The replay's state.
#[derive(Debug)]
pub struct ReplayCore {
    log: Log,
    source: OdometrySource,
    range_max_m: f64,
    drift: Option<Drift>,
    pacing: Pacing,
    /// The first record's due time (set by `start`).
    start: Option<Duration>,
    next: usize,
    last_stamp_ns: Option<u64>,
    waiting: Option<Waiting>,
    done: bool,
    /// Scans sent.
    pub sent: usize,
    /// Lockstep scans that got no answer in time.
    pub unanswered: usize,
    /// Scans the mapper's pose answered (each pose with a stamp after the last answered), in
    /// every pacing: paced, a scan lost on the way or never mapped has no answer.
    pub answered: usize,
    last_answer_ns: Option<u64>,
}

impl ReplayCore {
    /// A replay of `log`; each scan's odometry from `source` (drifted by `drift`), readings
    /// at or beyond `range_max_m` no return (where the line says no maximum of its own).
    pub fn new(
        log: Log,
        source: OdometrySource,
        range_max_m: f64,
        drift: Option<Drift>,
        pacing: Pacing,
    ) -> Self {
        Self {
            log,
            source,
            range_max_m,
            drift,
            pacing,
            start: None,
            next: 0,
            last_stamp_ns: None,
            waiting: None,
            done: false,
            sent: 0,
            unanswered: 0,
            answered: 0,
            last_answer_ns: None,
        }
    }

    /// The log replayed.
    pub fn log(&self) -> &Log {
        &self.log
    }

    /// What the replay says at its end.
    pub fn message(&self) -> String {
        format!(
            "replayed {} of {} scans ({} unanswered)",
            self.sent,
            self.log.scans.len(),
            self.unanswered
        )
    }

    /// When record `k` is due (paced).
    fn due(&self, k: usize, speed: f64) -> Option<Duration> {
        let (start, first) = (self.start?, self.log.scans.first()?);
        let r = self.log.scans.get(k)?;
        Some(start + Duration::from_secs_f64((r.t - first.t).max(0.0) / speed))
    }

    /// Sends the next record (its odometry, scan and reference line); in lockstep, waits on it.
    fn send_next(&mut self, now: Duration, out: &mut Outbox<ReplayOut>) {
        let (Some(r), Some(first)) = (self.log.scans.get(self.next), self.log.scans.first()) else {
            return;
        };
        // Strictly increasing in ns too (stamps a few ns apart in f64 could round together).
        let stamp_ns = (((r.t - first.t).max(0.0) * 1e9).round() as u64)
            .max(self.last_stamp_ns.map_or(0, |l| l + 1));
        self.last_stamp_ns = Some(stamp_ns);
        let o = match self.source {
            OdometrySource::Laser => r.odom,
            OdometrySource::Odom => odom_at(&self.log.odoms, r.t).unwrap_or(r.odom),
        };
        let o = match self.drift.as_mut() {
            Some(d) => d.next(Pose2::from_array(o)).to_array(),
            None => o,
        };
        let odom = Odometry {
            header: Header::new(stamp_ns, "odom"),
            x: o[0],
            y: o[1],
            theta: o[2],
            v: 0.0,
            omega: 0.0,
        };
        let scan = scan_of(r, stamp_ns, self.range_max_m);
        out.emit(ReplayOut::Reference(tum_line(
            stamp_ns as f64 * 1e-9,
            &Pose2::from_array(r.odom),
        )));
        if let Pacing::Lockstep { startup, answer } = self.pacing {
            let first = self.sent == 0;
            self.waiting = Some(Waiting {
                stamp_ns,
                deadline: now + if first { startup } else { answer },
                offer: first.then(|| {
                    let mut offer = Offer::new(now, REOFFER, startup);
                    // This call is the first offer.
                    offer.due(now);
                    (offer, odom.clone(), scan.clone())
                }),
            });
        }
        out.emit(ReplayOut::Odom(odom));
        out.emit(ReplayOut::Scan(scan));
        self.sent += 1;
        self.next += 1;
    }

    /// After a send or an answer: at the end of the log, says so once.
    fn end_if_over(&mut self, out: &mut Outbox<ReplayOut>) {
        if !self.done && self.next >= self.log.scans.len() && self.waiting.is_none() {
            self.done = true;
            out.emit(ReplayOut::Done(self.message()));
        }
    }
}

impl Step for ReplayCore {
    type In = ReplayIn;
    type Out = ReplayOut;

    fn start(&mut self, now: Duration, _out: &mut Outbox<ReplayOut>) {
        self.start = Some(now + SETTLE);
    }

    fn on_input(&mut self, now: Duration, input: ReplayIn, out: &mut Outbox<ReplayOut>) {
        let ReplayIn::Pose(p) = input;
        let t = p.header.stamp_ns;
        if self.last_answer_ns.is_none_or(|last| t > last)
            && self.last_stamp_ns.is_some_and(|sent| t <= sent)
        {
            self.answered += 1;
            self.last_answer_ns = Some(t);
        }
        if self
            .waiting
            .as_ref()
            .is_some_and(|w| p.header.stamp_ns >= w.stamp_ns)
        {
            self.waiting = None;
            self.send_next(now, out);
            self.end_if_over(out);
        }
    }

    fn next_timer(&self) -> Option<Duration> {
        if self.done {
            return None;
        }
        let start = self.start?;
        match self.pacing {
            Pacing::Paced { speed } => self.due(self.next, speed).or(Some(start)),
            Pacing::Burst => Some(start),
            Pacing::Lockstep { .. } => match &self.waiting {
                Some(w) => Some(match &w.offer {
                    Some((offer, ..)) => offer.next_timer().unwrap_or(w.deadline),
                    None => w.deadline,
                }),
                None => Some(start),
            },
        }
    }

    fn on_timer(&mut self, now: Duration, out: &mut Outbox<ReplayOut>) {
        if self.done || self.start.is_none_or(|s| now < s) {
            return;
        }
        match self.pacing {
            Pacing::Paced { speed } => {
                while self.due(self.next, speed).is_some_and(|t| t <= now) {
                    self.send_next(now, out);
                }
            }
            Pacing::Burst => {
                while self.next < self.log.scans.len() {
                    self.send_next(now, out);
                }
            }
            Pacing::Lockstep { .. } => match self.waiting.as_mut() {
                None => self.send_next(now, out),
                Some(w) => {
                    let given_up = match w.offer.as_mut() {
                        Some((offer, odom, scan)) => match offer.due(now) {
                            OfferDue::Send => {
                                out.emit(ReplayOut::Odom(odom.clone()));
                                out.emit(ReplayOut::Scan(scan.clone()));
                                false
                            }
                            OfferDue::Wait => false,
                            OfferDue::GiveUp => true,
                        },
                        None => now >= w.deadline,
                    };
                    if given_up {
                        self.unanswered += 1;
                        self.waiting = None;
                        self.send_next(now, out);
                    }
                }
            },
        }
        self.end_if_over(out);
    }
}

#[cfg(test)]
mod tests;
