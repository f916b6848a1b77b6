//! `ik-tracker`: keeps the linac's beam on the target.
//!
//! On each arm state it computes the joint setpoint (positions and velocities) that translates
//! the tool with the target while holding its orientation, so the beam axis keeps passing
//! through the target at the planned source-to-target distance `sad_m` (what CyberKnife
//! Synchrony does). It works on the command side: a commanded configuration `q_cmd` follows the
//! desired tool pose by resolved-rate IK (`robots::arm::RateIk`: damped least squares, null-space
//! posture, one scale for all joints within speed limits and position margins) and is published
//! as the setpoint for the joint controller.
//!
//! - Latency: observations are stamped at acquisition and arrive `latency` later. A predictor
//!   (`robots::predict::PrincipalAxisPredictor`) extrapolates them to the present plus
//!   `lookahead_s`, the tick of pipeline to the controller. It fits a quadratic over the last
//!   0.35 s along the motion's principal axis and a line over 2 s across it. With `prediction: false` it uses
//!   the newest observation as is (to show what prediction is worth).
//! - Singularities, as MoveIt Servo does: above `decelerate_condition` (condition number of J)
//!   the velocity scales down linearly, reaching zero at `halt_condition`; a command that
//!   lowers the condition number (moving away) is not slowed.
//! - Stale input: no observation for `stale_timeout_s` of simulation time → the arm holds
//!   still (setpoint velocity zero, position unchanged).
//!
//! It publishes `TrackingStatus` every cycle and, on shutdown, prints and writes a JSON summary.

use std::time::Duration;

use beamflow_kit::{KindSpec, Node, Outbox, PortSpec, Scheduled, StateQueue, Step};
use beamflow_messages::{
    Aim, JointSetpoint, JointState, Message, Proximity, Target, TrackingStatus,
};
use beamflow_robots::arm::load_model;

mod params;
mod tracker;

pub use params::Params;
pub(crate) use params::run_of;

pub use tracker::Tracker;

/// Condition number of a Jacobian (largest over smallest singular value), from J Jᵀ's eigenvalues.
pub fn condition_of(jac: &beamflow_robots::arm::Jac) -> f64 {
    beamflow_robots::arm::eigen::exact_condition(&(jac * jac.transpose()))
}

/// Condition number of J at `q`.
pub fn condition_number(
    model: &beamflow_robots::arm::ArmModel,
    q: &beamflow_robots::arm::JVec,
) -> f64 {
    condition_of(&beamflow_robots::arm::jacobian(model, q).0)
}

/// The kind's declaration.
pub static SPEC: KindSpec = KindSpec {
    kind: "ik-tracker",
    summary: "keeps the beam on the target: predicted, resolved-rate IK, singularity and limit aware",
    inputs: &[
        PortSpec {
            name: "state",
            schema: JointState::SCHEMA,
            required: true,
            doc: "measured arm state (drives the cycle)",
        },
        PortSpec {
            name: "target",
            schema: Target::SCHEMA,
            required: true,
            doc: "the target as observed (stamped at acquisition)",
        },
        PortSpec {
            name: "truth",
            schema: Target::SCHEMA,
            required: false,
            doc: "the true target, for evaluation only",
        },
        PortSpec {
            name: "aim",
            schema: Aim::SCHEMA,
            required: false,
            doc: "the treatment's request: move to a node and aim from it, or hold",
        },
        PortSpec {
            name: "proximity",
            schema: Proximity::SCHEMA,
            required: false,
            doc: "the proximity monitor: its interlock (or its silence) holds the arm",
        },
    ],
    outputs: &[
        PortSpec {
            name: "setpoint",
            schema: JointSetpoint::SCHEMA,
            required: false,
            doc: "joint positions and velocities for the controller",
        },
        PortSpec {
            name: "status",
            schema: TrackingStatus::SCHEMA,
            required: false,
            doc: "error, status code, condition number, beam on",
        },
    ],
    clock: None,
    recorder: false,
    terminal: false,
    hardware: false,
    open_ports: false,
    finite_source: false,
    check_params,
    run,
};

beamflow_kit::kind_entry_points!(Params, run_node);

/// An input of the tracker.
#[derive(Debug, Clone)]
pub enum TrackerIn {
    /// The arm's measured state (the clock).
    State(JointState),
    /// An observation of the target.
    Target(Target),
    /// The target's true position (simulation only, for the tracker's own scores).
    Truth(Target),
    /// A request of the treatment sequencer.
    Aim(Aim),
    /// The proximity monitor's word.
    Proximity(Proximity),
}

/// An output of the tracker.
#[derive(Debug, Clone)]
pub enum TrackerOut {
    /// The joint setpoint answering a state.
    Setpoint(JointSetpoint),
    /// The status of that tick.
    Status(TrackingStatus),
}

/// The node's core ([`beamflow_kit::Step`]): each state answered with a setpoint and a
/// status. Target samples (observed and true) are [`Scheduled`]: each is applied at the state
/// after the one by which it was usable, and in lockstep a state waits (at most `wait`) for a
/// sample its writer has sent by the state before, so which process ran first does not
/// change the run. The PID answers state k with the setpoint of state k − 1, so the plant may
/// send state k + 1 while state k waits: states queue, and are answered in order.
pub struct TrackerCore {
    /// The tracker.
    pub tracker: Tracker,
    /// The stamp of the last state handled.
    last_state_ns: Option<u64>,
    observed: Scheduled<Target>,
    truth: Scheduled<Target>,
    /// The treatment's requests (with every state, when it is wired).
    aim: Scheduled<Aim>,
    /// The proximity monitor's words (one answers each state, when it is wired).
    proximity: Scheduled<Proximity>,
    /// States not yet answered, oldest first.
    states: StateQueue<JointState>,
}

impl TrackerCore {
    /// A core around `tracker`; `truth_wired` says whether truth samples are to be expected,
    /// `wait` how long a lockstep state waits for an owed sample (`None`: never).
    pub fn new(tracker: Tracker, truth_wired: bool, wait: Option<Duration>) -> Self {
        Self {
            tracker,
            last_state_ns: None,
            observed: Scheduled::new(),
            truth: if truth_wired {
                Scheduled::new()
            } else {
                Scheduled::unscheduled()
            },
            aim: Scheduled::unscheduled(),
            proximity: Scheduled::unscheduled(),
            states: StateQueue::new(wait),
        }
    }

    /// The treatment's requests are wired: each state waits for the one answering the state
    /// before (the sequencer sends one with every state, and says so in `next_ns`).
    pub fn expect_aim(mut self) -> Self {
        self.aim = Scheduled::new();
        self
    }

    /// The proximity monitor is wired: each state waits for its word on the state before.
    pub fn expect_proximity(mut self) -> Self {
        self.tracker.expect_proximity();
        self.proximity = Scheduled::new();
        self
    }

    /// Times a state stopped waiting, by stream: the observed target, the true target, the
    /// treatment's request, the monitor's word.
    pub fn waits_given_up(&self) -> [u64; 4] {
        [
            self.observed.given_up(),
            self.truth.given_up(),
            self.aim.given_up(),
            self.proximity.given_up(),
        ]
    }

    fn owed(&self) -> bool {
        let p = self.last_state_ns;
        self.observed.owed(p) || self.truth.owed(p) || self.aim.owed(p) || self.proximity.owed(p)
    }

    fn handle(&mut self, s: &JointState, out: &mut Outbox<TrackerOut>) {
        // A repeat of the last state (the plant offers state 0 until answered) changes nothing.
        if self.last_state_ns != Some(s.header.stamp_ns) {
            let prev = self.last_state_ns;
            for o in self.observed.due(prev) {
                self.tracker.observe(&o, s.header.stamp_ns);
            }
            for t in self.truth.due(prev) {
                self.tracker.truth(t);
            }
            for a in self.aim.due(prev) {
                self.tracker.aim(a);
            }
            for p in self.proximity.due(prev) {
                self.tracker.proximity(&p);
            }
            self.last_state_ns = Some(s.header.stamp_ns);
        }
        if let Some((sp, st)) = self.tracker.step(s) {
            out.emit(TrackerOut::Setpoint(sp));
            out.emit(TrackerOut::Status(st));
        }
    }

    /// Answers the pending states in order, up to one that must wait (its wait armed at `now`).
    fn drain(&mut self, now: Duration, out: &mut Outbox<TrackerOut>) {
        loop {
            let owed = self.owed();
            let Some(s) = self.states.pop(now, owed, self.last_state_ns) else {
                break;
            };
            self.handle(&s, out);
        }
    }
}

impl Step for TrackerCore {
    type In = TrackerIn;
    type Out = TrackerOut;

    fn on_input(&mut self, now: Duration, input: TrackerIn, out: &mut Outbox<TrackerOut>) {
        match input {
            // A re-offer of a state already waiting is the same question.
            TrackerIn::State(s) => self.states.push(s.header.stamp_ns, s),
            TrackerIn::Target(t) => {
                let (at, next) = (t.available_ns, t.next_ns);
                self.observed.push(t, at, next, self.last_state_ns);
            }
            TrackerIn::Truth(t) => {
                let (at, next) = (t.available_ns, t.next_ns);
                self.truth.push(t, at, next, self.last_state_ns);
            }
            TrackerIn::Aim(a) => {
                let (at, next) = (a.header.stamp_ns, a.next_ns);
                self.aim.push(a, Some(at), next, self.last_state_ns);
            }
            // The monitor answers every state: its next word comes with the next state.
            TrackerIn::Proximity(p) => {
                let t = p.header.stamp_ns;
                self.proximity.push_answer(p, t, self.last_state_ns);
            }
        }
        self.drain(now, out);
    }

    fn next_timer(&self) -> Option<Duration> {
        self.states.timer()
    }

    /// The wait ran out: the streams still owing are given up, and the states go on without.
    fn on_timer(&mut self, now: Duration, out: &mut Outbox<TrackerOut>) {
        let prev = self.last_state_ns;
        self.observed.give_up_if_owed(
            prev,
            "no observed target sample by its schedule: going on without",
        );
        self.truth.give_up_if_owed(
            prev,
            "no true target sample by its schedule: going on without",
        );
        self.aim.give_up_if_owed(
            prev,
            "no request from the treatment for the last state: going on without",
        );
        self.proximity.give_up_if_owed(
            prev,
            "no proximity word for the last state: going on without",
        );
        self.states.expire();
        self.drain(now, out);
    }
}

async fn run_node(node: Node) -> anyhow::Result<()> {
    let mut p = Params::parse(&node.env().params).map_err(|e| anyhow::anyhow!("{e}"))?;
    // A `max_age` on an input is that stream's stale timeout (in simulated time).
    if let Some(age) = node.max_age("target") {
        p.stale_timeout_s = age.as_secs_f64();
    }
    if let Some(age) = node.max_age("proximity") {
        p.proximity_stale_s = age.as_secs_f64();
    }
    let model =
        load_model(&node.env().resolve_path(&p.model)).map_err(|e| anyhow::anyhow!("{e}"))?;
    let summary_path = p.summary_path.clone();
    let mut setpoint_out = node.output::<JointSetpoint>("setpoint").await?;
    let mut status_out = node.output::<TrackingStatus>("status").await?;
    let wait = p
        .lockstep
        .then(|| Duration::from_secs_f64(p.lockstep_wait_ms * 1e-3));
    let tracker = Tracker::new(model, p);
    let inputs = &node.env().inputs;
    let mut core = TrackerCore::new(tracker, inputs.contains_key("truth"), wait);
    if inputs.contains_key("aim") {
        core = core.expect_aim();
    }
    if inputs.contains_key("proximity") {
        core = core.expect_proximity();
    }
    let mut driver = node.driver(core, move |o| match o {
        TrackerOut::Setpoint(mut m) => setpoint_out.publish_now(&mut m),
        TrackerOut::Status(mut m) => status_out.publish_now(&mut m),
    });
    driver.input("target", TrackerIn::Target).await?;
    driver.input_opt("truth", TrackerIn::Truth).await?;
    driver.input_opt("aim", TrackerIn::Aim).await?;
    driver.input_opt("proximity", TrackerIn::Proximity).await?;
    driver.input("state", TrackerIn::State).await?;
    let core = driver.run().await?;
    let mut summary = core.tracker.summary();
    let [observed, truth, aim, proximity] = core.waits_given_up();
    summary["schedule_waits_given_up"] = serde_json::json!({
        "target": observed, "truth": truth, "aim": aim, "proximity": proximity,
    });
    println!("ik-tracker summary: {summary}");
    if let Some(path) = summary_path {
        node.write_summary(&path, &summary)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use beamflow_kit::Harness;
    use beamflow_messages::Header;

    fn core() -> Harness<TrackerCore> {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../models/lbr-iiwa-report.yaml");
        let model = load_model(&path).expect("model");
        let p = Params::parse(&serde_json::json!({"model": "x"})).expect("params");
        Harness::new(TrackerCore::new(
            Tracker::new(model, p),
            false,
            Some(Duration::from_millis(100)),
        ))
    }

    fn state(t_ns: u64) -> TrackerIn {
        let q: Vec<f64> = [0.0f64, 30.0, -45.0, 0.0, 75.0, 0.0]
            .iter()
            .map(|d| d.to_radians())
            .collect();
        TrackerIn::State(JointState {
            header: Header::new(t_ns, "world"),
            velocity: vec![0.0; 6],
            effort: vec![0.0; 6],
            position: q,
            safety: None,
        })
    }

    #[test]
    fn each_state_gets_a_setpoint_and_a_status_stamped_like_it_and_nothing_else_answers() {
        let mut h = core();
        let out = h.input(state(3_000_000));
        assert_eq!(out.len(), 2);
        match (&out[0], &out[1]) {
            (TrackerOut::Setpoint(sp), TrackerOut::Status(st)) => {
                assert_eq!(sp.header.stamp_ns, 3_000_000);
                assert_eq!(st.header.stamp_ns, 3_000_000);
                assert_eq!(sp.position.len(), 6);
            }
            other => panic!("setpoint then status, got {other:?}"),
        }
        let target = Target {
            header: Header::new(2_000_000, "world"),
            position: [0.5, 0.0, 0.5],
            velocity: [0.0; 3],
            ..Default::default()
        };
        assert!(h.input(TrackerIn::Target(target.clone())).is_empty());
        assert!(h.input(TrackerIn::Truth(target)).is_empty());
        assert_eq!(h.core.next_timer(), None, "no state waits");
    }

    fn observed(acquired_ns: u64, next_ns: u64) -> TrackerIn {
        TrackerIn::Target(Target {
            header: Header::new(acquired_ns, "world"),
            position: [0.5, 0.0, 0.5],
            velocity: [0.0; 3],
            available_ns: Some(acquired_ns),
            next_ns: Some(next_ns),
        })
    }

    #[test]
    fn a_lockstep_state_waits_for_the_target_sample_scheduled_before_it_and_no_longer_than_the_wait()
     {
        let ms = 1_000_000;
        let mut h = core();
        assert_eq!(h.input(state(0)).len(), 2);
        // The observation sent with state 0 is owed before state 1: state 1 waits for it.
        assert!(h.input(state(ms)).is_empty());
        assert_eq!(h.core.next_timer(), Some(Duration::from_millis(100)));
        // A re-offer of the waiting state does not answer either, and a newer state (the PID
        // answers with the setpoint before) queues behind it.
        assert!(h.input(state(ms)).is_empty());
        assert!(h.input(state(2 * ms)).is_empty());
        let out = h.input(observed(0, 3 * ms));
        let stamps: Vec<u64> = out
            .iter()
            .filter_map(|o| match o {
                TrackerOut::Setpoint(sp) => Some(sp.header.stamp_ns),
                TrackerOut::Status(_) => None,
            })
            .collect();
        assert_eq!(stamps, [ms, 2 * ms], "answered once each, in order");
        assert_eq!(h.core.next_timer(), None);
        // The next goes out with state 3 ms: state 3 ms is answered at once, 4 ms waits.
        assert_eq!(h.input(state(3 * ms)).len(), 2);
        assert!(h.input(state(4 * ms)).is_empty());
        // It never comes: after the wait, state 4 ms goes on without, counted, and the stream
        // is not waited for again until it is back.
        assert!(h.advance(Duration::from_millis(99)).is_empty());
        let out = h.advance(Duration::from_millis(1));
        assert!(matches!(&out[0], TrackerOut::Setpoint(sp) if sp.header.stamp_ns == 4 * ms));
        assert_eq!(h.core.waits_given_up(), [1, 0, 0, 0]);
        assert_eq!(h.input(state(5 * ms)).len(), 2);
        assert_eq!(h.input(state(6 * ms)).len(), 2);
    }

    #[test]
    fn without_lockstep_no_state_waits() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../models/lbr-iiwa-report.yaml");
        let model = load_model(&path).expect("model");
        let p = Params::parse(&serde_json::json!({"model": "x", "lockstep": false})).expect("p");
        let mut h = Harness::new(TrackerCore::new(Tracker::new(model, p), true, None));
        for k in 0..5 {
            assert_eq!(h.input(state(k * 1_000_000)).len(), 2);
        }
    }
}
