//! The node's core: the [`Sequencer`] with its inputs applied at states fixed by stamps.
//!
//! The tracker answers each arm state with a status, the proximity monitor with a word. The
//! sequencer, clocked by the same states, cannot tell from arrival alone whether the answer to
//! state `r` has reached it before state `r + 1`: they come from other processes over other
//! links. So, as the tracker does with its target samples (`beamflow_kit::Scheduled`), the
//! answers to state `r` are applied at the state after `r`, and in lockstep that state waits
//! (at most `lockstep_wait_ms`, then the stream is given up and counted) until they have come.
//! The gate and the MU count are then the same whichever process ran first.

use std::time::Duration;

use beamflow_kit::{Outbox, Scheduled, StateQueue, Step};
use beamflow_messages::{JointState, Proximity, TrackingStatus};

use crate::sequencer::{SeqIn, SeqOut, Sequencer};

/// The sequencer with its answers scheduled (see the module doc).
pub struct SequencerCore {
    /// The sequencer.
    pub seq: Sequencer,
    tracking: Scheduled<TrackingStatus>,
    proximity: Scheduled<Proximity>,
    states: StateQueue<JointState>,
    /// The stamp of the last state handed to the sequencer.
    last_state_ns: Option<u64>,
}

impl SequencerCore {
    /// A core around `seq`; `proximity_wired` says whether the monitor's words are to be
    /// expected, `wait` how long a lockstep state waits for an owed answer (`None`: never).
    pub fn new(seq: Sequencer, proximity_wired: bool, wait: Option<Duration>) -> Self {
        Self {
            seq,
            tracking: Scheduled::new(),
            proximity: if proximity_wired {
                Scheduled::new()
            } else {
                Scheduled::unscheduled()
            },
            states: StateQueue::new(wait),
            last_state_ns: None,
        }
    }

    /// Times a state stopped waiting for the tracker's status and for the monitor's word.
    pub fn waits_given_up(&self) -> (u64, u64) {
        (self.tracking.given_up(), self.proximity.given_up())
    }

    fn owed(&self) -> bool {
        self.tracking.owed(self.last_state_ns) || self.proximity.owed(self.last_state_ns)
    }

    fn drain(&mut self, now: Duration, out: &mut Outbox<SeqOut>) {
        loop {
            let owed = self.owed();
            let Some(s) = self.states.pop(now, owed, self.last_state_ns) else {
                break;
            };
            let stamp = s.header.stamp_ns;
            if self.last_state_ns.is_none_or(|l| stamp > l) {
                let prev = self.last_state_ns;
                for st in self.tracking.due(prev) {
                    self.seq.on_input(now, SeqIn::Tracking(st), out);
                }
                for p in self.proximity.due(prev) {
                    self.seq.on_input(now, SeqIn::Proximity(p), out);
                }
                self.last_state_ns = Some(stamp);
            }
            self.seq.on_input(now, SeqIn::State(s), out);
        }
    }
}

impl Step for SequencerCore {
    type In = SeqIn;
    type Out = SeqOut;

    fn on_input(&mut self, now: Duration, input: SeqIn, out: &mut Outbox<SeqOut>) {
        let last = self.last_state_ns;
        match input {
            SeqIn::State(s) => self.states.push(s.header.stamp_ns, s),
            // Both answer every state: the next one comes with the next state.
            SeqIn::Tracking(st) => {
                let t = st.header.stamp_ns;
                self.tracking.push_answer(st, t, last);
            }
            SeqIn::Proximity(p) => {
                let t = p.header.stamp_ns;
                self.proximity.push_answer(p, t, last);
            }
            other => self.seq.on_input(now, other, out),
        }
        self.drain(now, out);
    }

    fn next_timer(&self) -> Option<Duration> {
        self.states.timer()
    }

    /// The wait ran out: the streams still owing are given up, and the states go on without.
    fn on_timer(&mut self, now: Duration, out: &mut Outbox<SeqOut>) {
        let prev = self.last_state_ns;
        self.tracking.give_up_if_owed(
            prev,
            "treatment: no tracking status for the last state: going on without",
        );
        self.proximity.give_up_if_owed(
            prev,
            "treatment: no proximity word for the last state: going on without",
        );
        self.states.expire();
        self.drain(now, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use beamflow_kit::Harness;
    use beamflow_messages::{Header, TrackingCode};

    fn core() -> Harness<SequencerCore> {
        Harness::new(SequencerCore::new(
            crate::sequencer::tests::bare(),
            false,
            Some(Duration::from_millis(100)),
        ))
    }

    fn state(ms: u64) -> SeqIn {
        crate::sequencer::tests::home_state(ms)
    }

    fn status(ms: u64, aim: u64, code: TrackingCode) -> SeqIn {
        SeqIn::Tracking(TrackingStatus {
            header: Header::new(ms * 1_000_000, "world"),
            error_m: 0.2e-3,
            status: code,
            aim_seq: Some(aim),
            ..Default::default()
        })
    }

    fn beams(out: &[SeqOut]) -> Vec<u64> {
        out.iter()
            .filter_map(|o| match o {
                SeqOut::Beam(b) => Some(b.header.stamp_ns / 1_000_000),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn a_state_waits_for_the_status_answering_the_one_before_and_uses_it_whenever_it_came() {
        let mut h = core();
        // State 0 needs nothing before it.
        assert_eq!(beams(&h.input(state(0))), vec![0]);
        // State 1 waits for the status answering state 0 ...
        assert!(beams(&h.input(state(1))).is_empty());
        assert_eq!(h.core.next_timer(), Some(Duration::from_millis(100)));
        // ... and goes once it comes; a status that came early (answering 1) is kept for 2.
        assert_eq!(beams(&h.input(status(0, 1, TrackingCode::Moving))), vec![1]);
        h.input(status(1, 1, TrackingCode::Tracking));
        h.input(status(2, 1, TrackingCode::Tracking));
        assert_eq!(beams(&h.input(state(2))), vec![2]);
        assert_eq!(beams(&h.input(state(3))), vec![3]);
        // Arrival is seen at state 2 (the status answering 1), not at 1 or 3: by whichever
        // order the statuses and the states came.
        let moved = h
            .core
            .seq
            .record
            .transits
            .first()
            .and_then(|t| t.took_s)
            .expect("arrived");
        assert!((moved - 2e-3).abs() < 1e-12, "arrived at 2 ms: {moved}");
    }

    #[test]
    fn a_silent_tracker_costs_one_wait_then_the_states_go_on_and_it_is_counted() {
        let mut h = core();
        h.input(state(0));
        assert!(beams(&h.input(state(1))).is_empty());
        assert_eq!(beams(&h.advance(Duration::from_millis(100))), vec![1]);
        assert_eq!(h.core.waits_given_up(), (1, 0));
        assert_eq!(beams(&h.input(state(2))), vec![2]);
        assert_eq!(beams(&h.input(state(3))), vec![3]);
    }
}
