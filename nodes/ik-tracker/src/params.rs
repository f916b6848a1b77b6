//! The tracker's parameters, their defaults and range checks.

use beamflow_kit::{ParamError, parse_params};
use serde::Deserialize;

/// Parameters.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Arm description (relative to the dataflow file's folder).
    pub model: String,
    /// Source-to-target distance along the beam (tool z), m. 0: the tool point is on the target
    /// (the report's demo: the tool draws the circle).
    #[serde(default)]
    pub sad_m: f64,
    /// Predict the target across the imaging latency.
    #[serde(default = "default_true")]
    pub prediction: bool,
    /// Predictor history window, s.
    #[serde(default = "default_window")]
    pub predictor_window_s: f64,
    /// Long window of the predictor (principal axis and across-axis drift), s.
    #[serde(default = "default_axis_window")]
    pub predictor_axis_window_s: f64,
    /// Observations spreading less than this over the long window (RMS, m) are a still
    /// target: the prediction is their mean, not an extrapolation of their noise.
    #[serde(default = "default_still")]
    pub predictor_still_m: f64,
    /// Joint speeds are commanded up to this fraction of each limit: below the joint PID's
    /// speed guard (0.6), so the arm can follow the command and never runs behind it.
    #[serde(default = "default_speed_fraction")]
    pub speed_fraction: f64,
    /// Predict this far past the current state's time (the controller's pipeline), s.
    #[serde(default = "default_lookahead")]
    pub lookahead_s: f64,
    /// An observation acquired longer ago than this (its stamp, simulation time) is stale
    /// however lately it arrived, s: the imaging latency (0.115 s in the shipped files), a
    /// period of the 26 Hz observations and `stale_timeout_s`, with a margin. A target node
    /// frozen for 500 ms in lockstep fell 2 s behind and sent its backlog; the tracker
    /// extrapolated it 2 s ahead and kept the beam on at a true error of up to 7.9 mm.
    #[serde(default = "default_max_obs_age")]
    pub max_observation_age_s: f64,
    /// No observation for this long (simulation time) → hold still, s.
    #[serde(default = "default_stale")]
    pub stale_timeout_s: f64,
    /// Gain of the command-side pose loop, 1/s: the predicted velocity is fed forward, so the
    /// feedback only corrects; a higher gain chases the imaging noise.
    #[serde(default = "default_gain")]
    pub position_gain: f64,
    /// Gain of the orientation loop, 1/s.
    #[serde(default = "default_gain")]
    pub orientation_gain: f64,
    /// Condition number where the velocity starts to scale down (MoveIt Servo's
    /// `lower_singularity_threshold`; ours is higher because the report arm works at ~15).
    #[serde(default = "default_decel")]
    pub decelerate_condition: f64,
    /// Condition number where motion toward the singularity stops.
    #[serde(default = "default_halt")]
    pub halt_condition: f64,
    /// Joints are kept this far inside their limits, degrees.
    #[serde(default = "default_margin")]
    pub limit_margin_deg: f64,
    /// Null-space posture gain, 1/s.
    #[serde(default = "default_posture")]
    pub posture_gain: f64,
    /// The beam is on only while the error to the predicted target is below this, m: 0.6 mm,
    /// under the 2 mm bound on the *true* error by the predictor's own worst error (1.42 mm
    /// over the shipped breathing's 60 s; 0.35 mm RMS), which the tracker cannot see when it
    /// happens. At 2 mm, a real-time run under load had 31 beam-on states 2.0–2.45 mm off the
    /// true target (the fault suite, a frozen target); at 1 mm, one state 2.23 mm off, in CI.
    #[serde(default = "default_gate")]
    pub beam_gate_m: f64,
    /// And only once the target has been observed without a break for this long, s: the
    /// predictor's axis window (its model of the breathing) full, as Synchrony builds its
    /// correlation model before the beam is enabled (Ozhasoglu et al. 2008, Med. Dosim.
    /// 33:117). A stale target starts it again.
    #[serde(default = "default_axis_window")]
    pub beam_warmup_s: f64,
    /// And only once the error has stayed below the gate this long, s: on the way back to the
    /// target after a hold, the estimate crosses the gate while the pose loop (time constant
    /// 1/`position_gain`, 33 ms) is still closing, and the true error was then up to 2.5 mm
    /// (the fault suite). Once on, the beam stays on while the error is in the gate.
    #[serde(default = "default_settle")]
    pub beam_settle_s: f64,
    /// With the `proximity` port wired, no word from the monitor for this long (simulation
    /// time) holds the arm, s.
    #[serde(default = "default_proximity_stale")]
    pub proximity_stale_s: f64,
    /// Lockstep: before a state, wait for a target sample its writer has scheduled by the
    /// state before (`beamflow_kit::Scheduled`), so the run does not depend on which process
    /// ran first. Set it like the PID's `lockstep`.
    #[serde(default = "default_true")]
    pub lockstep: bool,
    /// Lockstep: how long to wait for such a sample (wall time, ms) before giving the stream
    /// up (counted; no more waits until it is back).
    #[serde(default = "default_wait_ms")]
    pub lockstep_wait_ms: f64,
    /// Score the summary from this simulation time on, s.
    #[serde(default)]
    pub score_after_s: f64,
    /// Where to write the JSON summary.
    #[serde(default)]
    pub summary_path: Option<String>,
}

fn default_true() -> bool {
    true
}
fn default_wait_ms() -> f64 {
    100.0
}
fn default_window() -> f64 {
    beamflow_robots::predict::DEFAULT_WINDOW_S
}
fn default_speed_fraction() -> f64 {
    0.5
}
fn default_still() -> f64 {
    beamflow_robots::predict::DEFAULT_STILL_M
}
fn default_axis_window() -> f64 {
    2.0
}
fn default_lookahead() -> f64 {
    0.001
}
fn default_stale() -> f64 {
    0.1
}
fn default_gain() -> f64 {
    20.0
}
fn default_decel() -> f64 {
    40.0
}
fn default_halt() -> f64 {
    100.0
}
fn default_margin() -> f64 {
    5.0
}
fn default_posture() -> f64 {
    1.0
}
fn default_proximity_stale() -> f64 {
    0.05
}
fn default_max_obs_age() -> f64 {
    0.3
}
fn default_settle() -> f64 {
    0.05
}
fn default_gate() -> f64 {
    0.0006
}

/// How long (s) `t_ns` is into the current run of `on` (its first stamp kept in `since`), or
/// −∞ when `on` is false (which ends the run).
pub(crate) fn run_of(since: &mut Option<u64>, on: bool, t_ns: u64) -> f64 {
    *since = if on { since.or(Some(t_ns)) } else { None };
    since.map_or(f64::NEG_INFINITY, |s| t_ns.saturating_sub(s) as f64 * 1e-9)
}

impl Params {
    /// Parses and range-checks.
    pub fn parse(value: &serde_json::Value) -> Result<Self, ParamError> {
        let p: Params = parse_params(value)?;
        if !(p.sad_m >= 0.0
            && p.predictor_window_s > 0.0
            && p.predictor_still_m >= 0.0
            && p.speed_fraction > 0.0
            && p.speed_fraction <= 1.0
            && p.stale_timeout_s > 0.0
            && p.max_observation_age_s > 0.0
            && p.lookahead_s >= 0.0
            && p.beam_warmup_s >= 0.0
            && p.beam_settle_s >= 0.0
            && p.proximity_stale_s > 0.0
            && p.lockstep_wait_ms > 0.0)
        {
            return Err(ParamError::at(
                "",
                "sad_m ≥ 0, predictor_window_s > 0, predictor_still_m ≥ 0, 0 < speed_fraction ≤ 1, stale_timeout_s > 0, max_observation_age_s > 0, \
                 lookahead_s ≥ 0, beam_warmup_s ≥ 0, beam_settle_s ≥ 0, proximity_stale_s > 0, lockstep_wait_ms > 0",
            ));
        }
        if !(p.position_gain > 0.0 && p.orientation_gain > 0.0) {
            return Err(ParamError::at("position_gain", "gains must be > 0"));
        }
        if !(p.decelerate_condition >= 1.0 && p.halt_condition > p.decelerate_condition) {
            return Err(ParamError::at(
                "halt_condition",
                format!(
                    "need 1 ≤ decelerate_condition < halt_condition, got {} and {}",
                    p.decelerate_condition, p.halt_condition
                ),
            ));
        }
        Ok(p)
    }
}
