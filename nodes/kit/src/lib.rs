//! What every beamflow node shares: the environment the launcher hands it, the Zenoh session,
//! typed ports with counters, typed parameters, graceful shutdown and the stats stream.
//!
//! A node kind is a [`KindSpec`]: its ports with their schemas (so `beamflow check` can verify
//! the wiring before anything starts), a parameter check, and an async `run` that takes a
//! [`Node`]. The node's logic is a [`Step`] of its own crate — inputs in, outputs out, time passed
//! in, no network, no wall clock — and `run` hands it to the kit's [`Driver`], which wires the
//! ports, fires its timers from the kit's [`Clock`] and turns its failure into the node's. Its
//! tests drive the same core with a [`Harness`] on a [`MockClock`].
//!
//! Only this crate (and the launcher) talk to Zenoh directly; `messages` and `robots` know
//! nothing of it.

#![warn(missing_docs)]

mod clock;
mod decoded;
mod env;
mod inline;
mod keep;
mod node;
mod offer;
mod params;
mod ports;
mod run;
mod schedule;
mod session;
mod shutdown;
mod spec;
mod step;
mod watch;

pub use clock::{Clock, MockClock, WallClock};
pub use env::{NodeEnv, env_vars};
pub use keep::{Keep, next_tick, wall_ns};
pub use node::{ClockOut, Node};
pub use params::{ParamError, parse_params};
pub use ports::{CallbackInput, Input, Output, PortCounters, RawOutput};
pub use run::{init_tracing, run_group, run_node};
pub use schedule::{Scheduled, StateQueue};
pub use session::{
    TX_PRIORITIES, TX_QUEUE_BATCHES, TX_WAIT_BEFORE_DROP_US, ZenohScope, open_session,
    scope_config, tx_queue,
};
pub use shutdown::Shutdown;
pub use spec::{KindSpec, PortSpec, RunFn, RunFuture};
pub use step::{CoreHandle, Driver, Feeder, Harness, Offer, OfferDue, Outbox, Step};
pub use watch::{Watch, WatchEvent};

/// How a plant paces its ticks (design, "Time"): the plant of each system is its clock.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TimeMode {
    /// Wait for each tick's answer before stepping: results do not depend on machine load.
    #[default]
    Lockstep,
    /// Pace ticks to wall time × `speed`; a late answer is a missed deadline.
    Realtime,
}

/// Part `n` of a recording saved in parts (the mirror's `part_minutes`): part 1 is `first`
/// itself, part n ≥ 2 is `FILE.part<n>.rrd` beside it. The mirror writes them and the launcher
/// lists them with this one rule.
pub fn recording_part(first: &std::path::Path, n: usize) -> std::path::PathBuf {
    if n <= 1 {
        return first.to_path_buf();
    }
    let stem = first
        .file_stem()
        .map(|s| s.to_string_lossy())
        .unwrap_or_default();
    first.with_file_name(format!("{stem}.part{n}.rrd"))
}

/// Re-export of the Zenoh crate the kit is built against, for nodes that need more.
pub use zenoh;

#[cfg(test)]
mod tests {
    use std::path::Path;

    #[test]
    fn recording_parts_are_named_beside_the_first() {
        let first = Path::new("out/beamflow.rrd");
        assert_eq!(super::recording_part(first, 1), first);
        assert_eq!(
            super::recording_part(first, 3),
            Path::new("out/beamflow.part3.rrd")
        );
    }
}
