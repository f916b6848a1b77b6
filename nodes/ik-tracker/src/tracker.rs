//! The tracker: prediction, resolved-rate IK, singularity scaling, stale hold, and its own
//! scores (the crate doc has the method).

use std::collections::BTreeMap;

use beamflow_messages::{
    Aim, AimMode, Header, JointSetpoint, JointState, Proximity, Target, TrackingCode,
    TrackingStatus,
};
use beamflow_robots::arm::eigen::Conditioning;
use beamflow_robots::arm::{ArmModel, IkParams, JVec, Pose, RateIk, forward, jacobian, log_so3};
use beamflow_robots::predict::PrincipalAxisPredictor;
use beamflow_treatment::transit::{Move, MoveLimits};
use nalgebra::{Vector3, Vector6};

use crate::Params;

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
}

/// The pure tracker.
pub struct Tracker {
    model: ArmModel,
    p: Params,
    ik: Option<RateIk>,
    predictor: PrincipalAxisPredictor,
    q_cmd: JVec,
    start: Option<Pose>,
    /// The newest observation: when it arrived, and when it was acquired (its stamp).
    last_obs_ns: Option<(u64, u64)>,
    /// The first state of the current unbroken run of fresh observations (the beam's warm-up),
    /// and of the current run of states within the beam's gate (its settling).
    fresh_since_ns: Option<u64>,
    gate_since_ns: Option<u64>,
    last_stamp_ns: Option<u64>,
    /// The answer to the state at `last_stamp_ns`.
    last_answer: Option<(JointSetpoint, TrackingStatus)>,
    truth: Option<Target>,
    scores: Scores,
    /// The treatment's newest request, not yet taken up.
    pending_aim: Option<Aim>,
    /// The request being executed.
    aim: Option<ActiveAim>,
    /// The proximity monitor's newest word: (stamp, interlock), when its port is wired.
    proximity: Option<(u64, bool)>,
    /// Whether the proximity port is wired (then its silence holds the arm).
    proximity_wired: bool,
    /// J's condition number at the command, tracked cycle to cycle.
    conditioning: Conditioning,
}

/// A treatment request being executed.
#[derive(Debug, Clone)]
struct ActiveAim {
    seq: u64,
    hold: bool,
    /// The move to the node and when it started, s (shifted while held, so it resumes).
    transit: Option<(Move, f64)>,
    q_to: JVec,
}

fn code_name(c: TrackingCode) -> &'static str {
    match c {
        TrackingCode::Tracking => "tracking",
        TrackingCode::Decelerating => "decelerating",
        TrackingCode::Halted => "halted",
        TrackingCode::JointBound => "joint_bound",
        TrackingCode::Stale => "stale",
        TrackingCode::Moving => "moving",
        TrackingCode::Holding => "holding",
        TrackingCode::Unknown => "unknown",
    }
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
            last_obs_ns: None,
            fresh_since_ns: None,
            gate_since_ns: None,
            last_stamp_ns: None,
            last_answer: None,
            truth: None,
            scores: Scores::default(),
            pending_aim: None,
            aim: None,
            proximity: None,
            proximity_wired: false,
            conditioning: Conditioning::default(),
        }
    }

    /// A request of the treatment sequencer: taken up at the next new state.
    pub fn aim(&mut self, aim: Aim) {
        let current = self
            .pending_aim
            .as_ref()
            .map(|a| a.aim_seq)
            .or(self.aim.as_ref().map(|a| a.seq));
        if current.is_none_or(|c| aim.aim_seq > c) {
            self.pending_aim = Some(aim);
        }
    }

    /// The proximity monitor's word. Once one has come, its interlock holds the arm, and so
    /// does its silence for `proximity_stale_s`.
    pub fn proximity(&mut self, p: &Proximity) {
        self.proximity_wired = true;
        if self.proximity.is_none_or(|(t, _)| p.header.stamp_ns >= t) {
            self.proximity = Some((p.header.stamp_ns, p.interlock));
        }
    }

    /// Marks the proximity port as wired: until the monitor speaks, the arm holds.
    pub fn expect_proximity(&mut self) {
        self.proximity_wired = true;
    }

    /// Whether the proximity monitor holds the arm at `t_ns`.
    fn interlocked(&self, t_ns: u64) -> bool {
        if !self.proximity_wired {
            return false;
        }
        match self.proximity {
            None => true,
            Some((stamp, interlock)) => {
                interlock || t_ns.saturating_sub(stamp) as f64 * 1e-9 > self.p.proximity_stale_s
            }
        }
    }

    /// Takes up a pending request at time `t`, s.
    fn take_aim(&mut self, t: f64) {
        let Some(a) = self.pending_aim.take() else {
            return;
        };
        let n = self.model.dof();
        let hold = a.mode != AimMode::Node;
        let q_to = if hold {
            self.q_cmd
        } else {
            let margin = self.p.limit_margin_deg.to_radians();
            let within = |q: &JVec| {
                self.model.joints.iter().enumerate().all(|(i, j)| {
                    q[i] >= j.limits.lower_rad + margin - 1e-9
                        && q[i] <= j.limits.upper_rad - margin + 1e-9
                })
            };
            match self.model.jvec(&a.q_to).filter(within) {
                Some(q) => q,
                None => {
                    tracing::warn!(
                        "aim {}: {} joints for a {n}-joint arm, or outside the limits less the margin: holding",
                        a.aim_seq,
                        a.q_to.len()
                    );
                    self.aim = Some(ActiveAim {
                        seq: a.aim_seq,
                        hold: true,
                        transit: None,
                        q_to: self.q_cmd,
                    });
                    return;
                }
            }
        };
        let transit = (!hold).then(|| {
            let mut limits = MoveLimits {
                speed_rad_s: JVec::zeros(),
                accel_rad_s2: JVec::zeros(),
            };
            for (i, j) in self.model.joints.iter().enumerate() {
                limits.speed_rad_s[i] = j.limits.velocity_rad_s * a.speed_fraction;
                limits.accel_rad_s2[i] = a.accel_rad_s2;
            }
            (Move::new(self.q_cmd, q_to, n, &limits), t)
        });
        if !hold {
            // The node's orientation is the one to hold while tracking from it.
            self.start = Some(forward(&self.model, &q_to).world_from_tool);
        }
        self.aim = Some(ActiveAim {
            seq: a.aim_seq,
            hold,
            transit,
            q_to,
        });
    }

    /// A new observation of the target (stamped at acquisition), arriving at `now_ns`.
    pub fn observe(&mut self, target: &Target, now_ns: u64) {
        self.predictor
            .observe(target.header.stamp_s(), Vector3::from(target.position));
        let newest = self
            .last_obs_ns
            .map_or(0, |(_, s)| s)
            .max(target.header.stamp_ns);
        self.last_obs_ns = Some((now_ns, newest));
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

        self.take_aim(t);
        // The arm stopped on its own (a safety stop: its controller lost): hold, and follow
        // the measured joints so that the takeover and the way on start from where it is.
        let arm_stopped = state.safety.is_some();
        let interlocked = self.interlocked(t_ns) || arm_stopped;

        // Where the target is now (predicted), or stale.
        // Fresh: an observation came lately, and what it saw is recent (a backlog of old
        // observations arriving late, after the target's node was frozen, is not).
        let age = |ns: u64| t_ns.saturating_sub(ns) as f64 * 1e-9;
        let fresh = self.last_obs_ns.is_some_and(|(a, s)| {
            age(a) <= self.p.stale_timeout_s && age(s) <= self.p.max_observation_age_s
        });
        let warm = crate::run_of(&mut self.fresh_since_ns, fresh, t_ns) >= self.p.beam_warmup_s;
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
        let cond = self.conditioning.of(&jac);
        // A treatment request first: hold, or move to the node (paused while interlocked).
        let mut moving = None;
        if let Some(a) = &mut self.aim {
            if interlocked || a.hold {
                if let Some((_, started)) = &mut a.transit {
                    *started += dt;
                }
            } else if let Some((mv, started)) = a.transit {
                let elapsed = t - started;
                if elapsed < mv.duration_s {
                    moving = Some(mv.sample(elapsed));
                } else {
                    // Arrived: track from the node, its posture the rest of the null space.
                    a.transit = None;
                    self.q_cmd = a.q_to;
                    let mut ikp = IkParams::new(a.q_to);
                    ikp.posture_gain = self.p.posture_gain;
                    ikp.limit_margin_rad = self.p.limit_margin_deg.to_radians();
                    ikp.speed_fraction = self.p.speed_fraction;
                    self.ik = Some(RateIk::new(ikp));
                }
            }
        }
        let held = interlocked || self.aim.as_ref().is_some_and(|a| a.hold);
        match predicted {
            _ if held => code = TrackingCode::Holding,
            _ if moving.is_some() => code = TrackingCode::Moving,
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
                // σ_min from the condition number's own tracking: one eigenvalue search a cycle.
                let min = self.conditioning.smallest();
                let step =
                    ik.step_knowing(&self.model, &self.q_cmd, &jac, &twist, dt.max(1e-4), min);
                qdot = step.qdot;
                if step.position_limited {
                    code = TrackingCode::JointBound;
                }
                // MoveIt Servo's singularity handling: slow down between the two thresholds,
                // stop at the second, unless the command moves away from the singularity.
                if cond > self.p.decelerate_condition {
                    let ahead = crate::condition_number(&self.model, &(self.q_cmd + qdot * 0.01));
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
        match moving {
            Some((q, qd)) => {
                self.q_cmd = q;
                qdot = qd;
            }
            None => self.q_cmd += qdot * dt,
        }
        if arm_stopped {
            self.q_cmd = q;
        }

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
        let cmd_beam = self.beam_point(&forward(&self.model, &self.q_cmd).world_from_tool);
        let prediction_error = predicted.zip(self.truth.as_ref()).map(|((p, _), tr)| {
            let p_true =
                Vector3::from(tr.position) + Vector3::from(tr.velocity) * (t - tr.header.stamp_s());
            (p - p_true).norm()
        });
        let aiming = !matches!(code, TrackingCode::Moving | TrackingCode::Holding);
        if t >= self.p.score_after_s && aiming {
            let s = &mut self.scores;
            s.arm_error.push((beam_point - cmd_beam).norm());
            s.prediction_error.extend(prediction_error);
            s.command_error.extend(command_error);
        }
        self.score(state, t, code, dt, error, error_to_truth);
        let gated = code == TrackingCode::Tracking && warm && error < self.p.beam_gate_m;
        let settled = crate::run_of(&mut self.gate_since_ns, gated, t_ns) >= self.p.beam_settle_s;
        let status = TrackingStatus {
            header: Header::new(t_ns, "world"),
            error_m: if error.is_finite() { error } else { 0.0 },
            error_to_truth_m: error_to_truth,
            status: code,
            condition_number: cond,
            beam_on: settled,
            aim_seq: self.aim.as_ref().map(|a| a.seq),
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
        // Errors are scored while aiming; moving between nodes and holding are not aiming.
        if t >= self.p.score_after_s
            && !matches!(code, TrackingCode::Moving | TrackingCode::Holding)
        {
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
            "max_speed_fraction_of_limit": s.max_speed_ratio,
            "max_torque_fraction_of_limit": s.max_torque_ratio,
            "prediction": self.p.prediction,
            "score_after_s": self.p.score_after_s,
        })
    }
}

#[cfg(test)]
mod tests;
