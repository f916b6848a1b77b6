//! The treatment messages (issue 13): what the sequencer asks of the tracker (`Aim`), the
//! beam's state as it is delivered (`BeamState`), the proximity monitor's word (`Proximity`),
//! and the imaging system's offset of the patient (`Imaging`).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::Header;
use crate::codec::{Invalid, Message, finite, finite_all};

/// What the tracker is asked to do.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum AimMode {
    /// Hold the command where it is (no beam).
    #[default]
    Hold,
    /// Move to the node's joints (`q_to`) time-optimally within `speed_fraction` of each
    /// joint's speed limit and `accel_rad_s2`, then track the target along the node's beam.
    Node,
    /// A mode this reader does not know (written by a newer version): hold.
    #[serde(other)]
    Unknown,
}

/// The treatment sequencer's request to the tracker: go to a node and aim from it, or hold.
/// The tracker answers with `aim_seq` in its status once it is executing this request.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Aim {
    /// Header; frame `world` (the arm's base).
    pub header: Header,
    /// Request number, from 1, new for each request.
    pub aim_seq: u64,
    /// What to do.
    pub mode: AimMode,
    /// The plan's node id.
    pub node: u64,
    /// The node's joints, rad (the beam source on the node, aimed at the planned target).
    pub q_to: Vec<f64>,
    /// The beam direction at the node, unit, from the source toward the target.
    pub direction: [f64; 3],
    /// Transit speed as a fraction of each joint's speed limit, (0, 1].
    pub speed_fraction: f64,
    /// Transit acceleration of every joint, rad/s².
    pub accel_rad_s2: f64,
    /// The clock time at which the sequencer publishes its next request (it repeats the
    /// current one with every arm state: `header` + 1 ns, "with the next state"), ns: a
    /// lockstep tracker that has seen a state at or after it waits for that request, so a
    /// request is taken up at the state after the one it answers, whichever process ran first
    /// (`beamflow_kit::Scheduled`). Absent: no schedule (taken up on arrival). Older readers
    /// skip it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub next_ns: Option<u64>,
}
message!(Aim, "beamflow/Aim/v1");

impl Aim {
    fn check_values(&self) -> Result<(), Invalid> {
        finite_all("q_to", &self.q_to)?;
        finite_all("direction", &self.direction)?;
        finite("speed_fraction", self.speed_fraction)?;
        finite("accel_rad_s2", self.accel_rad_s2)?;
        if self.mode == AimMode::Node {
            if self.q_to.is_empty() {
                return Err(Invalid::new("q_to", "empty for a node"));
            }
            if !(self.speed_fraction > 0.0 && self.speed_fraction <= 1.0) {
                return Err(Invalid::new("speed_fraction", "outside (0, 1]"));
            }
            if self.accel_rad_s2 <= 0.0 {
                return Err(Invalid::new("accel_rad_s2", "not > 0"));
            }
            let n = self.direction.iter().map(|v| v * v).sum::<f64>().sqrt();
            if (n - 1.0).abs() > 1e-6 {
                return Err(Invalid::new("direction", "not a unit vector"));
            }
        }
        Ok(())
    }
}

/// The beam as the treatment delivers it, every arm state: on or off (and why off), where it
/// comes from, where it points, and the monitor units so far.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct BeamState {
    /// Header: the stamp of the arm state it answers; frame `world`.
    pub header: Header,
    /// Radiation on.
    pub beam_on: bool,
    /// Index of the beam in the plan, from 0 (the last one once the plan is delivered).
    pub beam: u64,
    /// The plan's node id.
    pub node: u64,
    /// Beam source (the linac's focal spot) measured now, m.
    pub source_m: [f64; 3],
    /// Beam direction measured now, unit (tool z).
    pub direction: [f64; 3],
    /// Collimator cone diameter at 800 mm, mm.
    pub collimator_mm: f64,
    /// Monitor units delivered for this beam so far.
    pub mu_delivered: f64,
    /// Monitor units planned for this beam.
    pub mu_planned: f64,
    /// Why the beam is off (`moving`, `error 1.3 mm > gate 1.0 mm`, `interlock: too close`,
    /// `tracking stale`, `done`); empty while on.
    pub reason: String,
}
message!(BeamState, "beamflow/BeamState/v1");

impl BeamState {
    fn check_values(&self) -> Result<(), Invalid> {
        finite_all("source_m", &self.source_m)?;
        finite_all("direction", &self.direction)?;
        for (f, v) in [
            ("collimator_mm", self.collimator_mm),
            ("mu_delivered", self.mu_delivered),
            ("mu_planned", self.mu_planned),
        ] {
            finite(f, v)?;
            if v < 0.0 {
                return Err(Invalid::new(f, "negative"));
            }
        }
        Ok(())
    }
}

/// One image pair of the treatment room's imaging system (CyberKnife's two ceiling X-ray
/// sources and floor detectors): the patient's rigid offset from the planned position, as the
/// Target Locating System reports its 6-D correction (Kilby et al. 2010), and the target where
/// the image saw it. The offset is a rigid motion of the room: a point `x` of the patient as
/// planned is now at `R (x − c) + c + translation_m`, with `R` from `rotation_rad` (roll,
/// pitch, yaw about fixed x, y, z) and `c` the planned target. It excludes the breathing, which
/// the target stream carries.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Imaging {
    /// Header: stamped at acquisition (published when the image is processed); frame `world`.
    pub header: Header,
    /// Image number, from 0.
    pub image: u64,
    /// Translation of the planned target point, m.
    pub translation_m: [f64; 3],
    /// Rotation about the planned target: roll, pitch, yaw (fixed x, y, z), rad.
    pub rotation_rad: [f64; 3],
    /// The planned target (the machine centre) the offset is about, m.
    pub planned_m: [f64; 3],
    /// The target where the image saw it (with the breathing), m.
    pub target_m: [f64; 3],
}
message!(Imaging, "beamflow/Imaging/v1");

impl Imaging {
    fn check_values(&self) -> Result<(), Invalid> {
        finite_all("translation_m", &self.translation_m)?;
        finite_all("rotation_rad", &self.rotation_rad)?;
        finite_all("planned_m", &self.planned_m)?;
        finite_all("target_m", &self.target_m)?;
        if self
            .rotation_rad
            .iter()
            .any(|a| a.abs() > std::f64::consts::PI)
        {
            return Err(Invalid::new("rotation_rad", "an angle beyond ±π"));
        }
        Ok(())
    }

    /// The length of the translation, m.
    pub fn translation_norm(&self) -> f64 {
        self.translation_m.iter().map(|v| v * v).sum::<f64>().sqrt()
    }
}

/// The arm's clearance from everything it could hit, from one of its states: the closest pair
/// overall and the minimum per group, and the interlock (beam off, arm holds) when it is too
/// close or the state is stale or invalid.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Proximity {
    /// Header: the stamp of the state it was computed from (of the last good one when stale);
    /// frame `world` (the arm's base).
    pub header: Header,
    /// Minimum signed distance over every checked pair, m (negative: overlap).
    pub distance_m: f64,
    /// The arm body of the closest pair (`link3`, `linac`).
    pub body_a: String,
    /// The other body (an obstacle's name, or another arm body).
    pub body_b: String,
    /// Minimum distance, arm to its own non-adjacent links, m.
    pub self_m: f64,
    /// Minimum distance, arm to the couch, m.
    pub couch_m: f64,
    /// Minimum distance, arm to the patient, m.
    pub patient_m: f64,
    /// Minimum distance, arm to the imaging system, m.
    pub imaging_m: f64,
    /// Minimum distance, arm to the room (floor, walls, pedestal), m.
    pub room_m: f64,
    /// Beam off and arm on hold.
    pub interlock: bool,
    /// Why the interlock is raised (`too close`, `stale state`, `invalid state`), empty when
    /// it is not.
    pub reason: String,
    /// The closest points of the pair, on `body_a` then on `body_b`, m: sent while the pair is
    /// near (within the monitor's `near_m`), for drawing it; absent otherwise (an older reader
    /// skips it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub points_m: Option<[[f64; 3]; 2]>,
}
message!(Proximity, "beamflow/Proximity/v1");

impl Proximity {
    fn check_values(&self) -> Result<(), Invalid> {
        // A group with nothing in it reports +inf; only NaN is meaningless.
        for (f, v) in [
            ("distance_m", self.distance_m),
            ("self_m", self.self_m),
            ("couch_m", self.couch_m),
            ("patient_m", self.patient_m),
            ("imaging_m", self.imaging_m),
            ("room_m", self.room_m),
        ] {
            if v.is_nan() {
                return Err(Invalid::new(f, "NaN"));
            }
        }
        if let Some([a, b]) = &self.points_m {
            finite_all("points_m", a)?;
            finite_all("points_m", b)?;
        }
        Ok(())
    }
}

/// One structure's cumulative dose–volume histogram: the fraction of its volume at or above
/// each dose.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DvhCurve {
    /// Structure (`GTV`, `PTV`, `ring`).
    pub structure: String,
    /// Dose levels, Gy (ascending).
    pub dose_gy: Vec<f64>,
    /// Volume fraction at or above each level, 0–1.
    pub volume: Vec<f64>,
}

/// A dose on a voxel grid in the tumour's frame (the dose node's, one per run at its end): the
/// grid's geometry placed in the world at the planned target, the dose of each voxel (x
/// fastest), the prescription per fraction, and the DVH of each structure.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DoseGrid {
    /// Header; frame `world`.
    pub header: Header,
    /// Centre of voxel (0, 0, 0) in the world, m.
    pub origin_m: [f64; 3],
    /// Voxel size, m (cubic).
    pub spacing_m: f64,
    /// Voxels along x, y, z.
    pub dims: [u32; 3],
    /// Dose per voxel, Gy.
    pub dose_gy: Vec<f32>,
    /// Prescription per fraction, Gy.
    pub rx_gy: f64,
    /// Monitor units the dose is made of.
    pub mu: f64,
    /// The DVH of each structure.
    pub dvh: Vec<DvhCurve>,
}
message!(DoseGrid, "beamflow/DoseGrid/v1");

impl DoseGrid {
    fn check_values(&self) -> Result<(), Invalid> {
        finite_all("origin_m", &self.origin_m)?;
        if !(self.spacing_m > 0.0 && self.spacing_m.is_finite()) {
            return Err(Invalid::new("spacing_m", "must be finite and > 0"));
        }
        let n: u64 = self.dims.iter().map(|&d| u64::from(d)).product();
        if n != self.dose_gy.len() as u64 {
            return Err(Invalid::new(
                "dose_gy",
                format!("has {} voxels, dims give {n}", self.dose_gy.len()),
            ));
        }
        if self.dose_gy.iter().any(|d| !(d.is_finite() && *d >= 0.0)) {
            return Err(Invalid::new("dose_gy", "a dose not finite or below 0"));
        }
        if !(self.rx_gy > 0.0 && self.rx_gy.is_finite() && self.mu.is_finite()) {
            return Err(Invalid::new("rx_gy", "must be finite and > 0 (mu finite)"));
        }
        for c in &self.dvh {
            if c.dose_gy.len() != c.volume.len() {
                return Err(Invalid::new("dvh", "dose and volume lengths differ"));
            }
        }
        Ok(())
    }
}
