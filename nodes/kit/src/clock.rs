//! The clock a node's timeouts read: the kit owns it, so a node's core never calls
//! `Instant::now()` and its tests can move time by hand.
//!
//! This is *timeout* time (how long the node has waited for an answer), not simulated time:
//! simulated time travels in the messages' stamps (design, "Time"), and a core reads it there.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// Monotonic time since the clock's start.
pub trait Clock: Send + Sync {
    /// Time elapsed since the clock's start.
    fn now(&self) -> Duration;
}

/// The process's monotonic clock (`Instant`), counted from when it was made.
#[derive(Debug, Clone, Copy)]
pub struct WallClock {
    start: Instant,
}

impl WallClock {
    /// A clock starting now.
    pub fn new() -> Self {
        Self {
            start: Instant::now(),
        }
    }
}

impl Default for WallClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for WallClock {
    fn now(&self) -> Duration {
        self.start.elapsed()
    }
}

/// A clock that moves only when told to (tests). Clones share one time.
#[derive(Debug, Clone, Default)]
pub struct MockClock {
    ns: Arc<AtomicU64>,
}

impl MockClock {
    /// A clock at zero.
    pub fn new() -> Self {
        Self::default()
    }

    /// Moves the clock forward by `d`.
    pub fn advance(&self, d: Duration) {
        self.ns.fetch_add(nanos(d), Ordering::SeqCst);
    }

    /// Sets the clock to `t` (never backwards: an earlier `t` leaves it where it is).
    pub fn set(&self, t: Duration) {
        self.ns.fetch_max(nanos(t), Ordering::SeqCst);
    }
}

impl Clock for MockClock {
    fn now(&self) -> Duration {
        Duration::from_nanos(self.ns.load(Ordering::SeqCst))
    }
}

fn nanos(d: Duration) -> u64 {
    d.as_nanos().min(u128::from(u64::MAX)) as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_mock_clock_moves_only_forward_and_only_when_told() {
        let c = MockClock::new();
        assert_eq!(c.now(), Duration::ZERO);
        c.advance(Duration::from_millis(3));
        let shared = c.clone();
        shared.advance(Duration::from_millis(2));
        assert_eq!(c.now(), Duration::from_millis(5));
        c.set(Duration::from_millis(1));
        assert_eq!(c.now(), Duration::from_millis(5), "set never goes back");
        c.set(Duration::from_secs(1));
        assert_eq!(shared.now(), Duration::from_secs(1));
    }

    #[test]
    fn the_wall_clock_is_monotonic() {
        let c = WallClock::new();
        let a = c.now();
        let b = c.now();
        assert!(b >= a);
    }
}
