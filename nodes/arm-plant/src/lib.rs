//! `arm-plant`: the simulated arm. Integrates the rigid-body dynamics of the arm model at 1 kHz
//! (RK4) with viscous friction, torque saturation and hard stops at the joint limits, and
//! publishes `JointState` every tick: it is the arm's clock (design, "Time").
//!
//! - `lockstep`: after publishing state k it waits for the effort answering tick k (stamped
//!   with state k's time), up to `effort_timeout_ms` of wall time, counted when missed; the run
//!   then does not depend on machine load and goes as fast as the loop allows.
//! - `realtime`: ticks are paced to wall time × `speed`; an effort that is late for its tick is a
//!   missed deadline, counted, and the last effort is reused.
//!
//! Efforts with NaN (rejected by the kit), the wrong length, or beyond `reject_factor` × the
//! torque limit are rejected and counted; the plant keeps the last valid effort. Valid efforts
//! beyond the limit are saturated (counted).

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use beamflow_kit::{KindSpec, Node, ParamError, PortSpec, parse_params};
use beamflow_messages::{Header, JointEffort, JointState, Message};
use beamflow_robots::arm::{ArmModel, ArmState, JVec, load_model, rk4_step};
use serde::Deserialize;

pub use beamflow_kit::TimeMode;

mod lockstep;

pub use lockstep::{CLOCK_DECIMATION, Lockstep, OFFER_EVERY, PlantOut};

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
    /// Where to write the run summary (JSON), if anywhere.
    #[serde(default)]
    pub summary_path: Option<String>,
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
        Ok(p)
    }
}

/// Counters of the plant.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct PlantCounters {
    /// Ticks integrated.
    pub ticks: u64,
    /// Efforts rejected (wrong length, out of range).
    pub rejected: u64,
    /// Efforts saturated to the torque limit.
    pub saturated: u64,
    /// Ticks a joint hit a hard stop.
    pub stop_hits: u64,
    /// Ticks that reused the last effort (late or missing).
    pub missed: u64,
}

/// The pure plant.
pub struct ArmPlant {
    model: ArmModel,
    state: ArmState,
    effort: JVec,
    dt_s: f64,
    reject_factor: f64,
    /// Counters.
    pub counters: PlantCounters,
}

impl ArmPlant {
    /// A plant of `model` (with `friction` added to every joint) at `q0`, at rest.
    pub fn new(
        mut model: ArmModel,
        q0: JVec,
        friction: f64,
        dt_s: f64,
        reject_factor: f64,
    ) -> Self {
        for j in &mut model.joints {
            j.damping_nms_rad += friction;
        }
        let effort = beamflow_robots::arm::gravity_torques(&model, &q0);
        Self {
            model,
            state: ArmState {
                q: q0,
                qd: JVec::zeros(),
            },
            effort,
            dt_s,
            reject_factor,
            counters: PlantCounters::default(),
        }
    }

    /// The model.
    pub fn model(&self) -> &ArmModel {
        &self.model
    }

    /// The state message of tick `k`.
    pub fn state_message(&self, k: u64) -> JointState {
        let n = self.model.dof();
        JointState {
            header: Header::new((k as f64 * self.dt_s * 1e9).round() as u64, "world"),
            position: self.model.slice(&self.state.q).to_vec(),
            velocity: self.model.slice(&self.state.qd).to_vec(),
            effort: self.effort.as_slice()[..n].to_vec(),
        }
    }

    /// Accepts a new effort command: false (counted) when it is rejected.
    pub fn command(&mut self, effort: &JointEffort) -> bool {
        let n = self.model.dof();
        let limits = self.model.effort_limits();
        if effort.effort.len() != n
            || effort
                .effort
                .iter()
                .enumerate()
                .any(|(i, t)| !t.is_finite() || t.abs() > limits[i] * self.reject_factor)
        {
            self.counters.rejected += 1;
            return false;
        }
        let mut saturated = false;
        for i in 0..n {
            let t = effort.effort[i];
            let c = t.clamp(-limits[i], limits[i]);
            saturated |= c != t;
            self.effort[i] = c;
        }
        self.counters.saturated += u64::from(saturated);
        true
    }

    /// Integrates one tick with the current effort, then applies the hard stops (inelastic: the
    /// joint stops at its limit and its velocity into the limit is removed).
    pub fn step(&mut self) {
        self.state = rk4_step(&self.model, &self.state, &self.effort, self.dt_s);
        let mut hit = false;
        for (i, j) in self.model.joints.iter().enumerate() {
            let (lo, hi) = (j.limits.lower_rad, j.limits.upper_rad);
            if self.state.q[i] < lo {
                self.state.q[i] = lo;
                self.state.qd[i] = self.state.qd[i].max(0.0);
                hit = true;
            } else if self.state.q[i] > hi {
                self.state.q[i] = hi;
                self.state.qd[i] = self.state.qd[i].min(0.0);
                hit = true;
            }
        }
        self.counters.stop_hits += u64::from(hit);
        self.counters.ticks += 1;
    }
}

/// The kind's declaration.
pub static SPEC: KindSpec = KindSpec {
    kind: "arm-plant",
    summary: "simulated arm: rigid-body dynamics at 1 kHz, the arm's clock",
    inputs: &[PortSpec {
        name: "effort",
        schema: JointEffort::SCHEMA,
        required: true,
        doc: "joint torques, N·m",
    }],
    outputs: &[PortSpec {
        name: "state",
        schema: JointState::SCHEMA,
        required: false,
        doc: "joint state every tick (the clock)",
    }],
    clock: Some("state"),
    recorder: false,
    terminal: false,
    hardware: false,
    open_ports: false,
    check_params,
    run,
};

beamflow_kit::kind_entry_points!(Params, run_node);

fn percentile(sorted: &[u32], p: f64) -> u32 {
    if sorted.is_empty() {
        return 0;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// The answer to the current realtime tick, filled by the effort callback.
struct RealtimeSlot {
    expect_stamp: u64,
    sent: Instant,
    answer: Option<JointEffort>,
    latency_us: u32,
}

impl Default for RealtimeSlot {
    fn default() -> Self {
        Self {
            expect_stamp: u64::MAX,
            sent: Instant::now(),
            answer: None,
            latency_us: 0,
        }
    }
}

async fn run_node(node: Node) -> anyhow::Result<()> {
    let p = Params::parse(&node.env().params).map_err(|e| anyhow::anyhow!("{e}"))?;
    let model_path = node.env().resolve_path(&p.model);
    let model = load_model(&model_path).map_err(|e| anyhow::anyhow!("{e}"))?;
    let q0 = match &p.q0_deg {
        Some(deg) => model
            .jvec(&deg.iter().map(|d| d.to_radians()).collect::<Vec<_>>())
            .ok_or_else(|| {
                anyhow::anyhow!(
                    "q0_deg has {} values; the model has {} joints",
                    deg.len(),
                    model.dof()
                )
            })?,
        // The description's home pose, else all zeros.
        None => model
            .home_rad
            .as_deref()
            .and_then(|h| model.jvec(h))
            .unwrap_or_else(JVec::zeros),
    };
    let plant = ArmPlant::new(model, q0, p.friction_nms_rad, p.dt_s, p.reject_factor);
    let state_out = node.output::<JointState>("state").await?;
    let stop = node.shutdown().clone();
    let dt_ns = (p.dt_s * 1e9).round() as u64;
    let timeout = Duration::from_secs_f64(p.effort_timeout_ms * 1e-3);
    let started = Instant::now();
    let (counters, k, mut latencies_us) = if p.time == TimeMode::Lockstep {
        // Every node the dataflow wires to the state has subscribed before state 0 goes out,
        // so none misses the start and the run does not depend on who came up first. The
        // start-up limit covers this wait and the first answer together.
        let startup = Duration::from_secs_f64(p.startup_timeout_s);
        let waited = Instant::now();
        let missing = node.wait_for_readers("state", startup).await;
        if !missing.is_empty() {
            tracing::warn!(
                "starting without {}: not subscribed to the state after {} s",
                missing.join(", "),
                p.startup_timeout_s
            );
        }
        let left = startup
            .saturating_sub(waited.elapsed())
            .max(OFFER_EVERY * 5);
        let core = Lockstep::new(plant, dt_ns, node.env().run_until_ns, timeout, left);
        let (mut state_out, clock) = (state_out, node.clock_out());
        let mut driver = node.driver(core, move |o| match o {
            PlantOut::State(mut s) => state_out.publish_now(&mut s),
            PlantOut::Clock(t) => {
                clock.publish(t);
                Ok(())
            }
        });
        driver.input("effort", |e: JointEffort| e).await?;
        let mut core = driver.run().await?;
        (
            core.plant.counters,
            core.ticks(),
            std::mem::take(&mut core.latencies_us),
        )
    } else {
        // Realtime: a dedicated thread paces the ticks with the OS's high-resolution sleep
        // (tokio's timers have a 1 ms grain: at 1 kHz they made every deadline a coin toss),
        // and the effort callback drops each tick's answer into a slot.
        let slot = Arc::new(Mutex::new(RealtimeSlot::default()));
        let _effort_in = node
            .input_into("effort", &slot, |s: &mut RealtimeSlot, e: JointEffort| {
                if e.header.stamp_ns == s.expect_stamp && s.answer.is_none() {
                    s.latency_us = s.sent.elapsed().as_micros().min(u32::MAX as u128) as u32;
                    s.answer = Some(e);
                }
            })
            .await?;
        let clock = node.clock_out();
        let tick_ns = (p.dt_s / p.speed * 1e9).round() as u64;
        let stop_flag = stop.clone();
        let ticker =
            std::thread::spawn(move || -> anyhow::Result<(PlantCounters, u64, Vec<u32>)> {
                let mut plant = plant;
                let mut state_out = state_out;
                let mut latencies_us: Vec<u32> = Vec::new();
                let mut k: u64 = 0;
                let t0 = Instant::now();
                loop {
                    let stamp = k * dt_ns;
                    let mut st = plant.state_message(k);
                    {
                        let mut s = slot.lock().map_err(|_| anyhow::anyhow!("slot poisoned"))?;
                        s.expect_stamp = stamp;
                        s.answer = None;
                        s.sent = Instant::now();
                    }
                    state_out.publish_now(&mut st)?;
                    if k.is_multiple_of(CLOCK_DECIMATION) {
                        clock.publish(stamp);
                    }
                    let deadline = t0 + Duration::from_nanos(tick_ns * (k + 1));
                    let now = Instant::now();
                    if deadline > now {
                        std::thread::sleep(deadline - now);
                    }
                    let answer = {
                        let mut s = slot.lock().map_err(|_| anyhow::anyhow!("slot poisoned"))?;
                        s.expect_stamp = u64::MAX;
                        s.answer.take().map(|e| (e, s.latency_us))
                    };
                    match answer {
                        Some((e, us)) => {
                            latencies_us.push(us);
                            if !plant.command(&e) {
                                plant.counters.missed += 1;
                            }
                        }
                        None => plant.counters.missed += 1,
                    }
                    plant.step();
                    k += 1;
                    if stop_flag.is_set() {
                        break;
                    }
                }
                Ok((plant.counters, k, latencies_us))
            });
        stop.wait().await;
        ticker
            .join()
            .map_err(|_| anyhow::anyhow!("the realtime ticker panicked"))??
    };

    let wall_s = started.elapsed().as_secs_f64();
    let sim_s = k as f64 * p.dt_s;
    latencies_us.sort_unstable();
    let summary = serde_json::json!({
        "node": node.id(),
        "mode": format!("{:?}", p.time).to_lowercase(),
        "ticks": counters.ticks,
        "sim_s": sim_s,
        "wall_s": wall_s,
        "real_time_factor": if wall_s > 0.0 { sim_s / wall_s } else { 0.0 },
        "tick_latency_us": { "p50": percentile(&latencies_us, 0.5), "p99": percentile(&latencies_us, 0.99), "max": latencies_us.last().copied().unwrap_or(0) },
        "counters": counters,
    });
    println!("arm-plant summary: {summary}");
    if let Some(path) = &p.summary_path {
        let path = node.env().resolve_path(path);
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

    fn plant() -> ArmPlant {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../models/lbr-iiwa-report.yaml");
        let m = load_model(&path).expect("model");
        let q0 = m.jvec(&[0.0, 0.5, -0.8, 0.0, 1.3, 0.0]).expect("q0");
        ArmPlant::new(m, q0, 0.1, 1e-3, 1.5)
    }

    #[test]
    fn gravity_compensation_holds_the_arm_still() {
        let mut p = plant();
        let q0 = p.state.q;
        let g = beamflow_robots::arm::gravity_torques(p.model(), &q0);
        let msg = JointEffort {
            header: Header::default(),
            effort: p.model().slice(&g).to_vec(),
        };
        assert!(p.command(&msg));
        for _ in 0..1000 {
            p.step();
        }
        assert!((p.state.q - q0).norm() < 1e-9);
    }

    #[test]
    fn bad_efforts_are_rejected_and_the_last_valid_one_kept() {
        let mut p = plant();
        let before = p.effort;
        let wrong_len = JointEffort {
            header: Header::default(),
            effort: vec![0.0; 3],
        };
        let huge = JointEffort {
            header: Header::default(),
            effort: vec![1e6; 6],
        };
        assert!(!p.command(&wrong_len));
        assert!(!p.command(&huge));
        assert_eq!(p.effort, before);
        assert_eq!(p.counters.rejected, 2);
        let over = JointEffort {
            header: Header::default(),
            effort: vec![0.0, 200.0, 0.0, 0.0, 0.0, 0.0],
        };
        assert!(p.command(&over));
        assert_eq!(p.effort[1], 176.0, "saturated at the limit");
        assert_eq!(p.counters.saturated, 1);
    }

    #[test]
    fn hard_stops_hold_whatever_the_torque() {
        let mut p = plant();
        let max = JointEffort {
            header: Header::default(),
            effort: p.model().slice(&p.model().effort_limits()).to_vec(),
        };
        p.command(&max);
        for _ in 0..5000 {
            p.step();
            for (i, j) in p.model().joints.iter().enumerate() {
                assert!(p.state.q[i] >= j.limits.lower_rad && p.state.q[i] <= j.limits.upper_rad);
            }
        }
        assert!(p.counters.stop_hits > 0);
    }
}
