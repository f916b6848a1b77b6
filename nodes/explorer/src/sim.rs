//! The whole mapping loop in one process, deterministic: base, lidar, mapper and explorer
//! stepped in the order the lockstep dataflow runs them (base tick → lidar every 1/5 s →
//! mapper; the explorer answers the tick, and applies the scan, pose and map at the next).
//! For tests and tuning; the dataflow runs the same pieces as separate processes over Zenoh.

use beamflow_robots::base::{BaseSim, Burger, Pose2, SlipNoise};
use beamflow_robots::lidar::Lds01;
use beamflow_robots::world::World;
use beamflow_slam::{Mapper, MapperConfig, grid_message, scan_in};
use rand::SeedableRng;

use crate::plan::PlanConfig;
use crate::{Explorer, ExplorerConfig};

/// What a simulated exploration did.
#[derive(Debug, Clone)]
pub struct SimRun {
    /// Simulated time at the end, s.
    pub sim_time_s: f64,
    /// Whether the explorer declared the map complete.
    pub done: bool,
    /// Wall contacts.
    pub contacts: u64,
    /// True poses, one per scan.
    pub truth: Vec<Pose2>,
    /// Mapper poses, one per scan.
    pub estimate: Vec<Pose2>,
    /// Odometry poses in the world frame, one per scan.
    pub odom: Vec<Pose2>,
    /// The mapper at the end.
    pub mapper: Mapper,
    /// The explorer at the end.
    pub explorer: Explorer,
}

/// Runs exploration of `world` for at most `max_s` of simulated time.
pub fn explore(world: &World, noise: SlipNoise, lidar: Lds01, max_s: f64, seed: u64) -> SimRun {
    run(world, noise, lidar, max_s, seed, None)
}

/// Explores `world`, then drives to `goal` (the explorer's `goal` input) and holds there; ends
/// once the base has been at rest at the goal for a second, or at `max_s`.
pub fn explore_then_goal(
    world: &World,
    noise: SlipNoise,
    lidar: Lds01,
    max_s: f64,
    seed: u64,
    goal: Pose2,
) -> SimRun {
    run(world, noise, lidar, max_s, seed, Some(goal))
}

fn run(
    world: &World,
    noise: SlipNoise,
    lidar: Lds01,
    max_s: f64,
    seed: u64,
    goal: Option<Pose2>,
) -> SimRun {
    let dt = 0.02;
    let start = Pose2::from_array(world.start);
    let mut base = BaseSim::new(Burger::default(), start, noise);
    let mut rng_base = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut rng_lidar = rand_chacha::ChaCha8Rng::seed_from_u64(seed + 1);
    let mut mapper = Mapper::new(MapperConfig::default(), start);
    let mut ex = Explorer::new(
        ExplorerConfig {
            initial_pose: world.start,
            ..Default::default()
        },
        PlanConfig::default(),
    );
    let scan_every = (1.0 / lidar.rate_hz / dt).round() as u64;
    let map_every = 5 * scan_every;
    let (mut truth, mut estimate, mut odom) = (Vec::new(), Vec::new(), Vec::new());
    let mut k = 0u64;
    let mut done_at = None;
    let mut at_rest = 0;
    let mut pending = None;
    while (k as f64) * dt < max_s {
        let t = k * (dt * 1e9) as u64;
        // Applied at the tick after their own, as the explorer node does (`ExplorerCore`).
        if let Some((t0, pose, scan, map)) = pending.take() {
            ex.on_scan(&scan);
            ex.on_pose(t0, pose);
            if let Some(m) = map {
                ex.on_map(&m);
            }
        }
        if k.is_multiple_of(scan_every) {
            let ranges = lidar.scan(world, &base.truth, &mut rng_lidar);
            let scan = beamflow_messages::LaserScan {
                angle_min: 0.0,
                angle_increment: lidar.increment(),
                range_min: lidar.range_min,
                range_max: lidar.range_max,
                ranges,
                ..Default::default()
            };
            let out = mapper.on_scan(&scan_in(&scan), base.odom);
            truth.push(base.truth);
            estimate.push(out.pose);
            odom.push(start.compose(&base.odom));
            let map = k
                .is_multiple_of(map_every)
                .then(|| grid_message(&mapper, t));
            pending = Some((t, out.pose, scan, map));
        }
        if std::env::var_os("BEAMFLOW_SIM_TRACE").is_some() && k.is_multiple_of(500) {
            eprintln!(
                "t {:.0} s truth ({:.2}, {:.2}) est ({:.2}, {:.2}) mode {:?} path {} end {:?} {:?}",
                k as f64 * dt,
                base.truth.x,
                base.truth.y,
                ex.pose.x,
                ex.pose.y,
                ex.mode,
                ex.path().len(),
                ex.path().last(),
                ex.counts
            );
        }
        let (v, w) = ex.on_odom(t, base.odom);
        if ex.done() && done_at.is_none() {
            done_at = Some(k);
            match goal {
                Some(g) => ex.on_goal(g),
                None => break,
            }
        }
        if done_at.is_some() && goal.is_some() {
            if matches!(ex.mode, crate::Mode::AtGoal(_))
                && v == 0.0
                && w == 0.0
                && base.v == 0.0
                && base.omega == 0.0
            {
                at_rest += 1;
                if at_rest >= 50 {
                    break;
                }
            } else {
                at_rest = 0;
            }
        }
        let c0 = base.contacts;
        base.step(v, w, dt, world, &mut rng_base);
        if base.contacts > c0 && std::env::var_os("BEAMFLOW_SIM_TRACE").is_some() {
            eprintln!(
                "contact t {:.2} truth ({:.3}, {:.3}, {:.2}) cmd ({v:.3}, {w:.3})",
                k as f64 * dt,
                base.truth.x,
                base.truth.y,
                base.truth.theta
            );
        }
        k += 1;
    }
    SimRun {
        sim_time_s: k as f64 * dt,
        done: done_at.is_some(),
        contacts: base.contacts,
        truth,
        estimate,
        odom,
        mapper,
        explorer: ex,
    }
}
