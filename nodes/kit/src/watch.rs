//! The watchdog of one input stream (`max_age` on an input in the dataflow file).
//!
//! The kit times each valid sample of a watched input on its own [`Clock`]. A stream with no
//! valid sample for longer than `max_age` is *silent*: the kit counts the episode in the
//! port's stats (`silences`, `longest_gap_ms`, shown in the run's report) and says so once on
//! standard error, and again when the stream is back. The node's core takes the same age as
//! its own timeout for that stream ([`crate::Node::max_age`]): the arm's plant brakes, the
//! tracker holds. The core measures it in simulated time (the stamps), so a lockstep run stays
//! deterministic; the kit's watch is the wall-clock view of the same stream.
//!
//! Watching starts with the first valid sample (a node waiting for its first input is not a
//! fault), and ends when the stream does: a sample stamped at or past the run's end
//! (`--for`), or the node's stop.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use crate::clock::Clock;

/// What a watch saw change.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WatchEvent {
    /// No valid sample for longer than `max_age`.
    Silent {
        /// How long ago the last valid sample came.
        since: Duration,
    },
    /// A valid sample after a silence.
    Back {
        /// How long the silence lasted.
        after: Duration,
    },
}

#[derive(Debug, Default)]
struct State {
    /// Kit-clock time of the last valid sample (none yet: not watching).
    last: Option<Duration>,
    silent: bool,
    ended: bool,
    silences: u64,
    longest_gap: Duration,
}

/// The watchdog of one input (shared by its port and the kit's watch task).
pub struct Watch {
    max_age: Duration,
    /// A sample stamped at or past this (ns, simulated) is the stream's last.
    until_ns: Option<u64>,
    clock: Arc<dyn Clock>,
    state: Mutex<State>,
}

impl std::fmt::Debug for Watch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Watch")
            .field("max_age", &self.max_age)
            .field("until_ns", &self.until_ns)
            .finish_non_exhaustive()
    }
}

impl Watch {
    /// A watch of age `max_age` on `clock`; samples stamped at or past `until_ns` end it.
    pub fn new(max_age: Duration, until_ns: Option<u64>, clock: Arc<dyn Clock>) -> Self {
        Self {
            max_age,
            until_ns,
            clock,
            state: Mutex::default(),
        }
    }

    /// The age past which the stream is silent.
    pub fn max_age(&self) -> Duration {
        self.max_age
    }

    /// A valid sample stamped `stamp_ns` has arrived now: `Back` if it ends a silence.
    pub fn arrived(&self, stamp_ns: u64) -> Option<WatchEvent> {
        let now = self.clock.now();
        let Ok(mut s) = self.state.lock() else {
            return None;
        };
        if s.ended {
            return None;
        }
        let gap = s.last.map(|t| now.saturating_sub(t));
        if let Some(g) = gap {
            s.longest_gap = s.longest_gap.max(g);
        }
        s.last = Some(now);
        s.ended = self.until_ns.is_some_and(|u| stamp_ns >= u);
        if std::mem::take(&mut s.silent) {
            return gap.map(|after| WatchEvent::Back { after });
        }
        None
    }

    /// Checks the stream now: `Silent` when it has just gone silent; and when to check next
    /// (`None`: not watching yet, or any more; check again after `max_age`).
    pub fn check(&self) -> (Option<WatchEvent>, Option<Duration>) {
        let now = self.clock.now();
        let Ok(mut s) = self.state.lock() else {
            return (None, None);
        };
        let Some(last) = s.last.filter(|_| !s.ended) else {
            return (None, None);
        };
        let since = now.saturating_sub(last);
        if s.silent {
            return (None, None);
        }
        if since > self.max_age {
            s.silent = true;
            s.silences += 1;
            return (Some(WatchEvent::Silent { since }), None);
        }
        (None, Some(last + self.max_age + Duration::from_micros(100)))
    }

    /// No more silences are counted (the node is stopping).
    pub fn end(&self) {
        if let Ok(mut s) = self.state.lock() {
            s.ended = true;
        }
    }

    /// Silences so far, and the longest gap (the current silence included).
    pub fn counts(&self) -> (u64, Duration) {
        let now = self.clock.now();
        let Ok(s) = self.state.lock() else {
            return (0, Duration::ZERO);
        };
        let current = match (s.last, s.silent) {
            (Some(t), true) => now.saturating_sub(t),
            _ => Duration::ZERO,
        };
        (s.silences, s.longest_gap.max(current))
    }
}

/// Watches `watch` until `stop` is set: checks it when it could next go silent (every
/// `max_age` while it is silent or not yet started), and says what changed on standard error
/// as `what`.
pub(crate) async fn run(watch: Arc<Watch>, what: String, stop: crate::Shutdown) {
    loop {
        let (event, next) = watch.check();
        if let Some(WatchEvent::Silent { since }) = event {
            tracing::warn!(
                "{what}: silent: no valid sample for {:.1} ms (max_age {:.1} ms)",
                ms(since),
                ms(watch.max_age)
            );
        }
        let wait = next
            .map(|t| t.saturating_sub(watch.clock.now()))
            .unwrap_or(watch.max_age)
            .max(Duration::from_micros(200));
        tokio::select! {
            _ = tokio::time::sleep(wait) => {}
            _ = stop.wait() => {
                watch.end();
                return;
            }
        }
    }
}

/// Says on standard error that a watched stream is back.
pub(crate) fn say_back(what: &str, event: WatchEvent) {
    if let WatchEvent::Back { after } = event {
        tracing::warn!("{what}: back after {:.1} ms of silence", ms(after));
    }
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

impl crate::Node {
    /// The `max_age` the dataflow file gives input `port`, if any: the core's timeout for
    /// that stream (the kit watches it too, [`crate::Watch`]).
    pub fn max_age(&self, port: &str) -> Option<Duration> {
        self.env
            .max_age_ms
            .get(port)
            .filter(|ms| ms.is_finite() && **ms > 0.0)
            .map(|ms| Duration::from_secs_f64(ms * 1e-3))
    }

    /// The counters of input `port` on `key`, with its watch (and the watch's task) if the
    /// dataflow file gives the port a `max_age`.
    pub(crate) fn input_counters(
        &self,
        port: &str,
        key: &str,
        schema: &'static str,
    ) -> Arc<crate::ports::PortCounters> {
        let watch = self.max_age(port).map(|age| {
            let clock: Arc<dyn Clock> = Arc::new(self.clock);
            Arc::new(Watch::new(age, self.env.run_until_ns, clock))
        });
        if let Some(w) = &watch {
            let what = format!("{}.{port}", self.env.id);
            tokio::spawn(run(w.clone(), what, self.shutdown.clone()));
        }
        Arc::new(crate::ports::PortCounters::new(port, key, "input", schema).watched(watch))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::MockClock;

    fn watch(until: Option<u64>) -> (Watch, MockClock) {
        let clock = MockClock::new();
        let w = Watch::new(Duration::from_millis(20), until, Arc::new(clock.clone()));
        (w, clock)
    }

    #[test]
    fn nothing_is_silent_before_the_first_sample() {
        let (w, clock) = watch(None);
        clock.advance(Duration::from_secs(5));
        assert_eq!(w.check(), (None, None));
        assert_eq!(w.counts(), (0, Duration::ZERO));
    }

    #[test]
    fn a_silence_past_max_age_is_one_episode_and_its_end_is_said() {
        let (w, clock) = watch(None);
        for _ in 0..10 {
            assert_eq!(w.arrived(0), None);
            clock.advance(Duration::from_millis(1));
        }
        let (event, next) = w.check();
        assert_eq!(event, None);
        let next = next.expect("a deadline");
        assert!(next > Duration::from_millis(29) && next < Duration::from_millis(30));
        // The last sample came at 9 ms; it is 10 ms now.
        clock.advance(Duration::from_millis(19));
        assert_eq!(w.check().0, None, "20 ms is not past max_age");
        clock.advance(Duration::from_millis(2));
        assert_eq!(
            w.check().0,
            Some(WatchEvent::Silent {
                since: Duration::from_millis(22)
            })
        );
        clock.advance(Duration::from_millis(500));
        assert_eq!(w.check().0, None, "one episode, said once");
        assert_eq!(w.counts(), (1, Duration::from_millis(522)));
        assert_eq!(
            w.arrived(0),
            Some(WatchEvent::Back {
                after: Duration::from_millis(522)
            })
        );
        clock.advance(Duration::from_millis(1));
        assert_eq!(w.arrived(0), None);
        assert_eq!(w.counts(), (1, Duration::from_millis(522)));
    }

    #[test]
    fn the_last_sample_of_the_run_and_the_stop_end_the_watch() {
        let (w, clock) = watch(Some(1_000));
        w.arrived(999);
        w.arrived(1_000);
        clock.advance(Duration::from_secs(1));
        assert_eq!(w.check(), (None, None), "the stream ended with the run");
        let (w, clock) = watch(None);
        w.arrived(0);
        w.end();
        clock.advance(Duration::from_secs(1));
        assert_eq!(w.check(), (None, None), "the node stopped");
        assert_eq!(w.counts().0, 0);
    }
}
