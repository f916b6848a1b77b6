//! The base's tick as the node's core ([`beamflow_kit::Step`]): commands in; odometry, truth,
//! the clock and trajectory lines out.
//!
//! - Lockstep (`cmd_vel` wired): tick k goes out, and the command stamped at or after tick
//!   k's time steps the base to tick k+1. Tick 0 is offered every 100 ms until answered
//!   (none within the start-up limit fails the node); an answer that does not come within
//!   `answer_timeout` is a missed tick, stepped with the last command.
//! - Paced (`realtime`, or nothing wired to `cmd_vel`): a tick every `period` of kit-clock
//!   time; the newest command is used.
//! - Either way a command older than `cmd_timeout` of simulated time is dropped and the base
//!   brakes (the OpenCR firmware's `CONTROL_MOTOR_TIMEOUT`, see the crate doc). The tick at the
//!   run's end (`--for`) is the last.

use std::time::Duration;

use beamflow_kit::{Offer, OfferDue, Outbox, Step};
use beamflow_messages::{Header, Odometry, Pose2D, Twist};
use beamflow_robots::base::{BaseSim, Pose2, tum_line};
use beamflow_robots::world::World;

/// How often tick 0 is offered until answered (lockstep).
pub const OFFER_EVERY: Duration = Duration::from_millis(100);

/// An output of the base.
#[derive(Debug, Clone, PartialEq)]
pub enum BaseOut {
    /// Wheel odometry, frame `odom`.
    Odom(Odometry),
    /// The true pose in the world.
    Truth(Pose2D),
    /// The simulated time for the launcher, ns.
    Clock(u64),
    /// A line of the true trajectory's TUM file.
    TruthTum(String),
    /// A line of the odometry's TUM file (odometry composed onto the start pose).
    OdomTum(String),
    /// The state to keep for a restart, every [`crate::resume::KEEP_EVERY`] ticks.
    Keep(crate::resume::Kept),
}

/// How ticks are paced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pacing {
    /// Each tick waits for its answer: `answer` for one, `startup` for the first.
    Lockstep {
        /// Wait for each answer.
        answer: Duration,
        /// Wait for the first.
        startup: Duration,
    },
    /// A tick every this much kit-clock time.
    Paced(Duration),
}

/// Fixed settings of the core.
#[derive(Debug, Clone, Copy)]
pub struct BaseConfig {
    /// Tick, ns of simulated time.
    pub dt_ns: u64,
    /// Commands older than this (simulated time) are dropped, ns.
    pub cmd_timeout_ns: u64,
    /// The clock goes out every this many ticks.
    pub clock_every: u64,
    /// Trajectory lines every this many ticks.
    pub traj_every: u64,
    /// The run's end, ns of simulated time.
    pub until_ns: Option<u64>,
    /// How ticks are paced.
    pub pacing: Pacing,
}

/// Run counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct BaseCounters {
    /// Ticks stepped.
    pub ticks: u64,
    /// Lockstep ticks whose answer did not come in time.
    pub missed_answers: u64,
    /// Commands dropped as older than the timeout while moving.
    pub timed_out_commands: u64,
    /// Distance driven, m (truth).
    pub distance_m: f64,
}

/// The newest command and when (simulated time) it was given.
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct Command {
    pub(crate) v: f64,
    pub(crate) omega: f64,
    pub(crate) stamp_ns: Option<u64>,
}

impl Command {
    /// The command to apply at `t`: the newest one, or a stop once it is older than the timeout
    /// (counted once per command that timed out while moving).
    pub(crate) fn effective(&mut self, t: u64, timeout_ns: u64, timed_out: &mut u64) -> (f64, f64) {
        if self
            .stamp_ns
            .is_some_and(|s| t.saturating_sub(s) <= timeout_ns)
        {
            return (self.v, self.omega);
        }
        if self.stamp_ns.is_some() && (self.v != 0.0 || self.omega != 0.0) {
            *timed_out += 1;
            self.v = 0.0;
            self.omega = 0.0;
        }
        (0.0, 0.0)
    }
}

/// The simulated base and its tick.
pub struct BaseCore<R> {
    /// The simulated base.
    pub base: BaseSim,
    /// The start pose (odometry is composed onto it for the TUM file).
    pub start: Pose2,
    world: World,
    rng: R,
    config: BaseConfig,
    k: u64,
    cmd: Command,
    offer: Offer,
    /// Its controller is done: no more steps.
    released: bool,
    /// When the current tick went out (kit-clock time).
    sent: Duration,
    /// Counters.
    pub counters: BaseCounters,
}

impl<R: rand::Rng + Send + 'static> BaseCore<R> {
    /// A base at its start, ticking as `config` says.
    pub fn new(base: BaseSim, start: Pose2, world: World, rng: R, config: BaseConfig) -> Self {
        Self {
            base,
            start,
            world,
            rng,
            config,
            k: 0,
            cmd: Command::default(),
            offer: Offer::new(Duration::ZERO, OFFER_EVERY, Duration::ZERO),
            released: false,
            sent: Duration::ZERO,
            counters: BaseCounters::default(),
        }
    }

    /// Starts at tick `k` instead of 0 (a restarted base, [`crate::resume`]).
    pub fn from_tick(mut self, k: u64) -> Self {
        self.k = k;
        self
    }

    /// The current tick's simulated time, ns.
    pub fn t_ns(&self) -> u64 {
        self.k * self.config.dt_ns
    }

    fn at_end(&self) -> bool {
        self.released || self.config.until_ns.is_some_and(|u| self.t_ns() >= u)
    }

    fn odom(&self) -> Odometry {
        Odometry {
            header: Header::new(self.t_ns(), "odom"),
            x: self.base.odom.x,
            y: self.base.odom.y,
            theta: self.base.odom.theta,
            v: self.base.v,
            omega: self.base.omega,
        }
    }

    fn truth(&self) -> Pose2D {
        Pose2D {
            next_ns: None,
            header: Header::new(self.t_ns(), "map"),
            x: self.base.truth.x,
            y: self.base.truth.y,
            theta: self.base.truth.theta,
        }
    }

    /// Sends tick k (its state, and the clock and trajectory lines when due).
    fn send_tick(&mut self, now: Duration, out: &mut Outbox<BaseOut>) {
        let t = self.t_ns();
        self.sent = now;
        out.emit(BaseOut::Odom(self.odom()));
        out.emit(BaseOut::Truth(self.truth()));
        if self.k.is_multiple_of(self.config.clock_every) || self.at_end() {
            out.emit(BaseOut::Clock(t));
        }
        if self.k.is_multiple_of(crate::resume::KEEP_EVERY) {
            out.emit(BaseOut::Keep(crate::resume::Kept {
                tick: self.k,
                truth: self.base.truth.to_array(),
                odom: self.base.odom.to_array(),
                contacts: self.base.contacts,
                wall_ns: 0,
            }));
        }
        if self.k.is_multiple_of(self.config.traj_every) {
            let s = t as f64 * 1e-9;
            out.emit(BaseOut::TruthTum(tum_line(s, &self.base.truth)));
            out.emit(BaseOut::OdomTum(tum_line(
                s,
                &self.start.compose(&self.base.odom),
            )));
        }
    }

    /// Steps to tick k+1 and sends it.
    fn advance(&mut self, now: Duration, out: &mut Outbox<BaseOut>) {
        if self.at_end() {
            return;
        }
        let (v, w) = self.cmd.effective(
            self.t_ns(),
            self.config.cmd_timeout_ns,
            &mut self.counters.timed_out_commands,
        );
        let before = self.base.truth;
        self.base.step(
            v,
            w,
            self.config.dt_ns as f64 * 1e-9,
            &self.world,
            &mut self.rng,
        );
        self.counters.distance_m +=
            (self.base.truth.x - before.x).hypot(self.base.truth.y - before.y);
        self.counters.ticks += 1;
        self.k += 1;
        self.send_tick(now, out);
    }
}

/// An input of the base.
#[derive(Debug, Clone)]
pub enum BaseIn {
    /// A velocity command.
    Cmd(Twist),
    /// The node that commands the base is done (its `done` announcement): the base stops
    /// stepping at the tick it has sent. A controller that stops answering once it is done
    /// (the explorer) so ends every run at the same tick.
    Released,
}

impl<R: rand::Rng + Send + 'static> Step for BaseCore<R> {
    type In = BaseIn;
    type Out = BaseOut;

    fn start(&mut self, now: Duration, out: &mut Outbox<BaseOut>) {
        if let Pacing::Lockstep { startup, .. } = self.config.pacing {
            self.offer = Offer::new(now, OFFER_EVERY, startup);
            self.offer.due(now);
        } else {
            self.offer.answered();
        }
        self.send_tick(now, out);
    }

    fn on_input(&mut self, now: Duration, input: BaseIn, out: &mut Outbox<BaseOut>) {
        let c = match input {
            BaseIn::Cmd(c) => c,
            BaseIn::Released => {
                if !self.released {
                    self.released = true;
                    // The last tick's clock, so the run's end reads its time.
                    out.emit(BaseOut::Clock(self.t_ns()));
                }
                return;
            }
        };
        let t = self.t_ns();
        match self.config.pacing {
            Pacing::Lockstep { .. } => {
                let s = c.header.stamp_ns;
                if self.cmd.stamp_ns.is_none_or(|old| s >= old) {
                    self.cmd = Command {
                        v: c.linear[0],
                        omega: c.angular[2],
                        stamp_ns: Some(s),
                    };
                }
                if s >= t && !self.at_end() {
                    self.offer.answered();
                    self.advance(now, out);
                }
            }
            // Paced: the newest command counts from the tick it arrived in.
            Pacing::Paced(_) => {
                self.cmd = Command {
                    v: c.linear[0],
                    omega: c.angular[2],
                    stamp_ns: Some(t),
                };
            }
        }
    }

    fn next_timer(&self) -> Option<Duration> {
        if self.at_end() {
            return None;
        }
        match self.config.pacing {
            Pacing::Lockstep { .. } if !self.offer.is_answered() => self.offer.next_timer(),
            Pacing::Lockstep { answer, .. } => Some(self.sent + answer),
            Pacing::Paced(period) => Some(self.sent + period),
        }
    }

    fn on_timer(&mut self, now: Duration, out: &mut Outbox<BaseOut>) {
        match self.config.pacing {
            Pacing::Lockstep { startup, .. } if !self.offer.is_answered() => {
                match self.offer.due(now) {
                    // Nobody answered yet: offer tick 0 again (not its clock or TUM line).
                    OfferDue::Send => {
                        out.emit(BaseOut::Odom(self.odom()));
                        out.emit(BaseOut::Truth(self.truth()));
                    }
                    OfferDue::Wait => {}
                    OfferDue::GiveUp => out.fail(format!(
                        "no cmd_vel answered the first tick within {} s",
                        startup.as_secs_f64()
                    )),
                }
            }
            Pacing::Lockstep { answer, .. } => {
                if now >= self.sent + answer {
                    self.counters.missed_answers += 1;
                    self.advance(now, out);
                }
            }
            Pacing::Paced(period) => {
                // Ticks keep their own schedule: the next one is due a period after this
                // one was, not after it went out late.
                let due = self.sent + period;
                if now >= due {
                    self.advance(due, out);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use beamflow_kit::Harness;
    use beamflow_robots::base::{Burger, SlipNoise};
    use rand::SeedableRng;

    const MS: Duration = Duration::from_millis(1);
    const DT: u64 = 20_000_000;

    type Core = BaseCore<rand_chacha::ChaCha8Rng>;

    fn core(pacing: Pacing, until_ns: Option<u64>) -> Harness<Core> {
        let base = BaseSim::new(Burger::default(), Pose2::default(), SlipNoise::default());
        let config = BaseConfig {
            dt_ns: DT,
            cmd_timeout_ns: 500_000_000,
            clock_every: 5,
            traj_every: 10,
            until_ns,
            pacing,
        };
        let rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        Harness::new(BaseCore::new(
            base,
            Pose2::default(),
            World::default(),
            rng,
            config,
        ))
    }

    fn lockstep() -> Pacing {
        Pacing::Lockstep {
            answer: 50 * MS,
            startup: Duration::from_secs(1),
        }
    }

    fn cmd(t_ns: u64, v: f64) -> Twist {
        Twist {
            header: Header::new(t_ns, "base_link"),
            linear: [v, 0.0, 0.0],
            angular: [0.0, 0.0, 0.0],
        }
    }

    fn odom_stamps(out: &[BaseOut]) -> Vec<u64> {
        out.iter()
            .filter_map(|o| match o {
                BaseOut::Odom(o) => Some(o.header.stamp_ns / DT),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn in_lockstep_tick_0_is_offered_until_answered_and_each_answer_steps_one_tick() {
        let mut h = core(lockstep(), None);
        let first = h.start();
        assert_eq!(odom_stamps(&first), [0]);
        assert!(first.contains(&BaseOut::Clock(0)));
        assert_eq!(
            first
                .iter()
                .filter(|o| matches!(o, BaseOut::TruthTum(_)))
                .count(),
            1
        );
        let again = h.advance(250 * MS);
        assert_eq!(odom_stamps(&again), [0, 0], "offered at 100 and 200 ms");
        assert!(
            !again
                .iter()
                .any(|o| matches!(o, BaseOut::Clock(_) | BaseOut::TruthTum(_)))
        );
        for k in 0..5 {
            assert_eq!(
                odom_stamps(&h.input(BaseIn::Cmd(cmd(k * DT, 0.2)))),
                [k + 1]
            );
        }
        // A command for an older tick updates nothing and steps nothing.
        assert!(h.input(BaseIn::Cmd(cmd(DT, 0.0))).is_empty());
        assert_eq!(h.core.counters.ticks, 5);
        assert!(h.core.base.v > 0.0, "driving at the newest command");
    }

    #[test]
    fn released_by_its_controller_the_base_stops_at_the_tick_it_sent_and_counts_no_miss() {
        let mut h = core(lockstep(), None);
        h.start();
        for k in 0..3 {
            h.input(BaseIn::Cmd(cmd(k * DT, 0.2)));
        }
        // The controller answered tick 2 and is done: tick 3 is never answered.
        let out = h.input(BaseIn::Released);
        assert!(
            matches!(out.as_slice(), [BaseOut::Clock(t)] if *t == 3 * DT),
            "the last tick's clock: {out:?}"
        );
        assert_eq!(h.core.next_timer(), None, "no answer is waited for");
        assert!(h.advance(10_000 * MS).is_empty());
        assert!(
            h.input(BaseIn::Cmd(cmd(3 * DT, 0.2))).is_empty(),
            "no more steps"
        );
        assert!(h.input(BaseIn::Released).is_empty(), "released once");
        assert_eq!(
            (h.core.counters.ticks, h.core.counters.missed_answers),
            (3, 0)
        );
    }

    #[test]
    fn in_lockstep_a_missing_answer_is_counted_after_its_timeout() {
        let mut h = core(lockstep(), None);
        h.start();
        h.input(BaseIn::Cmd(cmd(0, 0.2)));
        assert!(h.advance(49 * MS).is_empty());
        assert_eq!(odom_stamps(&h.advance(MS)), [2]);
        assert_eq!(h.core.counters.missed_answers, 1);
    }

    #[test]
    fn in_lockstep_no_first_answer_fails_at_the_startup_limit() {
        let mut h = core(lockstep(), None);
        h.start();
        h.advance(999 * MS);
        assert_eq!(h.failure(), None);
        h.advance(MS);
        assert_eq!(
            h.failure(),
            Some("no cmd_vel answered the first tick within 1 s")
        );
    }

    #[test]
    fn paced_ticks_keep_their_schedule_and_stop_at_the_end() {
        let mut h = core(Pacing::Paced(10 * MS), Some(20 * DT));
        h.start();
        assert_eq!(odom_stamps(&h.advance(35 * MS)), [1, 2, 3]);
        h.input(BaseIn::Cmd(cmd(0, 0.2)));
        let rest = h.advance(Duration::from_secs(1));
        assert_eq!(odom_stamps(&rest), (4..=20).collect::<Vec<_>>());
        assert!(rest.contains(&BaseOut::Clock(20 * DT)), "the end's clock");
        assert_eq!(h.core.next_timer(), None);
        assert!(h.core.counters.distance_m > 0.0);
    }

    #[test]
    fn the_base_stops_within_one_timeout_after_commands_stop() {
        // Commands at 10 Hz (every 5 ticks of 20 ms) until 2 s, then none.
        let mut h = core(Pacing::Paced(10 * MS), None);
        h.start();
        let mut stopped_at = None;
        for k in 0..200u64 {
            if k * DT < 2_000_000_000 && k.is_multiple_of(5) {
                h.input(BaseIn::Cmd(cmd(0, 0.2)));
            }
            h.advance(10 * MS);
            let t = h.core.t_ns();
            if t > 2_000_000_000 && h.core.base.v == 0.0 && stopped_at.is_none() {
                stopped_at = Some(t);
            }
        }
        // The last command was at 1.9 s: dropped after 2.4 s, then braking at the acceleration
        // limit (0.2 m/s at 2.5 m/s²) takes 0.08 s more.
        let stop = stopped_at.expect("stopped") as f64 * 1e-9;
        assert!(
            stop <= 1.9 + 0.5 + 0.08 + 0.04 + 1e-9,
            "stopped at {stop} s"
        );
        assert!(stop > 2.4, "not before the timeout: {stop}");
        assert_eq!(h.core.counters.timed_out_commands, 1);
    }
}
