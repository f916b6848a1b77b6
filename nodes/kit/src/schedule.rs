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

    /// A sample answering the clock state stamped `stamp_ns`, from a writer that answers every
    /// state (a tracker's status, a monitor's word): usable from that state on, and the next
    /// one goes out with the next state.
    pub fn push_answer(&mut self, item: T, stamp_ns: u64, prev_ns: Option<u64>) {
        self.push(item, Some(stamp_ns), Some(stamp_ns + 1), prev_ns);
    }

    /// The writer's next sample goes out at `next_ns`, as learned from another of its streams
    /// (a mapper's map goes out with one of its poses).
    pub fn expect(&mut self, next_ns: u64) {
        self.next_ns = Some(next_ns);
    }

    /// On a wait that ran out: gives the stream up if it still owes a sample by `prev_ns`,
    /// saying `why` in the log; whether it did.
    pub fn give_up_if_owed(&mut self, prev_ns: Option<u64>, why: &str) -> bool {
        let owed = self.owed(prev_ns);
        if owed {
            tracing::warn!("{why}");
            self.give_up();
        }
        owed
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

/// The clock states a lockstep reader has received and not yet answered, oldest first: each
/// is answered once no [`Scheduled`] input owes it a sample, or once its wait ran out (the
/// core arms [`StateQueue::timer`] as its timer, and gives the owing streams up on it).
#[derive(Debug, Clone)]
pub struct StateQueue<S> {
    pending: VecDeque<(u64, S)>,
    /// How long a state waits for an owed sample; `None`: never (not in lockstep).
    wait: Option<std::time::Duration>,
    /// Until when (kit-clock time) the oldest pending state waits.
    until: Option<std::time::Duration>,
}

impl<S> StateQueue<S> {
    /// An empty queue whose states wait at most `wait` for what they are owed.
    pub fn new(wait: Option<std::time::Duration>) -> Self {
        Self {
            pending: VecDeque::new(),
            wait,
            until: None,
        }
    }

    /// Queues the state stamped `stamp_ns`, unless it repeats the newest one queued (a plant
    /// offers its first state again until it is answered: the same question).
    pub fn push(&mut self, stamp_ns: u64, s: S) {
        if self.pending.back().is_none_or(|(b, _)| *b != stamp_ns) {
            self.pending.push_back((stamp_ns, s));
        }
    }

    /// The oldest pending state, to be answered now, unless it must wait: `owed` says whether
    /// an input still owes it a sample, `last_ns` is the stamp of the last state answered (a
    /// repeat of it never waits). A state that must wait arms the timer at `now` + the wait.
    pub fn pop(&mut self, now: std::time::Duration, owed: bool, last_ns: Option<u64>) -> Option<S> {
        let (stamp, _) = self.pending.front()?;
        let repeat = last_ns == Some(*stamp);
        if let Some(wait) = self.wait
            && !repeat
            && owed
        {
            self.until.get_or_insert(now + wait);
            return None;
        }
        self.until = None;
        self.pending.pop_front().map(|(_, s)| s)
    }

    /// When the oldest state's wait runs out, if it waits.
    pub fn timer(&self) -> Option<std::time::Duration> {
        self.until
    }

    /// The wait ran out (the core gives the owing streams up): no state waits any more.
    pub fn expire(&mut self) {
        self.until = None;
    }
}

#[cfg(test)]
mod tests {
    use super::{Scheduled, StateQueue};
    use std::time::Duration;

    #[test]
    fn a_queued_state_waits_while_owed_at_most_its_wait_and_a_repeat_never_waits() {
        let mut q = StateQueue::new(Some(Duration::from_millis(100)));
        q.push(0, "s0");
        q.push(0, "s0 again");
        q.push(1, "s1");
        assert_eq!(q.pop(Duration::ZERO, false, None), Some("s0"));
        // Owed: s1 waits, the timer armed once, at the first wait.
        assert_eq!(q.pop(Duration::from_millis(5), true, Some(0)), None);
        assert_eq!(q.pop(Duration::from_millis(7), true, Some(0)), None);
        assert_eq!(q.timer(), Some(Duration::from_millis(105)));
        q.expire();
        assert_eq!(q.timer(), None);
        assert_eq!(
            q.pop(Duration::from_millis(106), false, Some(0)),
            Some("s1")
        );
        // A repeat of the last state answered does not wait; without a wait nothing does.
        q.push(1, "s1 again");
        q.push(1, "s1 a third time");
        assert_eq!(q.pop(Duration::ZERO, true, Some(1)), Some("s1 again"));
        assert_eq!(
            q.pop(Duration::ZERO, false, Some(1)),
            None,
            "a repeat is queued once"
        );
        let mut free = StateQueue::new(None);
        free.push(3, "s3");
        assert_eq!(free.pop(Duration::ZERO, true, Some(2)), Some("s3"));
    }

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

    #[test]
    fn an_answer_to_each_state_is_owed_by_the_next_and_given_up_only_when_owed() {
        let mut s: Scheduled<u8> = Scheduled::new();
        s.push_answer(1, 5, Some(4));
        assert!(!s.owed(Some(5)), "the answer to 5 is in");
        assert!(s.owed(Some(6)), "the answer to 6 is owed before 7");
        assert_eq!(s.due(Some(4)), Vec::<u8>::new());
        assert_eq!(s.due(Some(5)), vec![1]);
        assert!(!s.give_up_if_owed(Some(5), "not owed"));
        assert_eq!(s.given_up(), 0);
        assert!(s.give_up_if_owed(Some(6), "owed"));
        assert_eq!(s.given_up(), 1);
    }
}
