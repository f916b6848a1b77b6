//! The plant in lockstep, as the node's core ([`beamflow_kit::Step`]): the effort answering
//! tick k steps the plant and sends state k+1 at once.
//!
//! - Start-up: state 0 is offered every 100 ms until an effort answers it; none within the
//!   start-up limit fails the node.
//! - A tick whose answer does not come within `timeout` (kit-clock time: the controller died
//!   or froze) is stepped with the last effort, and counted as missed.
//! - The state at the run's end (`--for`) is the last: nothing more is stepped or waited for.
//! - Every [`CLOCK_DECIMATION`] ticks, and at the end, the simulated time also goes out for
//!   the launcher.

use std::time::Duration;

use beamflow_kit::{Offer, OfferDue, Outbox, Step};
use beamflow_messages::{JointEffort, JointState, SafetyState};

use crate::ArmPlant;

/// The simulated time goes to the launcher every this many ticks (its `--for` listens there,
/// not to the 1 kHz state).
pub const CLOCK_DECIMATION: u64 = 100;

/// How often state 0 is offered until answered.
pub const OFFER_EVERY: Duration = Duration::from_millis(100);

/// An output of the plant.
#[derive(Debug, Clone, PartialEq)]
pub enum PlantOut {
    /// The state of a tick, on the `state` port.
    State(JointState),
    /// The safety state, on the `safety` port: on change and with the clock.
    Safety(SafetyState),
    /// The simulated time for the launcher, ns.
    Clock(u64),
}

/// The plant, stepped in lockstep with its controller.
pub struct Lockstep {
    /// The plant.
    pub plant: ArmPlant,
    k: u64,
    dt_ns: u64,
    until_ns: Option<u64>,
    timeout: Duration,
    offer: Offer,
    startup: Duration,
    /// When the current state went out (kit-clock time).
    sent: Duration,
    /// Wall time from each state out to its answer in, µs (after tick 0).
    pub latencies_us: Vec<u32>,
    /// The loop's start (kit-clock time and tick of the first answer) and its last step's time.
    loop_span: Option<(Duration, u64, Duration)>,
}

impl Lockstep {
    /// Lockstep ticks of `plant` every `dt_ns` of simulated time, until `until_ns` if given;
    /// `timeout` for each answer, `startup` for the first.
    pub fn new(
        plant: ArmPlant,
        dt_ns: u64,
        until_ns: Option<u64>,
        timeout: Duration,
        startup: Duration,
    ) -> Self {
        Self {
            plant,
            k: 0,
            dt_ns,
            until_ns,
            timeout,
            offer: Offer::new(Duration::ZERO, OFFER_EVERY, startup),
            startup,
            sent: Duration::ZERO,
            latencies_us: Vec::new(),
            loop_span: None,
        }
    }

    /// Starts at tick `k` instead of 0 (a restarted plant, [`crate::resume`]).
    pub fn from_tick(mut self, k: u64) -> Self {
        self.k = k;
        self
    }

    /// The current tick.
    pub fn ticks(&self) -> u64 {
        self.k
    }

    /// Ticks stepped since the first answer, and the kit-clock time they took: the loop's own
    /// pace, without the start-up wait (the other nodes coming up, state 0 offered until
    /// answered) before it.
    pub fn loop_pace(&self) -> Option<(u64, Duration)> {
        let (first, k0, last) = self.loop_span?;
        Some((self.k - k0, last.saturating_sub(first)))
    }

    fn at_end(&self) -> bool {
        self.until_ns.is_some_and(|u| self.k * self.dt_ns >= u)
    }

    fn send_state(&mut self, now: Duration, out: &mut Outbox<PlantOut>) {
        self.sent = now;
        if self.plant.safety.changed() || self.k.is_multiple_of(CLOCK_DECIMATION) {
            out.emit(PlantOut::Safety(self.plant.safety.message(self.k)));
        }
        out.emit(PlantOut::State(self.plant.state_message(self.k)));
    }

    /// Steps to tick k+1 and sends its state.
    fn advance(&mut self, now: Duration, out: &mut Outbox<PlantOut>) {
        if self.at_end() {
            return;
        }
        self.plant.step();
        self.k += 1;
        if let Some((_, _, last)) = &mut self.loop_span {
            *last = now;
        }
        self.send_state(now, out);
        if self.k.is_multiple_of(CLOCK_DECIMATION) || self.at_end() {
            out.emit(PlantOut::Clock(self.k * self.dt_ns));
        }
    }
}

/// The `p` quantile of `sorted` (0 if empty).
pub(crate) fn percentile(sorted: &[u32], p: f64) -> u32 {
    if sorted.is_empty() {
        return 0;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

impl Step for Lockstep {
    type In = JointEffort;
    type Out = PlantOut;

    fn start(&mut self, now: Duration, out: &mut Outbox<PlantOut>) {
        self.offer = Offer::new(now, OFFER_EVERY, self.startup);
        self.on_timer(now, out);
    }

    fn on_input(&mut self, now: Duration, e: JointEffort, out: &mut Outbox<PlantOut>) {
        if e.header.stamp_ns != self.k * self.dt_ns || (self.at_end() && self.offer.is_answered()) {
            return; // an answer to an older tick, or one after the end
        }
        self.plant.command(&e);
        if self.offer.is_answered() {
            let us = now.saturating_sub(self.sent).as_micros();
            self.latencies_us.push(us.min(u128::from(u32::MAX)) as u32);
        } else {
            self.loop_span = Some((now, self.k, now));
        }
        self.offer.answered();
        self.advance(now, out);
    }

    fn next_timer(&self) -> Option<Duration> {
        if !self.offer.is_answered() {
            self.offer.next_timer()
        } else if self.at_end() {
            None
        } else {
            Some(self.sent + self.timeout)
        }
    }

    fn on_timer(&mut self, now: Duration, out: &mut Outbox<PlantOut>) {
        if !self.offer.is_answered() {
            match self.offer.due(now) {
                OfferDue::Send => self.send_state(now, out),
                OfferDue::Wait => {}
                OfferDue::GiveUp => out.fail(format!(
                    "no effort answered the first state within {} s",
                    self.startup.as_secs_f64()
                )),
            }
        } else if !self.at_end() && now >= self.sent + self.timeout {
            self.plant.counters.missed += 1;
            self.advance(now, out);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use beamflow_kit::Harness;
    use beamflow_messages::Header;
    use beamflow_robots::arm::{gravity_torques, load_model};

    const MS: Duration = Duration::from_millis(1);
    const DT: u64 = 1_000_000;

    fn lockstep(until_ns: Option<u64>) -> Harness<Lockstep> {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../models/lbr-iiwa-report.yaml");
        let model = load_model(&path).expect("model");
        let q0 = model.jvec(&[0.0, 0.5, -0.8, 0.0, 1.3, 0.0]).expect("q0");
        let safety = crate::SafetyParams {
            timeout_ticks: 10,
            resume_ticks: 1,
            takeover_fraction: 0.1,
            speed_fraction: 1.0,
        };
        let plant = ArmPlant::new(model, q0, 0.0, 1e-3, 1.5, safety);
        Harness::new(Lockstep::new(
            plant,
            DT,
            until_ns,
            20 * MS,
            Duration::from_secs(1),
        ))
    }

    /// The gravity torques at the plant's pose, stamped `k`: the arm holds still.
    fn holding(h: &Harness<Lockstep>, k: u64) -> JointEffort {
        let model = h.core.plant.model();
        let q = model
            .jvec(&h.core.plant.state_message(0).position)
            .expect("q");
        JointEffort {
            header: Header::new(k * DT, "world"),
            effort: model.slice(&gravity_torques(model, &q)).to_vec(),
        }
    }

    fn state_stamps(out: &[PlantOut]) -> Vec<u64> {
        out.iter()
            .filter_map(|o| match o {
                PlantOut::State(s) => Some(s.header.stamp_ns / DT),
                PlantOut::Clock(_) | PlantOut::Safety(_) => None,
            })
            .collect()
    }

    #[test]
    fn state_0_is_offered_until_answered_then_each_answer_steps_one_tick() {
        let mut h = lockstep(None);
        assert_eq!(state_stamps(&h.start()), [0]);
        assert_eq!(
            state_stamps(&h.advance(250 * MS)),
            [0, 0],
            "at 100 and 200 ms"
        );
        for k in 0..3 {
            let e = holding(&h, k);
            assert_eq!(state_stamps(&h.input(e)), [k + 1]);
        }
        // An answer to an old tick, or a repeated one, steps nothing.
        let stale = holding(&h, 1);
        assert!(h.input(stale).is_empty());
        assert_eq!(h.core.ticks(), 3);
        assert_eq!(h.core.plant.counters.missed, 0);
        assert_eq!(h.failure(), None);
    }

    /// The loop's pace leaves out the start-up: 250 ms of offers before the first answer,
    /// then 3 ticks 2 ms apart are 3 ticks in 4 ms (first answer to last step).
    #[test]
    fn the_loop_pace_runs_from_the_first_answer_to_the_last_step() {
        let mut h = lockstep(None);
        h.start();
        h.advance(250 * MS);
        assert_eq!(h.core.loop_pace(), None, "no answer yet");
        for k in 0..3 {
            if k > 0 {
                h.advance(2 * MS);
            }
            let e = holding(&h, k);
            h.input(e);
        }
        assert_eq!(h.core.loop_pace(), Some((3, 4 * MS)));
    }

    #[test]
    fn a_missing_answer_is_a_missed_tick_after_the_timeout_and_not_before() {
        let mut h = lockstep(None);
        h.start();
        let e = holding(&h, 0);
        h.input(e);
        assert!(h.advance(19 * MS).is_empty(), "inside the timeout");
        assert_eq!(
            state_stamps(&h.advance(MS)),
            [2],
            "stepped with the last effort"
        );
        assert_eq!(h.core.plant.counters.missed, 1);
        // The controller stays silent: one tick per timeout, each counted.
        assert_eq!(state_stamps(&h.advance(60 * MS)), [3, 4, 5]);
        assert_eq!(h.core.plant.counters.missed, 4);
    }

    #[test]
    fn no_answer_to_state_0_fails_at_the_startup_limit() {
        let mut h = lockstep(None);
        h.start();
        h.advance(999 * MS);
        assert_eq!(h.failure(), None);
        h.advance(MS);
        assert_eq!(
            h.failure(),
            Some("no effort answered the first state within 1 s")
        );
    }

    #[test]
    fn the_run_ends_at_its_time_with_a_clock_and_waits_for_nothing_after() {
        let mut h = lockstep(Some(150 * DT));
        h.start();
        let mut clocks = Vec::new();
        for k in 0..200 {
            let e = holding(&h, k);
            for o in h.input(e) {
                if let PlantOut::Clock(t) = o {
                    clocks.push(t / DT);
                }
            }
        }
        assert_eq!(h.core.ticks(), 150, "the state at 150 ms is the last");
        assert_eq!(clocks, [100, 150]);
        assert_eq!(h.core.next_timer(), None);
        assert!(h.advance(Duration::from_secs(1)).is_empty());
        assert_eq!(h.core.plant.counters.missed, 0);
    }
}
