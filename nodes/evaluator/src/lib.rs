//! `evaluator`: scores a tracking run from its streams alone, with a code path of its own (issue
//! 12, "honest scores"). The tracker keeps its own breakdown for diagnosis; tests and the README
//! quote this node. It reads the plant's measured `state`, the target's `truth`, and what was
//! commanded (`effort` from the PID, `setpoint` from the tracker), and writes its summary at the
//! end of the run ([`score`] has the definitions). It shares only the arm model library
//! (`beamflow-robots`: loading and forward kinematics, checked two ways in `robots/tests`) with
//! the nodes it scores.

pub mod beam;
pub mod score;

use std::sync::{Arc, Mutex};

use beamflow_kit::{KindSpec, Node, ParamError, PortSpec, parse_params};
use beamflow_messages::{BeamState, JointEffort, JointSetpoint, JointState, Message, Target};
use beamflow_robots::arm::load_model;
use serde::Deserialize;

use crate::beam::BeamLog;
use crate::score::{Config, Evaluator};

/// Parameters.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Arm description (relative to the dataflow folder): its limits are the ones checked.
    pub model: String,
    /// Source-to-axis distance of the beam, m.
    #[serde(default = "default_sad")]
    pub sad_m: f64,
    /// States before this time (s) are not scored.
    #[serde(default = "default_after")]
    pub score_after_s: f64,
    /// With the treatment's `beam` wired: the bound on the true error of a beam-on state, mm.
    #[serde(default = "default_beam_limit")]
    pub beam_limit_mm: f64,
    /// With `beam` wired: the dose rate the MU are integrated at, MU/min.
    #[serde(default = "default_rate")]
    pub mu_per_min: f64,
    /// Where to write the evaluation (JSON), if anywhere.
    #[serde(default)]
    pub summary_path: Option<String>,
}

fn default_sad() -> f64 {
    0.8
}
fn default_beam_limit() -> f64 {
    2.0
}
fn default_rate() -> f64 {
    1000.0
}
fn default_after() -> f64 {
    2.0
}

impl Params {
    /// Parses and range-checks.
    pub fn parse(value: &serde_json::Value) -> Result<Self, ParamError> {
        let p: Params = parse_params(value)?;
        if !(p.sad_m > 0.0 && p.sad_m < 10.0) {
            return Err(ParamError::at("sad_m", "must be in (0, 10) m"));
        }
        if !(p.score_after_s >= 0.0) {
            return Err(ParamError::at("score_after_s", "must be ≥ 0"));
        }
        if !(p.beam_limit_mm > 0.0 && p.mu_per_min > 0.0) {
            return Err(ParamError::at(
                "beam_limit_mm",
                "beam_limit_mm and mu_per_min must be > 0",
            ));
        }
        Ok(p)
    }
}

/// The kind.
pub static SPEC: KindSpec = KindSpec {
    kind: "evaluator",
    summary: "scores a tracking run from its streams: beam-to-target error, limits on what was commanded",
    inputs: &[
        PortSpec {
            name: "state",
            schema: JointState::SCHEMA,
            required: true,
            doc: "the plant's measured joints (1 kHz)",
        },
        PortSpec {
            name: "truth",
            schema: Target::SCHEMA,
            required: true,
            doc: "the true target (100 Hz)",
        },
        PortSpec {
            name: "effort",
            schema: JointEffort::SCHEMA,
            required: false,
            doc: "commanded torques, checked against the limits before any clamp",
        },
        PortSpec {
            name: "setpoint",
            schema: JointSetpoint::SCHEMA,
            required: false,
            doc: "commanded positions and speeds, checked against the limits",
        },
        PortSpec {
            name: "beam",
            schema: BeamState::SCHEMA,
            required: false,
            doc: "the treatment's beam: true error on beam-on states, MU from the on periods",
        },
    ],
    outputs: &[],
    clock: None,
    recorder: false,
    terminal: false,
    check_params,
    run,
};

beamflow_kit::kind_entry_points!(Params, run_node);

async fn run_node(node: Node) -> anyhow::Result<()> {
    let p = Params::parse(&node.env().params).map_err(|e| anyhow::anyhow!("{e}"))?;
    let model =
        load_model(&node.env().resolve_path(&p.model)).map_err(|e| anyhow::anyhow!("{e}"))?;
    let config = Config {
        sad_m: p.sad_m,
        score_after_s: p.score_after_s,
    };
    // The work per sample is a few µs (one FK per state), done where the sample lands.
    let core = Arc::new(Mutex::new(Evaluator::new(model, config)));
    let _state = node
        .input_into::<JointState, _, _>("state", &core, |e, s| e.on_state(&s))
        .await?;
    let _truth = node
        .input_into::<Target, _, _>("truth", &core, |e, t| e.on_truth(&t))
        .await?;
    let _effort = node
        .input_into_opt::<JointEffort, _, _>("effort", &core, |e, m| e.on_effort(&m))
        .await?;
    let _setpoint = node
        .input_into_opt::<JointSetpoint, _, _>("setpoint", &core, |e, m| e.on_setpoint(&m))
        .await?;
    let beams = Arc::new(Mutex::new(BeamLog::default()));
    let _beam = node
        .input_into_opt::<BeamState, _, _>("beam", &beams, |l, b| {
            l.on_beam(b.header.stamp_ns, b.beam_on, b.beam)
        })
        .await?;
    node.shutdown().wait().await;
    let poisoned = || anyhow::anyhow!("the evaluator's state was poisoned by a panic");
    let mut evaluator = core.lock().map_err(|_| poisoned())?;
    let mut evaluation = evaluator.finish();
    let log = beams.lock().map_err(|_| poisoned())?;
    if !log.is_empty() {
        evaluation.beam =
            Some(log.score(evaluator.errors_by_stamp(), p.beam_limit_mm, p.mu_per_min));
    }
    println!(
        "evaluator summary: {}",
        serde_json::to_string(&evaluation).unwrap_or_default()
    );
    if let Some(path) = &p.summary_path {
        node.write_summary(path, &evaluation)?;
    }
    Ok(())
}
