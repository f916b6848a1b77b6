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
use std::time::{Duration, Instant};

use beamflow_kit::{KindSpec, Node, ParamError, PortSpec, parse_params};
use beamflow_messages::{Header, Message, Odometry, Pose2D, Twist};
use beamflow_robots::base::{BaseSim, Burger, Pose2, SlipNoise, tum_line};
use beamflow_robots::world::World;
use rand::SeedableRng;
use serde::Deserialize;

pub use beamflow_kit::TimeMode;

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
    check_params,
    run,
};

beamflow_kit::kind_entry_points!(Params, run_node);

/// Command bookkeeping: the newest command and when (simulated time) it was given.
#[derive(Debug, Default, Clone, Copy)]
struct Command {
    v: f64,
    omega: f64,
    stamp_ns: Option<u64>,
}

impl Command {
    /// The command to apply at `t`: the newest one, or a stop once it is older than the timeout
    /// (counted once per command that timed out while moving).
    fn effective(&mut self, t: u64, timeout_ns: u64, timed_out: &mut u64) -> (f64, f64) {
        if self
            .stamp_ns
            .is_some_and(|s| t.saturating_sub(s) <= timeout_ns)
        {
            return (self.v, self.omega);
        }
        if self.stamp_ns.is_some() && (self.v != 0.0 || self.omega != 0.0) {
            *timed_out += 1;
            self.v = 0.0;
            self.omega = 0.0;
        }
        (0.0, 0.0)
    }
}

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

fn tum_writer(
    node: &Node,
    path: &Option<String>,
) -> anyhow::Result<Option<std::io::BufWriter<std::fs::File>>> {
    let Some(path) = path else { return Ok(None) };
    let path = node.env().resolve_path(path);
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let f = std::fs::File::create(&path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(Some(std::io::BufWriter::new(f)))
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
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(p.seed);
    let mut cmd_in = node.input_opt::<Twist>("cmd_vel").await?;
    let mut odom_out = node.output::<Odometry>("odom").await?;
    let mut truth_out = node.output::<Pose2D>("truth").await?;
    let clock = node.clock_out();
    let mut truth_tum = tum_writer(&node, &p.trajectory_path)?;
    let mut odom_tum = tum_writer(&node, &p.odom_trajectory_path)?;
    let stop = node.shutdown().clone();
    let dt_ns = (p.dt_s * 1e9).round() as u64;
    let cmd_timeout_ns = (p.cmd_timeout_s * 1e9) as u64;
    let clock_every = ((0.1 / p.dt_s).round() as u64).max(1);
    let traj_every = ((p.trajectory_period_s / p.dt_s).round() as u64).max(1);
    let answer_timeout = Duration::from_secs_f64(p.answer_timeout_ms * 1e-3);
    let lockstep = p.time == TimeMode::Lockstep && cmd_in.is_some();
    let mut cmd = Command::default();
    let (mut missed, mut timed_out, mut distance) = (0u64, 0u64, 0.0f64);
    let started = Instant::now();
    let mut k: u64 = 0;
    let mut answered_first = false;
    let mut next_wall = Instant::now();
    'ticks: loop {
        let t = k * dt_ns;
        // Publish tick k.
        let mut odom = Odometry {
            header: Header::new(t, "odom"),
            x: base.odom.x,
            y: base.odom.y,
            theta: base.odom.theta,
            v: base.v,
            omega: base.omega,
        };
        odom_out.publish(&mut odom).await?;
        let mut truth = Pose2D {
            header: Header::new(t, "map"),
            x: base.truth.x,
            y: base.truth.y,
            theta: base.truth.theta,
        };
        truth_out.publish(&mut truth).await?;
        if k.is_multiple_of(clock_every) {
            clock.publish(t);
        }
        if k.is_multiple_of(traj_every) {
            if let Some(w) = truth_tum.as_mut() {
                writeln!(w, "{}", tum_line(t as f64 * 1e-9, &base.truth))?;
            }
            if let Some(w) = odom_tum.as_mut() {
                let o = start.compose(&base.odom);
                writeln!(w, "{}", tum_line(t as f64 * 1e-9, &o))?;
            }
        }
        // The run's end (`--for`): tick k was the last; hold here until the launcher stops us.
        if node.env().run_until_ns.is_some_and(|until| t >= until) {
            clock.publish(t);
            stop.wait().await;
            break 'ticks;
        }
        // Gather commands: in lockstep until the answer to tick k arrives.
        if let Some(input) = cmd_in.as_mut() {
            if lockstep {
                let limit = if answered_first {
                    answer_timeout
                } else {
                    Duration::from_secs_f64(p.startup_timeout_s)
                };
                let deadline = tokio::time::Instant::now() + limit;
                let mut reoffer = tokio::time::Instant::now() + Duration::from_millis(100);
                loop {
                    tokio::select! {
                        _ = stop.wait() => break 'ticks,
                        m = input.recv() => match m {
                            Some(c) => {
                                let s = c.header.stamp_ns;
                                if cmd.stamp_ns.is_none_or(|old| s >= old) {
                                    cmd = Command { v: c.linear[0], omega: c.angular[2], stamp_ns: Some(s) };
                                }
                                if s >= t {
                                    answered_first = true;
                                    break;
                                }
                            }
                            None => break 'ticks,
                        },
                        _ = tokio::time::sleep_until(deadline) => {
                            anyhow::ensure!(answered_first, "no cmd_vel answered the first tick within {} s", p.startup_timeout_s);
                            missed += 1;
                            break;
                        }
                        _ = tokio::time::sleep_until(reoffer), if !answered_first => {
                            // Nobody listened yet: offer tick 0 again.
                            odom_out.publish(&mut odom).await?;
                            truth_out.publish(&mut truth).await?;
                            reoffer = tokio::time::Instant::now() + Duration::from_millis(100);
                        }
                    }
                }
            } else {
                while let Some(c) = input.try_recv() {
                    cmd = Command {
                        v: c.linear[0],
                        omega: c.angular[2],
                        stamp_ns: Some(t),
                    };
                }
            }
        }
        if !lockstep {
            next_wall += Duration::from_secs_f64(p.dt_s / p.speed);
            tokio::select! {
                _ = stop.wait() => break 'ticks,
                _ = tokio::time::sleep_until(next_wall.into()) => {}
            }
        } else if stop.is_set() {
            break;
        }
        // Step to tick k+1.
        let (v, w) = cmd.effective(t, cmd_timeout_ns, &mut timed_out);
        let before = base.truth;
        base.step(v, w, p.dt_s, &world, &mut rng);
        distance += (base.truth.x - before.x).hypot(base.truth.y - before.y);
        k += 1;
    }
    for w in [truth_tum.as_mut(), odom_tum.as_mut()]
        .into_iter()
        .flatten()
    {
        w.flush()?;
    }
    let sim = (k * dt_ns) as f64 * 1e-9;
    let wall = started.elapsed().as_secs_f64();
    let o = start.compose(&base.odom);
    let summary = Summary {
        ticks: k,
        sim_time_s: sim,
        wall_time_s: wall,
        realtime_factor: if wall > 0.0 { sim / wall } else { 0.0 },
        contacts: base.contacts,
        missed_answers: missed,
        timed_out_commands: timed_out,
        distance_m: distance,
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

#[cfg(test)]
mod tests {
    use super::*;
    use beamflow_robots::base::{BaseSim, Burger, Pose2, SlipNoise};
    use rand::SeedableRng;

    #[test]
    fn the_base_stops_within_one_timeout_after_commands_stop() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut base = BaseSim::new(Burger::default(), Pose2::default(), SlipNoise::default());
        let world = World::default();
        let dt_ns = 20_000_000u64;
        let timeout_ns = 500_000_000u64;
        let mut cmd = Command::default();
        let mut timed_out = 0;
        // Commands at 10 Hz until 2 s, then none.
        let mut stopped_at = None;
        for k in 0..200u64 {
            let t = k * dt_ns;
            if t < 2_000_000_000 && k.is_multiple_of(5) {
                cmd = Command {
                    v: 0.2,
                    omega: 0.5,
                    stamp_ns: Some(t),
                };
            }
            let (v, w) = cmd.effective(t, timeout_ns, &mut timed_out);
            base.step(v, w, 0.02, &world, &mut rng);
            if t > 2_000_000_000 && base.v == 0.0 && base.omega == 0.0 && stopped_at.is_none() {
                stopped_at = Some(t);
            }
        }
        // The last command was at 1.9 s: dropped after 2.4 s, then braking at the acceleration
        // limits (0.2 m/s at 2.5 m/s², 0.5 rad/s at 3.2 rad/s²) takes 0.16 s more.
        let stop = stopped_at.expect("stopped") as f64 * 1e-9;
        assert!(
            stop <= 1.9 + 0.5 + 0.16 + 0.04 + 1e-9,
            "stopped at {stop} s"
        );
        assert!(stop > 2.4, "not before the timeout: {stop}");
        assert_eq!(timed_out, 1);
    }
}
