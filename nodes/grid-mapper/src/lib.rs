//! `grid-mapper`: occupancy-grid SLAM from a 2-D lidar and wheel odometry.
//!
//! Each `scan` is paired with the odometry at its stamp (interpolated; the scan waits for the
//! odometry that covers it), predicted forward from the last estimate by the odometry increment,
//! corrected by point-to-line Gauss–Newton scan-to-map matching and integrated into a log-odds
//! grid that grows as the robot explores (the library crate `beamflow-slam`, `slam/`, has the
//! models and their sources; this crate is its I/O). It
//! publishes its estimated base `pose` (Pose2, frame `map`) for every scan and the `map`
//! (OccupancyGrid, ROS semantics) every `map_period_s` of simulated time while it changes (every
//! 10 periods when it does not).
//!
//! The map is saved as map_server files (`<save_path>.pgm` + `.yaml`) on shutdown and whenever a
//! Zenoh query arrives on `<ns>/<id>/save` (an optional payload is another path stem); the reply
//! is the YAML's path. With `trajectory_path`, every estimated pose goes to a TUM file.
//!
//! Without an `odom` input it maps from the scans alone (the odometry increment is taken as
//! zero; matching does the rest).

use std::collections::VecDeque;
use std::io::Write;

use beamflow_kit::{KindSpec, Node, ParamError, PortSpec, parse_params};
use beamflow_messages::{Header, LaserScan, Message, OccupancyGrid, Odometry, Pose2D};
use beamflow_robots::base::{Pose2, tum_line, wrap};
use beamflow_robots::mapfile::save_map;
use serde::Deserialize;

use beamflow_slam::{Mapper, MapperConfig, grid_message, map_grid, scan_in};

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
        Ok(p)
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
    ],
    clock: None,
    recorder: false,
    terminal: false,
    check_params,
    run,
};

beamflow_kit::kind_entry_points!(Params, run_node);

/// Odometry poses by stamp, for pairing each scan with the odometry at its time.
#[derive(Debug, Default)]
pub struct OdomBuffer {
    samples: VecDeque<(u64, Pose2)>,
}

impl OdomBuffer {
    /// Adds a sample (out-of-order ones are dropped).
    pub fn push(&mut self, stamp_ns: u64, pose: Pose2) {
        if self.samples.back().is_some_and(|(t, _)| *t >= stamp_ns) {
            return;
        }
        self.samples.push_back((stamp_ns, pose));
        while self.samples.len() > 4096 {
            self.samples.pop_front();
        }
    }

    /// The pose at `t` if the buffer covers it (linear interpolation; yaw along the short way).
    pub fn at(&self, t: u64) -> Option<Pose2> {
        let last = self.samples.back()?;
        if last.0 < t {
            return None;
        }
        let i = self.samples.partition_point(|(s, _)| *s < t);
        let (t1, p1) = self.samples[i];
        if t1 == t || i == 0 {
            return Some(p1);
        }
        let (t0, p0) = self.samples[i - 1];
        let f = (t - t0) as f64 / (t1 - t0) as f64;
        Some(Pose2::new(
            p0.x + f * (p1.x - p0.x),
            p0.y + f * (p1.y - p0.y),
            wrap(p0.theta + f * wrap(p1.theta - p0.theta)),
        ))
    }

    /// The newest pose.
    pub fn latest(&self) -> Option<Pose2> {
        self.samples.back().map(|s| s.1)
    }

    /// Drops samples older than `t` except the one just before it.
    pub fn trim(&mut self, t: u64) {
        while self.samples.len() > 2 && self.samples[1].0 < t {
            self.samples.pop_front();
        }
    }
}

#[derive(Debug, serde::Serialize)]
struct Summary {
    counts: beamflow_slam::MapperCounts,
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

fn known_cells(mapper: &Mapper) -> usize {
    mapper.map().cells.iter().filter(|c| !c.is_nan()).count()
}

async fn run_node(node: Node) -> anyhow::Result<()> {
    let p = Params::parse(&node.env().params).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut mapper = Mapper::new(p.mapper, Pose2::from_array(p.initial_pose));
    let mut scans = node.input::<LaserScan>("scan").await?;
    let mut odom_in = node.input_opt::<Odometry>("odom").await?;
    let mut map_out = node.output::<OccupancyGrid>("map").await?;
    let mut pose_out = node.output::<Pose2D>("pose").await?;
    let save_key = format!("{}/{}/save", node.env().namespace, node.id());
    let queryable = node
        .session()
        .declare_queryable(save_key.clone())
        .await
        .map_err(|e| anyhow::anyhow!("declaring the queryable {save_key}: {e}"))?;
    let mut trajectory = match &p.trajectory_path {
        Some(path) => {
            let path = node.env().resolve_path(path);
            if let Some(dir) = path.parent() {
                std::fs::create_dir_all(dir)?;
            }
            Some(std::io::BufWriter::new(
                std::fs::File::create(&path)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?,
            ))
        }
        None => None,
    };
    let default_stem = p.save_path.as_deref().map(|s| node.env().resolve_path(s));
    let save = |mapper: &Mapper, stem: Option<std::path::PathBuf>| -> anyhow::Result<String> {
        let stem = stem.ok_or_else(|| anyhow::anyhow!("no save_path and no path in the query"))?;
        let yaml = save_map(&map_grid(mapper), &stem)?;
        Ok(yaml.display().to_string())
    };
    let mut odom = OdomBuffer::default();
    let mut pending: VecDeque<(LaserScan, std::time::Instant)> = VecDeque::new();
    let mut last_map_ns: Option<u64> = None;
    let mut changed = false;
    // The stamp of the last scan processed (`None` before the first).
    let mut last_stamp: Option<u64> = None;
    let mut no_odom = 0u64;
    let mut out_of_order = 0u64;
    let mut first_map_known = None;
    let wait = std::time::Duration::from_secs_f64(p.odom_wait_s);
    let stop = node.shutdown().clone();
    let has_odom = odom_in.is_some();
    loop {
        tokio::select! {
            _ = stop.wait() => break,
            Some(s) = scans.recv() => pending.push_back((s, std::time::Instant::now())),
            Some(o) = async { match odom_in.as_mut() { Some(i) => i.recv().await, None => std::future::pending().await } } => {
                odom.push(o.header.stamp_ns, Pose2::new(o.x, o.y, o.theta));
            }
            Ok(q) = queryable.recv_async() => {
                let stem = q.payload().and_then(|b| String::from_utf8(b.to_bytes().to_vec()).ok())
                    .filter(|s| !s.trim().is_empty())
                    .map(|s| node.env().resolve_path(s.trim()))
                    .or_else(|| default_stem.clone());
                let reply = save(&mapper, stem);
                match reply {
                    Ok(path) => {
                        tracing::info!("map saved on request: {path}");
                        let _ = q.reply(save_key.clone(), path).await;
                    }
                    Err(e) => { let _ = q.reply_err(e.to_string()).await; }
                }
            }
            _ = tokio::time::sleep(wait) => {}
        }
        // Process every scan whose odometry has arrived (or waited too long).
        while let Some((scan, since)) = pending.front() {
            let t = scan.header.stamp_ns;
            let o = if !has_odom {
                Some(Pose2::default())
            } else {
                match odom.at(t) {
                    Some(o) => Some(o),
                    None if since.elapsed() >= wait => {
                        no_odom += 1;
                        odom.latest().or(Some(Pose2::default()))
                    }
                    None => None,
                }
            };
            let Some(o) = o else { break };
            let Some((scan, _)) = pending.pop_front() else {
                break;
            };
            if let Some(last) = last_stamp.filter(|&last| t <= last) {
                out_of_order += 1;
                tracing::debug!("scan at {t} ns dropped: not after {last} ns");
                continue;
            }
            last_stamp = Some(t);
            let out = mapper.on_scan(&scan_in(&scan), o);
            odom.trim(t);
            let mut pose = Pose2D {
                header: Header::new(t, "map"),
                x: out.pose.x,
                y: out.pose.y,
                theta: out.pose.theta,
            };
            pose_out.publish(&mut pose).await?;
            if let Some(w) = trajectory.as_mut() {
                writeln!(w, "{}", tum_line(t as f64 * 1e-9, &out.pose))?;
            }
            changed |= out.integrated;
            // Every map_period_s while the map changes; an unchanged map only every
            // 10 × map_period_s (for subscribers that joined late), not every period.
            let period = (p.map_period_s * 1e9) as u64;
            let due = match last_map_ns {
                None => true,
                Some(m) => (changed && t >= m + period) || t >= m + 10 * period,
            };
            if due {
                if last_map_ns.is_none() {
                    first_map_known = Some(known_cells(&mapper));
                }
                map_out.publish(&mut grid_message(&mapper, t)).await?;
                last_map_ns = Some(t);
                changed = false;
            }
        }
    }
    // Every processed scan went through `on_scan`: a stamp here means the map has scans.
    if let Some(t) = last_stamp {
        map_out.publish(&mut grid_message(&mapper, t)).await?;
    }
    if let Some(w) = trajectory.as_mut() {
        w.flush()?;
    }
    let saved = match &default_stem {
        Some(stem) if mapper.counts.scans > 0 => {
            let path = save(&mapper, Some(stem.clone()))?;
            println!("grid-mapper: map saved to {path}");
            Some(path)
        }
        _ => None,
    };
    let summary = Summary {
        counts: mapper.counts,
        scans_without_odometry: no_odom,
        scans_out_of_order: out_of_order,
        maps_published: map_out.counters().published(),
        saved,
        width: mapper.map().width,
        height: mapper.map().height,
        resolution_m: mapper.map().resolution,
        known_cells: known_cells(&mapper),
        first_map_known_cells: first_map_known,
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
