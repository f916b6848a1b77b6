//! `carmen-replay`: replays a CARMEN log (plain or gzipped) as `LaserScan` and `Odometry`.
//!
//! The log's FLASER and ROBOTLASER1 lines are the scans and its ODOM lines the raw odometry
//! ([`beamflow_slam::carmen`] has the formats). Readings at or beyond `range_max_m` (the logs
//! use their maximum, e.g. 50 m or 81.9 m), or a ROBOTLASER1 line's own maximum range, are no
//! return. One odometry sample goes out with each scan, stamped like it: the laser line's own
//! (`odometry: laser`, FLASER's `odom_*`, ROBOTLASER1's `robot_pose_*`; in a corrected log such
//! as ACES, the corrected pose), or the ODOM lines interpolated at the scan's stamp
//! (`odometry: odom`, the robot's raw wheel odometry). Stamps come from the log's better clock
//! and never repeat (`read_log`); each oddity of the log is one warning with its line, and the
//! counts go in the summary (`summary_path`).
//!
//! Pacing: `speed` × recorded time; `speed: 0` publishes as fast as the mapper answers — each
//! scan waits for the `pose` stamped with it (lockstep, the run does not depend on machine
//! load). At the end of the log it tells the launcher it is done.

use std::time::Duration;

use beamflow_kit::{KindSpec, Node, ParamError, PortSpec, parse_params};
use beamflow_messages::{LaserScan, Message, Odometry, Pose2D};
use beamflow_slam::carmen::{LogReport, read_log};
use beamflow_slam::noise::{Drift, DriftModel};
use serde::Deserialize;

pub mod core;

pub use crate::core::{Pacing, ReplayCore, ReplayIn, ReplayOut};

/// Parameters.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// The log (relative to the dataflow folder).
    pub log: String,
    /// Replay speed × recorded time; 0: as fast as the mapper answers.
    #[serde(default = "default_speed")]
    pub speed: f64,
    /// Readings at or beyond this are no return, m.
    #[serde(default = "default_range_max")]
    pub range_max_m: f64,
    /// Lockstep: wall time to wait for the mapper's answer to a scan, s.
    #[serde(default = "default_answer")]
    pub answer_timeout_s: f64,
    /// Lockstep: wall time to wait for the answer to the first scan, which is offered again
    /// every 100 ms until then (the mapper may still be starting), s.
    #[serde(default = "default_startup")]
    pub startup_timeout_s: f64,
    /// Tell the launcher when the log is over.
    #[serde(default = "default_true")]
    pub announce_done: bool,
    /// Where each scan's odometry comes from: `laser` (the laser line's) or `odom` (the ODOM
    /// lines, interpolated at the scan's stamp).
    #[serde(default)]
    pub odometry: OdometrySource,
    /// Where to write the summary (JSON): the log's counts and warnings, what was replayed.
    #[serde(default)]
    pub summary_path: Option<String>,
    /// Drifting odometry in place of the log's (`beamflow_slam::noise`, seeded): each step's
    /// translation and rotation scaled by `1 + N(0, σ)`, plus a heading bias per metre; so
    /// any log can be scored with the same bad wheels.
    #[serde(default)]
    pub odometry_noise: Option<DriftModel>,
    /// Where to write the laser lines' poses as a TUM file (a corrected log's are the
    /// reference to score a SLAM against: `evo_ape tum REFERENCE ESTIMATE --align`).
    #[serde(default)]
    pub reference_path: Option<String>,
}

/// Where a scan's odometry comes from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum OdometrySource {
    /// The laser line's own odometry.
    #[default]
    Laser,
    /// The ODOM lines, interpolated at the scan's stamp.
    Odom,
}

fn default_speed() -> f64 {
    1.0
}
fn default_range_max() -> f64 {
    50.0
}
fn default_answer() -> f64 {
    5.0
}
fn default_startup() -> f64 {
    30.0
}
fn default_true() -> bool {
    true
}

impl Params {
    /// Parses and range-checks.
    pub fn parse(value: &serde_json::Value) -> Result<Self, ParamError> {
        let p: Params = parse_params(value)?;
        if !(p.speed >= 0.0 && p.speed.is_finite()) {
            return Err(ParamError::at("speed", "must be ≥ 0"));
        }
        for (name, v) in [
            ("answer_timeout_s", p.answer_timeout_s),
            ("startup_timeout_s", p.startup_timeout_s),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(ParamError::at(name, "must be > 0"));
            }
        }
        if !(p.range_max_m > 0.0) {
            return Err(ParamError::at("range_max_m", "must be > 0"));
        }
        if let Some(m) = &p.odometry_noise {
            m.check().map_err(|e| ParamError::at("odometry_noise", e))?;
        }
        Ok(p)
    }
}

/// The kind.
pub static SPEC: KindSpec = KindSpec {
    kind: "carmen-replay",
    summary: "replays a CARMEN log (FLASER) as LaserScan + Odometry, recorded-speed or lockstep",
    inputs: &[PortSpec {
        name: "pose",
        schema: Pose2D::SCHEMA,
        required: false,
        doc: "the mapper's pose (speed 0: each scan waits for its answer)",
    }],
    outputs: &[
        PortSpec {
            name: "scan",
            schema: LaserScan::SCHEMA,
            required: false,
            doc: "the log's front laser",
        },
        PortSpec {
            name: "odom",
            schema: Odometry::SCHEMA,
            required: false,
            doc: "the log's odometry, one per scan",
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

async fn run_node(node: Node) -> anyhow::Result<()> {
    let p = Params::parse(&node.env().params).map_err(|e| anyhow::anyhow!("{e}"))?;
    let path = node.env().resolve_path(&p.log);
    let log = read_log(&path)?;
    let r = &log.report;
    println!(
        "carmen-replay: {} scans from {} ({} FLASER, {} ROBOTLASER1, {} ODOM, {} broken lines \
         skipped; {} clock; {} stamps spread, {} behind)",
        log.scans.len(),
        path.display(),
        r.flaser,
        r.robotlaser1,
        r.odom,
        r.broken,
        r.clock,
        r.stamps_spread,
        r.stamps_backwards
    );
    for w in &r.warnings {
        println!("carmen-replay: warning: {w}");
    }
    if p.odometry == OdometrySource::Odom {
        anyhow::ensure!(
            !log.odoms.is_empty(),
            "{}: no ODOM line, and `odometry: odom` was asked for",
            path.display()
        );
    }
    let pacing = if p.speed > 0.0 {
        Pacing::Paced { speed: p.speed }
    } else if node.env().inputs.contains_key("pose") {
        Pacing::Lockstep {
            startup: Duration::from_secs_f64(p.startup_timeout_s),
            answer: Duration::from_secs_f64(p.answer_timeout_s),
        }
    } else {
        Pacing::Burst
    };
    let mut reference = match &p.reference_path {
        Some(path) => {
            let path = node.env().resolve_path(path);
            if let Some(dir) = path.parent() {
                std::fs::create_dir_all(dir)?;
            }
            let file = std::fs::File::create(&path)
                .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
            Some((std::io::BufWriter::new(file), path))
        }
        None => None,
    };
    let core = ReplayCore::new(
        log,
        p.odometry,
        p.range_max_m,
        p.odometry_noise.map(Drift::new),
        pacing,
    );
    let mut scan_out = node.output::<LaserScan>("scan").await?;
    let mut odom_out = node.output::<Odometry>("odom").await?;
    let done_tx = node.done_sender(p.announce_done);
    let (tx_ref, rx_ref) = std::sync::mpsc::channel::<String>();
    let mut driver = node.driver(core, move |o| match o {
        ReplayOut::Odom(mut m) => odom_out.publish_now(&mut m),
        ReplayOut::Scan(mut m) => scan_out.publish_now(&mut m),
        ReplayOut::Reference(line) => {
            let _ = tx_ref.send(line);
            Ok(())
        }
        ReplayOut::Done(why) => {
            let _ = done_tx.send(why);
            Ok(())
        }
    });
    driver.input_opt("pose", ReplayIn::Pose).await?;
    let core = driver.run().await?;
    if let Some((w, path)) = reference.as_mut() {
        use std::io::Write;
        for line in rx_ref.try_iter() {
            writeln!(w, "{line}").map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        }
        w.flush()
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    }
    println!("carmen-replay: {}", core.message());
    // Paced, the replay does not wait for the answers, but it counts them: a scan with none
    // was lost on the way or never mapped.
    let answered = node
        .env()
        .inputs
        .contains_key("pose")
        .then_some(core.answered);
    if let Some(n) = answered.filter(|&n| n < core.sent)
        && matches!(pacing, Pacing::Paced { .. })
    {
        tracing::warn!(
            "{} of {} scans got no pose back from the mapper (lost on the way, or not mapped)",
            core.sent - n,
            core.sent
        );
    }
    if let Some(path) = &p.summary_path {
        #[derive(serde::Serialize)]
        struct Summary<'a> {
            log: &'a LogReport,
            odometry: OdometrySource,
            odometry_noise: Option<DriftModel>,
            scans: usize,
            sent: usize,
            unanswered: usize,
            /// With `pose` wired: the scans the mapper answered.
            answered: Option<usize>,
        }
        let summary = Summary {
            log: &core.log().report,
            odometry: p.odometry,
            odometry_noise: p.odometry_noise,
            scans: core.log().scans.len(),
            sent: core.sent,
            unanswered: core.unanswered,
            answered,
        };
        node.write_summary(path, &summary)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timeouts_must_be_positive() {
        let ok = serde_json::json!({ "log": "a.log" });
        let p = Params::parse(&ok).expect("defaults");
        assert_eq!((p.answer_timeout_s, p.startup_timeout_s), (5.0, 30.0));
        assert_eq!(p.odometry, OdometrySource::Laser);
        let odom = Params::parse(&serde_json::json!({ "log": "a.log", "odometry": "odom" }));
        assert_eq!(odom.expect("odom").odometry, OdometrySource::Odom);
        assert!(
            Params::parse(&serde_json::json!({ "log": "a.log", "odometry": "wheels" })).is_err()
        );
        let noisy = serde_json::json!({ "log": "a.log", "odometry_noise": {
            "translation": 0.03, "rotation": 0.03, "heading_bias_per_m": 0.01, "seed": 1 } });
        assert_eq!(
            Params::parse(&noisy)
                .expect("noise")
                .odometry_noise
                .map(|m| m.seed),
            Some(1)
        );
        let mut bad = noisy.clone();
        bad["odometry_noise"]["translation"] = serde_json::json!(-0.1);
        assert_eq!(
            Params::parse(&bad).expect_err("σ < 0").path,
            "odometry_noise"
        );
        for (key, v) in [
            ("startup_timeout_s", 0.0),
            ("answer_timeout_s", -1.0),
            ("speed", -1.0),
        ] {
            let mut bad = ok.clone();
            bad[key] = serde_json::json!(v);
            let e = Params::parse(&bad).expect_err(key);
            assert_eq!(e.path, key, "{}", e.message);
        }
    }
}
