//! The message types of the design contract (`shared/design.md`, "The wire contract").

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::codec::{Invalid, Message, finite, finite_all};

/// Common header of every message (ROS `std_msgs/Header`, with simulation time).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Header {
    /// Per-publisher sequence number, monotonic from 0.
    pub seq: u64,
    /// Simulation time since the run started, ns.
    pub stamp_ns: u64,
    /// Frame the data is expressed in (`world`, `map`, `odom`, `base`, `laser`, ...).
    pub frame: String,
}

impl Header {
    /// A header at `stamp_ns` in `frame`; `seq` is stamped by the publisher.
    pub fn new(stamp_ns: u64, frame: impl Into<String>) -> Self {
        Self {
            seq: 0,
            stamp_ns,
            frame: frame.into(),
        }
    }

    /// Stamp as seconds.
    pub fn stamp_s(&self) -> f64 {
        self.stamp_ns as f64 * 1e-9
    }
}

macro_rules! message {
    ($ty:ident, $schema:literal) => {
        impl Message for $ty {
            const TYPE: &'static str = stringify!($ty);
            const SCHEMA: &'static str = $schema;
            fn header(&self) -> &Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }
            fn check(&self) -> Result<(), Invalid> {
                self.check_values()
            }
        }
    };
}

/// Arm joint state (rad, rad/s, N·m), from the plant or the hardware.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct JointState {
    /// Header; frame `world`.
    pub header: Header,
    /// Joint positions, rad.
    pub position: Vec<f64>,
    /// Joint velocities, rad/s.
    pub velocity: Vec<f64>,
    /// Joint torques, N·m: from `arm-plant`, the torque it integrated over the step that ends
    /// at this state (so a controller can tell whether its answer came in time); from a real
    /// arm, its measured torques.
    pub effort: Vec<f64>,
    /// The arm controller's safety state when it is not `ok` (braking, braked): the arm is
    /// not under its controller's command. Absent while `ok`, and from sources that report
    /// none (an older reader skips it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub safety: Option<SafetyCode>,
}
message!(JointState, "beamflow/JointState/v1");

impl JointState {
    fn check_values(&self) -> Result<(), Invalid> {
        finite_all("position", &self.position)?;
        finite_all("velocity", &self.velocity)?;
        finite_all("effort", &self.effort)?;
        same_len("velocity", self.velocity.len(), self.position.len())?;
        same_len("effort", self.effort.len(), self.position.len())
    }
}

/// Joint setpoint from the IK tracker to the joint controller.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct JointSetpoint {
    /// Header.
    pub header: Header,
    /// Desired joint positions, rad.
    pub position: Vec<f64>,
    /// Desired joint velocities (feed-forward), rad/s.
    pub velocity: Vec<f64>,
}
message!(JointSetpoint, "beamflow/JointSetpoint/v1");

impl JointSetpoint {
    fn check_values(&self) -> Result<(), Invalid> {
        finite_all("position", &self.position)?;
        finite_all("velocity", &self.velocity)?;
        same_len("velocity", self.velocity.len(), self.position.len())
    }
}

/// Joint torque command, from the controller to the plant or the hardware.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct JointEffort {
    /// Header.
    pub header: Header,
    /// Joint torques, N·m.
    pub effort: Vec<f64>,
}
message!(JointEffort, "beamflow/JointEffort/v1");

impl JointEffort {
    fn check_values(&self) -> Result<(), Invalid> {
        finite_all("effort", &self.effort)
    }
}

/// A target point (the tumour), true or as observed by imaging.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Target {
    /// Header; frame `world`.
    pub header: Header,
    /// Position, m.
    pub position: [f64; 3],
    /// Velocity, m/s.
    pub velocity: [f64; 3],
    /// When a reader may first use it, ns of simulation time: the acquisition (`header`) plus
    /// the imaging system's processing latency. A simulator sets it and publishes the sample
    /// at acquisition, so that a lockstep reader applies it at a tick fixed by stamps, not by
    /// when it arrived; absent (a real device), the sample is usable on arrival. Older readers
    /// skip it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub available_ns: Option<u64>,
    /// The clock time at which the writer publishes this stream's next sample, ns: a lockstep
    /// reader that has seen a clock state at or after it waits for that sample before going on
    /// (`beamflow_kit::Scheduled`). Absent: the stream keeps no schedule.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub next_ns: Option<u64>,
}
message!(Target, "beamflow/Target/v1");

impl Target {
    fn check_values(&self) -> Result<(), Invalid> {
        finite_all("position", &self.position)?;
        finite_all("velocity", &self.velocity)?;
        if self.available_ns.is_some_and(|a| a < self.header.stamp_ns) {
            return Err(Invalid::new("available_ns", "before the acquisition stamp"));
        }
        Ok(())
    }
}

/// Health of the tracking loop.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum TrackingCode {
    /// On target.
    #[default]
    Tracking,
    /// Slowing down near a singularity.
    Decelerating,
    /// Halted at a singularity.
    Halted,
    /// Limited by a joint bound.
    JointBound,
    /// Target or state is stale: holding still.
    Stale,
    /// Moving to a treatment node (beam off).
    Moving,
    /// Holding for the proximity monitor's interlock, or on the treatment's request.
    Holding,
    /// A code this reader does not know (written by a newer version).
    #[serde(other)]
    Unknown,
}

/// Tracker health and accuracy, published every cycle.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TrackingStatus {
    /// Header.
    pub header: Header,
    /// Beam-to-target error (to the predicted target), m.
    pub error_m: f64,
    /// Error to the true target, m, when the evaluation-only truth is wired.
    #[serde(default)]
    pub error_to_truth_m: Option<f64>,
    /// Status code.
    pub status: TrackingCode,
    /// Condition number of the Jacobian.
    pub condition_number: f64,
    /// Whether the beam may be on.
    pub beam_on: bool,
    /// The treatment's request (`Aim::aim_seq`) the tracker is executing, when it has one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub aim_seq: Option<u64>,
}
message!(TrackingStatus, "beamflow/TrackingStatus/v1");

impl TrackingStatus {
    fn check_values(&self) -> Result<(), Invalid> {
        finite("error_m", self.error_m)?;
        if let Some(e) = self.error_to_truth_m {
            finite("error_to_truth_m", e)?;
        }
        // The condition number may be +inf at an exact singularity; only NaN is meaningless.
        if self.condition_number.is_nan() {
            return Err(Invalid::new("condition_number", "NaN"));
        }
        Ok(())
    }
}

/// Velocity command (ROS `geometry_msgs/Twist`): m/s and rad/s in the base frame.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Twist {
    /// Header; frame `base`.
    pub header: Header,
    /// Linear velocity (x forward), m/s.
    pub linear: [f64; 3],
    /// Angular velocity (z up), rad/s.
    pub angular: [f64; 3],
}
message!(Twist, "beamflow/Twist/v1");

impl Twist {
    fn check_values(&self) -> Result<(), Invalid> {
        finite_all("linear", &self.linear)?;
        finite_all("angular", &self.angular)
    }
}

/// Planar wheel odometry of the base in the `odom` frame.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Odometry {
    /// Header; frame `odom`.
    pub header: Header,
    /// Position x, m.
    pub x: f64,
    /// Position y, m.
    pub y: f64,
    /// Heading, rad.
    pub theta: f64,
    /// Forward velocity, m/s.
    pub v: f64,
    /// Yaw rate, rad/s.
    pub omega: f64,
}
message!(Odometry, "beamflow/Odometry/v1");

impl Odometry {
    fn check_values(&self) -> Result<(), Invalid> {
        finite_all("pose", &[self.x, self.y, self.theta])?;
        finite_all("twist", &[self.v, self.omega])
    }
}

/// A planar pose: ground truth (simulation only) or the mapper's estimate.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Pose2D {
    /// Header; frame `map`.
    pub header: Header,
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// Heading, rad.
    pub theta: f64,
    /// The clock time at which the writer publishes its next pose (it goes out with the first
    /// clock state at or after it), ns: a lockstep reader waits for it before the state after
    /// that one (`beamflow_kit::Scheduled`). The mapper sets its lidar's next revolution;
    /// absent (a goal, a real localiser), the stream keeps no schedule. Older readers skip it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub next_ns: Option<u64>,
}
message!(Pose2D, "beamflow/Pose2D/v1");

impl Pose2D {
    fn check_values(&self) -> Result<(), Invalid> {
        finite_all("pose", &[self.x, self.y, self.theta])
    }
}

/// A planar laser scan, with ROS `sensor_msgs/LaserScan` semantics: beams counter-clockwise from
/// `angle_min`, stamped at the first beam; a range outside `[range_min, range_max]` (or +inf,
/// per REP-117) is no return.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LaserScan {
    /// Header; frame `laser`.
    pub header: Header,
    /// Angle of the first beam, rad.
    pub angle_min: f64,
    /// Angle between beams, rad.
    pub angle_increment: f64,
    /// Time between beams, s.
    pub time_increment: f64,
    /// Time between scans, s.
    pub scan_time: f64,
    /// Minimum valid range, m.
    pub range_min: f64,
    /// Maximum valid range, m.
    pub range_max: f64,
    /// Ranges, m.
    pub ranges: Vec<f32>,
    /// Intensities (device units), empty or one per range.
    pub intensities: Vec<f32>,
    /// The clock time at which the next scan goes out (with the first clock state at or after
    /// it: the next revolution), ns, as `Pose2D::next_ns`. A simulated lidar sets it; a device
    /// driver does not. Not part of `sensor_msgs/LaserScan`; older readers skip it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub next_ns: Option<u64>,
}
message!(LaserScan, "beamflow/LaserScan/v1");

impl LaserScan {
    /// Angle of beam `i`, rad.
    pub fn angle(&self, i: usize) -> f64 {
        self.angle_min + i as f64 * self.angle_increment
    }

    fn check_values(&self) -> Result<(), Invalid> {
        finite_all(
            "geometry",
            &[
                self.angle_min,
                self.angle_increment,
                self.time_increment,
                self.scan_time,
                self.range_min,
                self.range_max,
            ],
        )?;
        // REP-117: +inf (no return) and -inf (too close) are meaningful; NaN is an error reading,
        // which receivers treat as no return, so it is accepted too.
        if !self.intensities.is_empty() {
            same_len("intensities", self.intensities.len(), self.ranges.len())?;
        }
        Ok(())
    }
}

/// A 2-D occupancy grid with ROS `nav_msgs/OccupancyGrid` semantics: row-major from the origin
/// cell, `-1` unknown, `0..=100` occupancy probability in percent.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct OccupancyGrid {
    /// Header; frame `map`.
    pub header: Header,
    /// Cell edge, m.
    pub resolution: f64,
    /// Cells along x.
    pub width: u32,
    /// Cells along y.
    pub height: u32,
    /// Pose of cell (0, 0)'s corner in the map frame.
    pub origin: Origin2D,
    /// Cells as a CBOR byte string: each byte is an `i8` (`0xFF` = -1 unknown).
    #[serde(with = "serde_bytes")]
    #[schemars(with = "Vec<u8>")]
    pub data: Vec<u8>,
    /// The writer's next map goes out with its first pose stamped at or after this, ns (the
    /// mapper maps every `map_period` of simulated time, on a scan): a lockstep reader of both
    /// that has that pose waits for the map too. Absent: no schedule. Older readers skip it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub next_ns: Option<u64>,
}
message!(OccupancyGrid, "beamflow/OccupancyGrid/v1");

/// Origin of a grid: position and yaw of its first cell's corner.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Origin2D {
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// Yaw, rad.
    pub theta: f64,
}

impl OccupancyGrid {
    /// The value of cell (`col`, `row`): -1 unknown, 0..=100 occupied percent.
    pub fn cell(&self, col: u32, row: u32) -> Option<i8> {
        if col >= self.width || row >= self.height {
            return None;
        }
        self.data
            .get(row as usize * self.width as usize + col as usize)
            .map(|&b| b as i8)
    }

    fn check_values(&self) -> Result<(), Invalid> {
        finite("resolution", self.resolution)?;
        if self.resolution <= 0.0 {
            return Err(Invalid::new("resolution", "must be positive"));
        }
        finite_all("origin", &[self.origin.x, self.origin.y, self.origin.theta])?;
        let cells = self.width as usize * self.height as usize;
        same_len("data", self.data.len(), cells)?;
        match self.data.iter().position(|&b| !(b <= 100 || b == 0xFF)) {
            Some(i) => Err(Invalid::new(
                format!("data[{i}]"),
                format!("{} is neither -1 nor 0..=100", self.data[i] as i8),
            )),
            None => Ok(()),
        }
    }
}

fn same_len(field: &str, len: usize, expected: usize) -> Result<(), Invalid> {
    if len == expected {
        Ok(())
    } else {
        Err(Invalid::new(
            field,
            format!("has {len} elements, expected {expected}"),
        ))
    }
}

/// Schema names of every message type, for tools that dispatch on the schema.
pub const ALL_SCHEMAS: &[&str] = &[
    JointState::SCHEMA,
    JointSetpoint::SCHEMA,
    JointEffort::SCHEMA,
    Target::SCHEMA,
    TrackingStatus::SCHEMA,
    Twist::SCHEMA,
    Odometry::SCHEMA,
    Pose2D::SCHEMA,
    LaserScan::SCHEMA,
    OccupancyGrid::SCHEMA,
    NodeStats::SCHEMA,
    Proximity::SCHEMA,
    Aim::SCHEMA,
    BeamState::SCHEMA,
    Imaging::SCHEMA,
    DoseGrid::SCHEMA,
    SafetyState::SCHEMA,
];

mod safety;
mod slam;
mod stats;
mod treatment;
pub use safety::*;
pub use slam::*;
pub use stats::*;
pub use treatment::*;
