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
//!
//! As a real arm's controller does, the plant stops the arm on its own when no valid effort
//! has come for `command_timeout_ms` of simulated time, brakes it on its path and holds it, and
//! releases it only to a controller that holds it steadily ([`safety`]).

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use beamflow_kit::{KindSpec, Node, PortSpec};
use beamflow_messages::{Header, JointEffort, JointState, Message, SafetyCode, SafetyState};
use beamflow_robots::arm::{ArmModel, ArmState, JVec, load_model, rk4_step};

pub use beamflow_kit::TimeMode;

mod lockstep;
mod params;
mod realtime;
pub mod resume;
pub mod safety;

use lockstep::percentile;
pub use lockstep::{CLOCK_DECIMATION, Lockstep, OFFER_EVERY, PlantOut};
pub use params::Params;
pub use safety::SafetyParams;
use safety::{Mode, STOPPED_RAD_S, Watchdog, braking_torque};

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
    /// Real time: wall time the plant was so far behind (frozen, starved) that it paused
    /// simulated time rather than catch up, ms.
    pub paused_ms: u64,
}

/// The pure plant.
pub struct ArmPlant {
    model: ArmModel,
    state: ArmState,
    effort: JVec,
    /// A takeover effort, applied when the brakes release.
    pending: JVec,
    dt_s: f64,
    reject_factor: f64,
    /// The command watchdog and the safe state.
    pub safety: Watchdog,
    /// Counters.
    pub counters: PlantCounters,
}

impl ArmPlant {
    /// A plant of `model` (with `friction` added to every joint) at `q0`, at rest and braked
    /// until a controller takes over (`safety`).
    pub fn new(
        mut model: ArmModel,
        q0: JVec,
        friction: f64,
        dt_s: f64,
        reject_factor: f64,
        safety: SafetyParams,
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
            pending: effort,
            dt_s,
            reject_factor,
            safety: Watchdog::new(safety, (dt_s * 1e9).round() as u64),
            counters: PlantCounters::default(),
        }
    }

    /// The model.
    pub fn model(&self) -> &ArmModel {
        &self.model
    }

    /// The state message of tick `k`: with the safety state when it is not `ok`.
    pub fn state_message(&self, k: u64) -> JointState {
        let n = self.model.dof();
        let code = self.safety.code();
        JointState {
            header: Header::new((k as f64 * self.dt_s * 1e9).round() as u64, "world"),
            position: self.model.slice(&self.state.q).to_vec(),
            velocity: self.model.slice(&self.state.qd).to_vec(),
            effort: self.effort.as_slice()[..n].to_vec(),
            safety: (code != SafetyCode::Ok).then_some(code),
        }
    }

    /// Accepts a new effort command: false (counted) when it is rejected. While the arm is
    /// braked a valid effort is not applied: it counts toward a takeover if it holds the arm.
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
        let mut clamped = JVec::zeros();
        for i in 0..n {
            let t = effort.effort[i];
            clamped[i] = t.clamp(-limits[i], limits[i]);
            saturated |= clamped[i] != t;
        }
        self.counters.saturated += u64::from(saturated);
        let stamp = effort.header.stamp_ns;
        if self.safety.under_command() {
            self.effort = clamped;
            self.safety.valid(stamp, true);
        } else {
            let fraction = self.safety.takeover_fraction();
            let holding = safety::holds(&self.model, &self.state.q, &effort.effort, fraction);
            if holding {
                self.pending = clamped;
            }
            self.safety.valid(stamp, holding);
        }
        true
    }

    /// Integrates one tick, then applies the hard stops (inelastic: the joint stops at its
    /// limit and its velocity into the limit is removed). Under command the tick integrates the
    /// commanded effort; stopped, the braking torque, then the brakes' hold.
    pub fn step(&mut self) {
        let n = self.model.dof();
        let stopped = (0..n).all(|i| self.state.qd[i].abs() < STOPPED_RAD_S);
        let mode = self.safety.before_step(self.counters.ticks, stopped);
        match mode {
            Mode::Release | Mode::Command => {
                if mode == Mode::Release {
                    self.effort = self.pending; // the brakes release: the takeover's effort
                }
                let next = rk4_step(&self.model, &self.state, &self.effort, self.dt_s);
                let fraction = self.safety.speed_fraction();
                match safety::overspeed(&self.model, &next, fraction) {
                    None => self.state = next,
                    Some(cause) => {
                        // Not taken: the arm brakes from where it is, on this tick.
                        self.safety.overspeed(self.counters.ticks, cause);
                        self.effort = braking_torque(&self.model, &self.state, self.dt_s);
                        self.state = rk4_step(&self.model, &self.state, &self.effort, self.dt_s);
                    }
                }
            }
            Mode::Brake => {
                self.effort = braking_torque(&self.model, &self.state, self.dt_s);
                self.state = rk4_step(&self.model, &self.state, &self.effort, self.dt_s);
            }
            Mode::Hold => {
                // The brakes carry the arm: at rest, the torque shown is gravity's.
                self.state.qd = JVec::zeros();
                self.effort = beamflow_robots::arm::gravity_torques(&self.model, &self.state.q);
            }
        }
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
    outputs: &[
        PortSpec {
            name: "state",
            schema: JointState::SCHEMA,
            required: false,
            doc: "joint state every tick (the clock), with the safety state when not ok",
        },
        PortSpec {
            name: "safety",
            schema: SafetyState::SCHEMA,
            required: false,
            doc: "the arm's safe state (ok, braking, braked) and why: on change and at 10 Hz",
        },
    ],
    clock: Some("state"),
    recorder: false,
    terminal: false,
    hardware: false,
    open_ports: false,
    finite_source: false,
    check_params,
    run,
};

beamflow_kit::kind_entry_points!(Params, run_node);

async fn run_node(node: Node) -> anyhow::Result<()> {
    let mut p = Params::parse(&node.env().params).map_err(|e| anyhow::anyhow!("{e}"))?;
    // A `max_age` on the effort input is the command timeout (in simulated time).
    if let Some(age) = node.max_age("effort") {
        p.command_timeout_ms = (age.as_secs_f64() * 1e3).max(p.dt_s * 1e3);
    }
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
    // A restart goes on where the arm is (`resume`), braked.
    let keeper = resume::Keeper::new(node.env().keep());
    let tick_wall_ns = (p.time == TimeMode::Realtime).then(|| (p.dt_s / p.speed * 1e9) as u64);
    let (q0, k0) = keeper.restart(q0, |q| model.jvec(q), tick_wall_ns);
    let plant = ArmPlant::new(
        model,
        q0,
        p.friction_nms_rad,
        p.dt_s,
        p.reject_factor,
        p.safety(),
    );
    let state_out = node.output::<JointState>("state").await?;
    let safety_out = node.output::<SafetyState>("safety").await?;
    let stop = node.shutdown().clone();
    let dt_ns = (p.dt_s * 1e9).round() as u64;
    let timeout = Duration::from_secs_f64(p.effort_timeout_ms * 1e-3);
    let started = Instant::now();
    let (plant, k, mut latencies_us, pace) = if p.time == TimeMode::Lockstep {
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
        let core =
            Lockstep::new(plant, dt_ns, node.env().run_until_ns, timeout, left).from_tick(k0);
        let (mut state_out, mut safety_out, clock) = (state_out, safety_out, node.clock_out());
        let mut driver = node.driver(core, move |o| match o {
            PlantOut::State(mut s) => {
                state_out.publish_now(&mut s)?;
                keeper.note(s.header.stamp_ns / dt_ns.max(1), &s);
                Ok(())
            }
            PlantOut::Safety(mut s) => safety_out.publish_now(&mut s),
            PlantOut::Clock(t) => {
                clock.publish(t);
                Ok(())
            }
        });
        driver.input("effort", |e: JointEffort| e).await?;
        let mut core = driver.run().await?;
        let (k, pace) = (core.ticks(), core.loop_pace());
        (core.plant, k, std::mem::take(&mut core.latencies_us), pace)
    } else {
        let slot = Arc::new(Mutex::new(realtime::Slot::default()));
        let _effort_in = node
            .input_into("effort", &slot, |s: &mut realtime::Slot, e: JointEffort| {
                s.offer(e)
            })
            .await?;
        let outs = realtime::Outs {
            state: state_out,
            safety: safety_out,
            clock: node.clock_out(),
            keeper,
        };
        let tick_ns = (p.dt_s / p.speed * 1e9).round() as u64;
        let stop_flag = stop.clone();
        let ticker = std::thread::spawn(move || {
            realtime::run(plant, outs, slot, dt_ns, tick_ns, k0, stop_flag)
        });
        stop.wait().await;
        let (plant, k, latencies) = ticker
            .join()
            .map_err(|_| anyhow::anyhow!("the realtime ticker panicked"))??;
        (plant, k, latencies, None)
    };
    let counters = plant.counters;
    let w = &plant.safety;
    let safety = serde_json::json!({
        "stops": w.stops,
        "refused_takeovers": w.refused,
        "stopped_s": w.stopped_ticks as f64 * p.dt_s,
        "longest_silence_ms": w.longest_silence_ticks as f64 * p.dt_s * 1e3,
        "overspeed_stops": w.overspeed_stops,
        "command_timeout_ms": p.command_timeout_ms,
        "final": w.code(),
    });

    let (wall_s, sim_s) = (started.elapsed().as_secs_f64(), (k - k0) as f64 * p.dt_s);
    // Lockstep: the loop's pace, from the first answer to the last tick (the start-up apart).
    let (loop_sim_s, loop_wall_s) = pace.map_or((sim_s, wall_s), |(n, d)| {
        (n as f64 * p.dt_s, d.as_secs_f64())
    });
    latencies_us.sort_unstable();
    let summary = serde_json::json!({
        "node": node.id(),
        "mode": format!("{:?}", p.time).to_lowercase(),
        "ticks": counters.ticks,
        "sim_s": sim_s,
        "wall_s": wall_s,
        "loop_wall_s": loop_wall_s,
        "real_time_factor": if loop_wall_s > 0.0 { loop_sim_s / loop_wall_s } else { 0.0 },
        "tick_latency_us": { "p50": percentile(&latencies_us, 0.5), "p99": percentile(&latencies_us, 0.99), "max": latencies_us.last().copied().unwrap_or(0) },
        "counters": counters,
        "safety": safety,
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
mod tests;
