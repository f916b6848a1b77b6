//! `rerun-mirror`: every stream of the dataflow's namespace, logged to Rerun.
//!
//! It subscribes to `<ns>/**` and `<ns>/@beamflow/**` (Zenoh's `**` does not match the `@`
//! admin chunk), reads each sample's schema from its encoding and logs it on the `sim_time`
//! timeline (its header's stamp) and the `wall_time` one:
//! - `JointState`: per-joint series of position, velocity and torque under
//!   `/<node>/<port>/<quantity>/<joint>` (one plot per quantity and unit), and, with an arm
//!   `model`, the torque as a fraction of its limit (`…/torque_fraction/<joint>`), the beam
//!   point per axis in mm (`…/beam_point_mm/{x,y,z}`), and the arm in 3-D: the links as
//!   capsules between successive joint origins, the tool frame, and the beam from the linac
//!   `sad_m` past the tool;
//! - `JointSetpoint`, `JointEffort`: per-joint series (and the effort's fraction of its limit);
//!   `Target`: a point, its trail and its position per axis in mm (`…/mm/{x,y,z}`);
//!   `TrackingStatus`: error series (with the treatment's `gate_mm` as a line), condition
//!   number, and a text line on each status change;
//! - `Aim`: a text line for each new request of the treatment (it is re-sent every 100 ms);
//! - `BeamState`: the beam as a line from its source (red on, grey off), MU series, a text line
//!   each time it goes on or off; with `room` and `plan`, the room's obstacles and the plan's
//!   nodes and paths, static;
//! - `SafetyState`: a text line each time the arm's safe state changes.
//! - `PoseGraph` (a grid-mapper with `loop_closure`): in the map view, the graph's nodes on
//!   their chain, each loop closure a line (green, red when switched off), and the counts;
//! - `Proximity`: the clearance overall and per group in mm, the interlock, and a text line
//!   (with the closest pair) each time the interlock rises or falls;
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
use std::time::Duration;

use beamflow_messages::{
    Aim, BeamState, DoseGrid, Imaging, JointEffort, JointSetpoint, JointState, LaserScan, Message,
    NodeStats, OccupancyGrid, Odometry, Pose2D, PoseGraph, Proximity, SafetyState, Target,
    TrackingStatus, Twist, decode,
};
use beamflow_robots::arm::ArmModel;
use beamflow_robots::base::Pose2;

mod blueprint;
mod dose;
mod draw;
mod map;
mod node;
mod params;
mod scene;
mod sinks;
mod treatment;

pub use blueprint::{Views, default_blueprint};
pub use node::SPEC;
pub use params::{Params, Sink, WebSink};
pub use scene::Scene;
pub use sinks::file_sink;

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

/// Known cells of a map nearer an edge of its image than this are given this margin, cells.
pub const MAP_MARGIN_CELLS: usize = 20;

/// The part of a grid an image shows: its first column and row (grid rows, south first) and
/// its size, cells.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Crop {
    /// First column.
    pub col: usize,
    /// First row (the southmost).
    pub row: usize,
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
}

/// Logs samples to a recording stream.
pub struct Mirror {
    rec: rerun::RecordingStream,
    namespace: String,
    model: Option<ArmModel>,
    sad_m: f64,
    gate_mm: Option<f64>,
    draw_period_ns: u64,
    trail_points: usize,
    last_drawn: BTreeMap<String, u64>,
    /// The newest sample of each key that decimation left undrawn: (encoding, payload).
    undrawn: BTreeMap<String, (String, Vec<u8>)>,
    trails: BTreeMap<String, VecDeque<[f32; 3]>>,
    last_status: BTreeMap<String, String>,
    /// Proximity keys whose closest pair is drawn now.
    near_drawn: std::collections::BTreeSet<String>,
    trails2d: BTreeMap<String, VecDeque<[f32; 2]>>,
    /// The newest base pose in the map (the mapper's, else the truth), for drawing scans.
    base_pose: Option<(bool, Pose2)>,
    odom_start: Pose2,
    laser_pose: Pose2,
    /// Size of the last map drawn (width, height, cells known), and the part of it the image
    /// shows.
    pub last_map: Option<(u32, u32, usize, Crop)>,
    /// Counts per key.
    pub counts: BTreeMap<String, Counts>,
    started: std::time::Instant,
    /// The `wall_time` of the next samples when they are not live (a recording converted
    /// after the run: its receive times), else the time since the mirror started.
    wall: Option<Duration>,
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
            gate_mm: p.gate_mm,
            draw_period_ns: (1e9 / p.draw_hz) as u64,
            trail_points: p.trail_points,
            last_drawn: BTreeMap::new(),
            undrawn: BTreeMap::new(),
            trails: BTreeMap::new(),
            last_status: BTreeMap::new(),
            near_drawn: Default::default(),
            trails2d: BTreeMap::new(),
            base_pose: None,
            odom_start: Pose2::from_array(p.odom_start),
            laser_pose: Pose2::from_array(p.laser_pose),
            last_map: None,
            counts: BTreeMap::new(),
            started: std::time::Instant::now(),
            wall: None,
        }
    }

    /// Sets the `wall_time` the next samples are logged at (a recording's receive times,
    /// relative to its first), instead of the time since the mirror started.
    pub fn set_wall_time(&mut self, t: Duration) {
        self.wall = Some(t);
    }

    fn wall(&self) -> Duration {
        self.wall.unwrap_or_else(|| self.started.elapsed())
    }

    /// The recording stream (to flush it, or to change its sink).
    pub fn stream(&self) -> &rerun::RecordingStream {
        &self.rec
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
        self.rec.set_time("wall_time", self.wall());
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
                Ok(m) => {
                    let drawn =
                        self.series(key, &entity, m.header.stamp_ns, &[("effort", &m.effort)])?;
                    if drawn {
                        self.torque_fraction(&entity, &m.effort)?;
                    }
                    drawn
                }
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
            s if s == Proximity::SCHEMA => match decode::<Proximity>(encoding, payload) {
                Ok(m) => self.proximity(key, &entity, &m)?,
                Err(e) => {
                    return self.undecodable(key, &entity, schema, payload.len(), &e.to_string());
                }
            },
            s if s == SafetyState::SCHEMA => match decode::<SafetyState>(encoding, payload) {
                Ok(m) => self.safety(key, &entity, &m)?,
                Err(e) => {
                    return self.undecodable(key, &entity, schema, payload.len(), &e.to_string());
                }
            },
            s if s == Aim::SCHEMA => match decode::<Aim>(encoding, payload) {
                Ok(m) => self.aim(key, &entity, &m)?,
                Err(e) => {
                    return self.undecodable(key, &entity, schema, payload.len(), &e.to_string());
                }
            },
            s if s == BeamState::SCHEMA => match decode::<BeamState>(encoding, payload) {
                Ok(m) => self.beam_state(key, &entity, &m)?,
                Err(e) => {
                    return self.undecodable(key, &entity, schema, payload.len(), &e.to_string());
                }
            },
            s if s == DoseGrid::SCHEMA => match decode::<DoseGrid>(encoding, payload) {
                Ok(m) => self.dose_grid(&entity, &m)?,
                Err(e) => {
                    return self.undecodable(key, &entity, schema, payload.len(), &e.to_string());
                }
            },
            s if s == Imaging::SCHEMA => match decode::<Imaging>(encoding, payload) {
                Ok(m) => self.imaging(&entity, &m)?,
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
            s if s == PoseGraph::SCHEMA => match decode::<PoseGraph>(encoding, payload) {
                Ok(m) => self.pose_graph(&entity, &m)?,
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
                self.rec.set_time("wall_time", self.wall());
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
        self.rec.set_time("wall_time", self.wall());
        self.text(
            entity,
            format!("{key}: a {len}-byte sample that does not decode as {schema}: {why}"),
            "WARN",
        )?;
        Ok(false)
    }
}

#[cfg(test)]
mod tests;
