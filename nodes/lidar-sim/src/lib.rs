//! `lidar-sim`: the LDS-01 ([`beamflow_robots::lidar`]) ray cast against the world from the
//! base's true `pose`. A scan goes out each time the pose's stamp reaches the next revolution
//! (every `1 / rate_hz` of simulated time), stamped at its first beam (the pose's stamp), with
//! `time_increment = scan_time / beams` and `scan_time = 1 / rate_hz` as `sensor_msgs/LaserScan`
//! defines them; beams counter-clockwise from the front, frame `laser`.

use beamflow_kit::{KindSpec, Node, ParamError, PortSpec, parse_params};
use beamflow_messages::{Header, LaserScan, Message, Pose2D};
use beamflow_robots::base::Pose2;
use beamflow_robots::lidar::Lds01;
use beamflow_robots::world::World;
use rand::SeedableRng;
use serde::Deserialize;

/// Parameters.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// World file (relative to the dataflow folder).
    pub world: String,
    /// The lidar (default: the LDS-01 with the Gazebo noise, at its Burger mount).
    #[serde(default)]
    pub lidar: Lds01,
    /// Seed of the range noise.
    #[serde(default)]
    pub seed: u64,
}

impl Params {
    /// Parses and range-checks.
    pub fn parse(value: &serde_json::Value) -> Result<Self, ParamError> {
        let p: Params = parse_params(value)?;
        let l = &p.lidar;
        if !(1..=10_000).contains(&l.beams) {
            return Err(ParamError::at("lidar.beams", "must be 1..=10000"));
        }
        if !(l.range_min >= 0.0 && l.range_max > l.range_min && l.range_max.is_finite()) {
            return Err(ParamError::at(
                "lidar",
                "needs 0 ≤ range_min < range_max < ∞",
            ));
        }
        if !(l.rate_hz > 0.0 && l.rate_hz <= 100.0) {
            return Err(ParamError::at("lidar.rate_hz", "must be in (0, 100]"));
        }
        if !(l.sigma_m >= 0.0) {
            return Err(ParamError::at("lidar.sigma_m", "must be ≥ 0"));
        }
        Ok(p)
    }
}

/// The kind.
pub static SPEC: KindSpec = KindSpec {
    kind: "lidar-sim",
    summary: "LDS-01 360° lidar ray cast against the world at 5 Hz",
    inputs: &[PortSpec {
        name: "pose",
        schema: Pose2D::SCHEMA,
        required: true,
        doc: "the base's true pose (world frame)",
    }],
    outputs: &[PortSpec {
        name: "scan",
        schema: LaserScan::SCHEMA,
        required: false,
        doc: "LaserScan, frame laser",
    }],
    clock: None,
    recorder: false,
    terminal: false,
    check_params,
    run,
};

beamflow_kit::kind_entry_points!(Params, run_node);

/// The scan message of `lidar` taken from base pose `pose` at `stamp_ns`.
pub fn scan_message(
    lidar: &Lds01,
    world: &World,
    pose: &Pose2,
    stamp_ns: u64,
    rng: &mut impl rand::Rng,
) -> LaserScan {
    let scan_time = 1.0 / lidar.rate_hz;
    LaserScan {
        header: Header::new(stamp_ns, "laser"),
        angle_min: 0.0,
        angle_increment: lidar.increment(),
        time_increment: scan_time / lidar.beams as f64,
        scan_time,
        range_min: lidar.range_min,
        range_max: lidar.range_max,
        ranges: lidar.scan(world, pose, rng),
        intensities: Vec::new(),
    }
}

async fn run_node(node: Node) -> anyhow::Result<()> {
    let p = Params::parse(&node.env().params).map_err(|e| anyhow::anyhow!("{e}"))?;
    let world_path = node.env().resolve_path(&p.world);
    let world = World::load(&world_path).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(p.seed);
    let mut pose_in = node.input::<Pose2D>("pose").await?;
    let mut scan_out = node.output::<LaserScan>("scan").await?;
    let period_ns = (1e9 / p.lidar.rate_hz).round() as u64;
    let mut next: Option<u64> = None;
    let stop = node.shutdown().clone();
    loop {
        let pose = tokio::select! {
            _ = stop.wait() => break,
            m = pose_in.recv() => match m { Some(m) => m, None => break },
        };
        let t = pose.header.stamp_ns;
        if next.is_some_and(|n| t < n) {
            continue;
        }
        let mut scan = scan_message(
            &p.lidar,
            &world,
            &Pose2::new(pose.x, pose.y, pose.theta),
            t,
            &mut rng,
        );
        scan_out.publish(&mut scan).await?;
        // The next revolution starts one period after this one.
        next = Some(next.map_or(t, |n| n) + period_ns * (1 + (t - next.unwrap_or(t)) / period_ns));
    }
    Ok(())
}
