//! The contract between the launcher and a node process: environment variables.
//!
//! Any executable can be a node: it reads these variables (all plain strings or JSON) and speaks
//! the keys and schemas they name. See the README's "Swapping a node for hardware".

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::session::ZenohScope;

/// Names of the environment variables the launcher sets for every node.
pub mod env_vars {
    /// The node's id in the dataflow.
    pub const ID: &str = "BEAMFLOW_NODE_ID";
    /// The node's kind (`target-motion`, ... or `command`).
    pub const KIND: &str = "BEAMFLOW_NODE_KIND";
    /// The dataflow's namespace (first key segment).
    pub const NAMESPACE: &str = "BEAMFLOW_NAMESPACE";
    /// JSON object: input port name → Zenoh key.
    pub const INPUTS: &str = "BEAMFLOW_INPUTS";
    /// JSON object: output port name → Zenoh key.
    pub const OUTPUTS: &str = "BEAMFLOW_OUTPUTS";
    /// JSON object: the node's `params` from the dataflow file.
    pub const PARAMS: &str = "BEAMFLOW_PARAMS";
    /// Key on which the node publishes its `NodeStats`.
    pub const STATS_KEY: &str = "BEAMFLOW_STATS_KEY";
    /// Comma-separated Zenoh endpoints to connect to (the isolated scope of the run).
    pub const ZENOH_CONNECT: &str = "BEAMFLOW_ZENOH_CONNECT";
    /// Path of a Zenoh config file to use instead (joining an existing Zenoh network).
    pub const ZENOH_CONFIG: &str = "BEAMFLOW_ZENOH_CONFIG";
    /// Comma-separated endpoints of the run's router, joined as a Zenoh client (a node on
    /// another machine, `machine:`).
    pub const ZENOH_CLIENT: &str = "BEAMFLOW_ZENOH_CLIENT";
    /// Pid of the launcher: the node stops when its parent is no longer this process.
    pub const LAUNCHER_PID: &str = "BEAMFLOW_LAUNCHER_PID";
    /// Folder of the dataflow file: relative paths in parameters resolve against it.
    pub const DATAFLOW_DIR: &str = "BEAMFLOW_DATAFLOW_DIR";
    /// Simulated time (ns) at which the run ends (`--for`): a lockstep clock stops there.
    pub const RUN_UNTIL_NS: &str = "BEAMFLOW_RUN_UNTIL_NS";
    /// For a process that runs several nodes (`beamflow group`): JSON array of their
    /// `NodeEnv`s; the other variables then describe the first.
    pub const GROUP: &str = "BEAMFLOW_GROUP";
    /// JSON object: output port → ids of the built-in nodes that read it (a clock waits for
    /// them to subscribe before its first tick).
    pub const READERS: &str = "BEAMFLOW_READERS";
    /// `1` when the run is lockstep (no clock of the dataflow paced by the wall clock): every
    /// output then blocks on a full link queue instead of dropping the sample.
    pub const RELIABLE: &str = "BEAMFLOW_RELIABLE";
    /// JSON object: input port → its `max_age` in ms, for the inputs the dataflow file gives
    /// one (a watchdog on that stream).
    pub const MAX_AGE_MS: &str = "BEAMFLOW_MAX_AGE_MS";
    /// A folder of the node's own for this run, kept across its restarts and removed when the
    /// run ends ([`crate::Keep`]: a simulated plant's physical state).
    pub const STATE_DIR: &str = "BEAMFLOW_STATE_DIR";
    /// Prefix of the per-port convenience variables `BEAMFLOW_INPUT_<PORT>=key`.
    pub const INPUT_PREFIX: &str = "BEAMFLOW_INPUT_";
    /// Prefix of the per-port convenience variables `BEAMFLOW_OUTPUT_<PORT>=key`.
    pub const OUTPUT_PREFIX: &str = "BEAMFLOW_OUTPUT_";
}

/// Everything a node process needs to know about its place in the dataflow.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct NodeEnv {
    /// Node id.
    pub id: String,
    /// Node kind.
    pub kind: String,
    /// Namespace.
    pub namespace: String,
    /// Input port → key.
    pub inputs: BTreeMap<String, String>,
    /// Output port → key.
    pub outputs: BTreeMap<String, String>,
    /// Parameters (JSON object).
    pub params: serde_json::Value,
    /// Stats key.
    pub stats_key: String,
    /// How to reach the dataflow's Zenoh network.
    pub zenoh: ZenohScope,
    /// Launcher pid to watch, when launched.
    pub launcher_pid: Option<u32>,
    /// Folder of the dataflow file (relative parameter paths resolve against it).
    pub dataflow_dir: Option<String>,
    /// Simulated time (ns) at which the run ends, when it has a length (`--for`). A clock node
    /// stops advancing there: a lockstep clock would otherwise run on, as fast as it can, after
    /// its work is done while another clock is still short of the end.
    pub run_until_ns: Option<u64>,
    /// Output port → ids of the built-in nodes the dataflow wires to it (they say they have
    /// subscribed with a liveliness token, [`crate::Node::wait_for_readers`]).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub readers: BTreeMap<String, Vec<String>>,
    /// The run is lockstep: outputs block on a full link queue (Zenoh's
    /// `CongestionControl::Block`) rather than drop, so no sample of the loop is lost to load
    /// and the run does not depend on it. Off (a realtime run), a stuck reader cannot stall a
    /// publisher: a sample waits at most 10 ms for room, then is dropped (`tx_queue`).
    #[serde(default)]
    pub reliable: bool,
    /// Input port → the age (ms of the kit's clock) past which its stream counts as silent
    /// (`max_age` in the dataflow file): the kit watches it ([`crate::Watch`]), and the node's
    /// core takes it as its own timeout for that stream ([`crate::Node::max_age`]).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub max_age_ms: BTreeMap<String, f64>,
    /// In a process shared with nodes pinned to other CPUs: the CPU whose delivery thread runs
    /// this node's callbacks (its lane, `crate::inline`; the first CPU of its `cpu_affinity`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lane_cpu: Option<usize>,
    /// The node's folder for what it keeps across its restarts in this run ([`crate::Keep`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state_dir: Option<String>,
}

/// Why the environment could not be read.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// A required variable is missing.
    #[error("environment variable {0} is not set (is this process started by `beamflow run`?)")]
    Missing(&'static str),
    /// A variable does not parse.
    #[error("environment variable {name} is not valid: {reason}")]
    Invalid {
        /// Variable name.
        name: &'static str,
        /// Parser's reason.
        reason: String,
    },
}

fn port_var(prefix: &str, port: &str) -> String {
    let upper: String = port
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_uppercase()
            } else {
                '_'
            }
        })
        .collect();
    format!("{prefix}{upper}")
}

impl NodeEnv {
    /// The `<namespace>/@beamflow/<id>/stats` key of a node.
    pub fn stats_key_of(namespace: &str, id: &str) -> String {
        format!("{namespace}/@beamflow/{id}/stats")
    }

    /// The variables to set for the node process.
    pub fn to_vars(&self) -> Vec<(String, String)> {
        use env_vars::*;
        let mut vars = vec![
            (ID.to_owned(), self.id.clone()),
            (KIND.to_owned(), self.kind.clone()),
            (NAMESPACE.to_owned(), self.namespace.clone()),
            (INPUTS.to_owned(), to_json(&self.inputs)),
            (OUTPUTS.to_owned(), to_json(&self.outputs)),
            (PARAMS.to_owned(), self.params.to_string()),
            (STATS_KEY.to_owned(), self.stats_key.clone()),
        ];
        match &self.zenoh {
            ZenohScope::Connect(endpoints) => {
                vars.push((ZENOH_CONNECT.to_owned(), endpoints.join(",")))
            }
            ZenohScope::Client(endpoints) => {
                vars.push((ZENOH_CLIENT.to_owned(), endpoints.join(",")))
            }
            ZenohScope::ConfigFile(path) => vars.push((ZENOH_CONFIG.to_owned(), path.clone())),
            ZenohScope::Default => {}
        }
        if let Some(pid) = self.launcher_pid {
            vars.push((LAUNCHER_PID.to_owned(), pid.to_string()));
        }
        if let Some(dir) = &self.dataflow_dir {
            vars.push((DATAFLOW_DIR.to_owned(), dir.clone()));
        }
        if let Some(until) = self.run_until_ns {
            vars.push((RUN_UNTIL_NS.to_owned(), until.to_string()));
        }
        if self.reliable {
            vars.push((RELIABLE.to_owned(), "1".to_owned()));
        }
        if let Some(dir) = &self.state_dir {
            vars.push((STATE_DIR.to_owned(), dir.clone()));
        }
        if !self.readers.is_empty() {
            vars.push((
                READERS.to_owned(),
                serde_json::to_string(&self.readers).unwrap_or_else(|_| "{}".to_owned()),
            ));
        }
        if !self.max_age_ms.is_empty() {
            vars.push((
                MAX_AGE_MS.to_owned(),
                serde_json::to_string(&self.max_age_ms).unwrap_or_else(|_| "{}".to_owned()),
            ));
        }
        for (port, key) in &self.inputs {
            vars.push((port_var(INPUT_PREFIX, port), key.clone()));
        }
        for (port, key) in &self.outputs {
            vars.push((port_var(OUTPUT_PREFIX, port), key.clone()));
        }
        vars
    }

    /// What the node keeps across its restarts ([`crate::Keep`]).
    pub fn keep(&self) -> crate::Keep {
        crate::Keep::new(self.state_dir.as_ref().map(std::path::PathBuf::from))
    }

    /// A path from the parameters: absolute as is, relative to the dataflow file's folder.
    pub fn resolve_path(&self, path: &str) -> std::path::PathBuf {
        let p = std::path::Path::new(path);
        match &self.dataflow_dir {
            Some(dir) if p.is_relative() => std::path::Path::new(dir).join(p),
            _ => p.to_path_buf(),
        }
    }

    /// Reads the environment the launcher set.
    pub fn from_process_env() -> Result<Self, EnvError> {
        Self::from_lookup(|name| std::env::var(name).ok())
    }

    /// Reads the variables through `get` (testable without touching the process environment).
    pub fn from_lookup(get: impl Fn(&str) -> Option<String>) -> Result<Self, EnvError> {
        use env_vars::*;
        let req = |name: &'static str| get(name).ok_or(EnvError::Missing(name));
        let parse_json =
            |name: &'static str, default: &str| -> Result<serde_json::Value, EnvError> {
                let text = get(name).unwrap_or_else(|| default.to_owned());
                serde_json::from_str(&text).map_err(|e| EnvError::Invalid {
                    name,
                    reason: e.to_string(),
                })
            };
        let ports = |name: &'static str| -> Result<BTreeMap<String, String>, EnvError> {
            serde_json::from_value(parse_json(name, "{}")?).map_err(|e| EnvError::Invalid {
                name,
                reason: e.to_string(),
            })
        };
        let id = req(ID)?;
        let namespace = req(NAMESPACE)?;
        let zenoh = if let Some(path) = get(ZENOH_CONFIG) {
            ZenohScope::ConfigFile(path)
        } else if let Some(endpoints) = get(ZENOH_CONNECT) {
            ZenohScope::Connect(endpoints.split(',').map(str::to_owned).collect())
        } else if let Some(endpoints) = get(ZENOH_CLIENT) {
            ZenohScope::Client(endpoints.split(',').map(str::to_owned).collect())
        } else {
            ZenohScope::Default
        };
        let launcher_pid = parse_opt(&get, LAUNCHER_PID, "a pid")?;
        let run_until_ns = parse_opt(&get, RUN_UNTIL_NS, "a time in ns")?;
        let readers =
            serde_json::from_value(parse_json(READERS, "{}")?).map_err(|e| EnvError::Invalid {
                name: READERS,
                reason: e.to_string(),
            })?;
        let max_age_ms = serde_json::from_value(parse_json(MAX_AGE_MS, "{}")?).map_err(|e| {
            EnvError::Invalid {
                name: MAX_AGE_MS,
                reason: e.to_string(),
            }
        })?;
        Ok(Self {
            max_age_ms,
            readers,
            reliable: get(RELIABLE).is_some_and(|v| v == "1"),
            stats_key: get(STATS_KEY).unwrap_or_else(|| Self::stats_key_of(&namespace, &id)),
            kind: get(KIND).unwrap_or_default(),
            inputs: ports(INPUTS)?,
            outputs: ports(OUTPUTS)?,
            params: parse_json(PARAMS, "{}")?,
            id,
            namespace,
            zenoh,
            launcher_pid,
            dataflow_dir: get(DATAFLOW_DIR),
            run_until_ns,
            state_dir: get(STATE_DIR),
            // Only a group's members have a lane; they read their env from the group's JSON.
            lane_cpu: None,
        })
    }
}

/// An optional variable that must parse as `T` (`what` names it in the error).
fn parse_opt<T: std::str::FromStr>(
    get: &impl Fn(&str) -> Option<String>,
    name: &'static str,
    what: &str,
) -> Result<Option<T>, EnvError> {
    get(name)
        .map(|text| {
            text.parse().map_err(|_| EnvError::Invalid {
                name,
                reason: format!("`{text}` is not {what}"),
            })
        })
        .transpose()
}

fn to_json(ports: &BTreeMap<String, String>) -> String {
    // A map of strings always serialises; the fallback is unreachable but not a panic.
    serde_json::to_string(ports).unwrap_or_else(|_| "{}".to_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vars_round_trip() {
        let env = NodeEnv {
            id: "target".into(),
            kind: "target-motion".into(),
            namespace: "demo".into(),
            inputs: [("clock".to_owned(), "demo/plant/state".to_owned())].into(),
            outputs: [("truth".to_owned(), "demo/target/truth".to_owned())].into(),
            params: serde_json::json!({"rate_hz": 50.0}),
            stats_key: "demo/@beamflow/target/stats".into(),
            zenoh: ZenohScope::Connect(vec!["tcp/127.0.0.1:7000".into()]),
            launcher_pid: Some(42),
            dataflow_dir: Some("/tmp/flows".into()),
            run_until_ns: Some(150_000_000_000),
            readers: [("truth".to_owned(), vec!["tracker".to_owned()])].into(),
            reliable: true,
            max_age_ms: [("clock".to_owned(), 20.0)].into(),
            state_dir: Some("/run/beamflow/runs/7.state/target".into()),
            lane_cpu: None,
        };
        let vars: BTreeMap<String, String> = env.to_vars().into_iter().collect();
        assert_eq!(vars["BEAMFLOW_INPUT_CLOCK"], "demo/plant/state");
        assert_eq!(vars["BEAMFLOW_OUTPUT_TRUTH"], "demo/target/truth");
        let back = NodeEnv::from_lookup(|k| vars.get(k).cloned()).expect("parse");
        assert_eq!(back, env);
        // A node on another machine: a client of the run's router.
        let remote = NodeEnv {
            zenoh: ZenohScope::Client(vec!["tcp/10.0.0.1:7447".into(), "tcp/10.0.1.1:7447".into()]),
            ..env
        };
        let vars: BTreeMap<String, String> = remote.to_vars().into_iter().collect();
        assert_eq!(
            vars["BEAMFLOW_ZENOH_CLIENT"],
            "tcp/10.0.0.1:7447,tcp/10.0.1.1:7447"
        );
        assert!(!vars.contains_key("BEAMFLOW_ZENOH_CONNECT"));
        let back = NodeEnv::from_lookup(|k| vars.get(k).cloned()).expect("parse");
        assert_eq!(back, remote);
    }

    #[test]
    fn missing_id_is_a_clear_error() {
        let err = NodeEnv::from_lookup(|_| None).expect_err("missing");
        assert!(err.to_string().contains("BEAMFLOW_NODE_ID"), "{err}");
    }
}
