//! The arm's own safe state: what a real arm controller does when its commands stop (issue 16).
//!
//! - **Command timeout.** No valid effort for `timeout_ticks` ticks (the controller died, froze,
//!   or its link went) stops the arm. Until then the last valid effort is applied, as before.
//!   KUKA's RSI stops the robot after `eERXmaxLatePackages` late answers in a row (KUKA.Ethernet
//!   RSI XML 1.2 manual); Mecademic's robots stop on their `ConnectionWatchdog` timeout.
//! - **Stop of category 1** (IEC 60204-1 §9.2.2: a controlled stop with the drives powered,
//!   then the brakes): every joint is decelerated as fast as the torque limits allow, all by
//!   one factor so that the tool stays on its path ("path-maintaining" braking), then the
//!   brakes hold the arm where it stopped ([`SafetyCode::Braked`]).
//! - **Takeover.** The brakes release only when a controller has answered `resume_ticks` ticks
//!   with no refusal between them and no silence as long as the command timeout (a tick missed
//!   under load is a late answer, not a lost controller: with every miss resetting the count,
//!   a real-time run in the closed scope, 5 to 24 % of its answers late, stayed braked for 7.8 s
//!   of 8), each effort within `takeover_fraction` of every joint's torque limit of
//!   the torque that holds the arm where it is (gravity: the braked arm is at rest). A
//!   controller that restarts from the measured state (the PID does, on a state that is not
//!   `ok`) asks exactly that; one that would jerk the arm toward an old setpoint is refused,
//!   counted, and the arm stays braked.
//! - The arm also starts braked, "waiting for a controller", and is taken over the same way.
//! - **Speed monitor.** A step that would end with a joint faster than `speed_fraction` of its
//!   speed limit is not taken: the arm brakes from where it is, as after a timeout, and the
//!   stop says which joint and how fast ([`overspeed`]). A real arm's safety controller
//!   watches each axis's speed and stops the arm past a set limit (KUKA's axis-specific
//!   velocity monitoring in KUKA.SafeOperation; category 1 stops of IEC 60204-1 §9.2.2 as
//!   above). The plant sees a joint's speed once a tick, and a wrist joint can pass its
//!   limit within one (θ7, from rest with every joint at its full torque, reached 1.6× its
//!   limit in one tick), so it checks the end of each step before taking it.

use beamflow_messages::{Header, SafetyCode, SafetyState};
use beamflow_robots::arm::{ArmModel, ArmState, JVec, gravity_torques, rnea};

/// Joint speed under which a braking joint counts as stopped, rad/s (the brakes then hold it).
pub const STOPPED_RAD_S: f64 = 1e-4;

/// The safety parameters, in ticks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyParams {
    /// Ticks without a valid effort that stop the arm.
    pub timeout_ticks: u64,
    /// Holding answers (no refusal, no silence of `timeout_ticks` between) that release the
    /// brakes.
    pub resume_ticks: u64,
    /// How far from the holding torque a takeover effort may be, as a fraction of each joint's
    /// torque limit.
    pub takeover_fraction: f64,
    /// The speed monitor's threshold, as a fraction of each joint's speed limit (`INFINITY`:
    /// off, for tests of what lies behind it).
    pub speed_fraction: f64,
}

/// What a tick's answer was.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Answer {
    None,
    /// Valid, applied (the arm is under command).
    Valid,
    /// Valid and holding: counts toward the takeover.
    Takeover,
    /// Valid but not holding: refused.
    Refused,
}

/// What the plant does with a tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Integrate with the commanded effort.
    Command,
    /// The brakes release on this tick: integrate with the takeover's effort.
    Release,
    /// Brake: integrate with the braking torque.
    Brake,
    /// The brakes hold: nothing moves.
    Hold,
}

/// The watchdog and its state machine.
#[derive(Debug, Clone)]
pub struct Watchdog {
    p: SafetyParams,
    dt_ns: u64,
    code: SafetyCode,
    cause: String,
    since_tick: u64,
    last_valid_tick: u64,
    last_effort_ns: u64,
    answer: Answer,
    in_row: u64,
    /// Ticks since the last takeover answer (braked).
    gap: u64,
    /// Stops so far (not counting the start).
    pub stops: u64,
    /// Ticks whose answer was refused as a takeover.
    pub refused: u64,
    /// Ticks spent braking or braked after a stop.
    pub stopped_ticks: u64,
    /// Longest run of ticks without a valid answer while under command.
    pub longest_silence_ticks: u64,
    /// Stops by the speed monitor (counted in `stops` too).
    pub overspeed_stops: u64,
    changed: bool,
}

impl Watchdog {
    /// A watchdog with `p`, ticks of `dt_ns`; the arm starts braked.
    pub fn new(p: SafetyParams, dt_ns: u64) -> Self {
        Self {
            p,
            dt_ns,
            code: SafetyCode::Braked,
            cause: "waiting for a controller".into(),
            since_tick: 0,
            last_valid_tick: 0,
            last_effort_ns: 0,
            answer: Answer::None,
            in_row: 0,
            gap: 0,
            stops: 0,
            refused: 0,
            stopped_ticks: 0,
            longest_silence_ticks: 0,
            overspeed_stops: 0,
            changed: true,
        }
    }

    /// The current code.
    pub fn code(&self) -> SafetyCode {
        self.code
    }

    /// How far from the holding torque a takeover effort may be (fraction of the limits).
    pub fn takeover_fraction(&self) -> f64 {
        self.p.takeover_fraction
    }

    /// Whether efforts are applied.
    pub fn under_command(&self) -> bool {
        self.code == SafetyCode::Ok
    }

    /// A valid effort answered this tick: applied (under command) or, when braked, counted
    /// toward the takeover if `holding`.
    pub fn valid(&mut self, stamp_ns: u64, holding: bool) {
        self.answer = if self.under_command() {
            self.last_effort_ns = stamp_ns;
            Answer::Valid
        } else if holding {
            self.last_effort_ns = stamp_ns;
            Answer::Takeover
        } else {
            Answer::Refused
        };
    }

    /// Before integrating tick `k` (the step from state k to k + 1): takes this tick's answer,
    /// changes state, and says what to do. `stopped` says whether every joint is at rest.
    pub fn before_step(&mut self, k: u64, stopped: bool) -> Mode {
        let answer = std::mem::replace(&mut self.answer, Answer::None);
        match answer {
            Answer::Valid => self.last_valid_tick = k,
            Answer::Takeover => {
                self.in_row += 1;
                self.gap = 0;
            }
            Answer::Refused => {
                self.in_row = 0;
                self.refused += 1;
            }
            // A late answer is not a lost controller: the row goes on unless the silence is
            // as long as the one that stops the arm.
            Answer::None => {
                self.gap += 1;
                if self.gap >= self.p.timeout_ticks {
                    self.in_row = 0;
                }
            }
        }
        match self.code {
            SafetyCode::Ok => {
                let silence = k - self.last_valid_tick;
                self.longest_silence_ticks = self.longest_silence_ticks.max(silence);
                if silence >= self.p.timeout_ticks {
                    self.stops += 1;
                    let ms = silence as f64 * self.dt_ns as f64 * 1e-6;
                    self.enter(
                        SafetyCode::Braking,
                        format!("no valid effort for {ms:.0} ms"),
                        k,
                    );
                }
            }
            SafetyCode::Braking if stopped => {
                let cause = std::mem::take(&mut self.cause);
                self.enter(SafetyCode::Braked, cause, k);
            }
            SafetyCode::Braked | SafetyCode::Unknown if self.in_row >= self.p.resume_ticks => {
                self.enter(SafetyCode::Ok, String::new(), k);
                self.last_valid_tick = k;
                self.in_row = 0;
                return Mode::Release;
            }
            _ => {}
        }
        if self.code != SafetyCode::Ok && self.stops > 0 {
            self.stopped_ticks += 1;
        }
        match self.code {
            SafetyCode::Ok => Mode::Command,
            SafetyCode::Braking => Mode::Brake,
            _ => Mode::Hold,
        }
    }

    /// The speed monitor's threshold (fraction of each speed limit).
    pub fn speed_fraction(&self) -> f64 {
        self.p.speed_fraction
    }

    /// The speed monitor tripped on tick `k`'s step (`cause` says how): the arm brakes from
    /// where it is, on this tick.
    pub fn overspeed(&mut self, k: u64, cause: String) {
        self.stops += 1;
        self.overspeed_stops += 1;
        self.stopped_ticks += 1;
        self.enter(SafetyCode::Braking, cause, k);
    }

    fn enter(&mut self, code: SafetyCode, cause: String, k: u64) {
        self.code = code;
        self.cause = cause;
        self.since_tick = k;
        self.changed = true;
    }

    /// Whether the state changed since the last [`Watchdog::message`] (then it goes out now).
    pub fn changed(&self) -> bool {
        self.changed
    }

    /// The state as a message, stamped with tick `k`'s time.
    pub fn message(&mut self, k: u64) -> SafetyState {
        self.changed = false;
        SafetyState {
            header: Header::new(k * self.dt_ns, "world"),
            state: self.code,
            cause: self.cause.clone(),
            since_ns: self.since_tick * self.dt_ns,
            last_effort_ns: self.last_effort_ns,
            stops: self.stops,
        }
    }
}

/// Whether `effort` holds the arm at rest at `q`: within `fraction` of each joint's torque
/// limit of the gravity torque there.
pub fn holds(model: &ArmModel, q: &JVec, effort: &[f64], fraction: f64) -> bool {
    let g = gravity_torques(model, q);
    let limits = model.effort_limits();
    effort
        .iter()
        .enumerate()
        .all(|(i, e)| (e - g[i]).abs() <= fraction * limits[i])
}

/// What the speed monitor says of a step that ends at `next`: the joint furthest past
/// `fraction` of its speed limit, as a stop's cause, or `None` when every joint is within it.
pub fn overspeed(model: &ArmModel, next: &ArmState, fraction: f64) -> Option<String> {
    let (mut worst, mut ratio) = (None, fraction);
    for (i, j) in model.joints.iter().enumerate() {
        let r = next.qd[i].abs() / j.limits.velocity_rad_s;
        // NaN (a step the dynamics could not take) trips it too.
        if r > ratio || r.is_nan() {
            (worst, ratio) = (Some(i), if r.is_nan() { f64::INFINITY } else { r });
        }
    }
    worst.map(|i| {
        let j = &model.joints[i];
        format!(
            "speed monitor: {} would reach {:.3} rad/s, {:.1} % of its {:.3} rad/s limit",
            j.name,
            next.qd[i].abs(),
            100.0 * ratio,
            j.limits.velocity_rad_s
        )
    })
}

/// The braking torque at `s` over a tick of `dt_s`: the inverse dynamics of stopping every joint
/// within the tick, `τ = M(q)(−q̇/dt) + C(q, q̇)q̇ + g(q) + D q̇`, with the deceleration part
/// scaled down by one factor for all joints until every torque is within its limit (so the
/// joints stop together and the tool keeps its path), then clamped (a joint whose limit cannot
/// even hold it against gravity).
pub fn braking_torque(model: &ArmModel, s: &ArmState, dt_s: f64) -> JVec {
    let n = model.dof();
    let zero = JVec::zeros();
    let mut hold = rnea(model, &s.q, &s.qd, &zero, true);
    for (i, j) in model.joints.iter().enumerate().take(n) {
        hold[i] += j.damping_nms_rad * s.qd[i];
    }
    let decel = rnea(model, &s.q, &zero, &(-s.qd / dt_s), false);
    let limits = model.effort_limits();
    let mut scale: f64 = 1.0;
    for i in 0..n {
        let (h, a, l) = (hold[i], decel[i], limits[i]);
        if a > 0.0 {
            scale = scale.min((l - h) / a);
        } else if a < 0.0 {
            scale = scale.min((l + h) / -a);
        }
    }
    let scale = scale.clamp(0.0, 1.0);
    let mut tau = hold + decel * scale;
    for i in 0..n {
        tau[i] = tau[i].clamp(-limits[i], limits[i]);
    }
    tau
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: SafetyParams = SafetyParams {
        timeout_ticks: 10,
        resume_ticks: 3,
        takeover_fraction: 0.1,
        speed_fraction: 1.0,
    };

    fn taken_over() -> Watchdog {
        let mut w = Watchdog::new(P, 1_000_000);
        assert_eq!(w.code(), SafetyCode::Braked, "starts braked");
        for k in 0..3 {
            w.valid(k, true);
            assert_eq!(
                w.before_step(k, true),
                if k < 2 { Mode::Hold } else { Mode::Release }
            );
        }
        assert_eq!(w.stops, 0);
        w
    }

    #[test]
    fn silence_of_the_timeout_stops_the_arm_and_not_before() {
        let mut w = taken_over();
        for k in 3..12 {
            assert_eq!(w.before_step(k, false), Mode::Command, "tick {k}");
        }
        assert_eq!(
            w.before_step(12, false),
            Mode::Brake,
            "10 ticks after the last answer"
        );
        assert_eq!(w.stops, 1);
        let m = w.message(12);
        assert_eq!((m.state, m.since_ns), (SafetyCode::Braking, 12_000_000));
        assert_eq!(m.cause, "no valid effort for 10 ms");
        assert_eq!(w.before_step(13, true), Mode::Hold, "stopped: braked");
        assert_eq!(w.message(13).cause, "no valid effort for 10 ms");
    }

    #[test]
    fn only_a_steady_holding_controller_releases_the_brakes() {
        let mut w = taken_over();
        for k in 3..14 {
            w.before_step(k, true);
        }
        assert_eq!(w.code(), SafetyCode::Braked);
        // Two holding answers, a refused one, one: no release.
        let mut k = 14;
        for answer in [Some(true), Some(true), Some(false), Some(true)] {
            if let Some(h) = answer {
                w.valid(k, h);
            }
            assert_eq!(w.before_step(k, true), Mode::Hold, "tick {k}");
            k += 1;
        }
        assert_eq!(w.refused, 1);
        // A silence as long as the timeout starts the count again.
        for _ in 0..P.timeout_ticks {
            assert_eq!(w.before_step(k, true), Mode::Hold);
            k += 1;
        }
        w.valid(k, true);
        assert_eq!(w.before_step(k, true), Mode::Hold);
        k += 1;
        // A late answer (a missed tick) does not: one, a miss, and a third release.
        w.valid(k, true);
        assert_eq!(w.before_step(k, true), Mode::Hold);
        k += 1;
        assert_eq!(w.before_step(k, true), Mode::Hold, "a late answer");
        k += 1;
        w.valid(k, true);
        assert_eq!(w.before_step(k, true), Mode::Release);
        assert!(w.changed());
        assert_eq!(w.message(k).state, SafetyCode::Ok);
        assert!(w.stopped_ticks > 0);
    }
}
