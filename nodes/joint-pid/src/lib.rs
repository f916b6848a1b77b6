//! `joint-pid`: per-joint PID with gravity feed-forward from the arm model.
//!
//! `τ = Kp e + Ki ∫e + Kd (q̇_d − q̇) + g(q)`, clamped to each joint's torque limit, with
//! - derivative on measurement (the D term acts on −q̇ plus the setpoint's own velocity, so a
//!   step of the setpoint gives no derivative kick);
//! - anti-windup by conditional integration (the integral stops growing while the output is
//!   saturated in the error's direction) and by a bound on the integral's torque;
//! - speed protection: the PD acts as a velocity loop whose command `q̇_d + (Kp/Kd) e` is
//!   saturated at 60 % of the joint's speed limit, so a wild setpoint cannot overspeed the arm;
//! - a stale setpoint (older than `setpoint_timeout_s` of simulation time) holds the last
//!   commanded position at zero velocity; before any setpoint, it holds where the arm is;
//! - a state that reports a safety stop (the plant's, or the arm's, `safety`) restarts the
//!   loop from the measured state: setpoints ignored, the integral reset, the holding torque
//!   of where the arm is (so a braked arm is taken over without a bump).
//!
//! It answers every state with an effort stamped like the state. In lockstep the setpoint used
//! for state k is the tracker's answer to state k−1 (one tick of pipeline, deterministic).
//! The report tuned "high proportional, small integral"; the defaults here do the same, scaled
//! per joint to the arm's inertia.

use std::time::Duration;

use beamflow_kit::{KindSpec, Node, ParamError, PortSpec, parse_params};
use beamflow_messages::{JointEffort, JointSetpoint, JointState, Message, Proximity};
use beamflow_robots::arm::load_model;
use serde::Deserialize;

mod join;
mod pid;

pub use join::{PidIn, PidJoin};
pub use pid::{ACCEL_FILTER_S, JointPid, PidMode, SPEED_GUARD, STABILITY_LIMIT};

/// Parameters.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Arm description (relative to the dataflow file's folder).
    pub model: String,
    /// Proportional gains, N·m/rad, one per joint. Leave `kp`, `ki` and `kd` out to have them
    /// tuned from the model (see `omega_rad_s`).
    #[serde(default)]
    pub kp: Vec<f64>,
    /// Integral gains, N·m/(rad·s).
    #[serde(default)]
    pub ki: Vec<f64>,
    /// Derivative gains, N·m·s/rad.
    #[serde(default)]
    pub kd: Vec<f64>,
    /// Tuning without explicit gains: natural frequency on the diagonal of M at the model's
    /// home pose, kp = M_ii ω², kd = 2 M_ii ω (critically damped), rad/s.
    #[serde(default = "default_omega")]
    pub omega_rad_s: f64,
    /// Tuning without explicit gains: the integrator's zero, ki = kp · this, rad/s.
    #[serde(default = "default_integral_zero")]
    pub integral_zero_rad_s: f64,
    /// Bound of the integral term, as a fraction of each torque limit.
    #[serde(default = "default_i_fraction")]
    pub integral_limit_fraction: f64,
    /// Add the model's gravity torques.
    #[serde(default = "default_true")]
    pub gravity_feedforward: bool,
    /// Add the model's inverse dynamics of the desired motion (M q̈_d + C q̇_d).
    #[serde(default = "default_true")]
    pub dynamics_feedforward: bool,
    /// Simulation time after which a setpoint is stale, s.
    #[serde(default = "default_timeout")]
    pub setpoint_timeout_s: f64,
    /// With the `proximity` port wired, no word from the monitor for this long (simulation
    /// time) holds the arm, s.
    #[serde(default = "default_proximity_stale")]
    pub proximity_stale_s: f64,
    /// Lockstep: wait (wall time, ms) for the setpoint answering the previous tick.
    #[serde(default = "default_wait_ms")]
    pub lockstep_wait_ms: f64,
    /// Use the lockstep pipeline (set it like the plant's `time`).
    #[serde(default = "default_true")]
    pub lockstep: bool,
}

fn default_omega() -> f64 {
    100.0
}
fn default_integral_zero() -> f64 {
    2.0
}
fn default_i_fraction() -> f64 {
    0.2
}
fn default_true() -> bool {
    true
}
fn default_proximity_stale() -> f64 {
    0.05
}
fn default_timeout() -> f64 {
    0.1
}
fn default_wait_ms() -> f64 {
    100.0
}

impl Params {
    /// Parses and range-checks (gain lengths are checked against the model when it loads).
    pub fn parse(value: &serde_json::Value) -> Result<Self, ParamError> {
        let p: Params = parse_params(value)?;
        if !(p.omega_rad_s.is_finite()
            && p.omega_rad_s > 0.0
            && p.integral_zero_rad_s.is_finite()
            && p.integral_zero_rad_s >= 0.0)
        {
            return Err(ParamError::at(
                "omega_rad_s",
                "omega_rad_s must be > 0 and integral_zero_rad_s ≥ 0",
            ));
        }
        for (name, g) in [("kp", &p.kp), ("ki", &p.ki), ("kd", &p.kd)] {
            if g.iter().any(|v| !v.is_finite() || *v < 0.0) {
                return Err(ParamError::at(name, "gains must be finite and ≥ 0"));
            }
        }
        if !(p.kp.len() == p.ki.len() && p.ki.len() == p.kd.len()) {
            return Err(ParamError::at(
                "kp",
                format!(
                    "kp, ki, kd have {}, {}, {} values",
                    p.kp.len(),
                    p.ki.len(),
                    p.kd.len()
                ),
            ));
        }
        if !(0.0..=1.0).contains(&p.integral_limit_fraction)
            || p.setpoint_timeout_s <= 0.0
            || !(p.proximity_stale_s > 0.0)
        {
            return Err(ParamError::at(
                "",
                "integral_limit_fraction in [0, 1], setpoint_timeout_s > 0, proximity_stale_s > 0",
            ));
        }
        Ok(p)
    }
}

/// The kind's declaration.
pub static SPEC: KindSpec = KindSpec {
    kind: "joint-pid",
    summary: "per-joint PID with gravity feed-forward, anti-windup, torque limits",
    inputs: &[
        PortSpec {
            name: "state",
            schema: JointState::SCHEMA,
            required: true,
            doc: "measured joint state",
        },
        PortSpec {
            name: "setpoint",
            schema: JointSetpoint::SCHEMA,
            required: true,
            doc: "desired joint positions and velocities",
        },
        PortSpec {
            name: "proximity",
            schema: Proximity::SCHEMA,
            required: false,
            doc: "the proximity monitor: its interlock (or its silence) holds the arm where it is",
        },
    ],
    outputs: &[PortSpec {
        name: "effort",
        schema: JointEffort::SCHEMA,
        required: false,
        doc: "joint torques, stamped like the state they answer",
    }],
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

async fn run_node(node: Node) -> anyhow::Result<()> {
    let p = Params::parse(&node.env().params).map_err(|e| anyhow::anyhow!("{e}"))?;
    let model =
        load_model(&node.env().resolve_path(&p.model)).map_err(|e| anyhow::anyhow!("{e}"))?;
    let pid = JointPid::new(model, &p).map_err(|e| anyhow::anyhow!("node `{}`: {e}", node.id()))?;
    let wait = Duration::from_secs_f64(p.lockstep_wait_ms * 1e-3);
    let mut effort_out = node.output::<JointEffort>("effort").await?;
    let mut join = PidJoin::new(pid, p.lockstep, wait);
    if node.env().inputs.contains_key("proximity") {
        join.expect_proximity(p.proximity_stale_s);
    }
    let mut driver = node.driver(join, move |mut e| effort_out.publish_now(&mut e));
    driver.input("setpoint", PidIn::Setpoint).await?;
    driver.input_opt("proximity", PidIn::Proximity).await?;
    driver.input("state", PidIn::State).await?;
    let join = driver.run().await?;
    println!(
        "joint-pid summary: {}",
        serde_json::json!({
            "speed_guard_joint_ticks": join.pid.speed_guard_ticks,
            "damping_scaled_ticks": join.pid.damping_scaled_ticks,
            "min_damping_scale": join.pid.min_damping_scale,
            "late_answers": join.pid.lateness.late_answers,
            "on_time_answers": join.pid.lateness.on_time_answers,
            "min_stability_limit": join.pid.min_stability_limit,
            "setpoint_waits_timed_out": join.waits_timed_out,
            "proximity_waits_given_up": join.proximity_waits_given_up(),
            "interlock_ticks": join.pid.interlock_ticks,
            "safety_ticks": join.pid.safety_ticks,
        })
    );
    Ok(())
}
