//! The dataflow file (`dataflow.yaml`): its model, loading, and the plan of node processes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use beamflow_kit::{KindSpec, NodeEnv, ZenohScope};
use serde::Deserialize;

use crate::kinds;

mod group;

/// A dataflow file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dataflow {
    /// First segment of every key: `<namespace>/<node id>/<output>`.
    #[serde(default = "default_namespace")]
    pub namespace: String,
    /// Default run length (`30s`, `500ms`, `2m`); `beamflow run --for` overrides it.
    #[serde(default)]
    pub duration: Option<String>,
    /// A Zenoh config file: join that network instead of an isolated scope.
    #[serde(default)]
    pub zenoh: Option<String>,
    /// The nodes.
    pub nodes: Vec<NodeDecl>,
}

fn default_namespace() -> String {
    "beamflow".to_owned()
}

/// Restart policy of a node.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Restart {
    /// Never restart; a failure is final.
    #[default]
    Never,
    /// Restart when it exits with an error, up to `max_restarts` times.
    OnFailure,
    /// Restart whenever it exits, up to `max_restarts` times.
    Always,
}

/// One node of the dataflow.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeDecl {
    /// Unique id; the second segment of its keys.
    pub id: String,
    /// A built-in kind, started as `beamflow node KIND`.
    #[serde(default)]
    pub node: Option<String>,
    /// Any executable and its arguments (a hardware driver, a Python script, ...).
    #[serde(default)]
    pub command: Option<Vec<String>>,
    /// Started elsewhere (e.g. on the robot): the launcher starts nothing for it.
    #[serde(default)]
    pub external: bool,
    /// Parameters, handed to the node as JSON.
    #[serde(default)]
    pub params: serde_yaml_ng::Value,
    /// Input port → `<node id>/<output>` (or `{from, schema}` for `command:` nodes).
    #[serde(default)]
    pub inputs: BTreeMap<String, InputDecl>,
    /// Output port → schema. Required for `command:` and `external` nodes; optional (and
    /// checked) for built-in kinds, which declare their own.
    #[serde(default)]
    pub outputs: BTreeMap<String, String>,
    /// Restart policy.
    #[serde(default)]
    pub restart: Restart,
    /// Restarts allowed before a failure is final.
    #[serde(default = "default_max_restarts")]
    pub max_restarts: u32,
    /// Extra environment variables for the process.
    #[serde(default)]
    pub env: BTreeMap<String, String>,
    /// CPUs the process (every thread of it) may run on, as `taskset`/`sched_setaffinity`;
    /// unset: any. A CPU this machine does not have is a warning at start, and the node then
    /// runs unpinned.
    #[serde(default)]
    pub cpu_affinity: Option<Vec<usize>>,
    /// This node gets the keyboard: the launcher's terminal as its standard input, and the
    /// terminal's foreground process group while it runs (teleop asks by its kind). At most one
    /// node per run; `false` for a kind that asks lets it go without.
    #[serde(default)]
    pub terminal: Option<bool>,
    /// This node records: the launcher starts it first and the others only once it has put
    /// `<ns>/@beamflow/<id>/ready` (at most 15 s), and stops it last, so it holds every sample
    /// of the run (rerun-mirror asks by its kind; a `command:` logger asks with `true`).
    #[serde(default)]
    pub recorder: Option<bool>,
    /// Runs this node in one process with the other nodes of the same group name (one Zenoh
    /// session between them); unset: its own process. Only built-in kinds that are neither
    /// recorders, keyboard nodes nor hardware-facing can share (`beamflow check` says so).
    #[serde(default)]
    pub group: Option<String>,
    /// Runs this node on another machine: the `beamflow daemon --machine NAME` that has joined
    /// the run's scope starts, supervises and stops it there (`beamflow run --listen`); unset:
    /// this machine.
    #[serde(default)]
    pub machine: Option<String>,
}

fn default_max_restarts() -> u32 {
    3
}

/// Where an input comes from.
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum InputDecl {
    /// `node/output`.
    From(String),
    /// `{ from: node/output, schema: beamflow/X/v1 }`.
    Detailed {
        /// `node/output`.
        from: String,
        /// The schema this input expects (checked against the output's).
        #[serde(default)]
        schema: Option<String>,
        /// The stream's watchdog (`20ms`): past this age with no valid sample it is silent
        /// (the kit counts it; the node takes it as its timeout for that stream).
        #[serde(default)]
        max_age: Option<String>,
    },
}

impl InputDecl {
    /// The `node/output` source.
    pub fn from(&self) -> &str {
        match self {
            InputDecl::From(s) => s,
            InputDecl::Detailed { from, .. } => from,
        }
    }

    /// The declared `max_age`, if any; an error says why it is not a positive duration.
    pub fn max_age(&self) -> Result<Option<Duration>, String> {
        match self {
            InputDecl::Detailed {
                max_age: Some(a), ..
            } => match parse_duration(a)? {
                d if d.is_zero() => Err(format!("`{a}` is not longer than zero")),
                d => Ok(Some(d)),
            },
            _ => Ok(None),
        }
    }

    /// The declared schema, if any.
    pub fn schema(&self) -> Option<&str> {
        match self {
            InputDecl::From(_) => None,
            InputDecl::Detailed { schema, .. } => schema.as_deref(),
        }
    }
}

/// How a node is started.
#[derive(Debug, Clone)]
pub enum Start {
    /// `beamflow node KIND`.
    Builtin(&'static KindSpec),
    /// An executable with arguments.
    Command(Vec<String>),
    /// Nothing: started elsewhere.
    External,
}

impl NodeDecl {
    /// Whether the node is a clock of the run (its kind declares one: the plants).
    pub fn is_clock(&self) -> bool {
        self.spec().is_some_and(|spec| spec.clock.is_some())
    }

    /// Whether the node's stream ends by itself, announced as done (its kind is a finite
    /// source and no `clock` input paces it).
    pub fn is_finite_source(&self) -> bool {
        self.spec().is_some_and(|spec| spec.finite_source) && !self.inputs.contains_key("clock")
    }

    /// How this node starts (after `check` has passed, exactly one of the three is set).
    pub fn start(&self) -> Option<Start> {
        match (&self.node, &self.command, self.external) {
            (Some(kind), None, false) => kinds::find(kind).map(Start::Builtin),
            (None, Some(cmd), false) => Some(Start::Command(cmd.clone())),
            (None, None, true) => Some(Start::External),
            _ => None,
        }
    }

    /// The label of its kind: the built-in kind, `command` or `external`.
    /// Whether this node gets the keyboard: its own `terminal:`, else its kind's wish.
    pub fn wants_terminal(&self) -> bool {
        self.terminal
            .unwrap_or_else(|| self.spec().is_some_and(|s| s.terminal))
    }

    /// Whether this node may share a process: a built-in kind, not a recorder (it starts first
    /// and stops last), not the keyboard node (it owns the process's standard input) and not a
    /// hardware-facing kind (a device that blocks or vanishes takes only its own process).
    pub fn can_share_a_process(&self) -> bool {
        matches!(self.start(), Some(Start::Builtin(_)))
            && !self.is_recorder()
            && !self.wants_terminal()
            && !self.is_hardware()
    }

    /// Whether its kind talks to a device (`KindSpec::hardware`).
    pub fn is_hardware(&self) -> bool {
        self.spec().is_some_and(|s| s.hardware)
    }

    /// Whether this node is a recorder (its own `recorder:`, else its kind's): started first,
    /// stopped last.
    pub fn is_recorder(&self) -> bool {
        self.recorder
            .unwrap_or_else(|| self.spec().is_some_and(|s| s.recorder))
    }

    /// The built-in kind's declaration, if this node is one.
    pub fn spec(&self) -> Option<&'static beamflow_kit::KindSpec> {
        self.node.as_deref().and_then(kinds::find)
    }

    pub fn kind_label(&self) -> &str {
        match (&self.node, &self.command) {
            (Some(kind), _) => kind,
            (None, Some(_)) => "command",
            _ => "external",
        }
    }

    /// Output port → schema: the kind's declaration for built-ins, the file's otherwise.
    pub fn output_schemas(&self) -> BTreeMap<String, String> {
        match self.node.as_deref().and_then(kinds::find) {
            Some(spec) if !spec.open_ports => spec
                .outputs
                .iter()
                .map(|p| (p.name.to_owned(), p.schema.to_owned()))
                .collect(),
            _ => self.outputs.clone(),
        }
    }

    /// The schema input `port` expects, if known.
    pub fn input_schema(&self, port: &str) -> Option<String> {
        match self.node.as_deref().and_then(kinds::find) {
            Some(spec) if !spec.open_ports => spec.input(port).map(|p| p.schema.to_owned()),
            _ => self
                .inputs
                .get(port)
                .and_then(|i| i.schema())
                .map(str::to_owned),
        }
    }
}

/// One node process to start, fully resolved.
#[derive(Debug, Clone)]
pub struct NodePlan {
    /// Node id.
    pub id: String,
    /// How it starts.
    pub start: Start,
    /// What it is told.
    pub env: NodeEnv,
    /// Extra variables from the file.
    pub extra_env: BTreeMap<String, String>,
    /// Restart policy.
    pub restart: Restart,
    /// Restarts allowed.
    pub max_restarts: u32,
    /// CPUs the process may run on (none: any).
    pub cpu_affinity: Option<Vec<usize>>,
    /// Gets the keyboard ([`NodeDecl::wants_terminal`]).
    pub terminal: bool,
    /// The nodes this process runs when it is a group (`group:`), each as its own `NodeEnv`;
    /// empty for a process of one node.
    pub members: Vec<NodeEnv>,
    /// The machine whose daemon runs it (`machine:`); `None`: this one.
    pub machine: Option<String>,
}

impl Dataflow {
    /// The key of `node`'s `output`.
    pub fn key(&self, node: &str, output: &str) -> String {
        format!("{}/{node}/{output}", self.namespace)
    }

    /// The node with id `id`.
    pub fn node(&self, id: &str) -> Option<&NodeDecl> {
        self.nodes.iter().find(|n| n.id == id)
    }

    /// The default duration, parsed.
    pub fn duration(&self) -> Option<Duration> {
        self.duration
            .as_deref()
            .and_then(|d| parse_duration(d).ok())
    }

    /// Whether the run is lockstep: no clock of the file is paced by the wall clock (`time:
    /// realtime`; a clock's default is lockstep). Its outputs then never drop a sample.
    pub fn is_lockstep(&self) -> bool {
        !self.nodes.iter().any(|n| {
            n.is_clock() && n.params.get("time").and_then(|t| t.as_str()) == Some("realtime")
        })
    }

    /// Output port of node `id` → the built-in nodes whose inputs the file wires to it (a
    /// `command:` or external node gives no sign that it has subscribed, so none waits for it).
    pub fn readers_of(&self, id: &str) -> BTreeMap<String, Vec<String>> {
        let mut readers: BTreeMap<String, Vec<String>> = BTreeMap::new();
        for n in self
            .nodes
            .iter()
            .filter(|n| matches!(n.start(), Some(Start::Builtin(_))))
        {
            for input in n.inputs.values() {
                if let Some((node, port)) = input.from().split_once('/')
                    && node == id
                {
                    let ids = readers.entry(port.to_owned()).or_default();
                    if !ids.contains(&n.id) {
                        ids.push(n.id.clone());
                    }
                }
            }
        }
        readers
    }

    /// The plan of node `decl` in Zenoh scope `zenoh`.
    pub fn plan_node(&self, decl: &NodeDecl, zenoh: &ZenohScope) -> Option<NodePlan> {
        let start = decl.start()?;
        let inputs = decl
            .inputs
            .iter()
            .filter_map(|(port, input)| {
                let (node, output) = input.from().split_once('/')?;
                Some((port.clone(), self.key(node, output)))
            })
            .collect();
        let max_age_ms = decl
            .inputs
            .iter()
            .filter_map(|(port, i)| Some((port.clone(), i.max_age().ok()??.as_secs_f64() * 1e3)))
            .collect();
        let outputs = decl
            .output_schemas()
            .into_keys()
            .map(|port| {
                let key = self.key(&decl.id, &port);
                (port, key)
            })
            .collect();
        let params = serde_json::to_value(&decl.params).unwrap_or(serde_json::Value::Null);
        Some(NodePlan {
            id: decl.id.clone(),
            env: NodeEnv {
                id: decl.id.clone(),
                kind: decl.kind_label().to_owned(),
                namespace: self.namespace.clone(),
                inputs,
                outputs,
                params,
                stats_key: NodeEnv::stats_key_of(&self.namespace, &decl.id),
                zenoh: zenoh.clone(),
                launcher_pid: None,
                dataflow_dir: None,
                run_until_ns: None,
                readers: self.readers_of(&decl.id),
                reliable: self.is_lockstep(),
                max_age_ms,
                state_dir: None,
                lane_cpu: None,
            },
            start,
            extra_env: decl.env.clone(),
            restart: decl.restart,
            max_restarts: decl.max_restarts,
            cpu_affinity: decl.cpu_affinity.clone(),
            terminal: decl.wants_terminal(),
            members: Vec::new(),
            machine: decl.machine.clone(),
        })
    }
}

/// Parses `30s`, `1.5s`, `500ms`, `2m`, `1h` or a bare number of seconds.
pub fn parse_duration(text: &str) -> Result<Duration, String> {
    let t = text.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (num, unit) = t.split_at(split);
    let value: f64 = num
        .parse()
        .map_err(|_| format!("`{text}` is not a duration (e.g. 30s, 500ms, 2m)"))?;
    let scale = match unit.trim() {
        "" | "s" => 1.0,
        "ms" => 1e-3,
        "us" | "µs" => 1e-6,
        "m" | "min" => 60.0,
        "h" => 3600.0,
        other => {
            return Err(format!(
                "unknown unit `{other}` in `{text}` (use ms, s, m or h)"
            ));
        }
    };
    let secs = value * scale;
    if !secs.is_finite() || secs < 0.0 {
        return Err(format!("`{text}` is not a duration"));
    }
    Ok(Duration::from_secs_f64(secs))
}

/// The folder of the dataflow file, against which `command:` paths resolve.
pub fn base_dir(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Resolves a `command:` program: a name with a `/` is relative to the dataflow's folder; a bare
/// name is looked up on `PATH`.
pub fn resolve_program(program: &str, base: &Path) -> Option<PathBuf> {
    use std::os::unix::fs::PermissionsExt;
    let executable = |p: &Path| {
        p.metadata()
            .map(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
            .unwrap_or(false)
    };
    if program.contains('/') {
        let p = Path::new(program);
        let p = if p.is_absolute() {
            p.to_path_buf()
        } else {
            base.join(p)
        };
        return executable(&p).then_some(p);
    }
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|dir| dir.join(program))
        .find(|p| executable(p))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A clock waits for the built-in nodes wired to its output, not for a `command:` one
    /// (it gives no sign of having subscribed).
    #[test]
    fn the_readers_of_an_output_are_the_built_in_nodes_wired_to_it() {
        let text = "nodes:\n  - id: plant\n    node: arm-plant\n    params: { model: m.yaml }\n    inputs: { effort: pid/effort }\n  - id: pid\n    node: joint-pid\n    params: { model: m.yaml }\n    inputs: { state: plant/state }\n  - id: mirror\n    node: rerun-mirror\n    inputs: { a: plant/state, b: pid/effort }\n  - id: log\n    command: [/bin/true]\n    inputs: { s: { from: plant/state, schema: beamflow/JointState/v1 } }\n";
        let df: Dataflow = serde_yaml_ng::from_str(text).expect("yaml");
        assert_eq!(
            df.readers_of("plant"),
            [(
                "state".to_owned(),
                vec!["pid".to_owned(), "mirror".to_owned()]
            )]
            .into()
        );
        assert_eq!(
            df.readers_of("pid"),
            [(
                "effort".to_owned(),
                vec!["plant".to_owned(), "mirror".to_owned()]
            )]
            .into()
        );
        assert!(df.readers_of("log").is_empty());
    }

    #[test]
    fn durations() {
        assert_eq!(parse_duration("30s"), Ok(Duration::from_secs(30)));
        assert_eq!(parse_duration("1.5s"), Ok(Duration::from_millis(1500)));
        assert_eq!(parse_duration("500ms"), Ok(Duration::from_millis(500)));
        assert_eq!(parse_duration("2m"), Ok(Duration::from_secs(120)));
        assert_eq!(parse_duration("7"), Ok(Duration::from_secs(7)));
        assert!(parse_duration("5 parsecs").is_err());
        assert!(parse_duration("fast").is_err());
    }
}
