//! The node around [`Explorer`]: its parameters, its kind and the loop that feeds it the
//! base's ticks, the mapper's maps and poses, scans and goals, and publishes its commands.

use beamflow_kit::{KindSpec, Node, ParamError, PortSpec, parse_params};
use beamflow_messages::{Header, LaserScan, Message, OccupancyGrid, Odometry, Pose2D, Twist};
use beamflow_robots::base::Pose2;
use serde::Deserialize;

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
    /// Run summary (JSON), if anywhere.
    #[serde(default)]
    pub summary_path: Option<String>,
}

fn default_true() -> bool {
    true
}

impl Params {
    /// Parses and range-checks.
    pub fn parse(value: &serde_json::Value) -> Result<Self, ParamError> {
        let p: Params = parse_params(value)?;
        let e = &p.explorer;
        if !(e.max_v > 0.0 && e.max_v <= 1.0) {
            return Err(ParamError::at("max_v", "must be in (0, 1] m/s"));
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
    check_params,
    run,
};

beamflow_kit::kind_entry_points!(Params, run_node);

async fn pending_or<M: Message>(i: &mut Option<beamflow_kit::Input<M>>) -> Option<M> {
    match i.as_mut() {
        Some(i) => i.recv().await,
        None => std::future::pending().await,
    }
}

async fn run_node(node: Node) -> anyhow::Result<()> {
    let p = Params::parse(&node.env().params).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut ex = Explorer::new(p.explorer, p.planner);
    let mut odom_in = node.input::<Odometry>("odom").await?;
    let mut map_in = node.input::<OccupancyGrid>("map").await?;
    let mut pose_in = node.input_opt::<Pose2D>("pose").await?;
    let mut scan_in = node.input_opt::<LaserScan>("scan").await?;
    let mut goal_in = node.input_opt::<Pose2D>("goal").await?;
    let mut cmd_out = node.output::<Twist>("cmd_vel").await?;
    let stop = node.shutdown().clone();
    let mut announced = false;
    let mut last_t = 0u64;
    loop {
        tokio::select! {
            biased;
            _ = stop.wait() => break,
            Some(m) = pending_or(&mut pose_in) => ex.on_pose(m.header.stamp_ns, Pose2::new(m.x, m.y, m.theta)),
            Some(m) = pending_or(&mut scan_in) => ex.on_scan(&m),
            Some(m) = map_in.recv() => ex.on_map(&m),
            Some(g) = pending_or(&mut goal_in) => {
                println!("explorer: goal ({:.2}, {:.2}, {:.2} rad)", g.x, g.y, g.theta);
                ex.on_goal(Pose2::new(g.x, g.y, g.theta));
            }
            m = odom_in.recv() => {
                let Some(o) = m else { break };
                last_t = o.header.stamp_ns;
                let (v, w) = ex.on_odom(o.header.stamp_ns, Pose2::new(o.x, o.y, o.theta));
                let mut cmd = Twist { header: Header::new(o.header.stamp_ns, "base"), linear: [v, 0.0, 0.0], angular: [0.0, 0.0, w] };
                cmd_out.publish(&mut cmd).await?;
            }
        }
        if ex.done() && !announced {
            announced = true;
            let msg = format!(
                "map complete after {:.1} s of simulated time: no reachable frontier left ({} places visited, {} given up)",
                last_t as f64 * 1e-9,
                ex.counts.reached,
                ex.counts.given_up
            );
            println!("explorer: {msg}");
            if p.announce_done {
                node.announce_done(&msg).await;
            }
        }
    }
    #[derive(serde::Serialize)]
    struct Summary {
        done: bool,
        counts: ExplorerCounts,
        sim_time_s: f64,
    }
    let summary = Summary {
        done: ex.done(),
        counts: ex.counts,
        sim_time_s: last_t as f64 * 1e-9,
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
