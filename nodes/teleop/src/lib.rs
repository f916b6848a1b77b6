//! `teleop`: keyboard driving in a terminal, like `turtlebot3_teleop_key` (ROBOTIS
//! `turtlebot3_teleop/nodes/turtlebot3_teleop_key`): the same keys, steps and Burger limits.
//!
//! ```text
//! w/x : increase/decrease linear velocity  (Burger: ~ 0.22 m/s, step 0.01)
//! a/d : increase/decrease angular velocity (Burger: ~ 2.84 rad/s, step 0.1)
//! space key, s : force stop
//! CTRL-C to quit
//! ```
//!
//! As in the original, the published command ramps toward the target by half a step per
//! update (`makeSimpleProfile`). It publishes at 10 Hz, faster than the base's 0.5 s command
//! timeout, so the base keeps moving while keys are idle and stops when teleop stops.
//! It reads keys from standard input. When that is a terminal, it turns off line buffering and
//! echo (keeping Ctrl-C) while it runs and puts the terminal's modes back when it ends, however
//! it ends but SIGKILL. `beamflow run` hands this node the terminal (`KindSpec::terminal`): its
//! standard input and the foreground process group, so keys reach it and Ctrl-C ends the run.
//! A pipe works too (`printf wwwww | beamflow node teleop …`): the keys are read as they come.

use std::io::Read;
use std::time::Duration;

use beamflow_kit::{KindSpec, Node, ParamError, PortSpec, parse_params};
use beamflow_messages::{Header, Message, Twist};
use serde::Deserialize;

/// Linear step, m/s (`LIN_VEL_STEP_SIZE`).
pub const LIN_STEP: f64 = 0.01;
/// Angular step, rad/s (`ANG_VEL_STEP_SIZE`).
pub const ANG_STEP: f64 = 0.1;

/// Parameters.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Linear limit, m/s (`BURGER_MAX_LIN_VEL`).
    #[serde(default = "default_max_v")]
    pub max_v: f64,
    /// Angular limit, rad/s (`BURGER_MAX_ANG_VEL`).
    #[serde(default = "default_max_w")]
    pub max_omega: f64,
    /// Publication rate, Hz.
    #[serde(default = "default_rate")]
    pub rate_hz: f64,
}

fn default_max_v() -> f64 {
    0.22
}
fn default_max_w() -> f64 {
    2.84
}
fn default_rate() -> f64 {
    10.0
}

impl Params {
    /// Parses and range-checks.
    pub fn parse(value: &serde_json::Value) -> Result<Self, ParamError> {
        let p: Params = parse_params(value)?;
        if !(p.rate_hz > 0.0 && p.rate_hz <= 100.0) {
            return Err(ParamError::at("rate_hz", "must be in (0, 100]"));
        }
        if !(p.max_v > 0.0 && p.max_omega > 0.0) {
            return Err(ParamError::at("max_v", "limits must be > 0"));
        }
        Ok(p)
    }
}

/// The kind.
pub static SPEC: KindSpec = KindSpec {
    kind: "teleop",
    summary: "keyboard driving in a terminal, as turtlebot3_teleop_key (w/x/a/d/s)",
    inputs: &[],
    outputs: &[PortSpec {
        name: "cmd_vel",
        schema: Twist::SCHEMA,
        required: false,
        doc: "velocity command at 10 Hz",
    }],
    clock: None,
    recorder: false,
    terminal: true,
    hardware: false,
    open_ports: false,
    finite_source: false,
    check_params,
    run,
};

beamflow_kit::kind_entry_points!(Params, run_node);

/// Target and ramped output velocities.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Teleop {
    /// Target linear velocity.
    pub target_v: f64,
    /// Target angular velocity.
    pub target_w: f64,
    /// Published linear velocity.
    pub v: f64,
    /// Published angular velocity.
    pub w: f64,
}

impl Teleop {
    /// Applies a key; returns whether it was one of the driving keys.
    pub fn key(&mut self, k: u8, max_v: f64, max_w: f64) -> bool {
        match k {
            b'w' => self.target_v = (self.target_v + LIN_STEP).clamp(-max_v, max_v),
            b'x' => self.target_v = (self.target_v - LIN_STEP).clamp(-max_v, max_v),
            b'a' => self.target_w = (self.target_w + ANG_STEP).clamp(-max_w, max_w),
            b'd' => self.target_w = (self.target_w - ANG_STEP).clamp(-max_w, max_w),
            b' ' | b's' => {
                *self = Teleop::default();
            }
            _ => return false,
        }
        // Round away float dust (0.1 + 0.2 ≠ 0.3).
        self.target_v = (self.target_v * 1e6).round() / 1e6;
        self.target_w = (self.target_w * 1e6).round() / 1e6;
        true
    }

    /// One output update: each velocity moves toward its target by half a step.
    pub fn update(&mut self) -> (f64, f64) {
        let ramp = |out: f64, target: f64, slop: f64| {
            if target > out {
                (out + slop).min(target)
            } else if target < out {
                (out - slop).max(target)
            } else {
                target
            }
        };
        self.v = ramp(self.v, self.target_v, LIN_STEP / 2.0);
        self.w = ramp(self.w, self.target_w, ANG_STEP / 2.0);
        (self.v, self.w)
    }
}

/// Puts a terminal in non-canonical, no-echo mode (signals kept, so Ctrl-C still interrupts);
/// restores it on drop.
struct RawTerminal {
    fd: i32,
    saved: libc::termios,
}

impl RawTerminal {
    fn new(fd: i32) -> Option<Self> {
        // SAFETY: tcgetattr/tcsetattr on a file descriptor we own, with a zeroed termios that
        // tcgetattr fills in.
        unsafe {
            let mut t: libc::termios = std::mem::zeroed();
            if libc::tcgetattr(fd, &mut t) != 0 {
                return None;
            }
            let saved = t;
            t.c_lflag &= !(libc::ICANON | libc::ECHO);
            t.c_cc[libc::VMIN] = 1;
            t.c_cc[libc::VTIME] = 0;
            if libc::tcsetattr(fd, libc::TCSANOW, &t) != 0 {
                return None;
            }
            Some(Self { fd, saved })
        }
    }
}

impl Drop for RawTerminal {
    fn drop(&mut self) {
        // SAFETY: restores the attributes read in `new` on the same descriptor.
        unsafe {
            libc::tcsetattr(self.fd, libc::TCSANOW, &self.saved);
        }
    }
}

const HELP: &str = "Control Your TurtleBot3!\n---------------------------\nMoving around:\n        w\n   a    s    d\n        x\n\nw/x : increase/decrease linear velocity (Burger : ~ 0.22)\na/d : increase/decrease angular velocity (Burger : ~ 2.84)\n\nspace key, s : force stop\n\nCTRL-C to quit";

async fn run_node(node: Node) -> anyhow::Result<()> {
    let p = Params::parse(&node.env().params).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut out = node.output::<Twist>("cmd_vel").await?;
    // Owned here, not by the reader thread: the process exits with that thread still blocked in
    // `read`, and the terminal must be restored first.
    // SAFETY: isatty takes a descriptor and has no other precondition.
    let _raw = if unsafe { libc::isatty(libc::STDIN_FILENO) } == 1 {
        RawTerminal::new(libc::STDIN_FILENO)
    } else {
        None
    };
    println!("{HELP}");
    let core = TeleopCore::new(&p);
    let driver = node.driver(core, move |o| match o {
        TeleopOut::Cmd(mut m) => out.publish_now(&mut m),
        TeleopOut::Say(line) => {
            println!("{line}");
            Ok(())
        }
    });
    let keys = driver.feeder();
    std::thread::spawn(move || {
        let mut stdin = std::io::stdin().lock();
        let mut b = [0u8; 1];
        while let Ok(1) = stdin.read(&mut b) {
            if !keys.push(b[0]) {
                break;
            }
        }
    });
    driver.run().await?;
    Ok(())
}

/// What the core sends.
#[derive(Debug, Clone, PartialEq)]
pub enum TeleopOut {
    /// A velocity command.
    Cmd(Twist),
    /// A line for the terminal (the new target velocities).
    Say(String),
}

/// The node's core ([`beamflow_kit::Step`]): keys in, a command every `1 / rate_hz` out, a
/// stop command when the node stops (as `turtlebot3_teleop_key` sends on exit). Stamps are the
/// time since the node started.
#[derive(Debug, Clone)]
pub struct TeleopCore {
    /// The velocities.
    pub teleop: Teleop,
    max_v: f64,
    max_omega: f64,
    period: Duration,
    start: Duration,
    next: Option<Duration>,
}

impl TeleopCore {
    /// A core with the limits and rate of `p`.
    pub fn new(p: &Params) -> Self {
        Self {
            teleop: Teleop::default(),
            max_v: p.max_v,
            max_omega: p.max_omega,
            period: Duration::from_secs_f64(1.0 / p.rate_hz),
            start: Duration::ZERO,
            next: None,
        }
    }

    fn cmd(&self, now: Duration, v: f64, w: f64) -> Twist {
        Twist {
            header: Header::new(now.saturating_sub(self.start).as_nanos() as u64, "base"),
            linear: [v, 0.0, 0.0],
            angular: [0.0, 0.0, w],
        }
    }
}

impl beamflow_kit::Step for TeleopCore {
    type In = u8;
    type Out = TeleopOut;

    fn start(&mut self, now: Duration, _out: &mut beamflow_kit::Outbox<TeleopOut>) {
        self.start = now;
        self.next = Some(now);
    }

    fn on_input(&mut self, _now: Duration, k: u8, out: &mut beamflow_kit::Outbox<TeleopOut>) {
        if self.teleop.key(k, self.max_v, self.max_omega) {
            let t = &self.teleop;
            out.emit(TeleopOut::Say(format!(
                "currently:\tlinear vel {:.2}\t angular vel {:.1}",
                t.target_v, t.target_w
            )));
        }
    }

    fn next_timer(&self) -> Option<Duration> {
        self.next
    }

    fn on_timer(&mut self, now: Duration, out: &mut beamflow_kit::Outbox<TeleopOut>) {
        let (v, w) = self.teleop.update();
        out.emit(TeleopOut::Cmd(self.cmd(now, v, w)));
        // On the rate's grid; a late timer is not caught up with a burst.
        let next = self.next.unwrap_or(now) + self.period;
        self.next = Some(if next <= now { now + self.period } else { next });
    }

    fn stop(&mut self, now: Duration, out: &mut beamflow_kit::Outbox<TeleopOut>) {
        out.emit(TeleopOut::Cmd(self.cmd(now, 0.0, 0.0)));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_step_and_clamp_like_turtlebot3_teleop_key() {
        let mut t = Teleop::default();
        for _ in 0..30 {
            t.key(b'w', 0.22, 2.84);
        }
        assert_eq!(t.target_v, 0.22);
        for _ in 0..3 {
            t.key(b'a', 0.22, 2.84);
        }
        assert!((t.target_w - 0.3).abs() < 1e-12);
        // The output ramps by half a step per update.
        let (v, w) = t.update();
        assert!((v - 0.005).abs() < 1e-12 && (w - 0.05).abs() < 1e-12);
        for _ in 0..100 {
            t.update();
        }
        assert_eq!((t.v, t.w), (0.22, 0.3));
        assert!(!t.key(b'q', 0.22, 2.84));
        t.key(b's', 0.22, 2.84);
        assert_eq!(t, Teleop::default());
        for _ in 0..40 {
            t.key(b'd', 0.22, 2.84);
        }
        assert_eq!(t.target_w, -2.84);
    }

    #[test]
    fn the_core_commands_at_its_rate_ramps_on_keys_and_stops_at_the_end() {
        use beamflow_kit::{Harness, Step};
        let p = Params::parse(&serde_json::json!({})).expect("defaults");
        let mut h = Harness::new(TeleopCore::new(&p));
        h.start();
        let ms = Duration::from_millis(1);
        let cmds = |out: Vec<TeleopOut>| -> Vec<(u64, f64)> {
            out.into_iter()
                .filter_map(|o| match o {
                    TeleopOut::Cmd(t) => Some((t.header.stamp_ns / 1_000_000, t.linear[0])),
                    TeleopOut::Say(_) => None,
                })
                .collect()
        };
        // At once, then every 100 ms (10 Hz), at rest.
        assert_eq!(
            cmds(h.advance(250 * ms)),
            [(0, 0.0), (100, 0.0), (200, 0.0)]
        );
        let said = h.input(b'w');
        assert_eq!(
            said,
            [TeleopOut::Say(
                "currently:\tlinear vel 0.01\t angular vel 0.0".into()
            )]
        );
        assert!(h.input(b'?').is_empty(), "not a driving key");
        h.input(b'w');
        // Half a step per command toward 0.02 m/s.
        let out = cmds(h.advance(200 * ms));
        assert_eq!(out.len(), 2);
        assert!((out[0].1 - 0.005).abs() < 1e-12 && (out[1].1 - 0.01).abs() < 1e-12);
        // A late timer: one command, then on the grid again from there.
        let late_at = h.now();
        h.core.next = Some(late_at - 350 * ms);
        assert_eq!(cmds(h.advance(ms)).len(), 1);
        assert_eq!(h.core.next_timer(), Some(late_at + 100 * ms));
        // Stopping: a last command at rest.
        let last = cmds(h.stop());
        assert_eq!(last.len(), 1);
        assert_eq!(last[0].1, 0.0);
    }
}
