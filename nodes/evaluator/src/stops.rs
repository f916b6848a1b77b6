//! Controller losses, scored from the streams (issue 16): a silence of the effort stream, what
//! the arm did during it (from the measured states: how far the beam point moved from where it
//! was at the last effort, whether a joint reached its limit), when the arm reported its safety
//! stop (the state's `safety`), when it braked, when it was taken over again, and whether a
//! beam was on while it was stopped. None of it comes from the plant's own counters.

use std::collections::BTreeMap;

use beamflow_messages::SafetyCode;
use nalgebra::Vector3;
use serde::Serialize;

/// A silence of the effort stream longer than this (simulated time) is a controller loss, ns
/// (ten periods of the 1 kHz loop).
pub const SILENCE_NS: u64 = 10_000_000;

/// Beam samples kept while their state has not come yet.
const MAX_EARLY_BEAMS: usize = 10_000;

/// One controller loss.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Loss {
    /// `silence`: the effort stream stopped (a dead controller, a cut link). `arm stop`: the
    /// arm reported a safety stop while efforts kept their stamps (a frozen controller whose
    /// late answers came after all): its times count from the last state under command.
    pub kind: &'static str,
    /// The stamp of the last effort before the silence (of the last state under command
    /// before an `arm stop`), s.
    pub last_effort_s: f64,
    /// From the last effort to the first state reporting a safety stop, ms.
    pub safety_stop_after_ms: Option<f64>,
    /// From the last effort to the first state reporting the arm braked, ms.
    pub braked_after_ms: Option<f64>,
    /// From the last effort to the state after its last beam-on sample (the tracker's status
    /// or the treatment's beam) in the loss, ms: the beam is known off from there on. With no
    /// beam-on sample in the loss, to its first state. `None` with no beam sample at all.
    /// (Not the first beam-off sample: a real-time run loses a few status samples under load,
    /// and a state whose sample was lost said nothing either way.)
    pub beam_off_after_ms: Option<f64>,
    /// States of the loss up to that point whose beam sample never came.
    pub beam_unseen_states: u64,
    /// From the last effort to the first state under command again with efforts flowing, s.
    pub recovered_after_s: Option<f64>,
    /// The furthest the beam point got from where it was at the last effort, until the
    /// recovery (or the end), mm.
    pub max_beam_drift_mm: f64,
    /// States with a joint at (within 1 µrad of) a position limit during the loss.
    pub at_limit_states: u64,
    /// Beam-on samples stamped while the arm reported a safety stop.
    pub beam_on_while_stopped: u64,
}

/// A silence of the tracker's status this long (simulated time) is a hold by the PID, ns
/// (fifty periods of the 1 kHz loop: a tracker late under load is not a hold).
pub const STATUS_SILENCE_NS: u64 = 50_000_000;

/// Holds most kept in the list (the counts cover them all).
const MAX_HOLDS_LISTED: usize = 20;

/// One hold of the arm (see [`Stops::holds`]).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Hold {
    /// `tracker holds` (its status said `Stale` or `Holding`) or `status silent`.
    pub cause: &'static str,
    /// The stamp of its first state, s.
    pub start_s: f64,
    /// To its last held state, s.
    pub duration_s: f64,
    /// The furthest the beam point got from where it was at the start, mm.
    pub max_drift_mm: f64,
    /// States with a joint at a position limit during it.
    pub at_limit_states: u64,
}

/// The holds of a run.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Holds {
    /// Holds found.
    pub count: u64,
    /// The longest, s.
    pub longest_s: f64,
    /// The largest drift of any, mm.
    pub max_drift_mm: f64,
    /// States at a position limit in any.
    pub at_limit_states: u64,
    /// The first [`MAX_HOLDS_LISTED`].
    pub list: Vec<Hold>,
}

impl Holds {
    fn push(&mut self, h: Hold) {
        self.count += 1;
        self.longest_s = self.longest_s.max(h.duration_s);
        self.max_drift_mm = self.max_drift_mm.max(h.max_drift_mm);
        self.at_limit_states += h.at_limit_states;
        if self.list.len() < MAX_HOLDS_LISTED {
            self.list.push(h);
        }
    }
}

/// A measured state, as much of it as the losses need (32 bytes: a whole run is kept).
#[derive(Debug, Clone, Copy)]
struct Rec {
    stamp: u64,
    point: [f32; 3],
    /// The state reported a safety stop (braking, braked, unknown).
    stopped: bool,
    braked: bool,
    at_limit: bool,
    /// The beam sample for this state: none yet, off, on.
    beam: Option<bool>,
    /// The tracker's status for this state: none yet, moving the arm, holding it still.
    hold: Option<bool>,
}

/// Finds and scores controller losses. Everything depends on the stamps alone, not on the
/// order the streams arrive in: the efforts are kept as runs of stamps (stamps closer than
/// [`SILENCE_NS`] are one run, whatever order they came in), the states as a list, and the
/// losses (the gaps between runs) are worked out at the end.
#[derive(Debug, Default)]
pub struct Stops {
    /// Effort runs: first stamp → last stamp.
    runs: BTreeMap<u64, u64>,
    states: Vec<Rec>,
    /// Beam samples whose state has not come yet.
    early_beams: BTreeMap<u64, bool>,
    /// Tracker statuses (holding or not) whose state has not come yet.
    early_holds: BTreeMap<u64, bool>,
}

impl Stops {
    /// An effort was commanded for the state at `stamp_ns`.
    pub fn on_effort(&mut self, t: u64) {
        let (mut start, mut end) = (t, t);
        if let Some((&s, &e)) = self.runs.range(..=t).next_back()
            && t <= e.saturating_add(SILENCE_NS)
        {
            self.runs.remove(&s);
            start = s;
            end = e.max(t);
        }
        while let Some((&s, &e)) = self.runs.range(start..).next()
            && s <= end.saturating_add(SILENCE_NS)
        {
            self.runs.remove(&s);
            end = end.max(e);
        }
        self.runs.insert(start, end);
    }

    /// A measured state: its stamp, beam point, safety state, and whether a joint is at a limit.
    pub fn on_state(
        &mut self,
        stamp_ns: u64,
        beam_point: Vector3<f64>,
        safety: Option<SafetyCode>,
        at_limit: bool,
    ) {
        self.states.push(Rec {
            stamp: stamp_ns,
            point: [
                beam_point.x as f32,
                beam_point.y as f32,
                beam_point.z as f32,
            ],
            stopped: safety.is_some(),
            braked: safety == Some(SafetyCode::Braked),
            at_limit,
            beam: self.early_beams.remove(&stamp_ns),
            hold: self.early_holds.remove(&stamp_ns),
        });
    }

    /// The state at `stamp_ns`, if it came. States come in stamp order from their one
    /// publisher: the newest are searched first.
    fn rec_at(states: &mut [Rec], stamp_ns: u64) -> Option<&mut Rec> {
        let recent = states
            .iter()
            .rev()
            .take(64)
            .position(|r| r.stamp == stamp_ns);
        let i = match recent {
            Some(back) => states.len() - 1 - back,
            None => states.partition_point(|r| r.stamp < stamp_ns),
        };
        states.get_mut(i).filter(|r| r.stamp == stamp_ns)
    }

    /// The tracker's status for the state at `stamp_ns`: whether it holds the arm still
    /// (`Stale`, `Holding`) or moves it.
    pub fn on_status(&mut self, stamp_ns: u64, holding: bool) {
        match Self::rec_at(&mut self.states, stamp_ns) {
            Some(r) => r.hold = Some(holding),
            None if self.early_holds.len() < MAX_EARLY_BEAMS => {
                self.early_holds.insert(stamp_ns, holding);
            }
            None => {}
        }
    }

    /// Every hold of the arm by its tracker, and how still it was: the states the tracker's
    /// status says it holds (`Stale`, `Holding`), and those in a silence of the status of
    /// [`STATUS_SILENCE_NS`] or more (a dead or frozen tracker: the PID holds its last
    /// setpoint). The drift of a hold is the furthest the beam point got from where it was at
    /// the hold's start (the last state with a status, for a silence).
    pub fn holds(&mut self) -> Holds {
        self.states.sort_by_key(|r| r.stamp);
        let mut out = Holds::default();
        let mut open: Option<Hold> = None;
        let mut anchor = [0.0f32; 3];
        let mut last_status: Option<&Rec> = None;
        for r in &self.states {
            let silent = r.hold.is_none()
                && last_status.is_some_and(|l| r.stamp >= l.stamp + STATUS_SILENCE_NS);
            let held = r.hold == Some(true) || silent;
            if held && open.is_none() {
                let (from, cause) = match (r.hold, last_status) {
                    (None, Some(l)) => (l, "status silent"),
                    _ => (r, "tracker holds"),
                };
                anchor = from.point;
                open = Some(Hold {
                    cause,
                    start_s: from.stamp as f64 * 1e-9,
                    ..Default::default()
                });
            }
            if let Some(h) = open.as_mut() {
                if held {
                    h.duration_s = r.stamp as f64 * 1e-9 - h.start_s;
                    let d: f32 = (0..3).map(|k| (r.point[k] - anchor[k]).powi(2)).sum();
                    h.max_drift_mm = h.max_drift_mm.max(f64::from(d.sqrt()) * 1e3);
                    h.at_limit_states += u64::from(r.at_limit);
                } else if r.hold == Some(false) {
                    out.push(open.take().expect("open"));
                }
            }
            if r.hold.is_some() {
                last_status = Some(r);
            }
        }
        if let Some(h) = open {
            out.push(h);
        }
        out
    }

    /// A beam sample (the tracker's status or the treatment's beam) for the state at
    /// `stamp_ns`.
    pub fn on_beam(&mut self, stamp_ns: u64, on: bool) {
        match Self::rec_at(&mut self.states, stamp_ns) {
            Some(r) => r.beam = Some(on),
            None if self.early_beams.len() < MAX_EARLY_BEAMS => {
                self.early_beams.insert(stamp_ns, on);
            }
            None => {}
        }
    }

    /// Every loss: each gap of the effort stream after the arm was first under command with
    /// efforts flowing (before, it waits for its first controller: the start, not a loss).
    pub fn losses(&mut self) -> Vec<Loss> {
        self.states.sort_by_key(|r| r.stamp);
        let runs: Vec<(u64, u64)> = self.runs.iter().map(|(&s, &e)| (s, e)).collect();
        let in_run = |t: u64| {
            runs.iter()
                .any(|&(s, e)| t >= s && t <= e.saturating_add(SILENCE_NS))
        };
        let Some(commanded) = self
            .states
            .iter()
            .find(|r| !r.stopped && in_run(r.stamp))
            .map(|r| r.stamp)
        else {
            return Vec::new();
        };
        let last_state = self.states.last().map_or(0, |r| r.stamp);
        let mut gaps: Vec<(u64, Option<u64>)> =
            runs.windows(2).map(|w| (w[0].1, Some(w[1].0))).collect();
        if let Some(&(_, end)) = runs.last()
            && last_state > end + SILENCE_NS
        {
            gaps.push((end, None));
        }
        let mut losses: Vec<Loss> = gaps
            .into_iter()
            .filter(|&(a, _)| a >= commanded)
            .map(|(a, b)| self.loss(a, b, "silence"))
            .collect();
        // Stops the arm reported outside every silence.
        let covered: Vec<(u64, u64)> = losses
            .iter()
            .map(|l| {
                let a = (l.last_effort_s * 1e9).round() as u64;
                let b = l
                    .recovered_after_s
                    .map_or(u64::MAX, |r| a + (r * 1e9).round() as u64);
                (a, b)
            })
            .collect();
        let mut prev: Option<&Rec> = None;
        for r in &self.states {
            if r.stopped
                && r.stamp > commanded
                && prev.is_some_and(|p| !p.stopped)
                && !covered.iter().any(|&(a, b)| r.stamp > a && r.stamp <= b)
                && let Some(p) = prev
            {
                losses.push(self.loss(p.stamp, Some(p.stamp), "arm stop"));
            }
            prev = Some(r);
        }
        losses.sort_by(|a, b| a.last_effort_s.total_cmp(&b.last_effort_s));
        losses
    }

    /// The loss from the last effort at `a` to the next at `b` (none: to the end).
    fn loss(&self, a: u64, b: Option<u64>, kind: &'static str) -> Loss {
        let at = self.states.partition_point(|r| r.stamp <= a);
        let anchor = at.checked_sub(1).map_or_else(
            || self.states.get(at).map(|r| r.point),
            |i| Some(self.states[i].point),
        );
        let anchor = anchor.map_or_else(Vector3::zeros, |p| {
            Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))
        });
        let mut loss = Loss {
            kind,
            last_effort_s: a as f64 * 1e-9,
            ..Default::default()
        };
        let ms = |t: u64| (t - a) as f64 * 1e-6;
        let mut stopped_at = None;
        // The state after the last beam-on sample, and whether a beam-off sample came since.
        let mut off: Option<u64> = None;
        let mut off_seen = false;
        // States since then with no beam sample, until the first beam-off sample.
        let mut unseen = 0;
        let mut seen = false;
        for r in &self.states[at..] {
            if b.is_some_and(|b| r.stamp >= b) && !r.stopped {
                loss.recovered_after_s = Some(ms(r.stamp) * 1e-3);
                break;
            }
            let p = Vector3::new(
                f64::from(r.point[0]),
                f64::from(r.point[1]),
                f64::from(r.point[2]),
            );
            loss.max_beam_drift_mm = loss.max_beam_drift_mm.max((p - anchor).norm() * 1e3);
            loss.at_limit_states += u64::from(r.at_limit);
            if r.stopped && stopped_at.is_none() {
                stopped_at = Some(r.stamp);
                loss.safety_stop_after_ms = Some(ms(r.stamp));
            }
            if r.braked && loss.braked_after_ms.is_none() {
                loss.braked_after_ms = Some(ms(r.stamp));
            }
            if off.is_none() {
                off = Some(r.stamp);
                off_seen = false;
                unseen = 0;
            }
            match r.beam {
                Some(true) => {
                    seen = true;
                    off = None;
                    loss.beam_on_while_stopped += u64::from(r.stopped);
                }
                Some(false) => {
                    seen = true;
                    off_seen = true;
                }
                None if !off_seen => unseen += 1,
                None => {}
            }
        }
        if seen && let Some(t) = off {
            loss.beam_off_after_ms = Some(ms(t));
            loss.beam_unseen_states = unseen;
        }
        loss
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn a_silence_is_found_scored_and_closed_on_recovery() {
        let mut s = Stops::default();
        let p = |mm: f64| Vector3::new(mm * 1e-3, 0.0, 0.0);
        // Before any effort: the start, not a loss.
        for k in 0..20 {
            s.on_state(k * MS, p(0.0), Some(SafetyCode::Braked), false);
        }
        assert!(s.losses().is_empty());
        for k in 20..100 {
            s.on_state(k * MS, p(k as f64 * 0.01), None, false);
            s.on_effort(k * MS);
            s.on_beam(k * MS, true);
        }
        // The controller dies after the effort for 99 ms; the arm goes on 20 ms, then stops.
        for k in 100..300 {
            let safety = match k {
                ..120 => None,
                120..123 => Some(SafetyCode::Braking),
                _ => Some(SafetyCode::Braked),
            };
            let x = 0.99 + (k.min(122) - 99) as f64 * 0.01;
            s.on_state(k * MS, p(x), safety, false);
            s.on_beam(k * MS, k < 120);
        }
        let l = &s.losses()[0];
        assert_eq!(l.last_effort_s, 0.099);
        assert_eq!(l.safety_stop_after_ms, Some(21.0));
        assert_eq!(l.braked_after_ms, Some(24.0));
        assert_eq!(l.beam_off_after_ms, Some(21.0));
        assert_eq!(l.beam_unseen_states, 0);
        assert!((l.max_beam_drift_mm - 0.23).abs() < 1e-6, "{l:?}");
        assert_eq!(l.recovered_after_s, None);
        // A controller is back.
        for k in 300..320 {
            s.on_effort(k * MS);
            s.on_state(
                k * MS,
                p(1.12),
                (k < 310).then_some(SafetyCode::Braked),
                false,
            );
        }
        let l = &s.losses()[0];
        assert!((l.recovered_after_s.expect("recovered") - 0.211).abs() < 1e-9);
        // A beam-on sample stamped inside the stop, arriving late, is still counted.
        s.on_beam(200 * MS, true);
        assert_eq!(s.losses()[0].beam_on_while_stopped, 1);
        assert_eq!(s.losses().len(), 1);
    }

    /// Beam samples lost on the way (a real-time run under load): the beam is off from the
    /// state after its last beam-on sample, and the states whose sample is missing until the
    /// first beam-off sample are counted, not taken for a late beam-off.
    #[test]
    fn lost_beam_samples_neither_delay_the_beam_off_nor_hide_a_beam_on() {
        let mut s = Stops::default();
        for k in 0..100 {
            s.on_state(k * MS, Vector3::zeros(), None, false);
            s.on_effort(k * MS);
            s.on_beam(k * MS, true);
        }
        // Dead after 99 ms; stopped at 120 ms; beam on to 119 ms, then its samples of
        // 120..135 lost, off from 135.
        for k in 100..200 {
            let safety = (k >= 120).then_some(SafetyCode::Braked);
            s.on_state(k * MS, Vector3::zeros(), safety, false);
            if !(120..135).contains(&k) {
                s.on_beam(k * MS, k < 120);
            }
        }
        let l = &s.losses()[0];
        assert_eq!(l.safety_stop_after_ms, Some(21.0));
        assert_eq!(l.beam_off_after_ms, Some(21.0));
        assert_eq!(l.beam_unseen_states, 15);
        assert_eq!(l.beam_on_while_stopped, 0);
        // One of them was on after all (arriving late): the beam was on into the stop.
        s.on_beam(130 * MS, true);
        let l = &s.losses()[0];
        assert_eq!(l.beam_off_after_ms, Some(32.0));
        assert_eq!(l.beam_on_while_stopped, 1);
        assert_eq!(l.beam_unseen_states, 4);
    }

    /// The losses depend on the stamps, not on which stream came first: the same run with
    /// every effort arriving after every state (and in reverse) gives the same losses.
    #[test]
    fn the_losses_do_not_depend_on_arrival_order() {
        let p = |k: u64| Vector3::new(k as f64 * 1e-5, 0.0, 0.0);
        let effort_ticks: Vec<u64> = (0..100).chain(150..400).chain(420..500).collect();
        let state = |s: &mut Stops, k: u64| {
            let stopped = (125..160).contains(&k);
            let safety = stopped.then_some(SafetyCode::Braked);
            s.on_state(k * MS, p(k.min(125)), safety, false);
        };
        let mut in_order = Stops::default();
        for k in 0..500 {
            state(&mut in_order, k);
            if effort_ticks.contains(&k) {
                in_order.on_effort(k * MS);
            }
        }
        let mut late = Stops::default();
        for k in 0..500 {
            state(&mut late, k);
        }
        for &k in effort_ticks.iter().rev() {
            late.on_effort(k * MS);
        }
        let losses = in_order.losses();
        assert_eq!(losses.len(), 2, "{losses:?}");
        assert_eq!(losses[0].safety_stop_after_ms, Some(26.0));
        assert_eq!(losses[1].safety_stop_after_ms, None, "a 20 ms gap, no stop");
        assert_eq!(losses, late.losses());
    }

    /// A frozen controller's late answers fill the effort stamps, yet the arm stopped: the
    /// state stream says so, and that is a loss too.
    #[test]
    fn a_stop_the_arm_reports_with_no_gap_in_the_efforts_is_an_arm_stop() {
        let mut s = Stops::default();
        for k in 0..400 {
            let safety = (200..260).contains(&k).then_some(SafetyCode::Braked);
            s.on_state(k * MS, Vector3::zeros(), safety, false);
            s.on_effort(k * MS);
        }
        let l = s.losses();
        assert_eq!(l.len(), 1, "{l:?}");
        assert_eq!(l[0].kind, "arm stop");
        assert_eq!(l[0].last_effort_s, 0.199);
        assert!((l[0].recovered_after_s.expect("back") - 0.061).abs() < 1e-9);
    }

    #[test]
    fn holds_by_status_and_by_silence_are_found_with_their_drift() {
        let mut s = Stops::default();
        let p = |mm: f64| Vector3::new(0.0, mm * 1e-3, 0.0);
        // Tracking: moving, never a hold.
        for k in 0..100 {
            s.on_state(k * MS, p(k as f64), None, false);
            s.on_status(k * MS, false);
        }
        // The tracker holds (stale) from 100 ms to 199 ms, creeping 0.5 mm; the status of some
        // states comes before them.
        for k in 100..200 {
            if k % 2 == 0 {
                s.on_status(k * MS, true);
            }
            s.on_state(k * MS, p(100.0 + (k - 100) as f64 * 0.005), None, false);
            if k % 2 == 1 {
                s.on_status(k * MS, true);
            }
        }
        // Tracking again, then the status stops at 299 ms: a late status under 50 ms is no
        // hold, a silence of 50 ms or more is one from the last status on.
        for k in 200..300 {
            s.on_state(k * MS, p(k as f64), None, false);
            if k % 40 != 0 {
                s.on_status(k * MS, false);
            }
        }
        for k in 300..500 {
            s.on_state(k * MS, p(299.0 + (k - 300) as f64 * 0.001), None, k == 450);
        }
        let h = s.holds();
        assert_eq!(h.count, 2, "{h:?}");
        let (a, b) = (&h.list[0], &h.list[1]);
        assert_eq!(a.cause, "tracker holds");
        assert!((a.start_s - 0.100).abs() < 1e-9 && (a.duration_s - 0.099).abs() < 1e-9);
        assert!((a.max_drift_mm - 0.495).abs() < 1e-4, "{a:?}");
        assert_eq!(b.cause, "status silent");
        assert!((b.start_s - 0.299).abs() < 1e-9, "{b:?}");
        assert!((b.duration_s - 0.200).abs() < 1e-9, "{b:?}");
        assert!((b.max_drift_mm - 0.199).abs() < 1e-3, "{b:?}");
        assert_eq!(h.at_limit_states, 1);
        assert!(
            (h.longest_s - 0.2).abs() < 1e-9 && (h.max_drift_mm - a.max_drift_mm).abs() < 1e-12
        );
    }
}
