//! When a run ends by itself: every clock at the duration, or released by a node that is done.
//! A run without a clock ends on a done announcement; when it plays recordings (`beamflow
//! replay` with every clock replaced), on the last player's: each player says it is done once it
//! has sent its last sample, and the others may still be sending.

use std::collections::BTreeMap;
use std::time::Duration;

use super::supervise::Outcome;

/// When the run ends by itself: every clock at the duration or released by a done node.
#[derive(Debug)]
pub(super) struct RunEnd {
    clocks: BTreeMap<String, bool>,
    limit_ns: Option<u64>,
    last_done: Option<String>,
    ended: bool,
    /// Players of recordings without a clock that have not said they are done.
    players: std::collections::BTreeSet<String>,
}

impl RunEnd {
    pub(super) fn new(clocks: Vec<String>, limit_ns: Option<u64>) -> Self {
        Self {
            clocks: clocks.into_iter().map(|c| (c, false)).collect(),
            limit_ns,
            last_done: None,
            ended: false,
            players: Default::default(),
        }
    }

    /// Without a clock, the run waits for each of these players to be done.
    pub(super) fn with_players(mut self, players: Vec<String>) -> Self {
        self.players = players.into_iter().collect();
        self
    }

    fn finished(&mut self, why: String) -> Option<String> {
        if self.ended || !self.clocks.values().all(|&v| v) {
            return None;
        }
        self.ended = true;
        Some(why)
    }

    /// Clock `id` reads `stamp_ns`.
    pub(super) fn tick(&mut self, id: &str, stamp_ns: u64) -> Option<String> {
        let limit = self.limit_ns?;
        if stamp_ns < limit || self.clocks.get(id).copied().unwrap_or(true) {
            return None;
        }
        self.clocks.insert(id.to_owned(), true);
        let d = Duration::from_nanos(limit);
        let why = match &self.last_done {
            Some(t) => format!("--for {d:?} of simulated time reached; {t}"),
            None => format!("--for {d:?} of simulated time reached"),
        };
        self.finished(why)
    }

    /// Node `id`, which reads from `from`, is done.
    pub(super) fn done(&mut self, id: &str, from: &[String], text: &str) -> Option<String> {
        let mut released = false;
        for c in std::iter::once(id.to_owned()).chain(from.iter().cloned()) {
            if let Some(v) = self.clocks.get_mut(&c) {
                *v = true;
                released = true;
            }
        }
        let why = format!("{id}: {text}");
        self.last_done = Some(why.clone());
        let player = self.players.remove(id);
        if self.clocks.is_empty() && player && !self.players.is_empty() {
            return None;
        }
        if self.clocks.is_empty() || released {
            self.finished(why)
        } else {
            None
        }
    }
}

/// Why the run ends now that node `id` ended with `outcome`, if it was a clock that failed for
/// good (no restart, or none left): simulated time stops for every node that reads it, so no
/// one could reach `--for` and the run would wait out its `--timeout`.
pub(super) fn clock_lost(clocks: &[String], id: &str, outcome: &Outcome) -> Option<String> {
    match outcome {
        Outcome::Failed { status, .. } if clocks.iter().any(|c| c == id) => Some(format!(
            "the clock `{id}` failed ({status}) and is not restarted: simulated time cannot go on"
        )),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::{Outcome, RunEnd, clock_lost};

    #[test]
    fn a_clock_that_failed_for_good_ends_the_run_and_nothing_else_does() {
        let clocks = vec!["plant".to_owned()];
        let failed = Outcome::Failed {
            restarts: 0,
            status: "signal 9".into(),
        };
        let why = clock_lost(&clocks, "plant", &failed).expect("ends");
        assert!(why.contains("`plant` failed (signal 9)"), "{why}");
        assert_eq!(clock_lost(&clocks, "pid", &failed), None);
        let finished = Outcome::Finished { restarts: 0 };
        assert_eq!(clock_lost(&clocks, "plant", &finished), None);
    }

    #[test]
    fn every_clock_must_reach_the_duration_or_be_released() {
        let mut e = RunEnd::new(vec!["arm".into(), "base".into()], Some(100));
        assert!(e.tick("arm", 150).is_none(), "the base still runs");
        assert!(
            e.done("explorer", &["mapper".into()], "x").is_none(),
            "not wired to a clock"
        );
        let why = e
            .done("explorer2", &["base".into()], "map complete")
            .expect("ends");
        assert!(why.contains("map complete"));
        assert!(e.tick("base", 500).is_none(), "ends once");

        let mut e = RunEnd::new(vec![], None);
        assert!(
            e.done("replay", &[], "log over").is_some(),
            "no clock: done ends the run"
        );

        let mut e = RunEnd::new(vec![], None).with_players(vec!["base".into(), "lidar".into()]);
        assert!(
            e.done("base", &[], "played 1001 samples").is_none(),
            "the lidar's player still plays"
        );
        let why = e
            .done("lidar", &[], "played 101 samples")
            .expect("the last player");
        assert!(why.contains("lidar"), "{why}");

        let mut e = RunEnd::new(vec![], None).with_players(vec!["base".into()]);
        assert!(
            e.done("explorer", &[], "map complete").is_some(),
            "a node that is not a player ends the run as before"
        );

        let mut e = RunEnd::new(vec!["base".into()], None);
        assert!(
            e.tick("base", u64::MAX).is_none(),
            "no duration: only a release ends it"
        );
        assert!(e.done("explorer", &["base".into()], "complete").is_some());
    }
}
