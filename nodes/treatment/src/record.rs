//! The treatment record (`record.json`).

use serde::Serialize;

/// A pause of a beam.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Pause {
    /// When the beam went off, s of simulation time.
    pub at_s: f64,
    /// How long it stayed off, s (until it came back on, or the run ended).
    pub for_s: f64,
    /// Why it went off.
    pub reason: String,
    /// The kinds of reason that held it off, in order, each once (the first is `reason`'s).
    pub kinds: Vec<String>,
}

/// One beam's record.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BeamRecord {
    /// Index in the plan.
    pub beam: usize,
    /// Node id.
    pub node: usize,
    /// Cone, mm.
    pub collimator_mm: f64,
    /// Planned MU.
    pub mu_planned: f64,
    /// Delivered MU.
    pub mu_delivered: f64,
    /// Time with the beam on, s.
    pub beam_on_s: f64,
    /// When the beam was first switched on, s.
    pub first_on_s: Option<f64>,
    /// When its MU were complete, s.
    pub done_s: Option<f64>,
    /// Pauses after it was first on, with why.
    pub pauses: Vec<Pause>,
    /// Why it was not delivered at all (its node's move was blocked), if it was not.
    pub skipped: Option<String>,
}

/// One node-to-node move.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TransitRecord {
    /// From node (none: the start pose).
    pub from_node: Option<usize>,
    /// To node.
    pub to_node: usize,
    /// The planned time-optimal duration, s.
    pub planned_s: f64,
    /// The same move at a constant 10°/s of the joint that moves most (the naive move the README
    /// compares with), s.
    pub naive_s: f64,
    /// From the request to the tracker's arrival, s.
    pub took_s: Option<f64>,
    /// Clearance along the planned move (room and self), m, and its pair.
    pub clearance_m: Option<f64>,
    /// The pair at that clearance.
    pub pair: Option<(String, String)>,
    /// Not made: the clearance is under `transit_clearance_m`.
    pub blocked: bool,
}

/// The treatment record (`record.json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Record {
    /// The plan's name.
    pub plan: String,
    /// Every beam.
    pub beams: Vec<BeamRecord>,
    /// Every move.
    pub transits: Vec<TransitRecord>,
    /// Whether every beam was delivered.
    pub delivered: bool,
    /// From the first state to the last beam's end (or the run's end), s.
    pub total_s: f64,
    /// Beam-on time, s.
    pub beam_on_s: f64,
    /// Beam-on over total time.
    pub duty_cycle: f64,
    /// The smallest clearance the proximity monitor reported, m, and its pair.
    pub min_distance_m: Option<f64>,
    /// The pair at that clearance.
    pub min_pair: Option<(String, String)>,
    /// The gate on the tracker's error to the predicted target, mm.
    pub gate_mm: f64,
    /// Dose rate, MU/min.
    pub mu_per_min: f64,
    /// Times the beam went off before its MU were complete, by kind of reason (`error over
    /// gate`, `tracking stale`, `tracking not healthy`, `interlock`, `proximity stale`, `patient
    /// shift`, `imaging stale`, `couch moving`).
    pub pauses_by_reason: std::collections::BTreeMap<String, u64>,
    /// Every correction of the patient's setup (an image over the limits, the couch moved).
    pub corrections: Vec<crate::setup::Correction>,
    /// Lockstep: times a state stopped waiting for the tracker's status and for the monitor's
    /// word (each costs one wait; 0 in a healthy run).
    pub schedule_waits_given_up: ScheduleWaits,
}

/// Lockstep waits given up, by stream.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct ScheduleWaits {
    /// The tracker's status.
    pub tracking: u64,
    /// The proximity monitor's word.
    pub proximity: u64,
}
