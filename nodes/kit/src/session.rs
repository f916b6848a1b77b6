//! Opening the Zenoh session of a node or of the launcher.

use serde::{Deserialize, Serialize};

/// How a process reaches the dataflow's Zenoh network.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub enum ZenohScope {
    /// The isolated scope of one run: connect to these loopback endpoints, no multicast.
    Connect(Vec<String>),
    /// A client of the run's router at these endpoints: a node on another machine, whose
    /// every sample goes through the router (peers would mesh over loopback addresses that
    /// another machine cannot reach).
    Client(Vec<String>),
    /// A user's Zenoh config file (an existing network, e.g. a `zenohd` router).
    ConfigFile(String),
    /// Zenoh's defaults (multicast scouting on the local network).
    #[default]
    Default,
}

/// A Zenoh configuration for `scope`.
///
/// In an isolated scope every node is a peer that connects to the launcher's router, listens on
/// a free loopback port so peers can link directly (gossip), and never scouts by multicast, so
/// two runs on one machine never see each other.
pub fn scope_config(scope: &ZenohScope) -> zenoh::Result<zenoh::Config> {
    match scope {
        ZenohScope::ConfigFile(path) => zenoh::Config::from_file(path),
        ZenohScope::Default => Ok(zenoh::Config::default()),
        ZenohScope::Connect(endpoints) => {
            let mut config = zenoh::Config::default();
            config.insert_json5("mode", "\"peer\"")?;
            config.insert_json5("connect/endpoints", &serde_json::to_string(endpoints)?)?;
            config.insert_json5("listen/endpoints", "[\"tcp/127.0.0.1:0\"]")?;
            config.insert_json5("scouting/multicast/enabled", "false")?;
            tx_queue(&mut config)?;
            Ok(config)
        }
        ZenohScope::Client(endpoints) => {
            let mut config = zenoh::Config::default();
            config.insert_json5("mode", "\"client\"")?;
            config.insert_json5("connect/endpoints", &serde_json::to_string(endpoints)?)?;
            config.insert_json5("scouting/multicast/enabled", "false")?;
            tx_queue(&mut config)?;
            Ok(config)
        }
    }
}

/// The transmit queue of every link in an isolated scope: 16 batches per priority instead of
/// Zenoh's 2, and 10 ms instead of 1 ms before a droppable sample is dropped.
///
/// Zenoh drops a `CongestionControl::Drop` sample (the default for `put`) when no batch of its
/// link's queue frees up within `wait_before_drop` (DEFAULT_CONFIG.json5 of zenoh 1.10:
/// `transport/link/tx/queue`). On a 2-core machine under load, with the defaults, 1 to 2 of the
/// ACES log's 440 scans never reached the mapper in 3 of 8 runs (the odometry published just
/// before each scan always did); with these settings, 0 in 10. The likely mechanism, not
/// traced inside Zenoh: express samples take a batch each, and two batches run out while the
/// transmit task waits for a CPU. Which of the two settings matters was not measured apart.
/// A stuck subscriber still cannot stall a publisher for more than 10 ms a sample.
pub fn tx_queue(config: &mut zenoh::Config) -> zenoh::Result<()> {
    let q = "transport/link/tx/queue";
    for p in TX_PRIORITIES {
        config.insert_json5(&format!("{q}/size/{p}"), &TX_QUEUE_BATCHES.to_string())?;
    }
    config.insert_json5(
        &format!("{q}/congestion_control/drop/wait_before_drop"),
        &TX_WAIT_BEFORE_DROP_US.to_string(),
    )?;
    Ok(())
}

/// The priorities of a link's transmit queue (`transport/link/tx/queue/size/<priority>`).
pub const TX_PRIORITIES: [&str; 8] = [
    "control",
    "real_time",
    "interactive_high",
    "interactive_low",
    "data_high",
    "data",
    "data_low",
    "background",
];
/// Batches per priority in the transmit queue of an isolated scope ([`tx_queue`]).
pub const TX_QUEUE_BATCHES: u32 = 16;
/// How long a droppable sample waits for room before it is dropped, µs ([`tx_queue`]).
pub const TX_WAIT_BEFORE_DROP_US: u32 = 10_000;

/// Opens a Zenoh session for `scope`.
pub async fn open_session(scope: &ZenohScope) -> anyhow::Result<zenoh::Session> {
    let config =
        scope_config(scope).map_err(|e| anyhow::anyhow!("zenoh config for {scope:?}: {e}"))?;
    zenoh::open(config)
        .await
        .map_err(|e| anyhow::anyhow!("opening the zenoh session ({scope:?}): {e}"))
}
