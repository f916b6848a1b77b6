//! What a node says of itself: per-port counters, published once a second on
//! `<ns>/@beamflow/<id>/stats` and read by the launcher's report and `beamflow topic`.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::Header;
use crate::codec::{Invalid, Message};

/// Counters of one node port, part of [`NodeStats`].
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PortStats {
    /// Port name as the node declares it.
    pub port: String,
    /// Zenoh key the port is mapped to.
    pub key: String,
    /// `input` or `output`.
    pub direction: String,
    /// Schema name.
    pub schema: String,
    /// Samples received and accepted (inputs).
    pub received: u64,
    /// Samples published (outputs).
    pub published: u64,
    /// Samples rejected (wrong schema, malformed, invalid values).
    pub rejected: u64,
    /// Samples an input never received: the gaps in its senders' `seq` (each output numbers
    /// its samples 0, 1, 2, …; a restarted sender starts again from 0, which is no loss).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub lost: u64,
    /// The last rejection's reason.
    #[serde(default)]
    pub last_error: Option<String>,
    /// The input's `max_age` (ms), when the dataflow file gives it one: the kit watches it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_age_ms: Option<f64>,
    /// Times a watched input went silent for longer than `max_age` (an episode each).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub silences: u64,
    /// A watched input's longest time between two valid samples (ms of the kit's clock), or
    /// its current silence if that is longer; counted from its first valid sample.
    #[serde(default, skip_serializing_if = "is_zero_f64")]
    pub longest_gap_ms: f64,
}

fn is_zero(v: &u64) -> bool {
    *v == 0
}

fn is_zero_f64(v: &f64) -> bool {
    *v == 0.0
}

/// Per-node counters, published on `<ns>/@beamflow/<id>/stats` once a second.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct NodeStats {
    /// Header; `stamp_ns` is wall time since the node started.
    pub header: Header,
    /// Node id.
    pub node: String,
    /// Node kind.
    pub kind: String,
    /// One entry per port.
    pub ports: Vec<PortStats>,
}
message!(NodeStats, "beamflow/NodeStats/v1");

impl NodeStats {
    fn check_values(&self) -> Result<(), Invalid> {
        Ok(())
    }

    /// The counters of port `port`, if the node has it.
    pub fn port(&self, port: &str) -> Option<&PortStats> {
        self.ports.iter().find(|p| p.port == port)
    }
}
