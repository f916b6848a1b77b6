//! `rerun-mirror`: every stream of the dataflow's namespace, logged to Rerun.
//!
//! It subscribes to `<ns>/**` and `<ns>/@beamflow/**` (Zenoh's `**` does not match the `@`
//! admin chunk), reads each sample's schema from its encoding and logs it on the `sim_time`
//! timeline (its header's stamp) and the `wall_time` one:
//! - `JointState`: per-joint series of position, velocity and torque under
//!   `/<node>/<port>/joints/<joint>/…`, and, with an arm `model`, the arm in 3-D: the links as
//!   capsules between successive joint origins, the tool frame, and the beam from the linac
//!   `sad_m` past the tool;
//! - `JointSetpoint`, `JointEffort`: per-joint series; `Target`: a point and its trail;
//!   `TrackingStatus`: error series, condition number, and a text line on each status change;
//! - `NodeStats`: per-port received / published / rejected series;
//! - anything else (another schema, or a sample that does not decode): a text line with the
//!   key, the schema and the size, so nothing published is invisible.
//!
//! High-rate streams are drawn at most `draw_hz` per key in simulated time; every sample is
//! still counted, and the counts (received, drawn) go to the summary the node prints and writes
//! at exit.
//!
//! Modes: `save` (a `.rrd` file, relative to the dataflow folder, in parts on long runs so the
//! SDK's per-file chunk manifest stays bounded), `connect` (a running viewer's gRPC address),
//! `spawn` (start `rerun` from PATH), `web` (serve the web viewer and a gRPC stream from this
//! process, and print the URL).

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::time::Duration;

use beamflow_kit::{KindSpec, Node, ParamError, parse_params};
use beamflow_messages::{
    JointEffort, JointSetpoint, JointState, LaserScan, Message, NodeStats, OccupancyGrid, Odometry,
    Pose2D, Target, TrackingStatus, Twist, decode,
};
use beamflow_robots::arm::{ArmModel, forward, load_model};
use beamflow_robots::base::Pose2;
use beamflow_robots::world::World;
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

/// The default layout: the arm in 3-D and the map in 2-D on the left, the joint and tracking
/// plots and the text log on the right.
pub fn default_blueprint() -> rerun::blueprint::Blueprint {
    use rerun::blueprint::components::PanelState;
    use rerun::blueprint::{
        Blueprint, BlueprintPanel, Horizontal, SelectionPanel, Spatial2DView, Spatial3DView,
        TextLogView, TimePanel, TimeSeriesView, Vertical,
    };
    Blueprint::new(Horizontal::new([
        Vertical::new([
            Spatial3DView::new("arm")
                .with_origin("/")
                .with_contents(["+ /plant/**", "+ /target/**", "- /plant/state/joints/**"])
                .into(),
            Spatial2DView::new("map")
                .with_origin("/")
                .with_contents([
                    "+ /mapper/map/**",
                    "+ /world/**",
                    "+ /base/truth/**",
                    "+ /base/odom/**",
                    "+ /mapper/pose/**",
                    "+ /lidar/scan/**",
                ])
                .into(),
        ])
        .into(),
        Vertical::new([
            TimeSeriesView::new("joints")
                .with_origin("/plant/state/joints")
                .into(),
            TimeSeriesView::new("tracking")
                .with_origin("/tracker/status")
                .into(),
            TextLogView::new("log").into(),
        ])
        .into(),
    ]))
    // The views get the room; the panels are a click away. The time axis is simulated time.
    .with_blueprint_panel(BlueprintPanel::new().with_state(PanelState::Collapsed))
    .with_selection_panel(SelectionPanel::new().with_state(PanelState::Collapsed))
    .with_time_panel(TimePanel::new().with_timeline("sim_time"))
}

/// A map-frame point in the 2-D view (y down there, so y is negated: north up).
fn p2(x: f64, y: f64) -> [f32; 2] {
    [x as f32, -y as f32]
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

/// The kind's declaration.
pub static SPEC: KindSpec = KindSpec {
    kind: "rerun-mirror",
    summary: "logs every stream of the namespace to Rerun (save, connect or spawn)",
    inputs: &[],
    outputs: &[],
    clock: None,
    recorder: true,
    terminal: false,
    check_params,
    run,
};

beamflow_kit::kind_entry_points!(Params, run_node);

/// Per-key counts.
#[derive(Debug, Default, Clone, Copy, serde::Serialize)]
pub struct Counts {
    /// Samples received.
    pub received: u64,
    /// Samples drawn (logged) after decimation.
    pub drawn: u64,
    /// Samples that did not decode as their schema.
    pub undecodable: u64,
}

/// Logs samples to a recording stream.
pub struct Mirror {
    rec: rerun::RecordingStream,
    namespace: String,
    model: Option<ArmModel>,
    sad_m: f64,
    draw_period_ns: u64,
    trail_points: usize,
    last_drawn: BTreeMap<String, u64>,
    /// The newest sample of each key that decimation left undrawn: (encoding, payload).
    undrawn: BTreeMap<String, (String, Vec<u8>)>,
    trails: BTreeMap<String, VecDeque<[f32; 3]>>,
    last_status: BTreeMap<String, String>,
    trails2d: BTreeMap<String, VecDeque<[f32; 2]>>,
    /// The newest base pose in the map (the mapper's, else the truth), for drawing scans.
    base_pose: Option<(bool, Pose2)>,
    odom_start: Pose2,
    laser_pose: Pose2,
    /// Size of the last map drawn (width, height, cells known).
    pub last_map: Option<(u32, u32, usize)>,
    /// Counts per key.
    pub counts: BTreeMap<String, Counts>,
    started: std::time::Instant,
}

impl Mirror {
    /// A mirror of `namespace` logging to `rec`.
    pub fn new(
        rec: rerun::RecordingStream,
        namespace: &str,
        model: Option<ArmModel>,
        p: &Params,
    ) -> Self {
        Self {
            rec,
            namespace: namespace.to_owned(),
            model,
            sad_m: p.sad_m,
            draw_period_ns: (1e9 / p.draw_hz) as u64,
            trail_points: p.trail_points,
            last_drawn: BTreeMap::new(),
            undrawn: BTreeMap::new(),
            trails: BTreeMap::new(),
            last_status: BTreeMap::new(),
            trails2d: BTreeMap::new(),
            base_pose: None,
            odom_start: Pose2::from_array(p.odom_start),
            laser_pose: Pose2::from_array(p.laser_pose),
            last_map: None,
            counts: BTreeMap::new(),
            started: std::time::Instant::now(),
        }
    }

    /// The entity path of a key: the key without the namespace (`demo/plant/state` →
    /// `plant/state`, `demo/@beamflow/pid/stats` → `stats/pid`).
    pub fn entity(&self, key: &str) -> String {
        let rest = key
            .strip_prefix(&self.namespace)
            .and_then(|r| r.strip_prefix('/'))
            .unwrap_or(key);
        match rest.strip_prefix("@beamflow/") {
            Some(admin) => {
                let mut parts = admin.splitn(2, '/');
                let node = parts.next().unwrap_or("");
                let what = parts.next().unwrap_or("");
                format!("{what}/{node}")
            }
            None => rest.to_owned(),
        }
    }

    fn due(&mut self, key: &str, stamp_ns: u64) -> bool {
        match self.last_drawn.get(key) {
            Some(&last) if stamp_ns < last + self.draw_period_ns && stamp_ns >= last => false,
            _ => {
                self.last_drawn.insert(key.to_owned(), stamp_ns);
                true
            }
        }
    }

    fn set_time(&self, stamp_ns: u64) {
        self.rec
            .set_time("sim_time", Duration::from_nanos(stamp_ns));
        self.rec.set_time("wall_time", self.started.elapsed());
    }

    fn scalar(&self, path: &str, v: f64) -> anyhow::Result<()> {
        if v.is_finite() {
            self.rec.log(path, &rerun::Scalars::new([v]))?;
        }
        Ok(())
    }

    fn text(&self, path: &str, text: String, level: &str) -> anyhow::Result<()> {
        self.rec
            .log(path, &rerun::TextLog::new(text).with_level(level))?;
        Ok(())
    }

    fn joint_names(&self, n: usize) -> Vec<String> {
        match &self.model {
            Some(m) if m.dof() == n => m.joints.iter().map(|j| j.name.clone()).collect(),
            _ => (0..n).map(|i| format!("j{i}")).collect(),
        }
    }

    /// Mirrors one sample. Returns an error only when the recording stream fails.
    pub fn sample(&mut self, key: &str, encoding: &str, payload: &[u8]) -> anyhow::Result<()> {
        let bad_before = {
            let c = self.counts.entry(key.to_owned()).or_default();
            c.received += 1;
            c.undecodable
        };
        if self.draw(key, encoding, payload)? {
            self.counts.entry(key.to_owned()).or_default().drawn += 1;
            self.undrawn.remove(key);
        } else if self.last_drawn.contains_key(key)
            && self
                .counts
                .get(key)
                .is_some_and(|c| c.undecodable == bad_before)
        {
            // Decimated away: kept (the newest only) so that the end of the run is drawn.
            let (enc, buf) = self.undrawn.entry(key.to_owned()).or_default();
            enc.clear();
            enc.push_str(encoding);
            buf.clear();
            buf.extend_from_slice(payload);
        }
        Ok(())
    }

    /// Draws the newest sample of each decimated key that was not drawn, so a recording ends on
    /// the last state published (called once the streams have stopped).
    pub fn draw_last(&mut self) -> anyhow::Result<()> {
        for (key, (encoding, payload)) in std::mem::take(&mut self.undrawn) {
            self.last_drawn.remove(&key);
            if self.draw(&key, &encoding, &payload)? {
                self.counts.entry(key).or_default().drawn += 1;
            }
        }
        Ok(())
    }

    /// Logs one sample; `true` when something was drawn, `false` when decimated away or
    /// undecodable.
    fn draw(&mut self, key: &str, encoding: &str, payload: &[u8]) -> anyhow::Result<bool> {
        let entity = self.entity(key);
        let schema = encoding.split_once(';').map(|(_, s)| s).unwrap_or("");
        let drawn = match schema {
            s if s == JointState::SCHEMA => match decode::<JointState>(encoding, payload) {
                Ok(m) => self.joint_state(key, &entity, &m)?,
                Err(e) => {
                    return self.undecodable(key, &entity, schema, payload.len(), &e.to_string());
                }
            },
            s if s == JointSetpoint::SCHEMA => match decode::<JointSetpoint>(encoding, payload) {
                Ok(m) => self.series(
                    key,
                    &entity,
                    m.header.stamp_ns,
                    &[("position", &m.position), ("velocity", &m.velocity)],
                )?,
                Err(e) => {
                    return self.undecodable(key, &entity, schema, payload.len(), &e.to_string());
                }
            },
            s if s == JointEffort::SCHEMA => match decode::<JointEffort>(encoding, payload) {
                Ok(m) => self.series(key, &entity, m.header.stamp_ns, &[("effort", &m.effort)])?,
                Err(e) => {
                    return self.undecodable(key, &entity, schema, payload.len(), &e.to_string());
                }
            },
            s if s == Target::SCHEMA => match decode::<Target>(encoding, payload) {
                Ok(m) => self.target(&entity, &m)?,
                Err(e) => {
                    return self.undecodable(key, &entity, schema, payload.len(), &e.to_string());
                }
            },
            s if s == TrackingStatus::SCHEMA => match decode::<TrackingStatus>(encoding, payload) {
                Ok(m) => self.status(key, &entity, &m)?,
                Err(e) => {
                    return self.undecodable(key, &entity, schema, payload.len(), &e.to_string());
                }
            },
            s if s == OccupancyGrid::SCHEMA => match decode::<OccupancyGrid>(encoding, payload) {
                Ok(m) => self.grid(&entity, &m)?,
                Err(e) => {
                    return self.undecodable(key, &entity, schema, payload.len(), &e.to_string());
                }
            },
            s if s == Pose2D::SCHEMA => match decode::<Pose2D>(encoding, payload) {
                Ok(m) => {
                    let p = Pose2::new(m.x, m.y, m.theta);
                    // The mapper's estimate wins over the truth for placing scans.
                    let estimate = !key.ends_with("/truth");
                    if estimate || !self.base_pose.is_some_and(|(e, _)| e) {
                        self.base_pose = Some((estimate, p));
                    }
                    self.pose2d(key, &entity, m.header.stamp_ns, &p)?
                }
                Err(e) => {
                    return self.undecodable(key, &entity, schema, payload.len(), &e.to_string());
                }
            },
            s if s == Odometry::SCHEMA => match decode::<Odometry>(encoding, payload) {
                Ok(m) => {
                    let p = self.odom_start.compose(&Pose2::new(m.x, m.y, m.theta));
                    let drawn = self.pose2d(key, &entity, m.header.stamp_ns, &p)?;
                    if drawn {
                        self.scalar(&format!("{entity}/v"), m.v)?;
                        self.scalar(&format!("{entity}/omega"), m.omega)?;
                    }
                    drawn
                }
                Err(e) => {
                    return self.undecodable(key, &entity, schema, payload.len(), &e.to_string());
                }
            },
            s if s == LaserScan::SCHEMA => match decode::<LaserScan>(encoding, payload) {
                Ok(m) => self.scan(&entity, &m)?,
                Err(e) => {
                    return self.undecodable(key, &entity, schema, payload.len(), &e.to_string());
                }
            },
            s if s == Twist::SCHEMA => match decode::<Twist>(encoding, payload) {
                Ok(m) => {
                    if self.due(key, m.header.stamp_ns) {
                        self.set_time(m.header.stamp_ns);
                        self.scalar(&format!("{entity}/linear"), m.linear[0])?;
                        self.scalar(&format!("{entity}/angular"), m.angular[2])?;
                        true
                    } else {
                        false
                    }
                }
                Err(e) => {
                    return self.undecodable(key, &entity, schema, payload.len(), &e.to_string());
                }
            },
            s if s == NodeStats::SCHEMA => match decode::<NodeStats>(encoding, payload) {
                Ok(m) => self.stats(&entity, &m)?,
                Err(e) => {
                    return self.undecodable(key, &entity, schema, payload.len(), &e.to_string());
                }
            },
            _ => {
                // A schema this mirror does not know: still visible, as a line of text.
                self.rec.set_time("wall_time", self.started.elapsed());
                self.text(
                    &entity,
                    format!("{key}: {} bytes, encoding `{encoding}`", payload.len()),
                    "INFO",
                )?;
                true
            }
        };
        Ok(drawn)
    }

    fn undecodable(
        &mut self,
        key: &str,
        entity: &str,
        schema: &str,
        len: usize,
        why: &str,
    ) -> anyhow::Result<bool> {
        self.counts.entry(key.to_owned()).or_default().undecodable += 1;
        self.rec.set_time("wall_time", self.started.elapsed());
        self.text(
            entity,
            format!("{key}: a {len}-byte sample that does not decode as {schema}: {why}"),
            "WARN",
        )?;
        Ok(false)
    }

    fn joint_state(&mut self, key: &str, entity: &str, m: &JointState) -> anyhow::Result<bool> {
        if m.position.is_empty() {
            // A time-only clock.
            if !self.due(key, m.header.stamp_ns) {
                return Ok(false);
            }
            self.set_time(m.header.stamp_ns);
            self.scalar(&format!("{entity}/sim_time_s"), m.header.stamp_s())?;
            return Ok(true);
        }
        if !self.series(
            key,
            entity,
            m.header.stamp_ns,
            &[
                ("position", &m.position),
                ("velocity", &m.velocity),
                ("torque", &m.effort),
            ],
        )? {
            return Ok(false);
        }
        let Some(model) = &self.model else {
            return Ok(true);
        };
        let Some(q) = model.jvec(&m.position) else {
            return Ok(true);
        };
        let frames = forward(model, &q);
        let mut points: Vec<[f32; 3]> = Vec::with_capacity(model.dof() + 2);
        points.push([0.0, 0.0, 0.0]);
        for i in 0..model.dof() {
            let p = frames.world_from_joint[i].translation;
            points.push([p.x as f32, p.y as f32, p.z as f32]);
        }
        let tool = frames.world_from_tool;
        let t = tool.translation;
        points.push([t.x as f32, t.y as f32, t.z as f32]);
        let starts: Vec<[f32; 3]> = points[..points.len() - 1].to_vec();
        let ends: Vec<[f32; 3]> = points[1..].to_vec();
        self.rec.log(
            format!("{entity}/arm/links"),
            &rerun::Capsules3D::from_endpoints_and_radii(starts, ends, [0.03f32])
                .with_colors([rerun::Color::from_rgb(255, 140, 0)]),
        )?;
        self.rec.log(
            format!("{entity}/arm/joints"),
            &rerun::Points3D::new(points[1..points.len() - 1].to_vec()).with_radii([0.04f32]),
        )?;
        let r = tool.rotation;
        let mat = [
            [r[(0, 0)] as f32, r[(1, 0)] as f32, r[(2, 0)] as f32],
            [r[(0, 1)] as f32, r[(1, 1)] as f32, r[(2, 1)] as f32],
            [r[(0, 2)] as f32, r[(1, 2)] as f32, r[(2, 2)] as f32],
        ];
        self.rec.log(
            format!("{entity}/arm/tool"),
            &rerun::Transform3D::from_translation_mat3x3([t.x as f32, t.y as f32, t.z as f32], mat),
        )?;
        let z = r.column(2);
        let beam_end = t + z * (self.sad_m * 1.25);
        self.rec.log(
            format!("{entity}/arm/beam"),
            &rerun::LineStrips3D::new([[
                [t.x as f32, t.y as f32, t.z as f32],
                [beam_end.x as f32, beam_end.y as f32, beam_end.z as f32],
            ]])
            .with_colors([rerun::Color::from_rgb(255, 40, 40)]),
        )?;
        // The traced paths: the beam's point at the source-to-target distance, and the tool's
        // origin (the linac's source).
        let bp = t + z * self.sad_m;
        for (path, p, color) in [
            (
                "beam_path",
                [bp.x, bp.y, bp.z],
                rerun::Color::from_rgb(120, 200, 255),
            ),
            (
                "tool_path",
                [t.x, t.y, t.z],
                rerun::Color::from_rgb(255, 220, 120),
            ),
        ] {
            let trail = self
                .trails
                .entry(format!("{entity}/arm/{path}"))
                .or_default();
            trail.push_back(p.map(|c| c as f32));
            while trail.len() > self.trail_points {
                trail.pop_front();
            }
            let trail: Vec<[f32; 3]> = trail.iter().copied().collect();
            self.rec.log(
                format!("{entity}/arm/{path}"),
                &rerun::LineStrips3D::new([trail]).with_colors([color]),
            )?;
        }
        Ok(true)
    }

    /// Per-joint series, decimated per key; `true` when drawn.
    fn series(
        &mut self,
        key: &str,
        entity: &str,
        stamp_ns: u64,
        fields: &[(&str, &Vec<f64>)],
    ) -> anyhow::Result<bool> {
        if !self.due(key, stamp_ns) {
            return Ok(false);
        }
        self.set_time(stamp_ns);
        let n = fields.iter().map(|(_, v)| v.len()).max().unwrap_or(0);
        let names = self.joint_names(n);
        for (field, values) in fields {
            for (name, v) in names.iter().zip(values.iter()) {
                self.scalar(&format!("{entity}/joints/{name}/{field}"), *v)?;
            }
        }
        Ok(true)
    }

    fn target(&mut self, entity: &str, m: &Target) -> anyhow::Result<bool> {
        self.set_time(m.header.stamp_ns);
        let p = [
            m.position[0] as f32,
            m.position[1] as f32,
            m.position[2] as f32,
        ];
        self.rec.log(
            format!("{entity}/point"),
            &rerun::Points3D::new([p]).with_radii([0.01f32]),
        )?;
        let trail = self.trails.entry(entity.to_owned()).or_default();
        trail.push_back(p);
        while trail.len() > self.trail_points {
            trail.pop_front();
        }
        // Every sample is a point; the whole trail is re-logged at most `draw_hz`.
        let trail_key = format!("{entity}/trail");
        if self.due(&trail_key, m.header.stamp_ns) {
            let trail: Vec<[f32; 3]> = self.trails[entity].iter().copied().collect();
            self.rec
                .log(trail_key, &rerun::LineStrips3D::new([trail]))?;
        }
        Ok(true)
    }

    fn status(&mut self, key: &str, entity: &str, m: &TrackingStatus) -> anyhow::Result<bool> {
        let code = format!("{:?}", m.status).to_lowercase();
        let changed = self.last_status.get(key) != Some(&code);
        if changed {
            self.set_time(m.header.stamp_ns);
            self.text(&format!("{entity}/log"), format!("status: {code}"), "INFO")?;
            self.last_status.insert(key.to_owned(), code);
        }
        if !self.due(key, m.header.stamp_ns) {
            return Ok(changed);
        }
        self.set_time(m.header.stamp_ns);
        self.scalar(&format!("{entity}/error_mm"), m.error_m * 1e3)?;
        if let Some(e) = m.error_to_truth_m {
            self.scalar(&format!("{entity}/error_to_truth_mm"), e * 1e3)?;
        }
        self.scalar(&format!("{entity}/condition_number"), m.condition_number)?;
        self.scalar(&format!("{entity}/beam_on"), f64::from(u8::from(m.beam_on)))?;
        Ok(true)
    }

    /// The walls and pillars of a world, once, static.
    pub fn world(&self, world: &World) -> anyhow::Result<()> {
        let mut strips: Vec<Vec<[f32; 2]>> = world
            .walls
            .iter()
            .map(|w| vec![p2(w.a[0], w.a[1]), p2(w.b[0], w.b[1])])
            .collect();
        for p in &world.pillars {
            strips.push(
                (0..=24)
                    .map(|k| {
                        let a = k as f64 * std::f64::consts::TAU / 24.0;
                        p2(p.c[0] + p.r * a.cos(), p.c[1] + p.r * a.sin())
                    })
                    .collect(),
            );
        }
        self.rec.log_static(
            "world/walls",
            &rerun::LineStrips2D::new(strips)
                .with_colors([rerun::Color::from_rgb(60, 120, 255)])
                .with_radii([0.02f32])
                .with_draw_order(20.0),
        )?;
        Ok(())
    }

    /// The occupancy grid as an image in the map view, updated in place: map_saver's greys
    /// (unknown 205, free 254, occupied 0, shades between), north up, one pixel per cell.
    fn grid(&mut self, entity: &str, m: &OccupancyGrid) -> anyhow::Result<bool> {
        self.set_time(m.header.stamp_ns);
        let (w, h) = (m.width as usize, m.height as usize);
        let mut img = vec![205u8; w * h];
        let mut known = 0;
        for row in 0..h {
            for col in 0..w {
                let v = m.data[row * w + col] as i8;
                if v >= 0 {
                    known += 1;
                    img[(h - 1 - row) * w + col] = (254.0 - 2.54 * v as f64).round() as u8;
                }
            }
        }
        let res = m.resolution as f32;
        self.rec.log(
            format!("{entity}/image"),
            &[
                &rerun::Image::from_l8(img, [m.width, m.height]).with_draw_order(-10.0)
                    as &dyn rerun::AsComponents,
                &rerun::Transform3D::from_translation([
                    m.origin.x as f32,
                    -(m.origin.y as f32 + h as f32 * res),
                    0.0,
                ])
                .with_scale([res, res, 1.0]),
            ],
        )?;
        self.scalar(&format!("{entity}/known_cells"), known as f64)?;
        self.last_map = Some((m.width, m.height, known));
        Ok(true)
    }

    /// A planar pose: a point, a heading line and a bounded trail.
    fn pose2d(
        &mut self,
        key: &str,
        entity: &str,
        stamp_ns: u64,
        p: &Pose2,
    ) -> anyhow::Result<bool> {
        if !self.due(key, stamp_ns) {
            return Ok(false);
        }
        self.set_time(stamp_ns);
        let color = if key.ends_with("/truth") {
            rerun::Color::from_rgb(40, 200, 40)
        } else if key.ends_with("/odom") {
            rerun::Color::from_rgb(230, 60, 60)
        } else {
            rerun::Color::from_rgb(255, 160, 0)
        };
        self.rec.log(
            format!("{entity}/pose"),
            &rerun::Points2D::new([p2(p.x, p.y)])
                .with_radii([0.105f32])
                .with_colors([color])
                .with_draw_order(30.0),
        )?;
        let nose = p.apply([0.2, 0.0]);
        self.rec.log(
            format!("{entity}/heading"),
            &rerun::LineStrips2D::new([[p2(p.x, p.y), p2(nose[0], nose[1])]])
                .with_colors([color])
                .with_draw_order(31.0),
        )?;
        // The trail grows by a point per 2 cm moved (a base at rest adds nothing), bounded.
        let trail = self.trails2d.entry(entity.to_owned()).or_default();
        let here = p2(p.x, p.y);
        let moved = trail
            .back()
            .is_none_or(|b| (b[0] - here[0]).hypot(b[1] - here[1]) >= 0.02);
        if moved {
            trail.push_back(here);
            while trail.len() > self.trail_points.max(2) * 10 {
                trail.pop_front();
            }
            let pts: Vec<[f32; 2]> = trail.iter().copied().collect();
            self.rec.log(
                format!("{entity}/trail"),
                &rerun::LineStrips2D::new([pts])
                    .with_colors([color])
                    .with_draw_order(25.0),
            )?;
        }
        self.scalar(&format!("{entity}/x"), p.x)?;
        self.scalar(&format!("{entity}/y"), p.y)?;
        self.scalar(&format!("{entity}/theta"), p.theta)?;
        Ok(true)
    }

    /// A scan as points in the map frame, placed with the newest base pose.
    fn scan(&mut self, entity: &str, m: &LaserScan) -> anyhow::Result<bool> {
        self.set_time(m.header.stamp_ns);
        let Some((_, base)) = self.base_pose else {
            self.scalar(
                &format!("{entity}/returns"),
                m.ranges.iter().filter(|r| r.is_finite()).count() as f64,
            )?;
            return Ok(true);
        };
        let laser = base.compose(&self.laser_pose);
        let pts: Vec<[f32; 2]> = m
            .ranges
            .iter()
            .enumerate()
            .filter(|(_, r)| (m.range_min..=m.range_max).contains(&(**r as f64)))
            .map(|(i, &r)| {
                let q = laser.apply({
                    let a = m.angle(i);
                    [r as f64 * a.cos(), r as f64 * a.sin()]
                });
                p2(q[0], q[1])
            })
            .collect();
        let n = pts.len();
        self.rec.log(
            format!("{entity}/points"),
            &rerun::Points2D::new(pts)
                .with_radii([0.025f32])
                .with_colors([rerun::Color::from_rgb(255, 0, 200)])
                .with_draw_order(28.0),
        )?;
        self.scalar(&format!("{entity}/returns"), n as f64)?;
        Ok(true)
    }

    fn stats(&mut self, entity: &str, m: &NodeStats) -> anyhow::Result<bool> {
        self.rec.set_time("wall_time", self.started.elapsed());
        for p in &m.ports {
            let base = format!("{entity}/{}", p.port);
            self.scalar(&format!("{base}/received"), p.received as f64)?;
            self.scalar(&format!("{base}/published"), p.published as f64)?;
            self.scalar(&format!("{base}/rejected"), p.rejected as f64)?;
        }
        Ok(true)
    }
}

/// A `.rrd` file sink.
fn file_sink(path: &Path, footer: bool) -> anyhow::Result<rerun::sink::FileSink> {
    rerun::sink::FileSink::with_options(
        path,
        rerun::sink::FileSinkOptions {
            write_footer: footer,
        },
    )
    .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

/// A recording saved in parts (see [`Params::part_minutes`]).
struct Parts {
    /// The parts written so far, the first first.
    written: Vec<PathBuf>,
    every: Duration,
    since: std::time::Instant,
}

impl Parts {
    fn next_path(&self) -> PathBuf {
        beamflow_kit::recording_part(&self.written[0], self.written.len() + 1)
    }
}

/// A port of `bind` that is free now (the OS's pick), for a server that needs a number.
fn free_port(bind: &str) -> anyhow::Result<u16> {
    let listener = std::net::TcpListener::bind((bind, 0))
        .map_err(|e| anyhow::anyhow!("finding a free port on {bind}: {e}"))?;
    Ok(listener.local_addr()?.port())
}

/// The gRPC server the recording streams to and the web viewer's HTTP server, and the URL that
/// opens the viewer on that stream.
fn serve_web(
    builder: rerun::RecordingStreamBuilder,
    w: &WebSink,
) -> anyhow::Result<(
    rerun::RecordingStream,
    Box<dyn std::any::Any + Send>,
    String,
)> {
    let grpc_port = match w.grpc_port {
        0 => free_port(&w.bind)?,
        p => p,
    };
    let rec = builder
        .serve_grpc_opts(
            &w.bind,
            grpc_port,
            rerun::ServerOptions {
                memory_limit: rerun::MemoryLimit::from_bytes(w.history_mb * 1_000_000),
                ..Default::default()
            },
        )
        .map_err(|e| anyhow::anyhow!("serving gRPC on {}:{grpc_port}: {e}", w.bind))?;
    let host = match w.bind.as_str() {
        "0.0.0.0" | "::" => "127.0.0.1",
        other => other,
    };
    let proxy = format!("rerun+http://{host}:{grpc_port}/proxy");
    let server = rerun::serve_web_viewer(rerun::web_viewer::WebViewerConfig {
        bind_ip: w.bind.clone(),
        web_port: w.web_port.into(),
        connect_to: vec![proxy.clone()],
        open_browser: false,
        ..Default::default()
    })
    .map_err(|e| anyhow::anyhow!("serving the web viewer on {}:{}: {e}", w.bind, w.web_port))?;
    let url = format!("{}/?url={}", server.server_url(), percent_encode(&proxy));
    Ok((rec, Box::new(server), url))
}

/// Percent-encodes everything but ASCII letters and digits (as the viewer's own URLs do).
fn percent_encode(s: &str) -> String {
    s.bytes()
        .map(|b| {
            if b.is_ascii_alphanumeric() {
                (b as char).to_string()
            } else {
                format!("%{b:02X}")
            }
        })
        .collect()
}

async fn run_node(node: Node) -> anyhow::Result<()> {
    let p = Params::parse(&node.env().params).map_err(|e| anyhow::anyhow!("{e}"))?;
    let model = match &p.model {
        Some(m) => {
            Some(load_model(&node.env().resolve_path(m)).map_err(|e| anyhow::anyhow!("{e}"))?)
        }
        None => None,
    };
    let builder = rerun::RecordingStreamBuilder::new("beamflow");
    // The web viewer's HTTP server lives as long as this handle.
    let mut web_server = None;
    let mut parts: Option<Parts> = None;
    let (rec, where_) = match &p.sink {
        Sink::Save(path) => {
            let path = node.env().resolve_path(path);
            if let Some(dir) = path.parent() {
                std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
            }
            let sink = file_sink(&path, p.rrd_footer)?;
            // Parts of an earlier recording at this path are not this one's.
            for n in 2.. {
                if std::fs::remove_file(beamflow_kit::recording_part(&path, n)).is_err() {
                    break;
                }
            }
            if p.part_minutes > 0.0 {
                parts = Some(Parts {
                    written: vec![path.clone()],
                    every: Duration::from_secs_f64(p.part_minutes * 60.0),
                    since: std::time::Instant::now(),
                });
            }
            let batching = rerun::log::ChunkBatcherConfig {
                flush_tick: Duration::from_secs_f64(p.save_flush_s),
                ..rerun::log::ChunkBatcherConfig::DEFAULT
            };
            (builder.batcher_config(batching).set_sinks((sink,))?, format!("saved to {} (open it with `rerun {}`)", path.display(), path.display()))
        }
        Sink::Connect(url) => (builder.connect_grpc_opts(url.clone())?, format!("streamed to {url}")),
        Sink::Spawn => (
            builder.spawn().map_err(|e| anyhow::anyhow!("spawning the `rerun` viewer (install it with `pip install rerun-sdk==0.36.3`): {e}"))?,
            "streamed to a spawned viewer".to_owned(),
        ),
        Sink::Web(w) => {
            let (rec, server, url) = serve_web(builder, w)?;
            web_server = Some(server);
            println!("rerun-mirror: web viewer at {url}");
            (rec, format!("served to the web viewer at {url}"))
        }
    };
    let ns = node.env().namespace.clone();
    let session = node.session().clone();
    let data = session
        .declare_subscriber(format!("{ns}/**"))
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to {ns}/**: {e}"))?;
    let admin = session
        .declare_subscriber(format!("{ns}/@beamflow/**"))
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to {ns}/@beamflow/**: {e}"))?;
    node.announce_ready().await;
    let mut mirror = Mirror::new(rec, &ns, model, &p);
    let world = match &p.world {
        Some(w) => {
            Some(World::load(&node.env().resolve_path(w)).map_err(|e| anyhow::anyhow!("{e}"))?)
        }
        None => None,
    };
    // What every part of a recording starts with: the layout and the static world.
    let preamble = |mirror: &Mirror| -> anyhow::Result<()> {
        if p.blueprint {
            default_blueprint().send(
                &mirror.rec,
                rerun::blueprint::BlueprintActivation::default(),
            )?;
        }
        if let Some(world) = &world {
            mirror.world(world)?;
        }
        Ok(())
    };
    preamble(&mirror)?;
    let stop = node.shutdown().clone();
    loop {
        let sample = tokio::select! {
            s = data.recv_async() => s,
            s = admin.recv_async() => s,
            _ = stop.wait() => break,
        };
        let Ok(sample) = sample else { break };
        let key = sample.key_expr().as_str().to_owned();
        let encoding = sample.encoding().to_string();
        let payload = sample.payload().to_bytes();
        mirror.sample(&key, &encoding, &payload)?;
        if let Some(parts) = parts
            .as_mut()
            .filter(|parts| parts.since.elapsed() >= parts.every)
        {
            // The old part is flushed and closed with its footer; the SDK sends the recording's
            // identity to the new one, which gets the layout and the world again.
            let path = parts.next_path();
            mirror
                .rec
                .set_sink(Box::new(file_sink(&path, p.rrd_footer)?));
            preamble(&mirror)?;
            tracing::info!("rerun-mirror: recording continues in {}", path.display());
            parts.written.push(path);
            parts.since = std::time::Instant::now();
        }
    }
    // What is still queued is mirrored too (a growing backlog would show here).
    let mut queued = 0u64;
    for sub in [&data, &admin] {
        while let Ok(Some(sample)) = sub.try_recv() {
            queued += 1;
            let key = sample.key_expr().as_str().to_owned();
            mirror.sample(
                &key,
                &sample.encoding().to_string(),
                &sample.payload().to_bytes(),
            )?;
        }
    }
    let drained = queued;
    mirror.draw_last()?;
    mirror.rec.flush_blocking()?;
    // A browser on the web viewer keeps what it received; the servers go now.
    drop(web_server);
    // What the mirror cost: CPU time and peak resident memory of this process.
    // SAFETY: getrusage fills the zeroed struct it is given.
    let usage = unsafe {
        let mut u: libc::rusage = std::mem::zeroed();
        libc::getrusage(libc::RUSAGE_SELF, &mut u);
        u
    };
    let cpu_s = usage.ru_utime.tv_sec as f64
        + usage.ru_utime.tv_usec as f64 * 1e-6
        + usage.ru_stime.tv_sec as f64
        + usage.ru_stime.tv_usec as f64 * 1e-6;
    let wall_s = mirror.started.elapsed().as_secs_f64();
    let where_ = match &parts {
        Some(parts) if parts.written.len() > 1 => {
            let files: Vec<String> = parts
                .written
                .iter()
                .map(|f| f.display().to_string())
                .collect();
            format!(
                "saved in {} parts, {} (open them together: `rerun {}`)",
                files.len(),
                files.join(", "),
                files.join(" ")
            )
        }
        _ => where_,
    };
    let summary = serde_json::json!({
        "node": node.id(),
        "sink": where_,
        "keys": mirror.counts,
        "cpu_s": cpu_s,
        "wall_s": wall_s,
        "cpu_fraction": if wall_s > 0.0 { cpu_s / wall_s } else { 0.0 },
        "max_rss_mb": usage.ru_maxrss as f64 / 1024.0,
        "queued_at_stop": drained,
        "last_map": mirror.last_map.map(|(w, h, known)| serde_json::json!({ "width": w, "height": h, "known_cells": known })),
    });
    println!("rerun-mirror: {where_}");
    println!("rerun-mirror summary: {summary}");
    if let Some(path) = &p.summary_path {
        let path = node.env().resolve_path(path);
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
        }
        std::fs::write(&path, serde_json::to_string_pretty(&summary)?)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    }
    Ok(())
}
