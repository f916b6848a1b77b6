//! The evaluator's pure core: scores from the streams alone, time from their stamps.
//!
//! Beam-to-target error: for every measured arm state at time t, the beam source and axis come
//! from forward kinematics of the measured joints (tool frame, z along the beam), the beam point
//! is the source + SAD · z, and the true target at t is interpolated linearly between the two
//! truth samples around t (a 100 Hz breathing truth: the interpolation error is below 1 µm). The
//! error is the distance from the beam point to the target; the off-axis distance is the
//! target's distance from the beam's line (what a dose sees). A state waits for the truth sample
//! after it; states newer than the last truth at the end are scored by extrapolating that truth
//! with its velocity, and counted. A state with no truth within 50 ms around it (the target's
//! node dead or frozen) is not scored, and counted: its truth would be made up.
//!
//! Limits are checked on what was *commanded* (every effort on the effort stream, every
//! setpoint's position and velocity) and on the measured state, each against the model's
//! limits: a plant that clamps a torque hides it in its state, not in the command.

use std::collections::{BTreeMap, VecDeque};

use beamflow_messages::{JointEffort, JointSetpoint, JointState, Target};
use beamflow_robots::arm::{ArmModel, forward};
use nalgebra::Vector3;
use serde::Serialize;

/// What the evaluator needs to know of the run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Config {
    /// Source-to-axis distance: the beam point is this far along the tool's z, m.
    pub sad_m: f64,
    /// States before this time (s) are not scored (the arm settling onto the target).
    pub score_after_s: f64,
}

/// Error statistics, mm.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Stats {
    /// Root mean square, mm.
    pub rms: f64,
    /// 95th percentile (nearest rank), mm.
    pub p95: f64,
    /// Largest, mm.
    pub max: f64,
}

impl Stats {
    /// Of `v` (m), in mm; `None` when empty.
    pub fn of(v: &[f64]) -> Option<Self> {
        if v.is_empty() {
            return None;
        }
        let mut s = v.to_vec();
        s.sort_by(f64::total_cmp);
        let rms = (s.iter().map(|e| e * e).sum::<f64>() / s.len() as f64).sqrt();
        Some(Self {
            rms: rms * 1e3,
            p95: s[((s.len() - 1) as f64 * 0.95).round() as usize] * 1e3,
            max: s[s.len() - 1] * 1e3,
        })
    }
}

/// Limit checks of one kind of sample.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct LimitCheck {
    /// Samples checked.
    pub samples: u64,
    /// Samples with at least one joint past a limit.
    pub violations: u64,
    /// The largest |value| / limit seen, over every joint and sample (position: how far past
    /// the nearer end, as a fraction of the range; 0 inside).
    pub max_fraction_of_limit: f64,
    /// The joint of the first violation, and what it was.
    pub first: Option<String>,
}

impl LimitCheck {
    fn check(&mut self, what: &str, t_s: f64, joint: &str, value: f64, limit: f64) -> bool {
        let fraction = value.abs() / limit;
        self.max_fraction_of_limit = self.max_fraction_of_limit.max(fraction);
        // A NaN is past every limit.
        let over = !(value.abs() <= limit * (1.0 + 1e-9));
        if over && self.first.is_none() {
            self.first = Some(format!(
                "{what} of {joint} = {value:.6} at {t_s:.3} s (limit {limit})"
            ));
        }
        over
    }

    fn check_position(&mut self, t_s: f64, joint: &str, q: f64, lower: f64, upper: f64) -> bool {
        let past = (lower - q).max(q - upper).max(0.0) / (upper - lower);
        self.max_fraction_of_limit = self.max_fraction_of_limit.max(past);
        let over = !(q >= lower - 1e-9 && q <= upper + 1e-9);
        if over && self.first.is_none() {
            self.first = Some(format!(
                "position of {joint} = {q:.6} rad at {t_s:.3} s (limits [{lower}, {upper}])"
            ));
        }
        over
    }

    fn count(&mut self, violated: bool) {
        self.samples += 1;
        self.violations += u64::from(violated);
    }
}

/// The evaluation of a run, as written to its summary.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Evaluation {
    /// States received.
    pub states: u64,
    /// States missing from the state stream (gaps in its `seq`).
    pub states_missing: u64,
    /// Truth samples received.
    pub truth_samples: u64,
    /// States scored (at or after `score_after_s`, with a truth).
    pub scored: u64,
    /// Of those, scored by extrapolating the last truth (no truth after them).
    pub scored_by_extrapolation: u64,
    /// States not scored: no truth within [`MAX_TRUTH_GAP_S`] around them (the target's node
    /// dead or frozen). A beam on for one counts as `beam.beam_on_unscored`.
    pub unscored_truth_gap: u64,
    /// Beam point to target, mm.
    pub beam_point_error_mm: Option<Stats>,
    /// Target's distance from the beam's line, mm.
    pub off_axis_mm: Option<Stats>,
    /// Commanded torques (the effort stream) against the torque limits.
    pub commanded_effort: LimitCheck,
    /// Commanded setpoint positions against the position limits.
    pub setpoint_position: LimitCheck,
    /// Commanded setpoint velocities against the speed limits.
    pub setpoint_velocity: LimitCheck,
    /// Measured positions, speeds and torques against the limits.
    pub state_limits: LimitCheck,
    /// States with a joint at (within 1 µrad of) a position limit: the arm on a hard stop,
    /// seen from outside the plant.
    pub at_limit_states: u64,
    /// Samples that did not fit the model (wrong joint count).
    pub malformed: u64,
    /// Silences of the effort stream (a controller lost) and what the arm did in each.
    pub controller_losses: Vec<crate::stops::Loss>,
    /// The tracker's holds (its status `Stale` or `Holding`, or silent) and how still the
    /// arm was in each, when its status is wired.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub holds: Option<crate::stops::Holds>,
    /// With the treatment's beam stream wired: the true error on beam-on states and the MU
    /// from the beam-on periods.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub beam: Option<crate::beam::BeamScore>,
}

/// The widest gap of the truth a state is scored across, s: five periods of the 100 Hz truth.
pub const MAX_TRUTH_GAP_S: f64 = 0.05;

/// The most truth samples kept while no state says which are still needed.
const MAX_TRUTH: usize = 1000;

/// A measured state waiting for its truth: (t, beam source, beam axis, stamp, whether it is
/// in the statistics).
type Pending = (f64, Vector3<f64>, Vector3<f64>, u64, bool);

/// Scores a tracking run from its streams.
pub struct Evaluator {
    model: ArmModel,
    config: Config,
    truth: VecDeque<Target>,
    /// Measured states waiting for a truth sample at or after their stamp: (t, beam source,
    /// beam axis, stamp, whether it is in the statistics).
    pending: VecDeque<Pending>,
    /// The error of each scored state by its stamp, m.
    by_stamp: BTreeMap<u64, f64>,
    last_seq: Option<u64>,
    /// The newest state's time, s: later states need the truth from the last sample before it.
    last_state_t: Option<f64>,
    errors: Vec<f64>,
    off_axis: Vec<f64>,
    stops: crate::stops::Stops,
    /// Tracker statuses received.
    statuses: u64,
    out: Evaluation,
}

impl Evaluator {
    /// An evaluator of runs of `model`.
    pub fn new(model: ArmModel, config: Config) -> Self {
        Self {
            model,
            config,
            truth: VecDeque::new(),
            pending: VecDeque::new(),
            by_stamp: BTreeMap::new(),
            last_seq: None,
            last_state_t: None,
            errors: Vec::new(),
            off_axis: Vec::new(),
            stops: Default::default(),
            statuses: 0,
            out: Evaluation::default(),
        }
    }

    /// A measured arm state.
    pub fn on_state(&mut self, s: &JointState) {
        self.out.states += 1;
        // Saturating: a `seq` from the network can be anything, up to u64::MAX.
        if let Some(last) = self.last_seq
            && s.header.seq > last.saturating_add(1)
        {
            self.out.states_missing = self
                .out
                .states_missing
                .saturating_add(s.header.seq - last - 1);
        }
        self.last_seq = Some(self.last_seq.map_or(s.header.seq, |l| l.max(s.header.seq)));
        let Some(q) = self.model.jvec(&s.position) else {
            self.out.malformed += 1;
            return;
        };
        let t = s.header.stamp_s();
        self.last_state_t = Some(self.last_state_t.map_or(t, |l| l.max(t)));
        let mut violated = false;
        let mut at_limit = false;
        for (i, j) in self.model.joints.iter().enumerate() {
            let l = &j.limits;
            at_limit |= (s.position[i] - l.lower_rad).abs() < 1e-6
                || (s.position[i] - l.upper_rad).abs() < 1e-6;
            let c = &mut self.out.state_limits;
            violated |= c.check_position(t, &j.name, s.position[i], l.lower_rad, l.upper_rad);
            let qd = s.velocity.get(i).copied().unwrap_or(0.0);
            violated |= c.check("speed", t, &j.name, qd, l.velocity_rad_s);
            let tau = s.effort.get(i).copied().unwrap_or(0.0);
            violated |= c.check("torque", t, &j.name, tau, l.effort_nm);
        }
        self.out.state_limits.count(violated);
        self.out.at_limit_states += u64::from(at_limit);
        let tool = forward(&self.model, &q).world_from_tool;
        let axis: Vector3<f64> = tool.rotation.column(2).into_owned();
        let beam_point = tool.translation + axis * self.config.sad_m;
        self.stops
            .on_state(s.header.stamp_ns, beam_point, s.safety, at_limit);
        // Every state's error is kept by stamp (a beam on during the settling is scored too);
        // only those from `score_after_s` on are in the tracking statistics.
        let counted = t >= self.config.score_after_s;
        self.pending
            .push_back((t, tool.translation, axis, s.header.stamp_ns, counted));
        self.score_pending(false);
    }

    /// A true target sample.
    pub fn on_truth(&mut self, target: &Target) {
        self.out.truth_samples += 1;
        if self
            .truth
            .back()
            .is_some_and(|b| target.header.stamp_ns <= b.header.stamp_ns)
        {
            return;
        }
        self.truth.push_back(target.clone());
        self.score_pending(false);
    }

    /// A commanded torque.
    pub fn on_effort(&mut self, e: &JointEffort) {
        if e.effort.len() != self.model.dof() {
            self.out.malformed += 1;
            return;
        }
        self.stops.on_effort(e.header.stamp_ns);
        let t = e.header.stamp_s();
        let mut violated = false;
        for (j, tau) in self.model.joints.iter().zip(&e.effort) {
            violated |=
                self.out
                    .commanded_effort
                    .check("torque", t, &j.name, *tau, j.limits.effort_nm);
        }
        self.out.commanded_effort.count(violated);
    }

    /// Whether a beam was on for the state at `stamp_ns` (the tracker's status or the
    /// treatment's beam).
    pub fn on_beam(&mut self, stamp_ns: u64, on: bool) {
        self.stops.on_beam(stamp_ns, on);
    }

    /// The tracker's status for the state at `stamp_ns`: whether it holds the arm still.
    pub fn on_status(&mut self, stamp_ns: u64, holding: bool) {
        self.statuses += 1;
        self.stops.on_status(stamp_ns, holding);
    }

    /// A commanded setpoint.
    pub fn on_setpoint(&mut self, sp: &JointSetpoint) {
        let n = self.model.dof();
        if sp.position.len() != n || sp.velocity.len() != n {
            self.out.malformed += 1;
            return;
        }
        let t = sp.header.stamp_s();
        let (mut bad_q, mut bad_v) = (false, false);
        for (i, j) in self.model.joints.iter().enumerate() {
            let l = &j.limits;
            bad_q |= self.out.setpoint_position.check_position(
                t,
                &j.name,
                sp.position[i],
                l.lower_rad,
                l.upper_rad,
            );
            bad_v |= self.out.setpoint_velocity.check(
                "speed",
                t,
                &j.name,
                sp.velocity[i],
                l.velocity_rad_s,
            );
        }
        self.out.setpoint_position.count(bad_q);
        self.out.setpoint_velocity.count(bad_v);
    }

    /// Whether the truth samples around `t` are at most [`MAX_TRUTH_GAP_S`] apart (or, past
    /// the last one or before the first, that close to it).
    fn truth_near(&self, t: f64) -> bool {
        let after = self.truth.iter().position(|s| s.header.stamp_s() >= t);
        let gap = match after {
            Some(0) => self.truth.front().map(|s| s.header.stamp_s() - t),
            Some(i) => Some(self.truth[i].header.stamp_s() - self.truth[i - 1].header.stamp_s()),
            None => self.truth.back().map(|s| t - s.header.stamp_s()),
        };
        gap.is_some_and(|g| g <= MAX_TRUTH_GAP_S)
    }

    /// The target at `t` from the truth around it, and whether it was extrapolated.
    fn target_at(&self, t: f64) -> Option<(Vector3<f64>, bool)> {
        let after = self.truth.iter().position(|s| s.header.stamp_s() >= t);
        let (a, b) = match after {
            Some(0) => (self.truth.front()?, None),
            Some(i) => (&self.truth[i - 1], Some(&self.truth[i])),
            None => (self.truth.back()?, None),
        };
        let pa = Vector3::from(a.position);
        let ta = a.header.stamp_s();
        Some(match b {
            Some(b) => {
                let tb = b.header.stamp_s();
                let w = if tb > ta { (t - ta) / (tb - ta) } else { 0.0 };
                (pa + (Vector3::from(b.position) - pa) * w, false)
            }
            // Before the first truth or past the last: along the sample's velocity.
            None => (pa + Vector3::from(a.velocity) * (t - ta), after.is_none()),
        })
    }

    /// Scores the pending states that have a truth sample after them (all of them at the end).
    fn score_pending(&mut self, at_end: bool) {
        while let Some(&(t, source, axis, stamp, counted)) = self.pending.front() {
            let covered = self.truth.back().is_some_and(|b| b.header.stamp_s() >= t);
            // At the end, a state past the last truth is scored along its velocity.
            let extrapolate = at_end && !self.truth.is_empty();
            if !(covered || extrapolate) {
                break;
            }
            self.pending.pop_front();
            let Some((target, extrapolated)) = self.target_at(t) else {
                break;
            };
            // No truth near the state (the target's node dead or frozen): not scored, rather
            // than scored against a truth made up across the gap.
            if !self.truth_near(t) {
                self.out.unscored_truth_gap += 1;
                continue;
            }
            let beam_point = source + axis * self.config.sad_m;
            let error = (beam_point - target).norm();
            self.by_stamp.insert(stamp, error);
            if !counted {
                continue;
            }
            self.errors.push(error);
            let rel = target - source;
            self.off_axis.push((rel - axis * rel.dot(&axis)).norm());
            self.out.scored += 1;
            self.out.scored_by_extrapolation += u64::from(extrapolated);
        }
        // Keep the truth a state may still need: the last sample before the oldest pending
        // state, or before the newest state seen (a state not yet here comes after it), onwards.
        // Pruned by the states alone, the samples a state is scored with do not depend on
        // whether the truth after it arrived before it or after.
        let bound = self.pending.front().map(|p| p.0).or(self.last_state_t);
        while self.truth.len() > 2 && bound.is_some_and(|t| self.truth[1].header.stamp_s() <= t) {
            self.truth.pop_front();
        }
        // No state yet (a silent plant): a bounded history.
        while self.truth.len() > MAX_TRUTH {
            self.truth.pop_front();
        }
    }

    /// The true error (m) of every state with a truth around it (from the start, not only
    /// from `score_after_s`), by stamp.
    pub fn errors_by_stamp(&self) -> &BTreeMap<u64, f64> {
        &self.by_stamp
    }

    /// States waiting for a truth sample after them.
    pub fn pending_states(&self) -> usize {
        self.pending.len()
    }

    /// The evaluation so far, with every pending state scored.
    pub fn finish(&mut self) -> Evaluation {
        self.score_pending(true);
        let mut out = self.out.clone();
        out.beam_point_error_mm = Stats::of(&self.errors);
        out.off_axis_mm = Stats::of(&self.off_axis);
        out.controller_losses = self.stops.losses();
        out.holds = (self.statuses > 0).then(|| self.stops.holds());
        out
    }
}

#[cfg(test)]
mod tests;
