//! What every beamflow node shares: the environment the launcher hands it, the Zenoh session,
//! typed ports with counters, typed parameters, graceful shutdown and the stats stream.
//!
//! A node kind is a [`KindSpec`]: its ports with their schemas (so `beamflow check` can verify
//! the wiring before anything starts), a parameter check, and an async `run` that takes a
//! [`Node`]. The node's logic lives in a pure `step` of its own crate; `run` only opens ports and
//! moves samples between them and `step`.
//!
//! Only this crate (and the launcher) talk to Zenoh directly; `messages` and `robots` know
//! nothing of it.

mod env;
mod node;
mod params;
mod ports;
mod session;
mod shutdown;
mod spec;

pub use env::{NodeEnv, env_vars};
pub use node::{ClockOut, Node, init_tracing, run_node};
pub use params::{ParamError, parse_params};
pub use ports::{CallbackInput, Input, Output, PortCounters};
pub use session::{ZenohScope, open_session, scope_config};
pub use shutdown::Shutdown;
pub use spec::{KindSpec, PortSpec, RunFn, RunFuture};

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

/// Re-export of the Zenoh crate the kit is built against, for nodes that need more.
pub use zenoh;
