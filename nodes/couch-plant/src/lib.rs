//! `couch-plant`: the RoboCouch (`beamflow_treatment::couch`, the report's "6-DOF SCARA-based
//! couch"), simulated: its six joints move toward the commanded ones at no more than each
//! joint's speed limit, clamped to the joint limits, on the arm plant's clock.
//!
//! - **Clock.** Every `clock` sample (the arm's state) advances the couch to that sample's time;
//!   the couch publishes its `state` every `period_ms` of simulation time (10 ms: 100 Hz), frame
//!   `couch`, joints in `COUCH_JOINTS` order (lift in m, the rest in rad).
//! - **Command** (`command`, a `JointSetpoint` of six positions): each joint moves toward it at
//!   its speed limit (`CouchModel::default`: 20 mm/s lift, 3°/s the axes — assumptions, stated
//!   there); a command outside the joint limits is clamped to them and counted; one with the
//!   wrong length or a non-finite value is rejected and counted, and the couch keeps the last
//!   good one.
//! - **Interlock.** With `proximity` wired, the couch stops where it is while the monitor's
//!   interlock is raised or the monitor has been silent for `proximity_stale_ms` (and before
//!   its first word), as the arm does: "the monitor stops both".

use std::time::Duration;

use beamflow_kit::{KindSpec, Node, Outbox, ParamError, PortSpec, Step, parse_params};
use beamflow_messages::{Header, JointSetpoint, JointState, Message, Proximity};
use beamflow_treatment::couch::{COUCH_DOF, CouchModel, CouchQ};
use serde::{Deserialize, Serialize};

/// Parameters.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// The couch's joints at the start, m and rad (`beamflow_treatment::couch::HOME`: the room
    /// file's couch pose).
    #[serde(default = "default_home")]
    pub home: [f64; COUCH_DOF],
    /// State period, ms of simulation time.
    #[serde(default = "default_period")]
    pub period_ms: u64,
    /// With `proximity` wired: the monitor's silence for this long holds the couch, ms.
    #[serde(default = "default_stale")]
    pub proximity_stale_ms: u64,
    /// Run summary (JSON), if anywhere.
    #[serde(default)]
    pub summary_path: Option<String>,
}

fn default_home() -> [f64; COUCH_DOF] {
    beamflow_treatment::couch::HOME
}
fn default_period() -> u64 {
    10
}
fn default_stale() -> u64 {
    50
}

impl Params {
    /// Parses and range-checks.
    pub fn parse(value: &serde_json::Value) -> Result<Self, ParamError> {
        let p: Params = parse_params(value)?;
        let m = CouchModel::default();
        for (i, v) in p.home.iter().enumerate() {
            if !(v.is_finite() && *v >= m.lower[i] && *v <= m.upper[i]) {
                return Err(ParamError::at(
                    "home",
                    format!("joint {i} outside its limits"),
                ));
            }
        }
        if p.period_ms == 0 || p.proximity_stale_ms == 0 {
            return Err(ParamError::at(
                "period_ms",
                "period_ms and proximity_stale_ms must be > 0",
            ));
        }
        Ok(p)
    }
}

/// The kind.
pub static SPEC: KindSpec = KindSpec {
    kind: "couch-plant",
    summary: "the RoboCouch simulated: six joints toward the command within speed and joint limits; holds on the interlock",
    inputs: &[
        PortSpec {
            name: "clock",
            schema: JointState::SCHEMA,
            required: true,
            doc: "the arm plant's state: its stamps are the couch's clock",
        },
        PortSpec {
            name: "command",
            schema: JointSetpoint::SCHEMA,
            required: false,
            doc: "the couch joints to go to (positions only)",
        },
        PortSpec {
            name: "proximity",
            schema: Proximity::SCHEMA,
            required: false,
            doc: "the proximity monitor: its interlock (or its silence) stops the couch",
        },
    ],
    outputs: &[PortSpec {
        name: "state",
        schema: JointState::SCHEMA,
        required: false,
        doc: "the couch joints (lift m, the rest rad), frame `couch`",
    }],
    clock: None,
    recorder: false,
    terminal: false,
    hardware: false,
    open_ports: false,
    finite_source: false,
    check_params,
    run,
};

beamflow_kit::kind_entry_points!(Params, run_node);

/// An input.
#[derive(Debug, Clone)]
pub enum CouchIn {
    /// A clock sample.
    Clock(JointState),
    /// A command.
    Command(JointSetpoint),
    /// The monitor's word.
    Proximity(Proximity),
}

/// What the couch counted.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct CouchSummary {
    /// States published.
    pub states: u64,
    /// Commands taken.
    pub commands: u64,
    /// Commands rejected (wrong length, non-finite).
    pub rejected: u64,
    /// Commands clamped to the joint limits.
    pub clamped: u64,
    /// Time held by the interlock, s.
    pub held_s: f64,
    /// The joints at the end.
    pub final_q: Vec<f64>,
}

/// The couch's core.
pub struct Couch {
    model: CouchModel,
    p: Params,
    q: CouchQ,
    goal: CouchQ,
    last_t_ns: Option<u64>,
    next_publish_ns: u64,
    proximity: Option<(u64, bool)>,
    proximity_wired: bool,
    /// What it counted.
    pub summary: CouchSummary,
}

impl Couch {
    /// A couch at `p.home`.
    pub fn new(p: Params) -> Self {
        Self {
            model: CouchModel::default(),
            q: p.home,
            goal: p.home,
            p,
            last_t_ns: None,
            next_publish_ns: 0,
            proximity: None,
            proximity_wired: false,
            summary: CouchSummary::default(),
        }
    }

    /// The proximity port is wired.
    pub fn expect_proximity(&mut self) {
        self.proximity_wired = true;
    }

    fn held(&self, t_ns: u64) -> bool {
        self.proximity_wired
            && match self.proximity {
                None => true,
                Some((stamp, on)) => {
                    on || t_ns.saturating_sub(stamp) > self.p.proximity_stale_ms * 1_000_000
                }
            }
    }

    fn command(&mut self, c: &JointSetpoint) {
        if c.position.len() != COUCH_DOF || c.position.iter().any(|v| !v.is_finite()) {
            self.summary.rejected += 1;
            tracing::warn!(
                "couch-plant: a command of {} joints rejected",
                c.position.len()
            );
            return;
        }
        let mut clamped = false;
        for i in 0..COUCH_DOF {
            let v = c.position[i].clamp(self.model.lower[i], self.model.upper[i]);
            clamped |= v != c.position[i];
            self.goal[i] = v;
        }
        self.summary.commands += 1;
        self.summary.clamped += u64::from(clamped);
    }

    fn clock(&mut self, s: &JointState, out: &mut Outbox<JointState>) {
        let t = s.header.stamp_ns;
        if self.last_t_ns.is_some_and(|l| t <= l) {
            return;
        }
        let dt = self.last_t_ns.map_or(0.0, |l| (t - l) as f64 * 1e-9);
        self.last_t_ns = Some(t);
        let held = self.held(t);
        let mut qd = [0.0; COUCH_DOF];
        if held {
            self.summary.held_s += dt;
        } else if dt > 0.0 {
            for (i, v) in qd.iter_mut().enumerate() {
                let step = (self.goal[i] - self.q[i])
                    .clamp(-self.model.speed[i] * dt, self.model.speed[i] * dt);
                self.q[i] += step;
                *v = step / dt;
            }
        }
        if t >= self.next_publish_ns {
            self.next_publish_ns = t + self.p.period_ms * 1_000_000;
            self.summary.states += 1;
            out.emit(JointState {
                header: Header::new(t, "couch"),
                position: self.q.to_vec(),
                velocity: qd.to_vec(),
                effort: vec![0.0; COUCH_DOF],
                safety: None,
            });
        }
    }
}

impl Step for Couch {
    type In = CouchIn;
    type Out = JointState;

    fn on_input(&mut self, _now: Duration, input: CouchIn, out: &mut Outbox<JointState>) {
        match input {
            CouchIn::Clock(s) => self.clock(&s, out),
            CouchIn::Command(c) => self.command(&c),
            CouchIn::Proximity(p) => {
                self.proximity_wired = true;
                if self.proximity.is_none_or(|(t, _)| p.header.stamp_ns >= t) {
                    self.proximity = Some((p.header.stamp_ns, p.interlock));
                }
            }
        }
    }
}

async fn run_node(node: Node) -> anyhow::Result<()> {
    let mut p = Params::parse(&node.env().params).map_err(|e| anyhow::anyhow!("{e}"))?;
    // A `max_age` on the proximity input is its stale timeout (in simulated time).
    if let Some(age) = node.max_age("proximity") {
        p.proximity_stale_ms = (age.as_millis() as u64).max(1);
    }
    let summary_path = p.summary_path.clone();
    let mut couch = Couch::new(p);
    if node.env().inputs.contains_key("proximity") {
        couch.expect_proximity();
    }
    let mut out = node.output::<JointState>("state").await?;
    let mut driver = node.driver(couch, move |mut m| out.publish_now(&mut m));
    driver.input_opt("command", CouchIn::Command).await?;
    driver.input_opt("proximity", CouchIn::Proximity).await?;
    driver.input("clock", CouchIn::Clock).await?;
    let mut core = driver.run().await?;
    core.summary.final_q = core.q.to_vec();
    println!(
        "couch-plant summary: {}",
        serde_json::to_string(&core.summary).unwrap_or_default()
    );
    if let Some(path) = summary_path {
        node.write_summary(&path, &core.summary)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use beamflow_kit::Harness;

    fn clock(ms: u64) -> CouchIn {
        CouchIn::Clock(JointState {
            header: Header::new(ms * 1_000_000, "world"),
            ..Default::default()
        })
    }

    #[test]
    fn the_couch_moves_at_its_speed_limits_clamps_bad_commands_and_stops_on_the_interlock() {
        let p = Params::parse(&serde_json::json!({})).expect("params");
        let home = p.home;
        let mut h = Harness::new(Couch::new(p));
        h.core.expect_proximity();
        let clear = |ms: u64, on: bool| {
            CouchIn::Proximity(Proximity {
                header: Header::new(ms * 1_000_000, "world"),
                interlock: on,
                ..Default::default()
            })
        };
        // Lift 0.1 m up: 20 mm/s, so 20 mm after 1 s; the shoulder beyond its limit: clamped.
        let mut goal = home.to_vec();
        goal[0] += 0.1;
        goal[1] = -10.0;
        h.input(CouchIn::Command(JointSetpoint {
            position: goal,
            velocity: vec![0.0; 6],
            ..Default::default()
        }));
        assert_eq!((h.core.summary.commands, h.core.summary.clamped), (1, 1));
        let mut states = 0;
        for ms in 0..=1000 {
            h.input(clear(ms, false));
            states += h.input(clock(ms)).len();
        }
        assert_eq!(states, 101, "every 10 ms");
        assert!(
            (h.core.q[0] - home[0] - 0.02).abs() < 1e-9,
            "{}",
            h.core.q[0]
        );
        assert!(
            (h.core.q[1] - home[1]).abs() > 0.05 - 1e-9,
            "the shoulder moves at 3°/s too"
        );
        // Interlocked: it stops where it is.
        let before = h.core.q;
        for ms in 1001..=1500 {
            h.input(clear(ms, true));
            h.input(clock(ms));
        }
        assert_eq!(h.core.q, before);
        assert!((h.core.summary.held_s - 0.5).abs() < 1e-9);
        // A bad command is rejected and the last good one kept.
        h.input(CouchIn::Command(JointSetpoint {
            position: vec![f64::NAN; 6],
            velocity: vec![0.0; 6],
            ..Default::default()
        }));
        assert_eq!(h.core.summary.rejected, 1);
        assert_eq!(h.core.goal[0], home[0] + 0.1);
    }
}
