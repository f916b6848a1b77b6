//! The plant's parameters, as the dataflow file gives them, range-checked.

use beamflow_kit::{ParamError, TimeMode, parse_params};
use serde::Deserialize;

use crate::SafetyParams;

/// Parameters.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Arm description (relative to the dataflow file's folder).
    pub model: String,
    /// Initial joint positions, degrees (default: the model's `home`, else all zero).
    #[serde(default)]
    pub q0_deg: Option<Vec<f64>>,
    /// Integration step, s.
    #[serde(default = "default_dt")]
    pub dt_s: f64,
    /// Time mode.
    #[serde(default)]
    pub time: TimeMode,
    /// Real-time factor in `realtime` mode.
    #[serde(default = "default_speed")]
    pub speed: f64,
    /// Lockstep: wall time to wait for a tick's effort before reusing the last one, ms.
    #[serde(default = "default_timeout_ms")]
    pub effort_timeout_ms: f64,
    /// Lockstep: wall time to wait for the controller's first effort, s.
    #[serde(default = "default_startup_s")]
    pub startup_timeout_s: f64,
    /// Viscous friction added to every joint, N·m·s/rad (KUKA publishes none; an assumption).
    #[serde(default = "default_friction")]
    pub friction_nms_rad: f64,
    /// Efforts beyond this many times the torque limit are rejected rather than saturated.
    #[serde(default = "default_reject_factor")]
    pub reject_factor: f64,
    /// No valid effort for this long (simulated time) stops the arm, ms.
    #[serde(default = "default_command_timeout_ms")]
    pub command_timeout_ms: f64,
    /// A braked arm is taken over after this long of on-time holding answers, ms.
    #[serde(default = "default_resume_ms")]
    pub resume_ms: f64,
    /// A takeover effort is within this fraction of each torque limit of the holding torque.
    #[serde(default = "default_takeover_fraction")]
    pub takeover_fraction: f64,
    /// The speed monitor: a step that would end with a joint faster than this fraction of its
    /// speed limit is not taken, and the arm brakes from where it is.
    #[serde(default = "default_speed_monitor_fraction")]
    pub speed_monitor_fraction: f64,
    /// Where to write the run summary (JSON), if anywhere.
    #[serde(default)]
    pub summary_path: Option<String>,
}

fn default_command_timeout_ms() -> f64 {
    20.0
}
fn default_resume_ms() -> f64 {
    20.0
}
fn default_takeover_fraction() -> f64 {
    0.1
}
fn default_speed_monitor_fraction() -> f64 {
    1.0
}

fn default_dt() -> f64 {
    1e-3
}
fn default_speed() -> f64 {
    1.0
}
fn default_timeout_ms() -> f64 {
    200.0
}
fn default_startup_s() -> f64 {
    30.0
}
fn default_friction() -> f64 {
    0.1
}
fn default_reject_factor() -> f64 {
    1.5
}

impl Params {
    /// Parses and range-checks.
    pub fn parse(value: &serde_json::Value) -> Result<Self, ParamError> {
        let p: Params = parse_params(value)?;
        if !(p.dt_s > 0.0 && p.dt_s <= 0.01) {
            return Err(ParamError::at(
                "dt_s",
                format!("{} is not in (0, 0.01] s", p.dt_s),
            ));
        }
        if !(p.speed > 0.0 && p.speed.is_finite()) {
            return Err(ParamError::at("speed", format!("{} must be > 0", p.speed)));
        }
        if !(p.effort_timeout_ms > 0.0 && p.friction_nms_rad >= 0.0 && p.reject_factor >= 1.0) {
            return Err(ParamError::at(
                "",
                "effort_timeout_ms > 0, friction_nms_rad ≥ 0 and reject_factor ≥ 1",
            ));
        }
        if !(p.command_timeout_ms >= p.dt_s * 1e3
            && p.resume_ms >= 0.0
            && p.takeover_fraction > 0.0
            && p.takeover_fraction <= 1.0)
        {
            return Err(ParamError::at(
                "",
                "command_timeout_ms ≥ one tick, resume_ms ≥ 0 and takeover_fraction in (0, 1]",
            ));
        }
        if !(p.speed_monitor_fraction > 0.0 && p.speed_monitor_fraction <= 1.0) {
            return Err(ParamError::at(
                "speed_monitor_fraction",
                format!("{} is not in (0, 1]", p.speed_monitor_fraction),
            ));
        }
        Ok(p)
    }

    /// The safety parameters in ticks.
    pub fn safety(&self) -> SafetyParams {
        let ticks = |ms: f64| (ms * 1e-3 / self.dt_s).round() as u64;
        SafetyParams {
            timeout_ticks: ticks(self.command_timeout_ms).max(1),
            resume_ticks: ticks(self.resume_ms).max(1),
            takeover_fraction: self.takeover_fraction,
            speed_fraction: self.speed_monitor_fraction,
        }
    }
}
