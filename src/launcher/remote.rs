//! Nodes on other machines: what the launcher and `beamflow daemon` say to each other.
//!
//! Zenoh is the only transport. A daemon joins the run's scope (the launcher's router,
//! `beamflow run --listen`) and holds a liveliness token, `@beamflow/daemon/<machine>`; the
//! launcher holds `@beamflow/launcher/<namespace>`. Under `@beamflow/daemon/<machine>/`:
//!
//! | key | from | what |
//! |---|---|---|
//! | `start` | launcher | a query: [`StartRequest`] (JSON; in a closed scope signed with the machine's key); the reply is [`Started`] or an error |
//! | `stop/<id>` | launcher | SIGTERM to the process group, SIGKILL after the grace |
//! | `out/<id>`, `err/<id>` | daemon | a line of the node's standard output or error |
//! | `exit/<id>` | daemon | [`ExitReport`] (JSON), once the process has exited |
//!
//! A daemon stops the nodes of a launcher whose token goes (the launcher died, or its machine
//! went away); the launcher counts a node whose daemon's token goes as failed ("machine lost"),
//! and its restart policy applies (a restart waits for the daemon to come back).

use std::time::Duration;

use serde::{Deserialize, Serialize};
use zenoh::Wait;
use zenoh::sample::SampleKind;

/// The key prefix of machine `machine`'s daemon (also its liveliness token).
pub(crate) fn daemon_key(machine: &str) -> String {
    format!("@beamflow/daemon/{machine}")
}

/// The machines the nodes of `df` name (`machine:`), each once, sorted.
pub(crate) fn machines(df: &crate::dataflow::Dataflow) -> Vec<&str> {
    let mut names: Vec<&str> = df
        .nodes
        .iter()
        .filter_map(|n| n.machine.as_deref())
        .collect();
    names.sort_unstable();
    names.dedup();
    names
}

/// The liveliness token of the launcher of the run in `namespace`.
pub(crate) fn launcher_key(namespace: &str) -> String {
    format!("@beamflow/launcher/{namespace}")
}

/// What a daemon is asked to start.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct StartRequest {
    /// The launcher's liveliness token: the node stops when it goes.
    pub launcher: String,
    /// The node's (or group's) id.
    pub id: String,
    /// The executable; `None`: the daemon's own `beamflow`.
    pub program: Option<String>,
    pub args: Vec<String>,
    /// The node's environment (its `BEAMFLOW_*` contract and the file's `env:`).
    pub env: Vec<(String, String)>,
    pub cpu_affinity: Option<Vec<usize>>,
    /// In a closed scope: who the node is, for the password the daemon derives from its
    /// machine key (`launcher/keys.rs`); none crosses the link.
    #[serde(default)]
    pub credentials: Option<Credentials>,
    /// In a closed scope: [`super::keys::MachineKey::sign`] of this request (with no tag),
    /// which a daemon with the machine's key checks before it starts anything.
    #[serde(default)]
    pub tag: Option<String>,
}

impl StartRequest {
    /// The bytes a tag covers: the request without its tag.
    pub(crate) fn signed_bytes(&self) -> anyhow::Result<Vec<u8>> {
        let mut plain = self.clone();
        plain.tag = None;
        Ok(serde_json::to_vec(&plain)?)
    }
}

/// What a daemon needs to make a node's Zenoh config file in a closed scope.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct Credentials {
    /// The node's Zenoh user name (its id, or `group.<name>`).
    pub user: String,
    /// The run's nonce.
    pub nonce: String,
    /// The router's endpoints the node connects to.
    pub endpoints: Vec<String>,
}

/// A daemon's answer to a start.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct Started {
    pub pid: u32,
}

/// How a node's process ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct ExitReport {
    /// Exited with success.
    pub success: bool,
    /// Ended by SIGINT.
    pub sigint: bool,
    /// As `std::process::ExitStatus` prints it, or why there is none.
    pub status: String,
}

impl ExitReport {
    pub(crate) fn of(status: std::io::Result<std::process::ExitStatus>) -> Self {
        use std::os::unix::process::ExitStatusExt;
        match status {
            Ok(s) => Self {
                success: s.success(),
                sigint: s.signal() == Some(libc::SIGINT),
                status: s.to_string(),
            },
            Err(e) => Self {
                success: false,
                sigint: false,
                status: e.to_string(),
            },
        }
    }

    fn lost(machine: &str) -> Self {
        Self {
            success: false,
            sigint: false,
            status: format!("machine `{machine}` lost"),
        }
    }
}

/// Waits until machine `machine`'s daemon has joined, up to `limit`; says how to start it.
pub(super) async fn wait_for_daemon(
    session: &zenoh::Session,
    machine: &str,
    endpoints: &[String],
    key_file: Option<&std::path::Path>,
    limit: Duration,
) -> anyhow::Result<()> {
    let key = daemon_key(machine);
    let deadline = tokio::time::Instant::now() + limit;
    let mut said = false;
    loop {
        let replies = session
            .liveliness()
            .get(&key)
            .await
            .map_err(|e| anyhow::anyhow!("asking for {key}: {e}"))?;
        if replies.recv_async().await.is_ok_and(|r| r.result().is_ok()) {
            return Ok(());
        }
        if !said {
            let with_key = key_file
                .map(|k| format!(" --key {} (that file, copied there)", k.display()))
                .unwrap_or_default();
            println!(
                "beamflow: waiting for machine `{machine}`: run `beamflow daemon --connect {} --machine {machine}{with_key}` there",
                endpoints.join(",")
            );
            said = true;
        }
        if tokio::time::Instant::now() >= deadline {
            anyhow::bail!("machine `{machine}` has no daemon in the scope after {limit:?}");
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// A node's process on another machine.
pub(super) struct RemoteProc {
    session: zenoh::Session,
    machine: String,
    id: String,
    pub(super) pid: u32,
    exits: tokio::sync::mpsc::UnboundedReceiver<ExitReport>,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl RemoteProc {
    /// Asks `machine`'s daemon to start `req`; its output is printed with `prefix`.
    pub(super) async fn start(
        session: &zenoh::Session,
        machine: &str,
        req: &StartRequest,
        prefix: String,
    ) -> anyhow::Result<Self> {
        let base = daemon_key(machine);
        let id = &req.id;
        let (tx, exits) = tokio::sync::mpsc::unbounded_channel();
        let mut subs = Vec::new();
        for (stream, to_stderr) in [("out", false), ("err", true)] {
            let prefix = prefix.clone();
            subs.push(
                session
                    .declare_subscriber(format!("{base}/{stream}/{id}"))
                    .callback(move |s| {
                        let line = String::from_utf8_lossy(&s.payload().to_bytes()).into_owned();
                        super::supervise::print_line(&prefix, &line, to_stderr);
                    })
                    .await
                    .map_err(|e| anyhow::anyhow!("subscribing to {base}: {e}"))?,
            );
        }
        let exit_tx = tx.clone();
        subs.push(
            session
                .declare_subscriber(format!("{base}/exit/{id}"))
                .callback(move |s| {
                    let report =
                        serde_json::from_slice(&s.payload().to_bytes()).unwrap_or(ExitReport {
                            success: false,
                            sigint: false,
                            status: "an exit report that does not parse".into(),
                        });
                    let _ = exit_tx.send(report);
                })
                .await
                .map_err(|e| anyhow::anyhow!("subscribing to {base}: {e}"))?,
        );
        let lost_machine = machine.to_owned();
        subs.push(
            session
                .liveliness()
                .declare_subscriber(&base)
                .callback(move |s| {
                    if s.kind() == SampleKind::Delete {
                        let _ = tx.send(ExitReport::lost(&lost_machine));
                    }
                })
                .await
                .map_err(|e| anyhow::anyhow!("watching {base}: {e}"))?,
        );
        let replies = session
            .get(format!("{base}/start"))
            .payload(serde_json::to_vec(req)?)
            .timeout(Duration::from_secs(10))
            .await
            .map_err(|e| anyhow::anyhow!("asking machine `{machine}` to start `{id}`: {e}"))?;
        let reply = replies.recv_async().await.map_err(|_| {
            anyhow::anyhow!("machine `{machine}` did not answer the start of `{id}`")
        })?;
        let started: Started = match reply.result() {
            Ok(s) => serde_json::from_slice(&s.payload().to_bytes())?,
            Err(e) => anyhow::bail!(
                "machine `{machine}` could not start `{id}`: {}",
                String::from_utf8_lossy(&e.payload().to_bytes())
            ),
        };
        Ok(Self {
            session: session.clone(),
            machine: machine.to_owned(),
            id: id.clone(),
            pid: started.pid,
            exits,
            _subs: subs,
        })
    }

    /// How the process ended (or that its machine was lost).
    pub(super) async fn wait(&mut self) -> ExitReport {
        self.exits
            .recv()
            .await
            .unwrap_or_else(|| ExitReport::lost(&self.machine))
    }

    /// Stops the process as the launcher stops a local one; says how it went.
    pub(super) async fn terminate(&mut self) -> String {
        let key = format!("{}/stop/{}", daemon_key(&self.machine), self.id);
        if let Err(e) = self.session.put(&key, "").wait() {
            return format!("not stopped ({e})");
        }
        match tokio::time::timeout(super::supervise::STOP_GRACE * 2, self.wait()).await {
            Ok(r) if r.success => "stopped".to_owned(),
            Ok(r) => format!("stopped ({})", r.status),
            Err(_) => format!("no answer from machine `{}`", self.machine),
        }
    }
}

/// The run's side of its machines: the launcher's token, held while the run lasts, and what
/// a node's supervision needs to start it there.
pub(super) struct Machines {
    pub remote: super::supervise::Remote,
    _token: Option<zenoh::liveliness::LivelinessToken>,
}

/// Checks that the run can use other machines, holds the launcher's token and waits for the
/// daemon of each machine the file names (up to [`super::supervise::DAEMON_WAIT`] each).
pub(super) async fn join(
    session: &zenoh::Session,
    df: &crate::dataflow::Dataflow,
    listen: &[String],
    secrets: Option<&super::secure::Secrets>,
    own_scope: bool,
) -> anyhow::Result<Machines> {
    let names = machines(df);
    let remote = super::supervise::Remote {
        session: session.clone(),
        launcher: launcher_key(&df.namespace),
        endpoints: listen.to_vec(),
        nonce: secrets.map(|s| s.nonce.clone()),
        keys: std::sync::Arc::new(secrets.map(|s| s.keys.clone()).unwrap_or_default()),
    };
    if names.is_empty() {
        return Ok(Machines {
            remote,
            _token: None,
        });
    }
    if !own_scope || listen.is_empty() {
        anyhow::bail!(
            "nodes on machines {} need the run's scope reachable from there: `beamflow run FILE --listen tcp/ADDRESS:PORT` (an address of this machine the others reach)",
            names.join(", ")
        );
    }
    let token = session
        .liveliness()
        .declare_token(&remote.launcher)
        .await
        .map_err(|e| anyhow::anyhow!("declaring {}: {e}", remote.launcher))?;
    for m in &names {
        let key = secrets.map(|_| super::keys::path(&super::keys::dir(), m));
        wait_for_daemon(
            session,
            m,
            listen,
            key.as_deref(),
            super::supervise::DAEMON_WAIT,
        )
        .await?;
        println!("beamflow: machine `{m}` has joined the scope");
    }
    Ok(Machines {
        remote,
        _token: Some(token),
    })
}
