//! `target-motion`: generates the target (tumour) trajectory and publishes it as `Target`.
//!
//! Modes: `circle` (the report's validation motion) and `static`. With its optional `clock`
//! input wired (the arm plant's `JointState`), it follows simulation time: a sample is due every
//! `1 / rate_hz` of clock time and is stamped exactly at that time. Unwired, it runs on its own
//! timer at `rate_hz`, stamping sample k at `k / rate_hz`.
//!
//! The logic is [`TargetMotion::step`]: pure, time in, sample out.

use beamflow_kit::{KindSpec, Node, ParamError, PortSpec, parse_params};
use beamflow_messages::{Header, JointState, Message, Target};
use beamflow_robots::motion::Circle;
use nalgebra::Vector3;
use serde::Deserialize;

/// Parameters of a `target-motion` node.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Samples per second of (simulation) time.
    #[serde(default = "default_rate_hz")]
    pub rate_hz: f64,
    /// Frame of the published targets.
    #[serde(default = "default_frame")]
    pub frame: String,
    /// The motion.
    #[serde(default)]
    pub motion: MotionParams,
}

fn default_rate_hz() -> f64 {
    100.0
}

fn default_frame() -> String {
    "world".to_owned()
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

impl Params {
    /// Parses and range-checks the parameters.
    pub fn parse(value: &serde_json::Value) -> Result<Self, ParamError> {
        let p: Params = parse_params(value)?;
        let bad = |path: &str, message: String| ParamError {
            path: path.to_owned(),
            message,
        };
        if !(p.rate_hz.is_finite() && p.rate_hz > 0.0 && p.rate_hz <= 10_000.0) {
            return Err(bad(
                "rate_hz",
                format!("{} is not in (0, 10000] Hz", p.rate_hz),
            ));
        }
        match &p.motion {
            MotionParams::Circle {
                center_m,
                radius_m,
                period_s,
                phase_rad,
            } => {
                if !center_m
                    .iter()
                    .chain([radius_m, period_s, phase_rad])
                    .all(|v| v.is_finite())
                {
                    return Err(bad("motion", "every value must be finite".into()));
                }
                if *radius_m < 0.0 {
                    return Err(bad("motion.radius_m", format!("{radius_m} < 0")));
                }
                if *period_s <= 0.0 {
                    return Err(bad("motion.period_s", format!("{period_s} must be > 0")));
                }
            }
            MotionParams::Static { position_m } => {
                if !position_m.iter().all(|v| v.is_finite()) {
                    return Err(bad("motion.position_m", "must be finite".into()));
                }
            }
        }
        Ok(p)
    }
}

enum Motion {
    Circle(Circle),
    Static(Vector3<f64>),
}

/// The pure logic: which sample is due at a given time, and its value.
pub struct TargetMotion {
    motion: Motion,
    period_ns: u64,
    next_k: u64,
    frame: String,
}

impl TargetMotion {
    /// A generator for `params`.
    pub fn new(params: &Params) -> Self {
        let motion = match params.motion {
            MotionParams::Circle {
                center_m,
                radius_m,
                period_s,
                phase_rad,
            } => Motion::Circle(Circle {
                center_m: Vector3::from(center_m),
                radius_m,
                period_s,
                phase_rad,
            }),
            MotionParams::Static { position_m } => Motion::Static(Vector3::from(position_m)),
        };
        Self {
            motion,
            period_ns: ((1e9 / params.rate_hz).round() as u64).max(1),
            next_k: 0,
            frame: params.frame.clone(),
        }
    }

    /// Sample period, ns.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The target at time `t_ns`.
    pub fn at(&self, t_ns: u64) -> Target {
        let t_s = t_ns as f64 * 1e-9;
        let (p, v) = match &self.motion {
            Motion::Circle(c) => c.sample(t_s),
            Motion::Static(p) => (*p, Vector3::zeros()),
        };
        Target {
            header: Header::new(t_ns, self.frame.clone()),
            position: p.into(),
            velocity: v.into(),
        }
    }

    /// Advances to clock time `now_ns`: the newest sample due at or before it, stamped at its own
    /// due time, or `None` if none is due. Samples skipped by a clock jump are not replayed.
    pub fn step(&mut self, now_ns: u64) -> Option<Target> {
        let due_ns = self.next_k.checked_mul(self.period_ns)?;
        if now_ns < due_ns {
            return None;
        }
        let k = now_ns / self.period_ns;
        self.next_k = k + 1;
        Some(self.at(k * self.period_ns))
    }
}

/// The kind's declaration.
pub static SPEC: KindSpec = KindSpec {
    kind: "target-motion",
    summary: "target (tumour) motion: circle, static",
    inputs: &[PortSpec {
        name: "clock",
        schema: JointState::SCHEMA,
        required: false,
        doc: "simulation clock (the arm plant's state); unwired: own timer",
    }],
    outputs: &[PortSpec {
        name: "truth",
        schema: Target::SCHEMA,
        required: false,
        doc: "true target position and velocity, world frame",
    }],
    check_params,
    run,
};

fn check_params(value: &serde_json::Value) -> Result<(), ParamError> {
    Params::parse(value).map(|_| ())
}

fn run(
    node: Node,
) -> std::pin::Pin<Box<dyn std::future::Future<Output = anyhow::Result<()>> + Send>> {
    Box::pin(run_node(node))
}

async fn run_node(node: Node) -> anyhow::Result<()> {
    let params = Params::parse(&node.env().params).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut motion = TargetMotion::new(&params);
    let mut truth = node.output::<Target>("truth").await?;
    let clock = node.input_opt::<JointState>("clock").await?;
    let stop = node.shutdown().clone();
    match clock {
        Some(mut clock) => loop {
            let state = tokio::select! {
                s = clock.recv() => s,
                _ = stop.wait() => return Ok(()),
            };
            let Some(state) = state else { return Ok(()) };
            if let Some(mut target) = motion.step(state.header.stamp_ns) {
                truth.publish(&mut target).await?;
            }
        },
        None => {
            let period = std::time::Duration::from_nanos(motion.period_ns());
            let mut tick = tokio::time::interval(period);
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
            let mut k: u64 = 0;
            loop {
                tokio::select! {
                    _ = tick.tick() => {}
                    _ = stop.wait() => return Ok(()),
                }
                if let Some(mut target) = motion.step(k * motion.period_ns()) {
                    truth.publish(&mut target).await?;
                }
                k += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(v: serde_json::Value) -> Result<Params, ParamError> {
        Params::parse(&v)
    }

    #[test]
    fn defaults_are_the_report_circle_at_100_hz() {
        let p = params(serde_json::json!({})).expect("defaults");
        assert_eq!(p.rate_hz, 100.0);
        let m = TargetMotion::new(&p);
        let t0 = m.at(0);
        assert!(
            (t0.position[2] - 0.6).abs() < 1e-12,
            "starts at the top: {:?}",
            t0.position
        );
    }

    #[test]
    fn unknown_and_out_of_range_parameters_are_named() {
        let err = params(
            serde_json::json!({"motion": {"mode": "circle", "center_m": [0,0,0], "radius": 1}}),
        )
        .expect_err("unknown");
        assert_eq!(err.field_path(), "motion.radius");
        let err = params(serde_json::json!({"rate_hz": 0.0})).expect_err("zero");
        assert_eq!(err.path, "rate_hz");
        let err = params(serde_json::json!({"motion": {"mode": "spiral"}})).expect_err("mode");
        assert!(err.message.contains("spiral"), "{err}");
    }

    #[test]
    fn clock_driven_samples_are_due_on_the_grid_and_stamped_there() {
        let p = params(serde_json::json!({"rate_hz": 100.0, "motion": {"mode": "static", "position_m": [1, 2, 3]}}))
            .expect("p");
        let mut m = TargetMotion::new(&p);
        // A 1 kHz clock: one sample every 10 ticks, stamped at multiples of 10 ms.
        let stamps: Vec<u64> = (0..100u64)
            .filter_map(|tick| m.step(tick * 1_000_000).map(|t| t.header.stamp_ns))
            .collect();
        assert_eq!(stamps.len(), 10);
        assert!(
            stamps
                .iter()
                .enumerate()
                .all(|(k, &s)| s == k as u64 * 10_000_000)
        );
        // A clock jump yields the newest due sample once, not a backlog.
        let t = m.step(1_000_000_000).expect("due");
        assert_eq!(t.header.stamp_ns, 1_000_000_000);
        assert!(m.step(1_000_000_001).is_none());
    }
}
