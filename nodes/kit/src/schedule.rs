//! Inputs a lockstep reader applies at ticks fixed by stamps, not by arrival: [`Scheduled`].
//!
//! A clocked writer (target-motion) answers clock state `r` with the samples due at `r`. A
//! reader clocked by the same states (the tracker) cannot tell, from arrival alone, whether the
//! sample released at `r` has reached it when state `r + 1` does: the two come from different
//! processes over different links. So each sample says when the writer publishes the stream's
//! next one (`next_ns`), and when the reader may use it (`available_ns`); the reader
//!
//! - applies, at state `s`, exactly the samples available at or before the state it handled
//!   last (`prev`), so a sample released with state `r` is used at the state after `r`;
//! - waits before handling state `s` while the stream owes a sample published at or before
//!   `prev` (see [`Scheduled::owed`]), for a bounded wall time that the node's core arms as a
//!   timer; on that timer it gives the stream up ([`Scheduled::give_up`]: counted, and no
//!   more waits until a sample comes back), so a dead writer costs one wait, not one a tick.
//!
//! Before its first sample a stream is owed from clock time 0 (a scheduled writer publishes
//! with the clock's first state), unless made with [`Scheduled::unscheduled`]. A writer that
//! sends no `next_ns` (a real device, a Python node) turns the waits off after its first sample.

use std::collections::VecDeque;

/// One scheduled input stream of a lockstep reader (see the module doc).
#[derive(Debug, Clone)]
pub struct Scheduled<T> {
    /// When the writer publishes the next sample, ns of clock time; `None`: not known.
    next_ns: Option<u64>,
    /// Received, not yet applied: (available at, sample), in arrival order.
    queue: VecDeque<(u64, T)>,
    /// Times the reader stopped waiting for an owed sample.
    given_up: u64,
}

impl<T> Default for Scheduled<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T> Scheduled<T> {
    /// A stream whose first sample goes out with the clock's first state.
    pub fn new() -> Self {
        Self {
            next_ns: Some(0),
            queue: VecDeque::new(),
            given_up: 0,
        }
    }

    /// A stream with no known schedule until its first sample says one.
    pub fn unscheduled() -> Self {
        Self {
            next_ns: None,
            ..Self::new()
        }
    }

    /// A sample arrived: usable from clock time `available_ns` (`None`: from the last state
    /// the reader handled, `prev_ns`, i.e. at the next state); the writer's next one goes out
    /// at `next_ns`.
    pub fn push(
        &mut self,
        item: T,
        available_ns: Option<u64>,
        next_ns: Option<u64>,
        prev_ns: Option<u64>,
    ) {
        let at = available_ns.unwrap_or_else(|| prev_ns.unwrap_or(0));
        self.queue.push_back((at, item));
        self.next_ns = next_ns;
    }

    /// Whether, before handling the state after `prev_ns`, the reader must wait for this
    /// stream: its next sample was due to go out at or before `prev_ns` and has not come.
    pub fn owed(&self, prev_ns: Option<u64>) -> bool {
        matches!((self.next_ns, prev_ns), (Some(n), Some(p)) if n <= p)
    }

    /// The owed sample did not come within the reader's wait: stop waiting for this stream
    /// until its next sample (which brings a schedule again).
    pub fn give_up(&mut self) {
        self.next_ns = None;
        self.given_up += 1;
    }

    /// How many times [`Scheduled::give_up`] was called.
    pub fn given_up(&self) -> u64 {
        self.given_up
    }

    /// Takes, in arrival order, the samples usable at the state after `prev_ns` (available at or
    /// before it). Before any state (`None`), none is.
    pub fn due(&mut self, prev_ns: Option<u64>) -> Vec<T> {
        let Some(p) = prev_ns else {
            return Vec::new();
        };
        let mut due = Vec::new();
        while self.queue.front().is_some_and(|(at, _)| *at <= p) {
            if let Some((_, item)) = self.queue.pop_front() {
                due.push(item);
            }
        }
        due
    }
}

#[cfg(test)]
mod tests {
    use super::Scheduled;

    #[test]
    fn a_sample_is_used_at_the_state_after_it_became_available_and_owed_until_it_came() {
        let mut s = Scheduled::new();
        // State 0: nothing yet, nothing owed before it.
        assert!(!s.owed(None));
        assert!(s.due(None).is_empty());
        // The writer publishes with state 0: before state 1 the reader must have it.
        assert!(s.owed(Some(0)));
        s.push("a", Some(0), Some(3_000_000), Some(0));
        assert!(!s.owed(Some(0)));
        assert_eq!(s.due(Some(0)), vec!["a"]);
        // Next goes out at 3 ms: not owed before state 3 ms, owed before the state after it.
        assert!(!s.owed(Some(2_000_000)));
        assert!(s.owed(Some(3_000_000)));
        // Published ahead of use: available at 5 ms, so used at the state after 5 ms only.
        s.push("b", Some(5_000_000), Some(6_000_000), Some(3_000_000));
        assert!(s.due(Some(4_000_000)).is_empty());
        assert_eq!(s.due(Some(5_000_000)), vec!["b"]);
    }

    #[test]
    fn giving_up_stops_the_waits_until_a_sample_comes_back_and_counts() {
        let mut s: Scheduled<u8> = Scheduled::new();
        assert!(s.owed(Some(0)));
        s.give_up();
        assert!(!s.owed(Some(0)) && !s.owed(Some(u64::MAX)));
        assert_eq!(s.given_up(), 1);
        s.push(7, None, Some(10), Some(8));
        assert_eq!(s.due(Some(8)), vec![7]);
        assert!(s.owed(Some(10)));
        // A writer without a schedule: never waited for.
        s.push(8, None, None, Some(10));
        assert!(!s.owed(Some(u64::MAX)));
        assert!(!Scheduled::<u8>::unscheduled().owed(Some(0)));
    }
}
