//! The mirror's parameters and sinks.

use beamflow_kit::{ParamError, parse_params};
use serde::Deserialize;

/// Where the recording goes.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Sink {
    /// Write a `.rrd` file.
    Save(String),
    /// Stream to a running viewer at this gRPC URL.
    Connect(String),
    /// Start the `rerun` viewer from PATH and stream to it.
    Spawn,
    /// Serve the web viewer from this process (rerun's `web_viewer` feature) and stream to it
    /// over a gRPC server of this process.
    Web(WebSink),
}

/// Where the web viewer and its gRPC stream are served.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WebSink {
    /// Address both servers bind (`0.0.0.0` to be reachable from other machines).
    #[serde(default = "default_bind")]
    pub bind: String,
    /// HTTP port of the viewer; 0 picks a free one.
    #[serde(default)]
    pub web_port: u16,
    /// gRPC port the viewer reads from; 0 picks a free one (the viewer's usual one is 9876).
    #[serde(default)]
    pub grpc_port: u16,
    /// History the gRPC server keeps for a viewer that connects late, MB; the oldest data goes
    /// first past it (static data, such as the world's walls, is kept).
    #[serde(default = "default_history_mb")]
    pub history_mb: u64,
}

impl Default for WebSink {
    fn default() -> Self {
        Self {
            bind: default_bind(),
            web_port: 0,
            grpc_port: 0,
            history_mb: default_history_mb(),
        }
    }
}

fn default_bind() -> String {
    "127.0.0.1".into()
}
fn default_history_mb() -> u64 {
    512
}

/// Parameters.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Where the recording goes (default: `save: beamflow.rrd`).
    #[serde(default = "default_sink")]
    pub sink: Sink,
    /// Arm description for drawing the arm from its joint states (relative to the dataflow).
    #[serde(default)]
    pub model: Option<String>,
    /// Source-to-target distance for drawing the beam, m.
    #[serde(default = "default_sad")]
    pub sad_m: f64,
    /// Most drawings per second of simulated time for each high-rate key.
    #[serde(default = "default_draw_hz")]
    pub draw_hz: f64,
    /// Points kept in each target's trail.
    #[serde(default = "default_trail")]
    pub trail_points: usize,
    /// Where to write the summary (JSON), relative to the dataflow folder.
    #[serde(default)]
    pub summary_path: Option<String>,
    /// A 2-D world file whose walls and pillars are drawn in the map view.
    #[serde(default)]
    pub world: Option<String>,
    /// Lay out the 2-D map view (the grid, the poses, the scans, the pose graph); default: when
    /// a `world` is drawn. `--rerun` sets it for a dataflow with a grid-mapper, so a map made
    /// from a real log (no world) is in view too.
    #[serde(default)]
    pub map_view: Option<bool>,
    /// A treatment room file (`rooms/`) drawn in 3-D, static.
    #[serde(default)]
    pub room: Option<String>,
    /// A plan file (`plans/`) whose nodes and paths are drawn in 3-D, static.
    #[serde(default)]
    pub plan: Option<String>,
    /// The treatment's gate on the tracker's error, mm: drawn as a line on the error plot.
    #[serde(default)]
    pub gate_mm: Option<f64>,
    /// Where the odometry frame starts in the map (x, y, yaw), to draw the odometry trail there.
    #[serde(default)]
    pub odom_start: [f64; 3],
    /// Laser pose in the base frame, to draw scans in the map frame.
    #[serde(default = "default_laser")]
    pub laser_pose: [f64; 3],
    /// Send the default blueprint (3-D arm, 2-D map, plots, log).
    #[serde(default = "default_true")]
    pub blueprint: bool,
    /// `save`: end each `.rrd` with Rerun's footer (a manifest of every chunk: random access in
    /// the viewer, and `rerun rrd verify` requires it). The SDK keeps that manifest in memory
    /// until the file closes (rerun issue #12623), which is why a long run is cut into parts.
    #[serde(default = "default_true")]
    pub rrd_footer: bool,
    /// `save`: start a new part of the recording every this many minutes of wall time
    /// (`FILE.rrd`, then `FILE.part2.rrd`, …; the same recording, which the viewer merges when
    /// the parts are opened together), so the footer's manifest held in memory stays bounded.
    /// 0: one file.
    #[serde(default = "default_part_minutes")]
    pub part_minutes: f64,
    /// `save`: how often the SDK cuts its buffered rows into chunks, s of wall time. Fewer,
    /// larger chunks compress better and cost less to write; a file has no live viewer to wait.
    #[serde(default = "default_save_flush_s")]
    pub save_flush_s: f64,
}

fn default_part_minutes() -> f64 {
    2.0
}
fn default_save_flush_s() -> f64 {
    5.0
}

fn default_laser() -> [f64; 3] {
    [-0.032, 0.0, 0.0]
}
fn default_true() -> bool {
    true
}

fn default_sink() -> Sink {
    Sink::Save("beamflow.rrd".into())
}
fn default_sad() -> f64 {
    0.8
}
fn default_draw_hz() -> f64 {
    50.0
}
fn default_trail() -> usize {
    200
}

impl Params {
    /// Parses and range-checks.
    pub fn parse(value: &serde_json::Value) -> Result<Self, ParamError> {
        let p: Params = parse_params(value)?;
        if !(p.draw_hz > 0.0 && p.draw_hz.is_finite()) {
            return Err(ParamError::at("draw_hz", "must be > 0"));
        }
        if !(p.part_minutes >= 0.0 && p.part_minutes.is_finite()) {
            return Err(ParamError::at("part_minutes", "must be ≥ 0"));
        }
        if !(p.save_flush_s > 0.0 && p.save_flush_s <= 60.0) {
            return Err(ParamError::at("save_flush_s", "must be in (0, 60]"));
        }
        if !(p.sad_m >= 0.0 && p.sad_m.is_finite()) {
            return Err(ParamError::at("sad_m", "must be ≥ 0"));
        }
        Ok(p)
    }
}
