//! A closed scope (`beamflow run --closed-scope`): every process of the run proves who it is,
//! and may touch only the keys its wiring gives it.
//!
//! - **Authentication.** Zenoh's user/password extension (`transport/auth/usrpwd`): the router
//!   holds a dictionary of one random password per process (128 bits from `/dev/urandom`), and
//!   a client answers the router's nonce with an HMAC of its password (zenoh-transport 1.10,
//!   `unicast/establishment/ext/auth/usrpwd.rs`), so the password never crosses the link. A
//!   process without a valid pair cannot open a session at all. The user name is the process's
//!   identity: the node id, `group.<name>` for a shared process, `beamflow-tools`, `ros2`.
//! - **Access control.** Zenoh's `access_control` on the router, `default_permission: deny`,
//!   generated from the wiring, subjects by user name: a node may put only on its outputs and
//!   its own `<ns>/@beamflow/<id>/**` keys (stats, ready, done, clock), subscribe only to its
//!   inputs and to the `done` announcements, and receive only those. The mirror, the recorder
//!   and the tools may read everything and put only on their own `@beamflow` keys.
//! - **Topology.** Every process, node, tool or ROS 2 program, is a client of the launcher's
//!   router, which enforces the list; no node listens on a port, so the router is the only way
//!   in. That costs the loop a hop each way (README, "A closed scope").
//! - Not TLS: Zenoh 1.10's TLS link shares one rustls connection between its reader and its
//!   writer task through an `UnsafeCell` (eclipse-zenoh/zenoh#2557, open). Under the treatment
//!   dataflow's load it corrupted the links here (samples lost; the router aborted on a
//!   140 TB allocation inside rustls). On loopback the HMAC challenge is enough; across hosts
//!   it will need TLS once that is fixed.
//!
//! Each process gets a Zenoh config file with its credentials (mode 0600, in a 0700 folder next
//! to the run's registry entry, removed at the end of the run) through `BEAMFLOW_ZENOH_CONFIG`.

use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;
use std::os::unix::fs::{DirBuilderExt, OpenOptionsExt};
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde_json::{Value, json};

use crate::dataflow::Dataflow;

/// The user name of the tools (`beamflow topic`, `beamflow record`, a test's own session):
/// read everything, put nothing but their own stats.
pub const TOOLS: &str = "beamflow-tools";
/// The user name of ROS 2 programs joining a dataflow that has a `ros2-bridge`: anything on
/// the bridge's ROS 2 domain, and read what the bridge reads.
pub const ROS2: &str = "ros2";
/// Kinds that read every stream of the run.
const READ_ALL: [&str; 2] = ["rerun-mirror", "mcap-recorder"];

/// What one Zenoh identity may do.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Grant {
    /// Keys it may put on.
    pub put: BTreeSet<String>,
    /// Keys it may subscribe to (and receive samples of).
    pub read: BTreeSet<String>,
    /// Keys of its queryables (it declares them and replies on them).
    pub serve: BTreeSet<String>,
    /// Keys it may query.
    pub query: BTreeSet<String>,
    /// Keys it may do anything on (a ROS 2 domain behind the bridge).
    pub all: BTreeSet<String>,
    /// Node ids whose `@beamflow` keys are its own.
    pub selves: BTreeSet<String>,
    /// Keys of its liveliness tokens (besides its nodes' `reads` tokens).
    pub tokens: BTreeSet<String>,
    /// Liveliness tokens it may watch (subscribe to, query).
    pub watch: BTreeSet<String>,
    /// Keys under which it hears of the others' subscribers and queryables (besides the run's).
    pub hear: BTreeSet<String>,
}

/// The identities of a run: the user name of each process (a node, or a `group:` as one
/// process) and what it may do.
pub fn grants(df: &Dataflow) -> BTreeMap<String, Grant> {
    let ns = &df.namespace;
    let read_all: BTreeSet<String> = [format!("{ns}/**"), format!("{ns}/@beamflow/**")].into();
    let done = format!("{ns}/@beamflow/*/done");
    let mut out: BTreeMap<String, Grant> = BTreeMap::new();
    let mut ros_domains = BTreeSet::new();
    // What a ros2-bridge reads: a ROS 2 program may read it too (it gets it bridged anyway).
    let mut bridged = BTreeSet::new();
    for decl in &df.nodes {
        let Some(plan) = df.plan_node(decl, &beamflow_kit::ZenohScope::Default) else {
            continue;
        };
        let g = out.entry(user_of(decl)).or_default();
        g.selves.insert(decl.id.clone());
        g.put.extend(plan.env.outputs.values().cloned());
        g.put.insert(format!("{ns}/@beamflow/{}/**", decl.id));
        g.read.extend(plan.env.inputs.values().cloned());
        g.read.insert(done.clone());
        let kind = decl.node.as_deref().unwrap_or("");
        if READ_ALL.contains(&kind) {
            g.read.extend(read_all.iter().cloned());
        }
        match kind {
            "grid-mapper" => {
                g.serve.insert(format!("{ns}/{}/save", decl.id));
            }
            "ros2-bridge" => {
                let domain = decl
                    .params
                    .get("domain")
                    .and_then(|d| d.as_u64())
                    .unwrap_or(0);
                ros_domains.insert(domain);
                g.all.extend(ros_keys(domain));
                bridged.extend(plan.env.inputs.values().cloned());
            }
            _ => {}
        }
    }
    // The daemon of each machine: its start queryable, its nodes' output and ends, its stop
    // requests, its token, and the launcher's token (`launcher/remote.rs`).
    for m in super::remote::machines(df) {
        let base = super::remote::daemon_key(m);
        let d = out.entry(super::keys::daemon_user(m)).or_default();
        d.put
            .extend(["out", "err", "exit"].map(|s| format!("{base}/{s}/**")));
        d.read.insert(format!("{base}/stop/*"));
        d.serve.insert(format!("{base}/start"));
        d.tokens.insert(base.clone());
        d.watch.insert("@beamflow/launcher/**".to_owned());
        d.hear.insert(format!("{base}/**"));
    }
    let tools = out.entry(TOOLS.to_owned()).or_default();
    tools.read.extend(read_all.iter().cloned());
    tools.put.insert(format!("{ns}/@beamflow/{TOOLS}/**"));
    tools.query.insert(format!("{ns}/*/save"));
    if !ros_domains.is_empty() {
        let ros = out.entry(ROS2.to_owned()).or_default();
        for d in ros_domains {
            ros.all.extend(ros_keys(d));
        }
        ros.read.extend(bridged);
    }
    out
}

/// rmw_zenoh's keys of ROS 2 domain `d`: its data and its liveliness tokens.
fn ros_keys(d: u64) -> [String; 2] {
    [format!("{d}/**"), format!("@ros2_lv/{d}/**")]
}

/// The Zenoh user name of the process that runs `decl`.
pub fn user_of(decl: &crate::dataflow::NodeDecl) -> String {
    match &decl.group {
        Some(g) => format!("group.{g}"),
        None => decl.id.clone(),
    }
}

/// The router's `access_control` block for `grants`: default deny, and for each identity the
/// rules of its grant (Zenoh 1.10's rules / subjects / policies, subjects by user name).
pub fn acl(namespace: &str, grants: &BTreeMap<String, Grant>) -> Value {
    let ns = namespace;
    let mut rules = vec![
        // Who subscribes to what is no secret, and a publisher must hear of its subscribers
        // (Zenoh filters on the writer's side): declarations flow out to every identity.
        rule(
            "declarations-out",
            &["declare_subscriber", "declare_queryable"],
            &["egress"],
            &["**".to_owned(), format!("{ns}/@beamflow/**")],
        ),
        // Each node's "I have subscribed" tokens (`Node::wait_for_readers`) are read by all.
        rule(
            "reads-tokens",
            &["liveliness_query", "declare_liveliness_subscriber"],
            &["ingress"],
            &[format!("{ns}/@beamflow/*/reads/**")],
        ),
        rule(
            "reads-tokens-out",
            &["liveliness_token", "reply"],
            &["egress"],
            &[format!("{ns}/@beamflow/*/reads/**")],
        ),
    ];
    let mut policies = vec![json!({
        "rules": ["declarations-out", "reads-tokens", "reads-tokens-out"],
        "subjects": grants.keys().map(|u| format!("as:{u}")).collect::<Vec<_>>(),
    })];
    let mut subjects = Vec::new();
    for (user, g) in grants {
        let subject = format!("as:{user}");
        subjects.push(json!({ "id": subject, "usernames": [user] }));
        let mut mine = Vec::new();
        let mut add = |id: String, messages: &[&str], flows: &[&str], keys: Vec<String>| {
            if !keys.is_empty() {
                rules.push(rule(&id, messages, flows, &keys));
                mine.push(id);
            }
        };
        let set = |s: &BTreeSet<String>| s.iter().cloned().collect::<Vec<_>>();
        add(
            format!("{user}:put"),
            &["put", "delete"],
            &["ingress"],
            set(&g.put),
        );
        add(
            format!("{user}:subscribe"),
            &["declare_subscriber"],
            &["ingress"],
            set(&g.read),
        );
        add(
            format!("{user}:receive"),
            &["put", "delete"],
            &["egress"],
            set(&g.read),
        );
        add(
            format!("{user}:tokens"),
            &["liveliness_token"],
            &["ingress"],
            g.selves
                .iter()
                .map(|id| format!("{ns}/@beamflow/{id}/reads/**"))
                .chain(g.tokens.iter().cloned())
                .collect(),
        );
        add(
            format!("{user}:watch"),
            &["declare_liveliness_subscriber", "liveliness_query"],
            &["ingress"],
            set(&g.watch),
        );
        add(
            format!("{user}:watch-out"),
            &["liveliness_token", "reply"],
            &["egress"],
            set(&g.watch),
        );
        add(
            format!("{user}:hear"),
            &["declare_subscriber", "declare_queryable"],
            &["egress"],
            set(&g.hear),
        );
        add(
            format!("{user}:serve"),
            &["declare_queryable", "reply"],
            &["ingress"],
            set(&g.serve),
        );
        add(
            format!("{user}:serve-in"),
            &["query"],
            &["egress"],
            set(&g.serve),
        );
        add(
            format!("{user}:query"),
            &["query"],
            &["ingress"],
            set(&g.query),
        );
        add(
            format!("{user}:query-out"),
            &["reply"],
            &["egress"],
            set(&g.query),
        );
        add(
            format!("{user}:all"),
            &[
                "put",
                "delete",
                "declare_subscriber",
                "query",
                "reply",
                "declare_queryable",
                "liveliness_token",
                "liveliness_query",
                "declare_liveliness_subscriber",
            ],
            &["ingress", "egress"],
            set(&g.all),
        );
        policies.push(json!({ "rules": mine, "subjects": [subject] }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

fn rule(id: &str, messages: &[&str], flows: &[&str], keys: &[String]) -> Value {
    json!({
        "id": id,
        "messages": messages,
        "flows": flows,
        "permission": "allow",
        "key_exprs": keys,
    })
}

/// Writes `text` to a new file only its owner can read.
pub(crate) fn write_private(path: &Path, text: &str) -> anyhow::Result<()> {
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .with_context(|| format!("creating {}", path.display()))?;
    f.write_all(text.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}

/// 128 random bits from the kernel, as hex.
fn password() -> anyhow::Result<String> {
    Ok(super::keys::hex(&super::keys::random(16)?))
}

/// A new folder only its owner may enter, `<pid>.secrets` under `parent` (after sweeping the
/// folders of dead processes there).
pub(crate) fn private_dir(parent: &Path) -> anyhow::Result<PathBuf> {
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    sweep(parent);
    let dir = parent.join(format!("{}.secrets", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::DirBuilder::new()
        .mode(0o700)
        .create(&dir)
        .with_context(|| format!("creating {}", dir.display()))?;
    Ok(dir)
}

/// A run's credentials on disk; the folder is removed when dropped.
pub struct Secrets {
    dir: PathBuf,
    passwords: BTreeMap<String, String>,
    /// Identities whose process runs on another machine (their password is derived there).
    remote: BTreeSet<String>,
    /// The run's nonce, from which the nodes on other machines derive their passwords.
    pub nonce: String,
    /// The key of each machine of the run.
    pub keys: BTreeMap<String, super::keys::MachineKey>,
    /// The router's `access_control` block.
    pub acl: Value,
}

impl Secrets {
    /// Makes a password for every identity of `df` and writes the router's dictionary, in a
    /// new private folder under `parent`. The identities of another machine (its daemon, the
    /// nodes it runs) get the passwords derived from that machine's key in `keys`.
    pub fn create(
        df: &Dataflow,
        parent: &Path,
        keys: BTreeMap<String, super::keys::MachineKey>,
    ) -> anyhow::Result<Self> {
        let grants = grants(df);
        let dir = private_dir(parent)?;
        let nonce = password()?;
        let mut machine_of: BTreeMap<String, &str> = BTreeMap::new();
        for d in &df.nodes {
            if let Some(m) = &d.machine {
                machine_of.insert(user_of(d), m);
                machine_of.insert(super::keys::daemon_user(m), m);
            }
        }
        let mut passwords = BTreeMap::new();
        for user in grants.keys() {
            let pw = match machine_of.get(user) {
                Some(m) => {
                    let key = keys
                        .get(*m)
                        .with_context(|| format!("no key for machine `{m}`"))?;
                    match user.strip_prefix("daemon.") {
                        Some(machine) if machine == *m => key.daemon_password(m),
                        _ => key.node_password(&nonce, user),
                    }
                }
                None => password()?,
            };
            passwords.insert(user.clone(), pw);
        }
        let secrets = Self {
            acl: acl(&df.namespace, &grants),
            dir,
            passwords,
            remote: machine_of.keys().cloned().collect(),
            nonce,
            keys,
        };
        let dictionary: String = secrets
            .passwords
            .iter()
            .map(|(u, p)| format!("{u}:{p}\n"))
            .collect();
        write_private(&secrets.dictionary(), &dictionary)?;
        Ok(secrets)
    }

    /// The router's user/password dictionary file.
    pub fn dictionary(&self) -> PathBuf {
        self.dir.join("passwords")
    }

    /// The folder of the run's credentials.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Writes the Zenoh config file of every identity: a client of the router at `endpoints`,
    /// with its user name and password.
    pub fn write_configs(&self, endpoints: &[String]) -> anyhow::Result<()> {
        for (user, password) in &self.passwords {
            if self.remote.contains(user) {
                continue;
            }
            let config = client_config(endpoints, user, password);
            write_private(&self.config(user), &serde_json::to_string_pretty(&config)?)?;
        }
        Ok(())
    }

    /// The Zenoh config file of identity `user`.
    pub fn config(&self, user: &str) -> PathBuf {
        self.dir.join(format!("{user}.json5"))
    }
}

/// Removes the credentials folders (`<pid>.secrets`) of launchers that are gone: one killed
/// with SIGKILL never ran its `Drop`.
fn sweep(parent: &Path) {
    let Ok(read) = std::fs::read_dir(parent) else {
        return;
    };
    for entry in read.flatten() {
        let name = entry.file_name();
        let pid = name
            .to_str()
            .and_then(|n| n.strip_suffix(".secrets"))
            .and_then(|p| p.parse::<u32>().ok());
        if let Some(pid) = pid
            && pid != std::process::id()
            && !crate::runs::alive(pid)
        {
            let _ = std::fs::remove_dir_all(entry.path());
        }
    }
}

impl Drop for Secrets {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// A client of `endpoints` with credentials `user` / `password`, multicast off, and the kit's
/// transmit queue (`beamflow_kit::tx_queue`).
pub fn client_config(endpoints: &[String], user: &str, password: &str) -> Value {
    use beamflow_kit::{TX_PRIORITIES, TX_QUEUE_BATCHES, TX_WAIT_BEFORE_DROP_US};
    let sizes: serde_json::Map<String, Value> = TX_PRIORITIES
        .iter()
        .map(|p| ((*p).to_owned(), json!(TX_QUEUE_BATCHES)))
        .collect();
    json!({
        "mode": "client",
        "connect": { "endpoints": endpoints },
        "scouting": { "multicast": { "enabled": false } },
        "transport": {
            "auth": { "usrpwd": { "user": user, "password": password } },
            "link": { "tx": { "queue": {
                "size": sizes,
                "congestion_control": { "drop": { "wait_before_drop": TX_WAIT_BEFORE_DROP_US } },
            } } },
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flow() -> Dataflow {
        let yaml = "namespace: demo\nnodes:\n  - id: plant\n    node: arm-plant\n    inputs: { effort: pid/effort }\n  - id: pid\n    node: joint-pid\n    inputs: { state: plant/state, setpoint: tracker/setpoint }\n  - id: mirror\n    node: rerun-mirror\n";
        serde_yaml_ng::from_str(yaml).expect("dataflow")
    }

    #[test]
    fn a_node_may_put_on_its_outputs_and_read_its_inputs_only() {
        let g = grants(&flow());
        let pid = &g["pid"];
        assert!(pid.put.contains("demo/pid/effort"));
        assert!(pid.put.contains("demo/@beamflow/pid/**"));
        assert!(!pid.put.iter().any(|k| k.starts_with("demo/plant")));
        assert!(pid.read.contains("demo/plant/state"));
        assert!(!pid.read.contains("demo/**"));
        assert!(g["mirror"].read.contains("demo/**"));
        assert!(g[TOOLS].read.contains("demo/@beamflow/**"));
        assert!(g[TOOLS].put.iter().all(|k| k.contains(TOOLS)));
        assert!(!g.contains_key(ROS2));
    }

    #[test]
    fn the_folders_of_dead_launchers_are_swept_and_live_ones_kept() {
        let parent = tempfile::tempdir().expect("tempdir");
        let dead = parent.path().join("4294967.secrets");
        let live = parent
            .path()
            .join(format!("{}.secrets", std::process::id()));
        let other = parent.path().join("4294967.json");
        for d in [&dead, &live] {
            std::fs::create_dir(d).expect("dir");
        }
        std::fs::write(&other, "{}").expect("file");
        sweep(parent.path());
        assert!(!dead.exists(), "a dead launcher's folder stays");
        assert!(live.exists() && other.exists());
    }

    #[test]
    fn another_machines_identities_get_passwords_from_its_key_and_no_file_here() {
        let yaml = "namespace: demo\nnodes:\n  - id: plant\n    node: arm-plant\n    inputs: { effort: pid/effort }\n  - id: pid\n    node: joint-pid\n    machine: controller\n    inputs: { state: plant/state, setpoint: tracker/setpoint }\n";
        let df: Dataflow = serde_yaml_ng::from_str(yaml).expect("dataflow");
        let g = grants(&df);
        let d = &g["daemon.controller"];
        assert!(d.serve.contains("@beamflow/daemon/controller/start"));
        assert!(d.tokens.contains("@beamflow/daemon/controller"));
        assert!(
            d.put
                .iter()
                .all(|k| k.starts_with("@beamflow/daemon/controller/"))
        );
        assert!(
            d.read
                .iter()
                .all(|k| k.starts_with("@beamflow/daemon/controller/"))
        );
        let keys_dir = tempfile::tempdir().expect("tempdir");
        let key = super::super::keys::load_or_create(keys_dir.path(), "controller").expect("key");
        let runs = tempfile::tempdir().expect("tempdir");
        let s = Secrets::create(
            &df,
            runs.path(),
            [("controller".to_owned(), key.clone())].into(),
        )
        .expect("secrets");
        assert_eq!(s.passwords["pid"], key.node_password(&s.nonce, "pid"));
        assert_eq!(
            s.passwords["daemon.controller"],
            key.daemon_password("controller")
        );
        assert_ne!(s.passwords["plant"], key.node_password(&s.nonce, "plant"));
        s.write_configs(&["tcp/127.0.0.1:1".to_owned()])
            .expect("configs");
        assert!(s.config("plant").exists());
        assert!(!s.config("pid").exists() && !s.config("daemon.controller").exists());
        let a = acl(&df.namespace, &g);
        let rules = a["rules"].as_array().expect("rules");
        assert!(rules.iter().any(|r| r["id"] == "daemon.controller:watch"));
    }

    #[test]
    fn the_acl_denies_by_default_and_names_every_identity() {
        let df = flow();
        let a = acl(&df.namespace, &grants(&df));
        assert_eq!(a["default_permission"], "deny");
        let users: Vec<&str> = a["subjects"]
            .as_array()
            .expect("subjects")
            .iter()
            .filter_map(|s| s["usernames"][0].as_str())
            .collect();
        assert_eq!(users, ["beamflow-tools", "mirror", "pid", "plant"]);
        let ids: BTreeSet<&str> = a["rules"]
            .as_array()
            .expect("rules")
            .iter()
            .filter_map(|r| r["id"].as_str())
            .collect();
        for p in a["policies"].as_array().expect("policies") {
            for r in p["rules"].as_array().expect("rules") {
                assert!(ids.contains(r.as_str().expect("id")), "{r}");
            }
        }
    }
}
