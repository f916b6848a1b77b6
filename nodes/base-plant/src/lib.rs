//! `base-plant`: the simulated TurtleBot3 Burger ([`beamflow_robots::base`]): `cmd_vel` in,
//! `odom` (drifting wheel odometry, frame `odom`) and `truth` (Pose2D in the world, sim only) out
//! every tick. It is the base's clock (design, "Time"):
//!
//! - `lockstep`: after publishing tick k it waits for the `cmd_vel` stamped with tick k's time
//!   (the controller's answer), up to `answer_timeout_ms` of wall time (then counted missed, the
//!   last command kept); the run does not depend on machine load.
//! - `realtime`: ticks are paced to wall time × `speed`; the newest command is used.
//!
//! Either way a command older than `cmd_timeout_s` of simulated time is dropped and the base
//! brakes to a stop, as the OpenCR firmware does after 500 ms without `cmd_vel`
//! (`CONTROL_MOTOR_TIMEOUT` in `turtlebot3_core.ino`). Walls stop the base (counted contacts).

use std::io::Write;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use beamflow_kit::{KindSpec, Node, ParamError, PortSpec, parse_params};
use beamflow_messages::{Message, Odometry, Pose2D, Twist};
use beamflow_robots::base::{BaseSim, Burger, Pose2, SlipNoise};
use beamflow_robots::world::World;
use rand::SeedableRng;
use serde::Deserialize;

pub use beamflow_kit::TimeMode;

mod core;
pub mod resume;

pub use core::{BaseConfig, BaseCore, BaseCounters, BaseIn, BaseOut, OFFER_EVERY, Pacing};

/// Parameters.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// World file (relative to the dataflow folder).
    pub world: String,
    /// Start pose x, y (m), yaw (rad); default: the world's `start`.
    #[serde(default)]
    pub start: Option<[f64; 3]>,
    /// Tick, s.
    #[serde(default = "default_dt")]
    pub dt_s: f64,
    /// Time mode.
    #[serde(default)]
    pub time: TimeMode,
    /// Real-time factor in `realtime` mode.
    #[serde(default = "default_speed")]
    pub speed: f64,
    /// Commands older than this (simulated time) are dropped, s.
    #[serde(default = "default_cmd_timeout")]
    pub cmd_timeout_s: f64,
    /// Lockstep: wall time to wait for a tick's answer, ms.
    #[serde(default = "default_answer_timeout")]
    pub answer_timeout_ms: f64,
    /// Lockstep: wall time to wait for the first answer, s.
    #[serde(default = "default_startup")]
    pub startup_timeout_s: f64,
    /// Geometry and limits (default: the Burger).
    #[serde(default)]
    pub burger: Burger,
    /// Odometry slip noise (default: none).
    #[serde(default)]
    pub odom_noise: SlipNoise,
    /// Seed of the noise.
    #[serde(default)]
    pub seed: u64,
    /// TUM file for the true trajectory, if any.
    #[serde(default)]
    pub trajectory_path: Option<String>,
    /// TUM file for the odometry trajectory, if any.
    #[serde(default)]
    pub odom_trajectory_path: Option<String>,
    /// Trajectory files get one pose every this many s of simulated time.
    #[serde(default = "default_traj_period")]
    pub trajectory_period_s: f64,
    /// Run summary (JSON), if anywhere.
    #[serde(default)]
    pub summary_path: Option<String>,
}

fn default_dt() -> f64 {
    0.02
}
fn default_speed() -> f64 {
    1.0
}
fn default_cmd_timeout() -> f64 {
    0.5
}
fn default_answer_timeout() -> f64 {
    500.0
}
fn default_startup() -> f64 {
    30.0
}
fn default_traj_period() -> f64 {
    0.1
}

impl Params {
    /// Parses and range-checks.
    pub fn parse(value: &serde_json::Value) -> Result<Self, ParamError> {
        let p: Params = parse_params(value)?;
        if !(p.dt_s >= 1e-4 && p.dt_s <= 0.1) {
            return Err(ParamError::at("dt_s", "must be in [0.0001, 0.1] s"));
        }
        if !(p.speed > 0.0 && p.speed.is_finite()) {
            return Err(ParamError::at("speed", "must be > 0"));
        }
        if !(p.cmd_timeout_s > 0.0) {
            return Err(ParamError::at("cmd_timeout_s", "must be > 0"));
        }
        let n = p.odom_noise;
        if !(n.sigma >= 0.0 && n.sigma < 0.5 && n.left_bias.abs() < 0.5 && n.right_bias.abs() < 0.5)
        {
            return Err(ParamError::at(
                "odom_noise",
                "sigma must be in [0, 0.5) and biases within ±0.5",
            ));
        }
        if let Some(s) = p.start
            && !s.iter().all(|v| v.is_finite())
        {
            return Err(ParamError::at("start", "must be finite"));
        }
        Ok(p)
    }
}

/// The kind.
pub static SPEC: KindSpec = KindSpec {
    kind: "base-plant",
    summary: "TurtleBot3 Burger diff drive: cmd_vel in, drifting odom and true pose out; the base's clock",
    inputs: &[PortSpec {
        name: "cmd_vel",
        schema: Twist::SCHEMA,
        required: false,
        doc: "velocity command (answers each tick in lockstep)",
    }],
    outputs: &[
        PortSpec {
            name: "odom",
            schema: Odometry::SCHEMA,
            required: false,
            doc: "wheel odometry, frame odom, every tick",
        },
        PortSpec {
            name: "truth",
            schema: Pose2D::SCHEMA,
            required: false,
            doc: "true pose in the world (simulation only), every tick",
        },
    ],
    clock: Some("odom"),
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
    ticks: u64,
    sim_time_s: f64,
    wall_time_s: f64,
    realtime_factor: f64,
    contacts: u64,
    missed_answers: u64,
    timed_out_commands: u64,
    distance_m: f64,
    truth: [f64; 3],
    odom_in_world: [f64; 3],
    odom_error_m: f64,
}

type TumFile = Arc<Mutex<Option<std::io::BufWriter<std::fs::File>>>>;

/// The TUM file at `path`: new, or appended to by a restarted base (`append`).
fn tum_writer(
    node: &Node,
    path: &Option<String>,
    append: bool,
) -> anyhow::Result<Option<std::io::BufWriter<std::fs::File>>> {
    let Some(path) = path else { return Ok(None) };
    let path = node.env().resolve_path(path);
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let f = std::fs::OpenOptions::new()
        .create(true)
        .write(true)
        .append(append)
        .truncate(!append)
        .open(&path)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(Some(std::io::BufWriter::new(f)))
}

fn write_line(file: &TumFile, line: &str) -> anyhow::Result<()> {
    let mut guard = file
        .lock()
        .map_err(|_| anyhow::anyhow!("a trajectory file was poisoned by a panic"))?;
    if let Some(w) = guard.as_mut() {
        writeln!(w, "{line}")?;
    }
    Ok(())
}

async fn run_node(node: Node) -> anyhow::Result<()> {
    let p = Params::parse(&node.env().params).map_err(|e| anyhow::anyhow!("{e}"))?;
    let world_path = node.env().resolve_path(&p.world);
    let world = World::load(&world_path).map_err(|e| anyhow::anyhow!("{e}"))?;
    let start = Pose2::from_array(p.start.unwrap_or(world.start));
    anyhow::ensure!(
        world.clearance([start.x, start.y]) >= p.burger.radius_m,
        "the start pose ({:.3}, {:.3}) is inside a wall of {}",
        start.x,
        start.y,
        world_path.display()
    );
    let mut base = BaseSim::new(p.burger, start, p.odom_noise);
    // A restart goes on where the base is (`resume`), stopped.
    let keeper = resume::Keeper::new(node.env().keep());
    let kept = keeper.load();
    if let Some(k) = &kept {
        (base.truth, base.odom) = (Pose2::from_array(k.truth), Pose2::from_array(k.odom));
        base.contacts = k.contacts;
    }
    let rng = rand_chacha::ChaCha8Rng::seed_from_u64(p.seed);
    let mut odom_out = node.output::<Odometry>("odom").await?;
    let mut truth_out = node.output::<Pose2D>("truth").await?;
    let clock = node.clock_out();
    let again = kept.is_some();
    let truth_tum: TumFile = Arc::new(Mutex::new(tum_writer(&node, &p.trajectory_path, again)?));
    let odom_tum: TumFile = Arc::new(Mutex::new(tum_writer(
        &node,
        &p.odom_trajectory_path,
        again,
    )?));
    let lockstep = p.time == TimeMode::Lockstep && node.env().inputs.contains_key("cmd_vel");
    let config = BaseConfig {
        dt_ns: (p.dt_s * 1e9).round() as u64,
        // A `max_age` on the command input is the command timeout (in simulated time).
        cmd_timeout_ns: node
            .max_age("cmd_vel")
            .map_or((p.cmd_timeout_s * 1e9) as u64, |a| a.as_nanos() as u64),
        clock_every: ((0.1 / p.dt_s).round() as u64).max(1),
        traj_every: ((p.trajectory_period_s / p.dt_s).round() as u64).max(1),
        until_ns: node.env().run_until_ns,
        pacing: if lockstep {
            Pacing::Lockstep {
                answer: Duration::from_secs_f64(p.answer_timeout_ms * 1e-3),
                startup: Duration::from_secs_f64(p.startup_timeout_s),
            }
        } else {
            Pacing::Paced(Duration::from_secs_f64(p.dt_s / p.speed))
        },
    };
    let started = Instant::now();
    let paced = (!lockstep).then(|| (p.dt_s / p.speed * 1e9) as u64);
    let now = beamflow_kit::wall_ns();
    let k0 = kept.map_or(0, |k| {
        beamflow_kit::next_tick(k.tick, k.wall_ns, paced, now)
    });
    if k0 > 0 {
        println!("base-plant: restarted: on from tick {k0} where the base was kept, stopped");
    }
    let core = BaseCore::new(base, start, world, rng, config).from_tick(k0);
    // The route writes the TUM lines; an error writing them stops the node.
    let (truth_file, odom_file) = (truth_tum.clone(), odom_tum.clone());
    let mut driver = node.driver(core, move |o| {
        match o {
            BaseOut::Odom(mut m) => odom_out.publish_now(&mut m)?,
            BaseOut::Truth(mut m) => truth_out.publish_now(&mut m)?,
            BaseOut::Clock(t) => clock.publish(t),
            BaseOut::TruthTum(line) => write_line(&truth_file, &line)?,
            BaseOut::OdomTum(line) => write_line(&odom_file, &line)?,
            BaseOut::Keep(k) => keeper.store(k),
        }
        Ok(())
    });
    driver.input_opt("cmd_vel", BaseIn::Cmd).await?;
    // A controller that is done (the explorer's map is complete) releases the clock.
    driver.input_done("cmd_vel", || BaseIn::Released).await?;
    if lockstep {
        // Every node the dataflow wires to the odometry and the truth has subscribed before
        // tick 0 (and the lidar and the mapper wait for theirs before they subscribe), so no
        // reader misses the start and the run does not depend on who came up first.
        let missing = node
            .wait_for_all_readers(Duration::from_secs_f64(p.startup_timeout_s))
            .await;
        if !missing.is_empty() {
            tracing::warn!("starting without {}: not subscribed", missing.join(", "));
        }
    }
    let core = driver.run().await?;
    for file in [&truth_tum, &odom_tum] {
        if let Ok(mut guard) = file.lock()
            && let Some(w) = guard.as_mut()
        {
            w.flush()?;
        }
    }
    let k = core.counters.ticks;
    let sim = core.t_ns() as f64 * 1e-9;
    let wall = started.elapsed().as_secs_f64();
    let base = &core.base;
    let o = core.start.compose(&base.odom);
    let summary = Summary {
        ticks: k,
        sim_time_s: sim,
        wall_time_s: wall,
        realtime_factor: if wall > 0.0 { sim / wall } else { 0.0 },
        contacts: base.contacts,
        missed_answers: core.counters.missed_answers,
        timed_out_commands: core.counters.timed_out_commands,
        distance_m: core.counters.distance_m,
        truth: base.truth.to_array(),
        odom_in_world: o.to_array(),
        odom_error_m: (o.x - base.truth.x).hypot(o.y - base.truth.y),
    };
    println!(
        "base-plant summary: {}",
        serde_json::to_string(&summary).unwrap_or_default()
    );
    if let Some(path) = &p.summary_path {
        node.write_summary(path, &summary)?;
    }
    Ok(())
}
