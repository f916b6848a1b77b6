//! `evaluator`: scores a tracking run from its streams alone, with a code path of its own (issue
//! 12, "honest scores"). The tracker keeps its own breakdown for diagnosis; tests and the README
//! quote this node. It reads the plant's measured `state`, the target's `truth`, and what was
//! commanded (`effort` from the PID, `setpoint` from the tracker), and writes its summary at the
//! end of the run ([`score`] has the definitions). It shares only the arm model library
//! (`beamflow-robots`: loading and forward kinematics, checked two ways in `robots/tests`) with
//! the nodes it scores.

pub mod beam;
pub mod score;
pub mod stops;

use std::time::Duration;

use beamflow_kit::{KindSpec, Node, Outbox, ParamError, PortSpec, Step, parse_params};
use beamflow_messages::{
    BeamState, JointEffort, JointSetpoint, JointState, Message, Target, TrackingCode,
    TrackingStatus,
};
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
    /// The bound on the true error of a beam-on state (the treatment's `beam`, else the
    /// tracker's flag), mm.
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
        PortSpec {
            name: "status",
            schema: TrackingStatus::SCHEMA,
            required: false,
            doc: "the tracker's status: its beam flag, for the beam-off time of a controller loss",
        },
    ],
    outputs: &[],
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

/// One input of the evaluator.
#[derive(Debug, Clone)]
pub enum EvalIn {
    /// The plant's measured joints.
    State(JointState),
    /// The true target.
    Truth(Target),
    /// A commanded torque.
    Effort(JointEffort),
    /// A commanded setpoint.
    Setpoint(JointSetpoint),
    /// The treatment's beam.
    Beam(BeamState),
    /// The tracker's status.
    Status(TrackingStatus),
}

/// The node's core ([`Step`]): the scores and the beam log, fed by the driver. It emits
/// nothing; the scores are read when the run ends.
pub struct EvalCore {
    /// The scores of the states, commands and truth.
    pub evaluator: Evaluator,
    /// The beam stream.
    pub beams: BeamLog,
    /// Whether the treatment's beam is wired: then it, not the tracker's flag, is the beam.
    pub beam_wired: bool,
}

impl Step for EvalCore {
    type In = EvalIn;
    type Out = ();

    fn on_input(&mut self, _now: Duration, input: EvalIn, _out: &mut Outbox<()>) {
        match input {
            EvalIn::State(s) => self.evaluator.on_state(&s),
            EvalIn::Truth(t) => self.evaluator.on_truth(&t),
            EvalIn::Effort(e) => self.evaluator.on_effort(&e),
            EvalIn::Setpoint(m) => self.evaluator.on_setpoint(&m),
            EvalIn::Beam(b) => {
                self.evaluator.on_beam(b.header.stamp_ns, b.beam_on);
                self.beams.on_beam(b.header.stamp_ns, b.beam_on, b.beam);
            }
            EvalIn::Status(st) => {
                let holding = matches!(st.status, TrackingCode::Stale | TrackingCode::Holding);
                self.evaluator.on_status(st.header.stamp_ns, holding);
                // Without the treatment's beam, the tracker's flag is the beam: a beam-on
                // state's true error is then scored as a treatment's would be.
                if !self.beam_wired {
                    self.evaluator.on_beam(st.header.stamp_ns, st.beam_on);
                    self.beams.on_beam(st.header.stamp_ns, st.beam_on, 0);
                    self.beams.on_estimate(st.header.stamp_ns, st.error_m);
                }
            }
        }
    }
}

async fn run_node(node: Node) -> anyhow::Result<()> {
    let p = Params::parse(&node.env().params).map_err(|e| anyhow::anyhow!("{e}"))?;
    let model =
        load_model(&node.env().resolve_path(&p.model)).map_err(|e| anyhow::anyhow!("{e}"))?;
    let config = Config {
        sad_m: p.sad_m,
        score_after_s: p.score_after_s,
    };
    // The work per sample is a few µs (one FK per state), done where the sample lands.
    let core = EvalCore {
        evaluator: Evaluator::new(model, config),
        beams: BeamLog::default(),
        beam_wired: node.env().inputs.contains_key("beam"),
    };
    let mut driver = node.driver(core, |()| Ok(()));
    driver.input("state", EvalIn::State).await?;
    driver.input("truth", EvalIn::Truth).await?;
    driver.input_opt("effort", EvalIn::Effort).await?;
    driver.input_opt("setpoint", EvalIn::Setpoint).await?;
    driver.input_opt("beam", EvalIn::Beam).await?;
    driver.input_opt("status", EvalIn::Status).await?;
    let mut core = driver.run().await?;
    let mut evaluation = core.evaluator.finish();
    if !core.beams.is_empty() {
        evaluation.beam = Some(core.beams.score(
            core.evaluator.errors_by_stamp(),
            p.beam_limit_mm,
            p.mu_per_min,
        ));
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

#[cfg(test)]
mod tests {
    use super::*;
    use beamflow_kit::Harness;
    use beamflow_messages::Header;
    use std::path::Path;

    #[test]
    fn the_core_scores_each_state_on_the_truth_and_integrates_the_beam() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let model = load_model(&root.join("models/lbr-iiwa-report.yaml")).expect("model");
        let q = model.home_rad.clone().expect("home");
        let core = EvalCore {
            evaluator: Evaluator::new(
                model,
                Config {
                    sad_m: 0.8,
                    score_after_s: 0.0,
                },
            ),
            beams: BeamLog::default(),
            beam_wired: true,
        };
        let mut h = Harness::new(core);
        let header = |ms: u64| Header {
            seq: ms,
            ..Header::new(ms * 1_000_000, "world")
        };
        for ms in 0..=100u64 {
            if ms % 10 == 0 {
                h.input(EvalIn::Truth(Target {
                    header: header(ms),
                    position: [1.0986374, 0.0, -0.0436597],
                    velocity: [0.0; 3],
                    ..Default::default()
                }));
            }
            h.input(EvalIn::State(JointState {
                header: header(ms),
                position: q.clone(),
                velocity: vec![0.0; q.len()],
                effort: vec![0.0; q.len()],
                safety: None,
            }));
            h.input(EvalIn::Beam(BeamState {
                header: header(ms),
                beam_on: ms < 60,
                ..Default::default()
            }));
        }
        let e = h.core.evaluator.finish();
        assert_eq!(e.states, 101);
        assert_eq!(e.states_missing, 0);
        assert!(e.scored >= 100, "{e:?}");
        let b = h
            .core
            .beams
            .score(h.core.evaluator.errors_by_stamp(), 2.0, 1000.0);
        assert_eq!(b.beam_on_samples, 60);
        // 60 ms on at 1000 MU/min.
        assert!((b.mu_by_beam[&0] - 1.0).abs() < 1e-9, "{b:?}");
        // The home pose's beam point is the target given: within a micrometre.
        assert!(b.beam_on_error_mm.expect("errors").max < 1e-3, "{b:?}");
    }
}
