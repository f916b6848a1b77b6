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
//! Modes: `save` (a `.rrd` file, relative to the dataflow folder), `connect` (a running viewer's
//! gRPC address), `spawn` (start `rerun` from PATH).

use std::collections::{BTreeMap, VecDeque};
use std::time::Duration;

use beamflow_kit::{KindSpec, Node, ParamError, parse_params};
use beamflow_messages::{
    JointEffort, JointSetpoint, JointState, Message, NodeStats, Target, TrackingStatus, decode,
};
use beamflow_robots::arm::{ArmModel, forward, load_model};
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
    trails: BTreeMap<String, VecDeque<[f32; 3]>>,
    last_status: BTreeMap<String, String>,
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
            trails: BTreeMap::new(),
            last_status: BTreeMap::new(),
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
        let entity = self.entity(key);
        self.counts.entry(key.to_owned()).or_default().received += 1;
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
        if drawn {
            self.counts.entry(key.to_owned()).or_default().drawn += 1;
        }
        Ok(())
    }

    fn undecodable(
        &mut self,
        key: &str,
        entity: &str,
        schema: &str,
        len: usize,
        why: &str,
    ) -> anyhow::Result<()> {
        self.counts.entry(key.to_owned()).or_default().undecodable += 1;
        self.rec.set_time("wall_time", self.started.elapsed());
        self.text(
            entity,
            format!("{key}: a {len}-byte sample that does not decode as {schema}: {why}"),
            "WARN",
        )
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
        let trail = self
            .trails
            .entry(format!("{entity}/arm/beam_point"))
            .or_default();
        let bp = t + z * self.sad_m;
        trail.push_back([bp.x as f32, bp.y as f32, bp.z as f32]);
        while trail.len() > self.trail_points {
            trail.pop_front();
        }
        let trail: Vec<[f32; 3]> = trail.iter().copied().collect();
        self.rec.log(
            format!("{entity}/arm/beam_path"),
            &rerun::LineStrips3D::new([trail]).with_colors([rerun::Color::from_rgb(120, 200, 255)]),
        )?;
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
        let trail: Vec<[f32; 3]> = trail.iter().copied().collect();
        self.rec.log(
            format!("{entity}/trail"),
            &rerun::LineStrips3D::new([trail]),
        )?;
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

async fn run_node(node: Node) -> anyhow::Result<()> {
    let p = Params::parse(&node.env().params).map_err(|e| anyhow::anyhow!("{e}"))?;
    let model = match &p.model {
        Some(m) => {
            Some(load_model(&node.env().resolve_path(m)).map_err(|e| anyhow::anyhow!("{e}"))?)
        }
        None => None,
    };
    let builder = rerun::RecordingStreamBuilder::new("beamflow");
    let (rec, where_) = match &p.sink {
        Sink::Save(path) => {
            let path = node.env().resolve_path(path);
            if let Some(dir) = path.parent() {
                std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
            }
            (builder.save(&path)?, format!("saved to {} (open it with `rerun {}`)", path.display(), path.display()))
        }
        Sink::Connect(url) => (builder.connect_grpc_opts(url.clone())?, format!("streamed to {url}")),
        Sink::Spawn => (
            builder.spawn().map_err(|e| anyhow::anyhow!("spawning the `rerun` viewer (install it with `pip install rerun-sdk==0.36.3`): {e}"))?,
            "streamed to a spawned viewer".to_owned(),
        ),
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
    let mut mirror = Mirror::new(rec, &ns, model, &p);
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
    }
    // What is still queued is mirrored too.
    for sub in [&data, &admin] {
        while let Ok(Some(sample)) = sub.try_recv() {
            let key = sample.key_expr().as_str().to_owned();
            mirror.sample(
                &key,
                &sample.encoding().to_string(),
                &sample.payload().to_bytes(),
            )?;
        }
    }
    mirror.rec.flush_blocking()?;
    let summary = serde_json::json!({ "node": node.id(), "sink": where_, "keys": mirror.counts });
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
