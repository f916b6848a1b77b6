//! Opening the Zenoh session of a node or of the launcher.

use serde::{Deserialize, Serialize};

/// How a process reaches the dataflow's Zenoh network.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub enum ZenohScope {
    /// The isolated scope of one run: connect to these loopback endpoints, no multicast.
    Connect(Vec<String>),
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
            Ok(config)
        }
    }
}

/// Opens a Zenoh session for `scope`.
pub async fn open_session(scope: &ZenohScope) -> anyhow::Result<zenoh::Session> {
    let config =
        scope_config(scope).map_err(|e| anyhow::anyhow!("zenoh config for {scope:?}: {e}"))?;
    zenoh::open(config)
        .await
        .map_err(|e| anyhow::anyhow!("opening the zenoh session ({scope:?}): {e}"))
}
