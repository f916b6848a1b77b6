//! The node's parameters: rates, frame, the motion model and the imaging observation, checked
//! when parsed (finite values, ranges).

use beamflow_kit::{ParamError, parse_params};
use nalgebra::Vector3;
use serde::Deserialize;

/// Parameters of a `target-motion` node.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Truth samples per second of (simulation) time.
    #[serde(default = "default_rate_hz")]
    pub rate_hz: f64,
    /// Frame of the published targets.
    #[serde(default = "default_frame")]
    pub frame: String,
    /// The motion.
    #[serde(default)]
    pub motion: MotionParams,
    /// The fast target stream (Synchrony's).
    #[serde(default)]
    pub observed: ObservedParams,
    /// The room's X-ray imaging (the patient's offset each image pair).
    #[serde(default)]
    pub imaging: ImagingParams,
    /// A patient shift to inject (a fault): the patient moves on the couch.
    #[serde(default)]
    pub shift: Option<ShiftParams>,
}

/// The room's stereo X-ray imaging: an image pair every `period_s`, each giving the patient's
/// rigid offset from the planned position (`beamflow/Imaging/v1`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImagingParams {
    /// Time between image pairs, s. On CyberKnife the user sets it during treatment; 1 s is an
    /// assumption, short enough that a shift shows within a short run.
    #[serde(default = "default_imaging_period")]
    pub period_s: f64,
    /// From acquisition to the offset being available, s (an assumption: Synchrony's 115 ms).
    #[serde(default = "default_latency_s")]
    pub latency_s: f64,
    /// Standard deviation of the translation's noise per axis, m (an assumption: 0.1 mm).
    #[serde(default = "default_noise_m")]
    pub noise_m: f64,
    /// Seed of the noise.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// The planned target (the machine centre) the offset is about, m; default the motion's
    /// centre.
    #[serde(default)]
    pub planned_m: Option<[f64; 3]>,
}

fn default_imaging_period() -> f64 {
    1.0
}

impl Default for ImagingParams {
    fn default() -> Self {
        Self {
            period_s: default_imaging_period(),
            latency_s: default_latency_s(),
            noise_m: default_noise_m(),
            seed: default_seed(),
            planned_m: None,
        }
    }
}

/// A patient shift: from `at_s` on, the patient (and the target) is `offset_m` away from where
/// it lay on the couch (in the couch's frame at its home pose, which is the room's).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShiftParams {
    /// When the patient moves, s of simulation time.
    pub at_s: f64,
    /// By how much, m.
    pub offset_m: [f64; 3],
}

fn default_rate_hz() -> f64 {
    100.0
}

fn default_frame() -> String {
    "world".to_owned()
}

/// How the imaging system sees the target.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObservedParams {
    /// Delay from acquisition to availability, s. 115 ms is the figure published for CyberKnife
    /// Synchrony (Seppenwoolde et al., *Med. Phys.* 34(7):2774–2784, 2007).
    #[serde(default = "default_latency_s")]
    pub latency_s: f64,
    /// Imaging rate, Hz (26 Hz: Synchrony's optical marker rate, ibid.).
    #[serde(default = "default_obs_rate_hz")]
    pub rate_hz: f64,
    /// Standard deviation of the position noise per axis, m.
    #[serde(default = "default_noise_m")]
    pub noise_m: f64,
    /// Seed of the noise.
    #[serde(default = "default_seed")]
    pub seed: u64,
}

fn default_latency_s() -> f64 {
    0.115
}
fn default_obs_rate_hz() -> f64 {
    26.0
}
fn default_noise_m() -> f64 {
    1e-4
}
fn default_seed() -> u64 {
    1
}

impl Default for ObservedParams {
    fn default() -> Self {
        Self {
            latency_s: default_latency_s(),
            rate_hz: default_obs_rate_hz(),
            noise_m: default_noise_m(),
            seed: default_seed(),
        }
    }
}

/// The motion model, chosen by `mode`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "mode", rename_all = "snake_case", deny_unknown_fields)]
pub enum MotionParams {
    /// A circle in the XZ plane (the report's demo: r = 100 mm, 5 s, starting at θ = π/2).
    Circle {
        /// Centre, m.
        center_m: [f64; 3],
        /// Radius, m.
        #[serde(default = "default_radius_m")]
        radius_m: f64,
        /// Period, s.
        #[serde(default = "default_period_s")]
        period_s: f64,
        /// Angle at t = 0, rad.
        #[serde(default = "default_phase_rad")]
        phase_rad: f64,
    },
    /// Breathing: `z(t) = z0 − b cos²ⁿ(πt/τ − φ)` along `direction` (Lujan et al. 1999).
    Breathing {
        /// Position at exhale rest (z0), m.
        center_m: [f64; 3],
        /// Direction of the motion (normalised).
        #[serde(default = "default_direction")]
        direction: [f64; 3],
        /// Peak-to-peak amplitude b, m.
        #[serde(default = "default_amplitude_m")]
        amplitude_m: f64,
        /// Period τ, s.
        #[serde(default = "default_breathing_period_s")]
        period_s: f64,
        /// Shape exponent n.
        #[serde(default = "default_n")]
        n: u32,
        /// Time shift, s.
        #[serde(default)]
        phase_s: f64,
        /// Baseline drift, m/s.
        #[serde(default)]
        drift_m_s: [f64; 3],
        /// Relative standard deviation of each cycle's amplitude.
        #[serde(default)]
        amplitude_variation: f64,
        /// Relative standard deviation of each cycle's period.
        #[serde(default)]
        period_variation: f64,
        /// Inhale/exhale path separation, m.
        #[serde(default)]
        hysteresis_m: f64,
        /// Direction of the hysteresis offset.
        #[serde(default = "default_hysteresis_direction")]
        hysteresis_direction: [f64; 3],
        /// Seed of the per-cycle variation.
        #[serde(default = "default_seed")]
        seed: u64,
    },
    /// A recorded motion: CSV of `t_s, x_mm, y_mm, z_mm`, linearly interpolated.
    Trace {
        /// The CSV file (relative to the dataflow file's folder).
        file: String,
        /// Added to every position, m (where the trace's origin sits in the world).
        #[serde(default)]
        offset_m: [f64; 3],
        /// Repeat after the end (else hold the last point).
        #[serde(default = "default_true")]
        looped: bool,
    },
    /// A target that does not move.
    Static {
        /// Position, m.
        position_m: [f64; 3],
    },
}

fn default_radius_m() -> f64 {
    0.1
}
fn default_period_s() -> f64 {
    5.0
}
fn default_phase_rad() -> f64 {
    std::f64::consts::FRAC_PI_2
}
fn default_direction() -> [f64; 3] {
    [0.0, 0.0, 1.0]
}
fn default_amplitude_m() -> f64 {
    0.02
}
fn default_breathing_period_s() -> f64 {
    4.0
}
fn default_n() -> u32 {
    2
}
fn default_hysteresis_direction() -> [f64; 3] {
    [1.0, 0.0, 0.0]
}
fn default_true() -> bool {
    true
}

impl Default for MotionParams {
    fn default() -> Self {
        // The report's circle (r = 100 mm, 5 s, from the top) centred 0.5 m ahead, 0.5 m up.
        MotionParams::Circle {
            center_m: [0.5, 0.0, 0.5],
            radius_m: default_radius_m(),
            period_s: default_period_s(),
            phase_rad: default_phase_rad(),
        }
    }
}

fn finite(values: &[f64]) -> bool {
    values.iter().all(|v| v.is_finite())
}

impl Params {
    /// Parses and range-checks the parameters.
    pub fn parse(value: &serde_json::Value) -> Result<Self, ParamError> {
        let p: Params = parse_params(value)?;
        if !(p.rate_hz.is_finite() && p.rate_hz > 0.0 && p.rate_hz <= 10_000.0) {
            return Err(ParamError::at(
                "rate_hz",
                format!("{} is not in (0, 10000] Hz", p.rate_hz),
            ));
        }
        let o = &p.observed;
        if !(o.latency_s.is_finite() && o.latency_s >= 0.0) {
            return Err(ParamError::at(
                "observed.latency_s",
                format!("{} must be ≥ 0", o.latency_s),
            ));
        }
        if !(o.rate_hz.is_finite() && o.rate_hz > 0.0 && o.rate_hz <= 1000.0) {
            return Err(ParamError::at(
                "observed.rate_hz",
                format!("{} is not in (0, 1000] Hz", o.rate_hz),
            ));
        }
        if !(o.noise_m.is_finite() && o.noise_m >= 0.0) {
            return Err(ParamError::at(
                "observed.noise_m",
                format!("{} must be ≥ 0", o.noise_m),
            ));
        }
        let i = &p.imaging;
        if !(i.period_s.is_finite() && i.period_s > 0.0) {
            return Err(ParamError::at(
                "imaging.period_s",
                format!("{} must be > 0", i.period_s),
            ));
        }
        if !(i.latency_s.is_finite() && i.latency_s >= 0.0 && i.latency_s < i.period_s) {
            return Err(ParamError::at(
                "imaging.latency_s",
                format!("{} must be in [0, period_s)", i.latency_s),
            ));
        }
        if !(i.noise_m.is_finite() && i.noise_m >= 0.0 && i.planned_m.is_none_or(|c| finite(&c))) {
            return Err(ParamError::at(
                "imaging",
                "noise_m must be ≥ 0 and planned_m finite",
            ));
        }
        if let Some(sh) = &p.shift
            && !(sh.at_s.is_finite() && sh.at_s >= 0.0 && finite(&sh.offset_m))
        {
            return Err(ParamError::at(
                "shift",
                "at_s must be ≥ 0 and offset_m finite",
            ));
        }
        match &p.motion {
            MotionParams::Circle {
                center_m,
                radius_m,
                period_s,
                phase_rad,
            } => {
                if !finite(center_m) || !finite(&[*radius_m, *period_s, *phase_rad]) {
                    return Err(ParamError::at("motion", "every value must be finite"));
                }
                if *radius_m < 0.0 {
                    return Err(ParamError::at("motion.radius_m", format!("{radius_m} < 0")));
                }
                if *period_s <= 0.0 {
                    return Err(ParamError::at(
                        "motion.period_s",
                        format!("{period_s} must be > 0"),
                    ));
                }
            }
            MotionParams::Breathing {
                center_m,
                direction,
                amplitude_m,
                period_s,
                n,
                amplitude_variation,
                period_variation,
                ..
            } => {
                if !finite(center_m) || !finite(direction) || !finite(&[*amplitude_m, *period_s]) {
                    return Err(ParamError::at("motion", "every value must be finite"));
                }
                if Vector3::from(*direction).norm() < 1e-9 {
                    return Err(ParamError::at("motion.direction", "must not be zero"));
                }
                if *period_s <= 0.0 {
                    return Err(ParamError::at(
                        "motion.period_s",
                        format!("{period_s} must be > 0"),
                    ));
                }
                if *amplitude_m < 0.0 || *n == 0 || *n > 10 {
                    return Err(ParamError::at(
                        "motion",
                        format!("amplitude {amplitude_m} must be ≥ 0 and n {n} in 1..=10"),
                    ));
                }
                if !(0.0..=0.5).contains(amplitude_variation)
                    || !(0.0..=0.5).contains(period_variation)
                {
                    return Err(ParamError::at("motion", "variations must be in [0, 0.5]"));
                }
            }
            MotionParams::Trace { offset_m, .. } => {
                if !finite(offset_m) {
                    return Err(ParamError::at("motion.offset_m", "must be finite"));
                }
            }
            MotionParams::Static { position_m } => {
                if !finite(position_m) {
                    return Err(ParamError::at("motion.position_m", "must be finite"));
                }
            }
        }
        Ok(p)
    }
}
