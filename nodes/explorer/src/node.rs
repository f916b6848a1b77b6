//! The node around [`Explorer`]: its parameters, its kind and the loop that feeds it the
//! base's ticks, the mapper's maps and poses, scans and goals, and publishes its commands.

use std::time::Duration;

use beamflow_kit::{KindSpec, Node, ParamError, PortSpec, parse_params};
use beamflow_messages::{LaserScan, Message, OccupancyGrid, Odometry, Pose2D, Twist};
use serde::Deserialize;

use crate::core::{ExplorerCore, ExplorerIn, ExplorerOut, WaitsGivenUp};
use crate::plan::PlanConfig;
use crate::{Explorer, ExplorerConfig, ExplorerCounts};

/// Parameters.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Behaviour.
    #[serde(flatten)]
    pub explorer: ExplorerConfig,
    /// Planner.
    #[serde(default)]
    pub planner: PlanConfig,
    /// Tell the launcher when the map is complete.
    #[serde(default = "default_true")]
    pub announce_done: bool,
    /// Lockstep runs: how long a tick waits for a scan, pose or map its writer has scheduled
    /// by the tick before (wall time, ms), before giving that stream up (counted; no more
    /// waits until it is back). Realtime runs never wait. Simulated time stands still while
    /// it waits, so the wait only has to catch a writer that died; 100 ms gave up once on a
    /// pose on a loaded 2-core machine (one CI run, four lockstep runs at once) and the run
    /// went another way.
    #[serde(default = "default_wait_ms")]
    pub lockstep_wait_ms: f64,
    /// Run summary (JSON), if anywhere.
    #[serde(default)]
    pub summary_path: Option<String>,
}

fn default_true() -> bool {
    true
}

fn default_wait_ms() -> f64 {
    2000.0
}

impl Params {
    /// Parses and range-checks.
    pub fn parse(value: &serde_json::Value) -> Result<Self, ParamError> {
        let p: Params = parse_params(value)?;
        let e = &p.explorer;
        if !(e.max_v > 0.0 && e.max_v <= 1.0) {
            return Err(ParamError::at("max_v", "must be in (0, 1] m/s"));
        }
        if !(p.lockstep_wait_ms > 0.0 && p.lockstep_wait_ms.is_finite()) {
            return Err(ParamError::at("lockstep_wait_ms", "must be > 0"));
        }
        if !(e.lookahead_m > 0.0) {
            return Err(ParamError::at("lookahead_m", "must be > 0"));
        }
        if !(p.planner.robot_radius_m > 0.0 && p.planner.inflation_m >= p.planner.robot_radius_m) {
            return Err(ParamError::at(
                "planner",
                "needs 0 < robot_radius_m ≤ inflation_m",
            ));
        }
        Ok(p)
    }
}

/// The kind.
pub static SPEC: KindSpec = KindSpec {
    kind: "explorer",
    summary: "frontier exploration and goal navigation: A*/Dijkstra on the inflated grid, pure pursuit, scan guard",
    inputs: &[
        PortSpec {
            name: "odom",
            schema: Odometry::SCHEMA,
            required: true,
            doc: "the base's ticks (each is answered)",
        },
        PortSpec {
            name: "pose",
            schema: Pose2D::SCHEMA,
            required: false,
            doc: "the mapper's pose estimate",
        },
        PortSpec {
            name: "map",
            schema: OccupancyGrid::SCHEMA,
            required: true,
            doc: "the map to plan on",
        },
        PortSpec {
            name: "scan",
            schema: LaserScan::SCHEMA,
            required: false,
            doc: "the newest scan (obstacle guard)",
        },
        PortSpec {
            name: "goal",
            schema: Pose2D::SCHEMA,
            required: false,
            doc: "drive to this pose (map frame)",
        },
    ],
    outputs: &[PortSpec {
        name: "cmd_vel",
        schema: Twist::SCHEMA,
        required: false,
        doc: "velocity command",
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
    let env = node.env();
    // Waits only in a lockstep run: in realtime the base does not wait for the answer.
    let wait = env
        .reliable
        .then(|| Duration::from_secs_f64(p.lockstep_wait_ms * 1e-3));
    let scan_wired = env.inputs.contains_key("scan");
    let mut explorer = Explorer::new(p.explorer, p.planner);
    if scan_wired {
        explorer = explorer.needs_scans();
    }
    let mut core = ExplorerCore::new(explorer, scan_wired, wait);
    if env.inputs.contains_key("pose") {
        core = core.expect_pose();
    }
    let mut cmd_out = node.output::<Twist>("cmd_vel").await?;
    let done_tx = node.done_sender(p.announce_done);
    let mut driver = node.driver(core, move |o| match o {
        ExplorerOut::CmdVel(mut m) => cmd_out.publish_now(&mut m),
        ExplorerOut::Done(why) => {
            let _ = done_tx.send(why);
            Ok(())
        }
    });
    driver.input("map", ExplorerIn::Map).await?;
    driver.input_opt("pose", ExplorerIn::Pose).await?;
    driver.input_opt("scan", ExplorerIn::Scan).await?;
    driver.input_opt("goal", ExplorerIn::Goal).await?;
    driver.input("odom", ExplorerIn::Odom).await?;
    let core = driver.run().await?;
    #[derive(serde::Serialize)]
    struct Summary {
        done: bool,
        counts: ExplorerCounts,
        schedule_waits_given_up: WaitsGivenUp,
        sim_time_s: f64,
    }
    let summary = Summary {
        done: core.explorer.done(),
        counts: core.explorer.counts,
        schedule_waits_given_up: core.waits_given_up(),
        sim_time_s: core.last_tick_ns().unwrap_or(0) as f64 * 1e-9,
    };
    println!(
        "explorer summary: {}",
        serde_json::to_string(&summary).unwrap_or_default()
    );
    if let Some(path) = &p.summary_path {
        node.write_summary(path, &summary)?;
    }
    Ok(())
}
