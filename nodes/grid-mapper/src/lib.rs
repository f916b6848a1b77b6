//! `grid-mapper`: occupancy-grid SLAM from a 2-D lidar and wheel odometry.
//!
//! Each `scan` is paired with the odometry at its stamp (interpolated; the scan waits for the
//! odometry that covers it), predicted forward from the last estimate by the odometry increment,
//! corrected by point-to-line Gauss–Newton scan-to-map matching and integrated into a log-odds
//! grid that grows as the robot explores (the library crate `beamflow-slam`, `slam/`, has the
//! models and their sources; this crate is its I/O). It
//! publishes its estimated base `pose` (Pose2, frame `map`) for every scan and the `map`
//! (OccupancyGrid, ROS semantics) every `map_period_s` of simulated time, on a scan, before that
//! scan's pose. Each pose carries its lidar's `next_ns` and each map the time the next map goes
//! out with the first pose at or after, so a lockstep reader knows what it is owed.
//!
//! The map is saved as map_server files (`<save_path>.pgm` + `.yaml`) on shutdown and whenever a
//! Zenoh query arrives on `<ns>/<id>/save` (an optional payload is another path stem); the reply
//! is the YAML's path. With `trajectory_path`, every estimated pose goes to a TUM file.
//!
//! Without an `odom` input it maps from the scans alone (the odometry increment is taken as
//! zero; matching does the rest).
//!
//! With `loop_closure: true` the matcher becomes the front end of a SLAM that closes its loops
//! (`beamflow_slam::Slam`): scans matched to local submaps, a pose graph of the scans, closures
//! searched in older submaps by branch and bound and optimised by Levenberg–Marquardt with a
//! robust kernel; the map is the submaps laid in at their optimised places, and the trajectory
//! file holds the optimised trajectory of the graph's nodes, written at the end. `back_end`
//! sets the graph (`beamflow_slam::SlamConfig` without its `front_end`, which is the top
//! level's matcher settings).

use std::io::Write;

use beamflow_kit::{KindSpec, Node, ParamError, PortSpec, parse_params};
use beamflow_messages::{LaserScan, Message, OccupancyGrid, Odometry, Pose2D, PoseGraph};
use beamflow_robots::base::Pose2;
use beamflow_robots::mapfile::save_map;
use serde::Deserialize;

use beamflow_slam::{Mapper, MapperConfig, Slam, SlamConfig, map_grid_of};

mod core;

pub use core::{Engine, MapperCore, MapperIn, MapperOut, OdomBuffer, PairingCounts, known_cells};

/// Parameters.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Mapping and matching settings.
    #[serde(flatten)]
    pub mapper: MapperConfig,
    /// Pose of the base at its first scan, in `map` (x, y, yaw).
    #[serde(default)]
    pub initial_pose: [f64; 3],
    /// Map publication period, s of simulated time.
    #[serde(default = "default_map_period")]
    pub map_period_s: f64,
    /// Where to save the map (path stem, relative to the dataflow folder).
    #[serde(default = "default_save")]
    pub save_path: Option<String>,
    /// Where to write the estimated trajectory (TUM), if anywhere.
    #[serde(default)]
    pub trajectory_path: Option<String>,
    /// Where to write the run summary (JSON), if anywhere.
    #[serde(default)]
    pub summary_path: Option<String>,
    /// A scan waits at most this long (wall time) for the odometry that covers it, s.
    #[serde(default = "default_odom_wait")]
    pub odom_wait_s: f64,
    /// Close loops: a pose graph behind the matcher (see the crate doc).
    #[serde(default)]
    pub loop_closure: bool,
    /// The graph's settings (`front_end` excepted), with `loop_closure`.
    #[serde(default)]
    pub back_end: Option<serde_json::Value>,
}

fn default_map_period() -> f64 {
    1.0
}
fn default_save() -> Option<String> {
    Some("out/map".into())
}
fn default_odom_wait() -> f64 {
    1.0
}

impl Params {
    /// Parses and range-checks.
    pub fn parse(value: &serde_json::Value) -> Result<Self, ParamError> {
        let p: Params = parse_params(value)?;
        let m = &p.mapper;
        if !(m.resolution_m > 0.001 && m.resolution_m <= 1.0) {
            return Err(ParamError::at("resolution_m", "must be in (0.001, 1] m"));
        }
        if !(m.initial_size_m > 0.0 && m.initial_size_m <= 1000.0) {
            return Err(ParamError::at("initial_size_m", "must be in (0, 1000] m"));
        }
        if !(m.max_range_m > 0.0) {
            return Err(ParamError::at("max_range_m", "must be > 0"));
        }
        if !(1..=6).contains(&m.levels) {
            return Err(ParamError::at("levels", "must be 1..=6"));
        }
        if !(p.map_period_s > 0.0 && p.map_period_s.is_finite()) {
            return Err(ParamError::at("map_period_s", "must be > 0"));
        }
        if !p.initial_pose.iter().all(|v| v.is_finite()) {
            return Err(ParamError::at("initial_pose", "must be finite"));
        }
        p.slam_config()?;
        Ok(p)
    }

    /// The SLAM's settings: `back_end` over the defaults, the top level's matcher as its
    /// front end.
    pub fn slam_config(&self) -> Result<SlamConfig, ParamError> {
        let mut cfg = match &self.back_end {
            None => SlamConfig::default(),
            Some(v) => {
                if v.get("front_end").is_some() {
                    return Err(ParamError::at(
                        "back_end.front_end",
                        "the front end is the top level's matcher settings",
                    ));
                }
                serde_json::from_value::<SlamConfig>(v.clone())
                    .map_err(|e| ParamError::at("back_end", e.to_string()))?
            }
        };
        if self.back_end.is_some() && !self.loop_closure {
            return Err(ParamError::at("back_end", "is for loop_closure: true"));
        }
        cfg.front_end = self.mapper;
        let c = &cfg.closure;
        if !(c.window_m > 0.0 && c.window_rad > 0.0 && (1..=10).contains(&c.depth)) {
            return Err(ParamError::at(
                "back_end.closure",
                "window_m and window_rad must be > 0, depth 1..=10",
            ));
        }
        if cfg.submap_scans < 2 {
            return Err(ParamError::at("back_end.submap_scans", "must be ≥ 2"));
        }
        Ok(cfg)
    }
}

/// The kind.
pub static SPEC: KindSpec = KindSpec {
    kind: "grid-mapper",
    summary: "log-odds occupancy grid + Gauss–Newton scan matching; saves map_server files",
    inputs: &[
        PortSpec {
            name: "scan",
            schema: LaserScan::SCHEMA,
            required: true,
            doc: "the lidar's scans",
        },
        PortSpec {
            name: "odom",
            schema: Odometry::SCHEMA,
            required: false,
            doc: "wheel odometry (prediction between scans)",
        },
    ],
    outputs: &[
        PortSpec {
            name: "map",
            schema: OccupancyGrid::SCHEMA,
            required: false,
            doc: "the occupancy grid, every map_period_s",
        },
        PortSpec {
            name: "pose",
            schema: Pose2D::SCHEMA,
            required: false,
            doc: "estimated base pose in map, one per scan",
        },
        PortSpec {
            name: "graph",
            schema: PoseGraph::SCHEMA,
            required: false,
            doc: "with loop_closure: the pose graph (nodes, closures) after each optimisation and at the end",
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

#[derive(Debug, serde::Serialize)]
struct Summary {
    /// The matcher's counters (without loop closure).
    counts: Option<beamflow_slam::MapperCounts>,
    /// The SLAM's counters (with loop closure).
    slam: Option<beamflow_slam::backend::SlamCounts>,
    /// The last optimisation (with loop closure).
    last_optimization: Option<beamflow_slam::graph::OptimizeReport>,
    /// The odometry's heading bias as the graph estimated it (with odometry edges).
    odometry_bias: Option<beamflow_slam::graph::OdometryBias>,
    /// The closures found: the two nodes, the search's score, and whether the optimiser
    /// switched it off as an outlier.
    closures: Vec<beamflow_slam::backend::Closure>,
    scans_without_odometry: u64,
    /// Scans dropped for a stamp at or before one already processed (out of order, or the
    /// same scan offered again).
    scans_out_of_order: u64,
    maps_published: u64,
    saved: Option<String>,
    width: usize,
    height: usize,
    resolution_m: f64,
    known_cells: usize,
    /// Known cells of the first map published (its first scans): how much the run added.
    first_map_known_cells: Option<usize>,
}

async fn run_node(node: Node) -> anyhow::Result<()> {
    let p = Params::parse(&node.env().params).map_err(|e| anyhow::anyhow!("{e}"))?;
    let start = Pose2::from_array(p.initial_pose);
    // A restarted mapper goes on from its last pose, with a new map: the base has moved since
    // the start. The map itself is not kept (yet).
    let keep = node.env().keep();
    let kept: Option<([f64; 3], [f64; 3])> = keep.load("pose");
    if let Some((pose, _)) = kept {
        println!("grid-mapper: restarted: on from its last pose {pose:?}, with a new map");
    }
    let (pose, odom) = kept.map_or((start, None), |(p, o)| {
        (Pose2::from_array(p), Some(Pose2::from_array(o)))
    });
    let engine = if p.loop_closure {
        let cfg = p.slam_config().map_err(|e| anyhow::anyhow!("{e}"))?;
        Engine::Graph(Box::new(match odom {
            Some(o) => Slam::resumed(cfg, pose, o),
            None => Slam::new(cfg, pose),
        }))
    } else {
        Engine::Scan(Box::new(match odom {
            Some(o) => Mapper::resumed(p.mapper, pose, o),
            None => Mapper::new(p.mapper, pose),
        }))
    };
    let mut map_out = node.output::<OccupancyGrid>("map").await?;
    let mut pose_out = node.output::<Pose2D>("pose").await?;
    let mut graph_out = match &engine {
        Engine::Graph(_) => Some(node.output::<PoseGraph>("graph").await?),
        Engine::Scan(_) => None,
    };
    let save_key = format!("{}/{}/save", node.env().namespace, node.id());
    let queryable = node
        .session()
        .declare_queryable(save_key.clone())
        .await
        .map_err(|e| anyhow::anyhow!("declaring the queryable {save_key}: {e}"))?;
    let trajectory = match &p.trajectory_path {
        Some(path) => {
            let path = node.env().resolve_path(path);
            if let Some(dir) = path.parent() {
                std::fs::create_dir_all(dir)?;
            }
            // Appended to by a restarted mapper.
            Some(std::io::BufWriter::new(
                std::fs::OpenOptions::new()
                    .create(true)
                    .write(true)
                    .append(kept.is_some())
                    .truncate(kept.is_none())
                    .open(&path)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?,
            ))
        }
        None => None,
    };
    let default_stem = p.save_path.as_deref().map(|s| node.env().resolve_path(s));
    let save = |engine: &Engine, stem: Option<std::path::PathBuf>| -> anyhow::Result<String> {
        let stem = stem.ok_or_else(|| anyhow::anyhow!("no save_path and no path in the query"))?;
        let yaml = save_map(&map_grid_of(&engine.grid()), &stem)?;
        Ok(yaml.display().to_string())
    };
    let wait = std::time::Duration::from_secs_f64(p.odom_wait_s);
    let period = std::time::Duration::from_secs_f64(p.map_period_s);
    let has_odom = node.env().inputs.contains_key("odom");
    let core = MapperCore::new(engine, has_odom, wait, period);
    let trajectory = std::sync::Arc::new(std::sync::Mutex::new(trajectory));
    let tum = trajectory.clone();
    let mut driver = node.driver(core, move |o| {
        match o {
            MapperOut::Pose(mut m) => pose_out.publish_now(&mut m)?,
            MapperOut::Map(mut m) => map_out.publish_now(&mut m)?,
            MapperOut::Graph(mut m) => {
                if let Some(g) = graph_out.as_mut() {
                    g.publish_now(&mut m)?;
                }
            }
            // Best effort: a full disk costs the resume, not the run.
            MapperOut::Keep { pose, odom } => {
                let _ = keep.store("pose", &(pose, odom));
            }
            MapperOut::Tum(line) => {
                if let Ok(mut guard) = tum.lock()
                    && let Some(w) = guard.as_mut()
                {
                    writeln!(w, "{line}")?;
                }
            }
        }
        Ok(())
    });
    if node.env().reliable {
        // Its readers first (the explorer waits for pose 0 and map 0), then the scans: the
        // lidar waits for this subscription before it reads the clock.
        let missing = node
            .wait_for_all_readers(std::time::Duration::from_secs(30))
            .await;
        if !missing.is_empty() {
            tracing::warn!("mapping without {}: not subscribed", missing.join(", "));
        }
    }
    driver.input("scan", MapperIn::Scan).await?;
    driver.input_opt("odom", MapperIn::Odom).await?;
    // Save requests: the map as it stands between two scans.
    let handle = driver.handle();
    let saver_stem = default_stem.clone();
    let saver_env = node.env().clone();
    let saver_key = save_key.clone();
    let saver = tokio::spawn(async move {
        while let Ok(q) = queryable.recv_async().await {
            let stem = q
                .payload()
                .and_then(|b| String::from_utf8(b.to_bytes().to_vec()).ok())
                .filter(|s| !s.trim().is_empty())
                .map(|s| saver_env.resolve_path(s.trim()))
                .or_else(|| saver_stem.clone());
            let reply = handle
                .with(|c| save(&c.engine, stem))
                .unwrap_or_else(|| Err(anyhow::anyhow!("the mapper has stopped")));
            match reply {
                Ok(path) => {
                    tracing::info!("map saved on request: {path}");
                    let _ = q.reply(saver_key.clone(), path).await;
                }
                Err(e) => {
                    let _ = q.reply_err(e.to_string()).await;
                }
            }
        }
    });
    let core = driver.run().await;
    saver.abort();
    let core = core?;
    if let Ok(mut guard) = trajectory.lock()
        && let Some(w) = guard.as_mut()
    {
        if let Engine::Graph(s) = &core.engine {
            for (t, pose) in s.trajectory() {
                writeln!(
                    w,
                    "{}",
                    beamflow_robots::base::tum_line(t as f64 * 1e-9, &pose)
                )?;
            }
        }
        w.flush()?;
    }
    let engine = &core.engine;
    let saved = match &default_stem {
        Some(stem) if engine.scans() > 0 => {
            let path = save(engine, Some(stem.clone()))?;
            println!("grid-mapper: map saved to {path}");
            Some(path)
        }
        _ => None,
    };
    let grid = engine.grid();
    let (counts, slam, last_optimization, closures, odometry_bias) = match engine {
        Engine::Scan(m) => (Some(m.counts), None, None, Vec::new(), None),
        Engine::Graph(s) => (
            None,
            Some(s.counts),
            s.last_optimization,
            s.closures().to_vec(),
            s.graph().odometry_bias,
        ),
    };
    let summary = Summary {
        counts,
        slam,
        last_optimization,
        odometry_bias,
        closures,
        scans_without_odometry: core.counts.scans_without_odometry,
        scans_out_of_order: core.counts.scans_out_of_order,
        maps_published: core.counts.maps,
        saved,
        width: grid.width,
        height: grid.height,
        resolution_m: grid.resolution,
        known_cells: known_cells(&grid),
        first_map_known_cells: core.first_map_known_cells,
    };
    println!(
        "grid-mapper summary: {}",
        serde_json::to_string(&summary).unwrap_or_default()
    );
    if let Some(path) = &p.summary_path {
        node.write_summary(path, &summary)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loop_closure_takes_its_back_end_over_the_defaults_and_refuses_what_does_not_belong() {
        let plain = Params::parse(&serde_json::json!({})).expect("defaults");
        assert!(!plain.loop_closure);
        let p = Params::parse(&serde_json::json!({
            "max_range_m": 20.0,
            "loop_closure": true,
            "back_end": { "node_min_m": 0.0, "closure": { "window_m": 4.0 } }
        }))
        .expect("loop closure");
        let cfg = p.slam_config().expect("config");
        assert_eq!(cfg.node_min_m, 0.0);
        assert_eq!(cfg.closure.window_m, 4.0);
        assert_eq!(cfg.closure.depth, SlamConfig::default().closure.depth);
        // The front end is the top level's matcher.
        assert_eq!(cfg.front_end.max_range_m, 20.0);
        for (bad, path) in [
            (
                serde_json::json!({ "back_end": { "node_min_m": 0.0 } }),
                "back_end",
            ),
            (
                serde_json::json!({ "loop_closure": true, "back_end": { "front_end": {} } }),
                "back_end.front_end",
            ),
            (
                serde_json::json!({ "loop_closure": true, "back_end": { "nodes_min": 1 } }),
                "back_end",
            ),
            (
                serde_json::json!({ "loop_closure": true, "back_end": { "closure": { "depth": 0 } } }),
                "back_end.closure",
            ),
        ] {
            let e = Params::parse(&bad).expect_err(path);
            assert_eq!(e.path, path, "{bad}: {}", e.message);
        }
    }
}
