//! The sequencer: the node's [`beamflow_kit::Step`] core (the crate doc has the method); the
//! gate and the `Step` impl are in `sequencer/gate.rs`.

use beamflow_kit::Outbox;
use beamflow_messages::{
    Aim, BeamState, Header, Imaging, JointSetpoint, JointState, Proximity, TrackingCode,
    TrackingStatus,
};
use beamflow_robots::arm::{ArmModel, JVec, forward};
use beamflow_treatment::Plan;
use beamflow_treatment::Scene;

use crate::Params;
use crate::record::{BeamRecord, Pause, Record};
use crate::setup::{Limits, Setup};

mod gate;
mod moves;

/// The naive move's constant speed, °/s (as in `treatment/tests/transit.rs`).
const NAIVE_SPEED_DEG_S: f64 = 10.0;

/// An input of the sequencer.
#[derive(Debug, Clone)]
pub enum SeqIn {
    /// The arm's measured state (the clock).
    State(JointState),
    /// The tracker's status.
    Tracking(TrackingStatus),
    /// The proximity monitor's word.
    Proximity(Proximity),
    /// An image pair's offset of the patient.
    Imaging(Imaging),
    /// The couch's state.
    Couch(JointState),
}

/// An output of the sequencer.
#[derive(Debug, Clone)]
pub enum SeqOut {
    /// A request to the tracker.
    Aim(Aim),
    /// The beam's state, each arm state.
    Beam(BeamState),
    /// A couch command (a setup correction).
    Couch(JointSetpoint),
    /// The plan is delivered (the reason to tell the launcher).
    Done(String),
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// No state yet.
    Start,
    /// A node request is out: waiting for the tracker to arrive.
    Moving,
    /// At the node: the beam is gated.
    AtNode,
    /// The couch moves under another command: the arm holds where it is (it would chase the
    /// target the couch carries); it goes back to the node once the couch is still.
    Held,
    /// Every beam delivered.
    Done,
}

/// The sequencer.
pub struct Sequencer {
    model: ArmModel,
    plan: Plan,
    scene: Option<Scene>,
    p: Params,
    phase: Phase,
    beam: usize,
    aim_seq: u64,
    aim: Option<Aim>,
    aim_sent_s: f64,
    aim_first_s: f64,
    last_t_ns: Option<u64>,
    first_t_ns: Option<u64>,
    beam_on: bool,
    gate_since_ns: Option<u64>,
    tracking: Option<TrackingStatus>,
    proximity: Option<Proximity>,
    proximity_wired: bool,
    last_q: Option<JVec>,
    setup: Setup,
    couch_sent_s: f64,
    /// The record so far.
    pub record: Record,
}

impl Sequencer {
    /// A sequencer of `plan` for `model`; `scene` (the room) checks the moves' clearance.
    pub fn new(model: ArmModel, plan: Plan, scene: Option<Scene>, p: Params) -> Self {
        let beams = plan
            .beams
            .iter()
            .enumerate()
            .map(|(i, b)| BeamRecord {
                beam: i,
                node: b.node,
                collimator_mm: b.collimator_mm,
                mu_planned: b.mu,
                mu_delivered: 0.0,
                beam_on_s: 0.0,
                first_on_s: None,
                done_s: None,
                pauses: Vec::new(),
                skipped: None,
            })
            .collect();
        let record = Record {
            plan: plan.name.clone(),
            beams,
            transits: Vec::new(),
            delivered: false,
            total_s: 0.0,
            beam_on_s: 0.0,
            duty_cycle: 0.0,
            min_distance_m: None,
            min_pair: None,
            gate_mm: p.gate_mm,
            mu_per_min: p.mu_per_min,
            pauses_by_reason: Default::default(),
            corrections: Vec::new(),
            schedule_waits_given_up: Default::default(),
        };
        let setup = Setup::new(Limits {
            shift_m: p.shift_limit_mm * 1e-3,
            rotation_rad: p.rotation_limit_deg.to_radians(),
            stale_ns: p.imaging_stale_ms * 1_000_000,
            max_correction_m: p.max_correction_mm * 1e-3,
            max_correction_rad: p.max_correction_deg.to_radians(),
        });
        Self {
            model,
            plan,
            scene,
            p,
            phase: Phase::Start,
            beam: 0,
            aim_seq: 0,
            aim: None,
            aim_sent_s: 0.0,
            aim_first_s: 0.0,
            last_t_ns: None,
            first_t_ns: None,
            beam_on: false,
            gate_since_ns: None,
            tracking: None,
            proximity: None,
            proximity_wired: false,
            last_q: None,
            setup,
            couch_sent_s: f64::NEG_INFINITY,
            record,
        }
    }

    /// Marks the proximity port as wired: then the beam needs the monitor's fresh word.
    pub fn expect_proximity(&mut self) {
        self.proximity_wired = true;
    }

    /// Marks the imaging port as wired: then the beam needs a fresh image.
    pub fn expect_imaging(&mut self) {
        self.setup.expect_imaging();
    }

    fn on_state(&mut self, s: JointState, out: &mut Outbox<SeqOut>) {
        let t_ns = s.header.stamp_ns;
        if self.last_t_ns.is_some_and(|l| t_ns <= l) {
            return; // an offer again, or late
        }
        let Some(q) = self.model.jvec(&s.position) else {
            tracing::warn!(
                "treatment: a state with {} joints: ignored",
                s.position.len()
            );
            return;
        };
        let t = t_ns as f64 * 1e-9;
        let dt = self
            .last_t_ns
            .map(|l| (t_ns - l) as f64 * 1e-9)
            .unwrap_or(0.0);
        self.first_t_ns.get_or_insert(t_ns);
        self.last_t_ns = Some(t_ns);
        self.last_q = Some(q);

        // The beam was on over the last period: count its MU.
        let rate = self.p.mu_per_min / 60.0;
        if self.beam_on && self.phase == Phase::AtNode {
            let r = &mut self.record.beams[self.beam];
            r.mu_delivered += rate * dt;
            r.beam_on_s += dt;
            self.record.beam_on_s += dt;
            if r.mu_delivered >= r.mu_planned {
                r.done_s = Some(t);
                self.beam_on = false;
                self.gate_since_ns = None;
                let node = r.node;
                self.beam += 1;
                if self.beam == self.plan.beams.len() {
                    self.beam -= 1;
                    self.end_plan(t_ns, out);
                } else if self.plan.beams[self.beam].node != node {
                    let from = self
                        .plan
                        .node(node)
                        .and_then(|n| self.model.jvec(&n.q_rad))
                        .unwrap_or(q);
                    self.go_to_beam_node(from, Some(node), out);
                }
            }
        }

        match self.phase {
            Phase::Start => self.go_to_beam_node(q, None, out),
            Phase::Moving => {
                let arrived = self.tracking.as_ref().is_some_and(|st| {
                    st.aim_seq == Some(self.aim_seq)
                        && !matches!(st.status, TrackingCode::Moving | TrackingCode::Holding)
                });
                if arrived {
                    self.phase = Phase::AtNode;
                    if let Some(tr) = self.record.transits.last_mut() {
                        tr.took_s = Some(t - self.aim_first_s);
                    }
                }
            }
            Phase::AtNode | Phase::Done => {}
            Phase::Held => {
                // Back to the node once the couch is still and the monitor clear (a move from
                // where the interlock stopped the arm would start inside the clearance).
                if !self.setup.couch_moving() && self.proximity_gate(t_ns).is_none() {
                    let node = self.plan.beams[self.beam].node;
                    self.go_to_beam_node(q, Some(node), out);
                }
            }
        }
        if matches!(self.phase, Phase::Moving | Phase::AtNode) && self.setup.couch_moving_unbidden()
        {
            tracing::warn!("treatment: the couch moves under another command: the arm holds");
            self.hold();
            self.phase = Phase::Held;
        }

        self.setup.tick(t_ns);
        // Gate: the beam comes on once the gate has held for `settle_ms` (`resume_ms` after a
        // pause for the error: the predictor needs a few observations to recover from what
        // threw it), and goes off at once.
        let why = self.gate(t_ns);
        let was_on = self.beam_on;
        match &why {
            None => {
                let since = *self.gate_since_ns.get_or_insert(t_ns);
                let after_error = self.phase == Phase::AtNode
                    && self.record.beams[self.beam].pauses.last().is_some_and(|p| {
                        p.for_s == 0.0 && p.kinds.iter().any(|k| k == "error over gate")
                    });
                let hold_ms = if after_error {
                    self.p.resume_ms
                } else {
                    self.p.settle_ms
                };
                self.beam_on = t_ns - since >= hold_ms * 1_000_000;
            }
            Some(_) => {
                self.gate_since_ns = None;
                self.beam_on = false;
            }
        }
        if self.phase != Phase::Done {
            let r = &mut self.record.beams[self.beam];
            if self.beam_on && r.first_on_s.is_none() {
                r.first_on_s = Some(t);
            }
            if was_on
                && !self.beam_on
                && let Some((kind, full)) = &why
            {
                *self
                    .record
                    .pauses_by_reason
                    .entry(kind.clone())
                    .or_default() += 1;
                r.pauses.push(Pause {
                    at_s: t,
                    for_s: 0.0,
                    reason: full.clone(),
                    kinds: vec![kind.clone()],
                });
            }
            // Reasons that take over while the beam is off are recorded too, each kind once.
            if !self.beam_on
                && let Some((kind, _)) = &why
                && let Some(p) = r.pauses.last_mut()
                && p.for_s == 0.0
                && !p.kinds.contains(kind)
            {
                p.kinds.push(kind.clone());
            }
            if !was_on
                && self.beam_on
                && let Some(p) = r.pauses.last_mut()
                && p.for_s == 0.0
            {
                p.for_s = t - p.at_s;
            }
        }

        // The request, with every state: a lost put is not a lost treatment, and a lockstep
        // tracker takes a request up at the state after the one it answers, so it must hear
        // with each state whether one is on its way (`next_ns`: with the next state).
        if let Some(a) = &mut self.aim {
            if self.aim_sent_s == f64::NEG_INFINITY {
                self.aim_first_s = t;
            }
            self.aim_sent_s = t;
            a.header = Header::new(t_ns, "world");
            a.next_ns = Some(t_ns + 1);
            out.emit(SeqOut::Aim(a.clone()));
        }
        if t - self.couch_sent_s >= self.p.resend_ms as f64 * 1e-3
            && let Some(c) = self.setup.command(t_ns)
        {
            self.couch_sent_s = t;
            out.emit(SeqOut::Couch(c));
        }

        let tool = forward(&self.model, &q).world_from_tool;
        let b = &self.plan.beams[self.beam];
        let r = &self.record.beams[self.beam];
        out.emit(SeqOut::Beam(BeamState {
            header: Header::new(t_ns, "world"),
            beam_on: self.beam_on,
            beam: self.beam as u64,
            node: b.node as u64,
            source_m: tool.translation.into(),
            direction: tool.rotation.column(2).into_owned().into(),
            collimator_mm: b.collimator_mm,
            mu_delivered: r.mu_delivered,
            mu_planned: r.mu_planned,
            reason: why.map(|(_, full)| full).unwrap_or_default(),
        }));
    }

    /// Closes the record at the end of the run.
    pub fn finish(&mut self) {
        self.record.corrections = self.setup.corrections.clone();
        let t_ns = self.last_t_ns.unwrap_or(0);
        let t = t_ns as f64 * 1e-9;
        if !self.record.delivered {
            self.record.total_s = (t_ns - self.first_t_ns.unwrap_or(t_ns)) as f64 * 1e-9;
        }
        for b in &mut self.record.beams {
            if let Some(p) = b.pauses.last_mut()
                && p.for_s == 0.0
            {
                p.for_s = t - p.at_s;
            }
        }
        self.record.duty_cycle = if self.record.total_s > 0.0 {
            self.record.beam_on_s / self.record.total_s
        } else {
            0.0
        };
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use beamflow_kit::Harness;
    use beamflow_messages::AimMode;
    use beamflow_robots::arm::load_model;
    use beamflow_treatment::{PlanBeam, PlanNode, Prescription};

    fn model() -> ArmModel {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        load_model(&root.join("models/lbr-iiwa-report.yaml")).expect("model")
    }

    fn node(id: usize, q: &[f64]) -> PlanNode {
        PlanNode {
            id,
            source_m: [0.0; 3],
            direction: [0.0, 0.0, -1.0],
            q_rad: q.to_vec(),
            clearance_m: 0.2,
            closest: ("link3".into(), "linac".into()),
        }
    }

    /// Two beams of 1 MU on node 1 (joints `q1`), then one on node 2 (`q2`).
    fn unit_plan(q1: &[f64], q2: &[f64]) -> Plan {
        let beam = |node, mu| PlanBeam {
            node,
            collimator_mm: 10.0,
            mu,
        };
        Plan {
            name: "unit".into(),
            target_m: [1.0, 0.0, 0.0],
            sad_m: 0.8,
            clearance_m: 0.05,
            prescription: Prescription {
                dose_gy: 1.0,
                fractions: 1,
            },
            nodes: vec![node(1, q1), node(2, q2)],
            paths: vec![vec![1, 2]],
            beams: vec![beam(1, 1.0), beam(1, 1.0), beam(2, 1.0)],
        }
    }

    /// Two beams of 1 MU on node 1, then one on node 2; 1 MU is 60 states at 1 kHz.
    fn sequencer() -> Harness<Sequencer> {
        Harness::new(bare())
    }

    /// The sequencer of [`sequencer`], without its harness.
    pub(crate) fn bare() -> Sequencer {
        let m = model();
        let home = m.home_rad.clone().expect("home");
        let mut other = home.clone();
        other[0] += 0.2;
        let plan = unit_plan(&home, &other);
        plan.check().expect("plan");
        let p = Params::parse(
            &serde_json::json!({"model": "m", "plan": "p", "settle_ms": 5, "resume_ms": 8}),
        )
        .expect("params");
        Sequencer::new(m, plan, None, p)
    }

    /// The arm at home at `ms`.
    pub(crate) fn home_state(ms: u64) -> SeqIn {
        let q = model().home_rad.clone().expect("home");
        SeqIn::State(JointState {
            header: Header::new(ms * 1_000_000, "world"),
            velocity: vec![0.0; q.len()],
            effort: vec![0.0; q.len()],
            position: q,
        })
    }

    fn state(h: &Harness<Sequencer>, ms: u64) -> SeqIn {
        let q = h.core.model.home_rad.clone().expect("home");
        SeqIn::State(JointState {
            header: Header::new(ms * 1_000_000, "world"),
            velocity: vec![0.0; q.len()],
            effort: vec![0.0; q.len()],
            position: q,
        })
    }

    fn status(ms: u64, aim: u64, code: TrackingCode, error_mm: f64) -> SeqIn {
        SeqIn::Tracking(TrackingStatus {
            header: Header::new(ms * 1_000_000, "world"),
            error_m: error_mm * 1e-3,
            status: code,
            aim_seq: Some(aim),
            ..Default::default()
        })
    }

    fn beam(out: &[SeqOut]) -> &BeamState {
        out.iter()
            .find_map(|o| match o {
                SeqOut::Beam(b) => Some(b),
                _ => None,
            })
            .expect("a beam sample on every state")
    }

    fn aims(out: &[SeqOut]) -> Vec<&Aim> {
        out.iter()
            .filter_map(|o| match o {
                SeqOut::Aim(a) => Some(a),
                _ => None,
            })
            .collect()
    }

    /// Feeds states from `from` to `to` ms with a healthy tracking status (error `mm`) of aim
    /// `aim` before each; returns the beam samples.
    fn run(h: &mut Harness<Sequencer>, from: u64, to: u64, aim: u64, mm: f64) -> Vec<BeamState> {
        let mut beams = Vec::new();
        for ms in from..to {
            h.input(status(ms, aim, TrackingCode::Tracking, mm));
            let s = state(h, ms);
            beams.push(beam(&h.input(s)).clone());
        }
        beams
    }

    #[test]
    fn it_moves_to_each_node_gates_the_beam_and_counts_mu_to_the_plan() {
        let mut h = sequencer();
        let s = state(&h, 0);
        let out = h.input(s);
        let a = aims(&out);
        assert_eq!(a.len(), 1);
        assert_eq!((a[0].aim_seq, a[0].mode, a[0].node), (1, AimMode::Node, 1));
        assert_eq!(beam(&out).reason, "moving");
        // A status of the old request (none) is not an arrival; moving is not either.
        h.input(status(1, 1, TrackingCode::Moving, 0.1));
        let s = state(&h, 1);
        assert!(!beam(&h.input(s)).beam_on);
        // Arrived and healthy: on after the 5 ms settle, and 1 MU takes 60 periods.
        let beams = run(&mut h, 2, 200, 1, 0.3);
        let first_on = beams.iter().position(|b| b.beam_on).expect("on") as u64 + 2;
        assert_eq!(first_on, 2 + 5, "on once the gate has held 5 ms");
        let r = &h.core.record;
        assert_eq!(r.beams[0].done_s, Some((first_on + 60) as f64 * 1e-3));
        assert!(
            (r.beams[0].mu_delivered - 1.0).abs() < 1e-9,
            "{}",
            r.beams[0].mu_delivered
        );
        // The second beam on the same node follows with no move; the third needs one.
        assert!(r.beams[1].done_s.is_some());
        assert_eq!(r.transits.len(), 2, "home → 1 and 1 → 2");
        assert_eq!(r.transits[1].from_node, Some(1));
        assert!(r.transits[1].planned_s > 0.0);
        assert_eq!(h.core.aim_seq, 2);
        // The tracker arrives at node 2: the last beam, then done and a hold.
        let beams = run(&mut h, 200, 400, 2, 0.3);
        assert!(beams.iter().any(|b| b.beam == 2 && b.beam_on));
        assert!(h.core.record.delivered);
        assert_eq!(beams.last().map(|b| b.reason.as_str()), Some("done"));
        assert_eq!(h.core.aim.as_ref().map(|a| a.mode), Some(AimMode::Hold));
    }

    #[test]
    fn a_move_that_would_collide_is_not_made_and_its_beams_are_skipped() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let (scene, home) = beamflow_treatment::room::shipped_scene(&root).expect("scene");
        let home: Vec<f64> = home.iter().take(scene.model.dof()).copied().collect();
        // Shoulder down 110°: the arm ends in the couch and the floor.
        let mut down = home.clone();
        down[1] = 110f64.to_radians();
        let mut other = home.clone();
        other[0] += 0.2;
        let plan = unit_plan(&down, &other);
        let p = Params::parse(&serde_json::json!({"model": "m", "plan": "p", "settle_ms": 5}))
            .expect("params");
        let model = scene.model.clone();
        let mut h = Harness::new(Sequencer::new(model, plan, Some(scene), p));
        let out = h.input(state(&h, 0));
        // Node 1's move is refused (both its beams skipped, with why); the arm goes to node 2.
        let a = aims(&out);
        assert_eq!(
            a.first().map(|a| (a.mode, a.node)),
            Some((AimMode::Node, 2))
        );
        let r = &h.core.record;
        assert!(
            r.transits[0].blocked && !r.transits[1].blocked,
            "{:?}",
            r.transits
        );
        for b in &r.beams[..2] {
            let why = b.skipped.as_deref().expect("skipped");
            assert!(why.contains("not made"), "{why}");
        }
        assert_eq!(h.core.beam, 2);
        // Node 2's beam is delivered; the plan ends undelivered, saying why.
        let mut done = None;
        for ms in 1..200 {
            h.input(status(ms, 1, TrackingCode::Tracking, 0.3));
            let s = state(&h, ms);
            for o in h.input(s) {
                if let SeqOut::Done(why) = o {
                    done = Some(why);
                }
            }
        }
        let why = done.expect("done");
        assert!(why.contains("2 beams skipped"), "{why}");
        assert!(!h.core.record.delivered);
        assert!(h.core.record.beams[2].done_s.is_some());
    }

    #[test]
    fn a_couch_moved_by_another_command_holds_the_arm_and_the_beam_until_it_is_still() {
        use beamflow_treatment::couch::HOME;
        let mut h = sequencer();
        let s = state(&h, 0);
        h.input(s);
        run(&mut h, 1, 20, 1, 0.3);
        assert!(h.core.beam_on);
        let couch = |ms: u64, v: f64| {
            SeqIn::Couch(JointState {
                header: Header::new(ms * 1_000_000, "couch"),
                position: HOME.to_vec(),
                velocity: vec![0.0, v, 0.0, 0.0, 0.0, 0.0],
                effort: vec![0.0; 6],
            })
        };
        h.input(couch(20, 0.05));
        h.input(status(20, 1, TrackingCode::Tracking, 0.3));
        let s = state(&h, 20);
        let out = h.input(s);
        assert!(!beam(&out).beam_on);
        assert_eq!(aims(&out).first().map(|a| a.mode), Some(AimMode::Hold));
        assert_eq!(h.core.phase, Phase::Held);
        let pause = h.core.record.beams[0].pauses.last().expect("a pause");
        assert!(pause.reason.starts_with("couch moving"), "{pause:?}");
        // Still again: back to the node (a new request), and the beam after arrival.
        h.input(couch(30, 0.0));
        let s = state(&h, 30);
        let out = h.input(s);
        let a = aims(&out);
        assert_eq!(
            a.first().map(|a| (a.mode, a.aim_seq)),
            Some((AimMode::Node, 3))
        );
        let beams = run(&mut h, 31, 60, 3, 0.3);
        assert!(beams.last().is_some_and(|b| b.beam_on));
    }

    #[test]
    fn an_error_over_the_gate_an_interlock_or_a_stale_status_turns_the_beam_off_and_is_recorded() {
        let mut h = sequencer();
        let s = state(&h, 0);
        h.input(s);
        run(&mut h, 1, 20, 1, 0.3);
        assert!(h.core.beam_on);
        // 1.5 mm to the predicted target: off at once, with the reason.
        let b = run(&mut h, 20, 21, 1, 1.5).remove(0);
        assert!(!b.beam_on);
        assert_eq!(b.reason, "error 1.50 mm > gate 1.00 mm");
        // After an error pause the gate must hold `resume_ms` (8 ms here), not `settle_ms` (5).
        run(&mut h, 21, 27, 1, 0.3);
        assert!(!h.core.beam_on, "held 5 ms after an error pause: still off");
        run(&mut h, 27, 30, 1, 0.3);
        assert!(h.core.beam_on, "back on once under the gate again");
        // The proximity monitor raises its interlock.
        h.input(SeqIn::Proximity(Proximity {
            header: Header::new(30_000_000, "world"),
            distance_m: 0.02,
            interlock: true,
            reason: "too close".into(),
            ..Default::default()
        }));
        let b = run(&mut h, 30, 31, 1, 0.3).remove(0);
        assert_eq!(
            (b.beam_on, b.reason.as_str()),
            (false, "interlock: too close")
        );
        // Monitor clear again, but it then falls silent: stale after 50 ms.
        h.input(SeqIn::Proximity(Proximity {
            header: Header::new(31_000_000, "world"),
            distance_m: 0.2,
            ..Default::default()
        }));
        let beams = run(&mut h, 31, 90, 1, 0.3);
        assert!(beams.iter().any(|b| b.beam_on));
        assert_eq!(
            beams.last().map(|b| b.reason.as_str()),
            Some("proximity stale")
        );
        // No tracking status for 20 ms: stale.
        let mut h = sequencer();
        let s = state(&h, 0);
        h.input(s);
        run(&mut h, 1, 20, 1, 0.3);
        let mut last = None;
        for ms in 20..45 {
            let s = state(&h, ms);
            last = Some(beam(&h.input(s)).clone());
        }
        assert_eq!(last.map(|b| b.reason), Some("tracking stale".to_owned()));
        let r = &h.core.record;
        assert_eq!(r.pauses_by_reason.get("tracking stale"), Some(&1), "{r:?}");
        assert_eq!(r.beams[0].pauses.len(), 1);
    }
}
