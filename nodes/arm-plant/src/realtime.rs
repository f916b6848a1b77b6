//! The plant in realtime: a dedicated thread paces the ticks with the OS's high-resolution
//! sleep (tokio's timers have a 1 ms grain: at 1 kHz they made every deadline a coin toss),
//! and the effort callback drops each tick's answer into a slot. An answer missing at the
//! deadline is a missed tick (counted; the last effort is reused); the command watchdog
//! ([`crate::safety`]) stops the arm when they go on for the command timeout.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use beamflow_kit::{ClockOut, Output, Shutdown};
use beamflow_messages::{JointEffort, JointState, SafetyState};

use crate::{ArmPlant, CLOCK_DECIMATION};

/// Ticks behind the wall clock past which the plant pauses simulated time instead of catching
/// up (the command timeout's twenty periods at 1 kHz).
const PAUSE_AFTER_TICKS: u64 = 20;

/// The answer to the current realtime tick, filled by the effort callback.
pub struct Slot {
    expect_stamp: u64,
    sent: Instant,
    answer: Option<JointEffort>,
    latency_us: u32,
}

impl Default for Slot {
    fn default() -> Self {
        Self {
            expect_stamp: u64::MAX,
            sent: Instant::now(),
            answer: None,
            latency_us: 0,
        }
    }
}

impl Slot {
    /// The effort callback: keeps the first answer to the tick being waited for.
    pub fn offer(&mut self, e: JointEffort) {
        if e.header.stamp_ns == self.expect_stamp && self.answer.is_none() {
            self.latency_us = self.sent.elapsed().as_micros().min(u32::MAX as u128) as u32;
            self.answer = Some(e);
        }
    }
}

/// The outputs of the ticker.
pub struct Outs {
    /// `state`.
    pub state: Output<JointState>,
    /// `safety`.
    pub safety: Output<SafetyState>,
    /// The launcher's clock.
    pub clock: ClockOut,
    /// Keeps the state for a restart.
    pub keeper: crate::resume::Keeper,
}

/// Runs the ticks from tick `k0` until `stop`: `tick_ns` of wall time per `dt_ns` of
/// simulation. Returns the plant, the last tick and the answers' latencies, µs.
#[allow(clippy::too_many_arguments)]
pub fn run(
    mut plant: ArmPlant,
    mut outs: Outs,
    slot: Arc<Mutex<Slot>>,
    dt_ns: u64,
    tick_ns: u64,
    k0: u64,
    stop: Shutdown,
) -> anyhow::Result<(ArmPlant, u64, Vec<u32>)> {
    let mut latencies_us: Vec<u32> = Vec::new();
    let mut k: u64 = k0;
    // The deadline of tick k is t0 + (k + 1) ticks: from now on for a plant that goes on.
    let mut t0 = Instant::now() - Duration::from_nanos(tick_ns * k0);
    let behind_limit = Duration::from_nanos(tick_ns * PAUSE_AFTER_TICKS);
    loop {
        let stamp = k * dt_ns;
        let mut st = plant.state_message(k);
        {
            let mut s = slot.lock().map_err(|_| anyhow::anyhow!("slot poisoned"))?;
            s.expect_stamp = stamp;
            s.answer = None;
            s.sent = Instant::now();
        }
        if plant.safety.changed() || k.is_multiple_of(CLOCK_DECIMATION) {
            outs.safety.publish_now(&mut plant.safety.message(k))?;
        }
        outs.state.publish_now(&mut st)?;
        outs.keeper.note(k, &st);
        if k.is_multiple_of(CLOCK_DECIMATION) {
            outs.clock.publish(stamp);
        }
        let deadline = t0 + Duration::from_nanos(tick_ns * (k + 1));
        let now = Instant::now();
        if deadline > now {
            std::thread::sleep(deadline - now);
        } else if now - deadline > behind_limit {
            // Far behind the wall clock (the process was frozen or starved): the world
            // paused with it. Simulated time goes on from here rather than running the lost
            // ticks at once, uncontrolled, while no controller could answer them.
            let behind = now - deadline;
            t0 += behind;
            plant.counters.paused_ms += behind.as_millis() as u64;
        }
        let answer = {
            let mut s = slot.lock().map_err(|_| anyhow::anyhow!("slot poisoned"))?;
            s.expect_stamp = u64::MAX;
            s.answer.take().map(|e| (e, s.latency_us))
        };
        match answer {
            Some((e, us)) => {
                latencies_us.push(us);
                if !plant.command(&e) {
                    plant.counters.missed += 1;
                }
            }
            None => plant.counters.missed += 1,
        }
        plant.step();
        k += 1;
        if stop.is_set() {
            break;
        }
    }
    Ok((plant, k, latencies_us))
}
