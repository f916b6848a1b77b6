//! How often the plant applied the PID's answer late, and the loop gain that this delay
//! allows.
//!
//! In real time the plant integrates each tick with the answer to that tick's state if it came
//! before the deadline, and otherwise with the last answer it had (a zero-order hold). Each
//! late answer is a tick of dead time inside the velocity loop. On a sampled loop
//! `v ← v + g·(v_cmd − v)` with a dead time of d ticks the loop is stable only while
//! `g < 2 sin(π / (2(2d + 1)))`: 2 with none, 1 with one tick, 0.62 with two, 0.45 with three
//! (the roots of `z^{d+1} − z^d + g` leave the unit circle there; checked numerically for
//! d = 0 to 4). The PID runs its least-inert direction at g = 1 ([`super::STABILITY_LIMIT`]),
//! so under load, with a third of the answers late in runs of two or three, the loop oscillated
//! and the light wrist joint θ6 reached 2–6× its speed limit while every commanded effort
//! stayed within its limit (a CI run and 2 of 15 runs beside two busy loops; the sweep in the
//! unit tests reproduces it).
//!
//! The plant says which effort it applied: each state's `effort` is the torque it integrated
//! over the step that ends at that state. When that is not, bit for bit, the PID's answer to the
//! state before, the answer was late. The late fraction is a moving average over about twenty
//! answers, and the loop's stability limit is lowered with it: `1 − 1.3·late`, down to 0.15.
//! The slope was read off a sweep of fixed limits against late answers, run once on the unit
//! tests' plant while this was written and not kept (each case started with a setpoint step):
//! at 29 % late in single ticks a limit of 0.7 held the speeds, at 44 % in runs of two 0.5 did,
//! at 55 % in runs of three 0.3 did. With the slope, no joint of the kept sweep
//! (`late_answers_slow_the_loop_so_that_no_joint_overspeeds`) passes 7 % of its speed limit,
//! where the loop as tuned reaches up to 146 times it. In lockstep every answer is on
//! time: the limit stays exactly 1 and the run is the same, bit for bit.
//!
//! A plant whose `effort` is a measured torque (a real arm) never echoes an answer: the
//! average starts only once one echo was seen, so such an arm keeps the loop as tuned.

use beamflow_messages::JointState;
use beamflow_robots::arm::JVec;

/// The moving average's weight of each answer (about twenty answers).
pub const LATE_RATE: f64 = 0.05;
/// The stability limit's slope in the late fraction.
pub const LATE_SLOPE: f64 = 1.3;
/// The lowest stability limit.
pub const MIN_STABILITY_LIMIT: f64 = 0.15;

/// The answers' lateness as the plant reports it.
#[derive(Debug, Clone, Default)]
pub struct Lateness {
    /// The last answer: the stamp of the state it answered and its effort.
    last: Option<(u64, JVec)>,
    /// The previous state was under command (its safety code `ok`).
    prev_under_command: bool,
    /// One state has echoed an answer: the plant reports what it applied.
    echoes: bool,
    /// The moving late fraction.
    late: f64,
    /// Answers found late.
    pub late_answers: u64,
    /// Answers found on time.
    pub on_time_answers: u64,
}

impl Lateness {
    /// Reads `state` (of `n` joints, `period_ns` after the one before): was the last answer
    /// the effort it was integrated with?
    pub fn on_state(&mut self, state: &JointState, n: usize, period_ns: u64) {
        let under_command = state.safety.is_none();
        if let Some((stamp, effort)) = &self.last
            && under_command
            && self.prev_under_command
            && state.effort.len() == n
        {
            let previous = state.header.stamp_ns.saturating_sub(*stamp) <= period_ns;
            let echoed = previous && (0..n).all(|i| state.effort[i] == effort[i]);
            self.echoes |= echoed;
            if self.echoes {
                if echoed {
                    self.on_time_answers += 1;
                } else {
                    self.late_answers += 1;
                }
                let x = if echoed { 0.0 } else { 1.0 };
                self.late += (x - self.late) * LATE_RATE;
            }
        }
        self.prev_under_command = under_command;
    }

    /// Notes the answer to the state stamped `stamp`.
    pub fn answered(&mut self, stamp: u64, effort: JVec) {
        self.last = Some((stamp, effort));
    }

    /// The stability limit `limit` lowered for the lateness.
    /// With no late answer it is `limit` exactly.
    pub fn limit(&self, limit: f64) -> f64 {
        (limit * (1.0 - LATE_SLOPE * self.late)).max(MIN_STABILITY_LIMIT)
    }
}
