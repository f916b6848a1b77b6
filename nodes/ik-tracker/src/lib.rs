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

use std::collections::BTreeMap;

use std::sync::{Arc, Mutex};
use std::time::Duration;

use beamflow_kit::{KindSpec, Node, Output, ParamError, PortSpec, parse_params};
use beamflow_messages::{
    Header, JointSetpoint, JointState, Message, Target, TrackingCode, TrackingStatus,
};
use beamflow_robots::arm::{
    ArmModel, IkParams, JVec, Jac, Pose, RateIk, forward, jacobian, load_model, log_so3,
};
use beamflow_robots::predict::PrincipalAxisPredictor;
use nalgebra::{Vector3, Vector6};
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
    /// The beam is on only while the error to the predicted target is below this, m.
    #[serde(default = "default_gate")]
    pub beam_gate_m: f64,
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
fn default_gate() -> f64 {
    0.002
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
            && p.lookahead_s >= 0.0)
        {
            return Err(ParamError::at(
                "",
                "sad_m ≥ 0, predictor_window_s > 0, predictor_still_m ≥ 0, 0 < speed_fraction ≤ 1, stale_timeout_s > 0, \
                 lookahead_s ≥ 0",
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

/// Accumulated scores for the summary.
#[derive(Debug, Default)]
struct Scores {
    error_to_truth: Vec<f64>,
    error: Vec<f64>,
    prediction_error: Vec<f64>,
    arm_error: Vec<f64>,
    command_error: Vec<f64>,
    status_s: BTreeMap<&'static str, f64>,
    limit_violations: u64,
    states: u64,
    max_speed_ratio: f64,
    max_torque_ratio: f64,
    /// Beam point when the input went stale, and the largest drift from it while stale, m.
    stale_anchor: Option<Vector3<f64>>,
    max_stale_drift: f64,
}

/// The pure tracker.
pub struct Tracker {
    model: ArmModel,
    p: Params,
    ik: Option<RateIk>,
    predictor: PrincipalAxisPredictor,
    q_cmd: JVec,
    start: Option<Pose>,
    last_obs_arrival_ns: Option<u64>,
    last_stamp_ns: Option<u64>,
    /// The answer to the state at `last_stamp_ns`.
    last_answer: Option<(JointSetpoint, TrackingStatus)>,
    truth: Option<Target>,
    scores: Scores,
}

fn code_name(c: TrackingCode) -> &'static str {
    match c {
        TrackingCode::Tracking => "tracking",
        TrackingCode::Decelerating => "decelerating",
        TrackingCode::Halted => "halted",
        TrackingCode::JointBound => "joint_bound",
        TrackingCode::Stale => "stale",
        TrackingCode::Unknown => "unknown",
    }
}

/// Condition number of a Jacobian: largest over smallest of its 6 singular values.
pub fn condition_of(jac: &Jac) -> f64 {
    let sv = jac.svd(false, false).singular_values;
    let (max, min) = sv
        .iter()
        .fold((0.0f64, f64::INFINITY), |(a, b), &v| (a.max(v), b.min(v)));
    if min <= 0.0 { f64::INFINITY } else { max / min }
}

/// Condition number of J at `q`.
pub fn condition_number(model: &ArmModel, q: &JVec) -> f64 {
    condition_of(&jacobian(model, q).0)
}

impl Tracker {
    /// A tracker for `model`.
    pub fn new(model: ArmModel, p: Params) -> Self {
        Self {
            predictor: PrincipalAxisPredictor::new(p.predictor_window_s, p.predictor_axis_window_s)
                .with_still(p.predictor_still_m),
            model,
            p,
            ik: None,
            q_cmd: JVec::zeros(),
            start: None,
            last_obs_arrival_ns: None,
            last_stamp_ns: None,
            last_answer: None,
            truth: None,
            scores: Scores::default(),
        }
    }

    /// A new observation of the target (stamped at acquisition), arriving at `now_ns`.
    pub fn observe(&mut self, target: &Target, now_ns: u64) {
        self.predictor
            .observe(target.header.stamp_s(), Vector3::from(target.position));
        self.last_obs_arrival_ns = Some(now_ns);
    }

    /// The newest true target (evaluation only).
    pub fn truth(&mut self, target: Target) {
        self.truth = Some(target);
    }

    fn beam_point(&self, tool: &Pose) -> Vector3<f64> {
        tool.translation + tool.rotation.column(2).into_owned() * self.p.sad_m
    }

    /// One cycle on the arm state `state`: the setpoint to publish and the status.
    ///
    /// A state with the stamp of the last one (the plant offers state 0 until it is answered)
    /// gets the same answer again and changes nothing: the run does not depend on how many
    /// offers start-up took.
    pub fn step(&mut self, state: &JointState) -> Option<(JointSetpoint, TrackingStatus)> {
        if self.last_stamp_ns == Some(state.header.stamp_ns)
            && let Some(answer) = &self.last_answer
        {
            return Some(answer.clone());
        }
        let answer = self.step_new(state);
        self.last_answer.clone_from(&answer);
        answer
    }

    fn step_new(&mut self, state: &JointState) -> Option<(JointSetpoint, TrackingStatus)> {
        let n = self.model.dof();
        let q = self.model.jvec(&state.position)?;
        let t_ns = state.header.stamp_ns;
        let dt = self
            .last_stamp_ns
            .map(|l| t_ns.saturating_sub(l) as f64 * 1e-9)
            .unwrap_or(0.0);
        self.last_stamp_ns = Some(t_ns);
        let t = t_ns as f64 * 1e-9;
        let start = *self
            .start
            .get_or_insert_with(|| forward(&self.model, &q).world_from_tool);
        if self.ik.is_none() {
            self.q_cmd = q;
            let mut ikp = IkParams::new(q);
            ikp.posture_gain = self.p.posture_gain;
            ikp.limit_margin_rad = self.p.limit_margin_deg.to_radians();
            ikp.speed_fraction = self.p.speed_fraction;
            self.ik = Some(RateIk::new(ikp));
        }

        // Where the target is now (predicted), or stale.
        let fresh = self
            .last_obs_arrival_ns
            .is_some_and(|a| t_ns.saturating_sub(a) as f64 * 1e-9 <= self.p.stale_timeout_s);
        let predicted = if !fresh {
            None
        } else if self.p.prediction {
            self.predictor.predict(t + self.p.lookahead_s)
        } else {
            self.predictor.last().map(|p| (p, Vector3::zeros()))
        };

        let mut code = TrackingCode::Tracking;
        let mut qdot = JVec::zeros();
        let mut command_error = None;
        // One Jacobian (and its FK) at the command per cycle, for the condition number and the IK.
        let (jac, frames) = jacobian(&self.model, &self.q_cmd);
        let cond = condition_of(&jac);
        match predicted {
            None => code = TrackingCode::Stale,
            Some((p_target, v_target)) => {
                let beam = start.rotation.column(2).into_owned();
                let p_desired = p_target - beam * self.p.sad_m;
                let tool = frames.world_from_tool;
                let e_p = p_desired - tool.translation;
                command_error = Some(e_p.norm());
                let e_o = log_so3(&(start.rotation * tool.rotation.transpose()));
                let v = v_target + e_p * self.p.position_gain;
                let w = e_o * self.p.orientation_gain;
                let twist = Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z);
                let ik = self.ik.as_ref()?;
                let step = ik.step(&self.model, &self.q_cmd, &jac, &twist, dt.max(1e-4));
                qdot = step.qdot;
                if step.position_limited {
                    code = TrackingCode::JointBound;
                }
                // MoveIt Servo's singularity handling: slow down between the two thresholds,
                // stop at the second, unless the command moves away from the singularity.
                if cond > self.p.decelerate_condition {
                    let ahead = condition_number(&self.model, &(self.q_cmd + qdot * 0.01));
                    if ahead >= cond {
                        let s = ((self.p.halt_condition - cond)
                            / (self.p.halt_condition - self.p.decelerate_condition))
                            .clamp(0.0, 1.0);
                        qdot *= s;
                        code = if s == 0.0 {
                            TrackingCode::Halted
                        } else {
                            TrackingCode::Decelerating
                        };
                    }
                }
            }
        }
        self.q_cmd += qdot * dt;

        // Health of the real arm (the measured state), against the prediction and the truth.
        let tool = forward(&self.model, &q).world_from_tool;
        let beam_point = self.beam_point(&tool);
        let error = predicted
            .map(|(p, _)| (beam_point - p).norm())
            .unwrap_or(f64::NAN);
        let error_to_truth = self.truth.as_ref().map(|tr| {
            let dt_truth = t - tr.header.stamp_s();
            let p = Vector3::from(tr.position) + Vector3::from(tr.velocity) * dt_truth;
            (beam_point - p).norm()
        });
        if code == TrackingCode::Stale {
            let anchor = *self.scores.stale_anchor.get_or_insert(beam_point);
            self.scores.max_stale_drift = self
                .scores
                .max_stale_drift
                .max((beam_point - anchor).norm());
        } else {
            self.scores.stale_anchor = None;
        }
        let cmd_beam = self.beam_point(&forward(&self.model, &self.q_cmd).world_from_tool);
        let prediction_error = predicted.zip(self.truth.as_ref()).map(|((p, _), tr)| {
            let p_true =
                Vector3::from(tr.position) + Vector3::from(tr.velocity) * (t - tr.header.stamp_s());
            (p - p_true).norm()
        });
        if t >= self.p.score_after_s {
            let s = &mut self.scores;
            s.arm_error.push((beam_point - cmd_beam).norm());
            s.prediction_error.extend(prediction_error);
            s.command_error.extend(command_error);
        }
        self.score(state, t, code, dt, error, error_to_truth);
        let status = TrackingStatus {
            header: Header::new(t_ns, "world"),
            error_m: if error.is_finite() { error } else { 0.0 },
            error_to_truth_m: error_to_truth,
            status: code,
            condition_number: cond,
            beam_on: code == TrackingCode::Tracking
                && error.is_finite()
                && error < self.p.beam_gate_m,
        };
        let setpoint = JointSetpoint {
            header: Header::new(t_ns, "world"),
            position: self.q_cmd.as_slice()[..n].to_vec(),
            velocity: qdot.as_slice()[..n].to_vec(),
        };
        Some((setpoint, status))
    }

    fn score(
        &mut self,
        state: &JointState,
        t: f64,
        code: TrackingCode,
        dt: f64,
        error: f64,
        to_truth: Option<f64>,
    ) {
        let s = &mut self.scores;
        s.states += 1;
        let mut violated = false;
        for (i, j) in self.model.joints.iter().enumerate() {
            let l = &j.limits;
            let (q, qd, tau) = (
                state.position[i],
                state.velocity.get(i).copied().unwrap_or(0.0),
                state.effort.get(i).copied().unwrap_or(0.0),
            );
            violated |= q < l.lower_rad - 1e-9
                || q > l.upper_rad + 1e-9
                || qd.abs() > l.velocity_rad_s
                || tau.abs() > l.effort_nm + 1e-9;
            s.max_speed_ratio = s.max_speed_ratio.max(qd.abs() / l.velocity_rad_s);
            s.max_torque_ratio = s.max_torque_ratio.max(tau.abs() / l.effort_nm);
        }
        s.limit_violations += u64::from(violated);
        *s.status_s.entry(code_name(code)).or_insert(0.0) += dt;
        if t >= self.p.score_after_s {
            if error.is_finite() {
                s.error.push(error);
            }
            if let Some(e) = to_truth {
                s.error_to_truth.push(e);
            }
        }
    }

    /// The run summary.
    pub fn summary(&self) -> serde_json::Value {
        fn stats(v: &[f64]) -> serde_json::Value {
            if v.is_empty() {
                return serde_json::json!(null);
            }
            let mut s = v.to_vec();
            s.sort_by(f64::total_cmp);
            let rms = (s.iter().map(|e| e * e).sum::<f64>() / s.len() as f64).sqrt();
            let p95 = s[((s.len() - 1) as f64 * 0.95).round() as usize];
            serde_json::json!({"rms": rms * 1e3, "p95": p95 * 1e3, "max": s[s.len() - 1] * 1e3})
        }
        let s = &self.scores;
        serde_json::json!({
            "samples": s.error_to_truth.len(),
            "states": s.states,
            "error_to_truth_mm": stats(&s.error_to_truth),
            "error_to_prediction_mm": stats(&s.error),
            "breakdown_mm": {
                "prediction_vs_truth": stats(&s.prediction_error),
                "arm_vs_command": stats(&s.arm_error),
                "command_vs_desired": stats(&s.command_error),
            },
            "status_s": s.status_s,
            "limit_violations": s.limit_violations,
            "max_drift_while_stale_mm": s.max_stale_drift * 1e3,
            "max_speed_fraction_of_limit": s.max_speed_ratio,
            "max_torque_fraction_of_limit": s.max_torque_ratio,
            "prediction": self.p.prediction,
            "score_after_s": self.p.score_after_s,
        })
    }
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
    check_params,
    run,
};

beamflow_kit::kind_entry_points!(Params, run_node);

fn lock(io: &Mutex<TrackerIo>) -> anyhow::Result<std::sync::MutexGuard<'_, TrackerIo>> {
    io.lock()
        .map_err(|_| anyhow::anyhow!("the tracker state was poisoned by a panic"))
}

/// The tracker and its outputs, shared by the input callbacks.
struct TrackerIo {
    tracker: Tracker,
    setpoint_out: Output<JointSetpoint>,
    status_out: Output<TrackingStatus>,
    last_state_ns: u64,
    failed: Option<String>,
}

impl TrackerIo {
    fn on_state(&mut self, state: &JointState) {
        self.last_state_ns = state.header.stamp_ns;
        if let Some((mut sp, mut st)) = self.tracker.step(state)
            && let Err(e) = self
                .setpoint_out
                .publish_now(&mut sp)
                .and_then(|()| self.status_out.publish_now(&mut st))
        {
            self.failed.get_or_insert(e.to_string());
        }
    }
}

async fn run_node(node: Node) -> anyhow::Result<()> {
    let p = Params::parse(&node.env().params).map_err(|e| anyhow::anyhow!("{e}"))?;
    let model =
        load_model(&node.env().resolve_path(&p.model)).map_err(|e| anyhow::anyhow!("{e}"))?;
    let summary_path = p.summary_path.clone().map(|s| node.env().resolve_path(&s));
    // Every input is served on Zenoh's receive thread (`Node::input_callback`): the state is
    // answered where it lands, without waking the node's task.
    let io = Arc::new(Mutex::new(TrackerIo {
        tracker: Tracker::new(model, p),
        setpoint_out: node.output::<JointSetpoint>("setpoint").await?,
        status_out: node.output::<TrackingStatus>("status").await?,
        last_state_ns: 0,
        failed: None,
    }));
    let _target_in = node
        .input_into("target", &io, |io: &mut TrackerIo, t: Target| {
            let now = io.last_state_ns;
            io.tracker.observe(&t, now);
        })
        .await?;
    let _truth_in = node
        .input_into_opt("truth", &io, |io: &mut TrackerIo, t: Target| {
            io.tracker.truth(t)
        })
        .await?;
    let _state_in = node
        .input_into("state", &io, |io: &mut TrackerIo, s: JointState| {
            io.on_state(&s)
        })
        .await?;
    let stop = node.shutdown().clone();
    loop {
        tokio::select! {
            _ = stop.wait() => break,
            _ = tokio::time::sleep(Duration::from_millis(100)) => {}
        }
        if let Some(e) = lock(&io)?.failed.take() {
            anyhow::bail!(e);
        }
    }
    let io = lock(&io)?;
    let tracker = &io.tracker;
    let summary = tracker.summary();
    println!("ik-tracker summary: {summary}");
    if let Some(path) = summary_path {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
        }
        std::fs::write(&path, serde_json::to_string_pretty(&summary)?)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> ArmModel {
        load_model(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../../models/lbr-iiwa-report.yaml"),
        )
        .expect("model")
    }

    fn tracker() -> Tracker {
        let p = Params::parse(&serde_json::json!({"model": "x", "sad_m": 0.0})).expect("params");
        Tracker::new(model(), p)
    }

    fn state(m: &ArmModel, t_ns: u64, q_deg: &[f64]) -> JointState {
        let q: Vec<f64> = q_deg.iter().map(|d| d.to_radians()).collect();
        JointState {
            header: Header::new(t_ns, "world"),
            velocity: vec![0.0; m.dof()],
            effort: vec![0.0; m.dof()],
            position: q,
        }
    }

    fn target(t_ns: u64, p: Vector3<f64>) -> Target {
        Target {
            header: Header::new(t_ns, "world"),
            position: p.into(),
            velocity: [0.0; 3],
        }
    }

    /// The plant offers state 0 until it is answered: each offer gets the same answer, and the
    /// tracker's counts and clock do not move, so start-up leaves no trace in the run.
    #[test]
    fn a_repeated_state_gets_the_same_answer_and_changes_nothing() {
        let m = model();
        let q0 = [0.0, 30.0, -45.0, 0.0, 75.0, 0.0];
        let (mut once, mut thrice) = (tracker(), tracker());
        let first = once.step(&state(&m, 0, &q0)).expect("step");
        for _ in 0..3 {
            let again = thrice.step(&state(&m, 0, &q0)).expect("step");
            assert_eq!(again.0.position, first.0.position);
            assert_eq!(again.1.status, first.1.status);
        }
        for t in [&mut once, &mut thrice] {
            t.step(&state(&m, 1_000_000, &q0)).expect("step");
        }
        assert_eq!(once.summary(), thrice.summary());
    }

    #[test]
    fn without_a_fresh_target_the_setpoint_holds_still() {
        let m = model();
        let mut tr = tracker();
        let q0 = [0.0, 30.0, -45.0, 0.0, 75.0, 0.0];
        let (sp, st) = tr.step(&state(&m, 0, &q0)).expect("step");
        assert_eq!(st.status, TrackingCode::Stale, "no target yet");
        assert!(sp.velocity.iter().all(|v| *v == 0.0));
        let tool = forward(&m, &m.jvec(&q0.map(f64::to_radians)).expect("q"))
            .world_from_tool
            .translation;
        // A target 5 mm away: tracking moves the command toward it.
        tr.observe(&target(0, tool + Vector3::new(0.0, 0.005, 0.0)), 1_000_000);
        let (sp1, st1) = tr.step(&state(&m, 1_000_000, &q0)).expect("step");
        assert_eq!(st1.status, TrackingCode::Tracking);
        assert!(sp1.velocity.iter().any(|v| v.abs() > 1e-6));
        // 200 ms without an observation: stale, and the command stops where it is.
        let (sp2, st2) = tr.step(&state(&m, 201_000_000, &q0)).expect("step");
        assert_eq!(st2.status, TrackingCode::Stale);
        assert!(sp2.velocity.iter().all(|v| *v == 0.0));
        let (sp3, _) = tr.step(&state(&m, 202_000_000, &q0)).expect("step");
        assert_eq!(sp3.position, sp2.position, "holds still");
    }

    #[test]
    fn near_a_singularity_it_halts_toward_it_and_may_move_away() {
        let m = model();
        // Elbow 2° from straight: condition number well above the halt threshold.
        let q = [0.0, 30.0, -2.0, 0.0, 75.0, 0.0];
        let qv = m.jvec(&q.map(f64::to_radians)).expect("q");
        assert!(condition_number(&m, &qv) > 100.0);
        let tool = forward(&m, &qv).world_from_tool.translation;
        let shoulder = Vector3::new(0.0, 0.0, 0.36);
        let outward = (tool - shoulder).normalize();
        for (dir, expect_halt) in [(outward, true), (-outward, false)] {
            let mut tr = tracker();
            tr.observe(&target(0, tool + dir * 0.05), 0);
            tr.step(&state(&m, 0, &q)).expect("step");
            let (sp, st) = tr.step(&state(&m, 1_000_000, &q)).expect("step");
            if expect_halt {
                assert_eq!(
                    st.status,
                    TrackingCode::Halted,
                    "stretching further: halted"
                );
                assert!(sp.velocity.iter().all(|v| *v == 0.0));
            } else {
                assert_ne!(st.status, TrackingCode::Halted, "bending back: allowed");
                assert!(sp.velocity.iter().any(|v| v.abs() > 1e-6));
            }
        }
    }
}
