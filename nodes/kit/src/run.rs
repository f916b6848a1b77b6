//! Running nodes to completion: one in its process, or several sharing one process and one
//! Zenoh session (`group:`, `--one-process`), each with its stats task and stop grace.

use std::sync::Arc;

use anyhow::Context;

use crate::clock::WallClock;
use crate::node::{Node, STATS_PERIOD, STOP_GRACE};
use crate::{KindSpec, NodeEnv, Shutdown, open_session};

/// Installs the `tracing` subscriber: `BEAMFLOW_LOG` (or `RUST_LOG`) filters, default `info`
/// with Zenoh's own chatter at `warn`.
pub fn init_tracing() {
    use tracing_subscriber::EnvFilter;
    let filter = std::env::var("BEAMFLOW_LOG")
        .ok()
        .or_else(|| std::env::var("RUST_LOG").ok())
        .unwrap_or_else(|| "info,zenoh=warn,zenoh_transport=warn".to_owned());
    let _ = tracing_subscriber::fmt()
        .with_env_filter(EnvFilter::new(filter))
        .with_target(false)
        .without_time()
        .with_writer(std::io::stderr)
        .try_init();
}

/// Runs one node of kind `spec` to completion: opens the session, publishes stats once a second
/// (and a final time), stops on SIGINT/SIGTERM or when the launcher dies.
pub fn run_node(spec: &'static KindSpec, env: NodeEnv) -> anyhow::Result<()> {
    run_group(vec![(spec, env)])
}

/// Runs several nodes in this one process (`group:` in the dataflow file, `beamflow run
/// --one-process`) until each has finished: one Zenoh session (opened as the first member's
/// environment says) shared by all, so a put to a co-located subscriber is delivered in
/// process; each node keeps its own id, ports, stats, parameters and stop flag. SIGINT, SIGTERM
/// or the launcher's death stops them all, and so does a member that fails. The error of the first
/// member that failed, if any.
pub fn run_group(members: Vec<(&'static KindSpec, NodeEnv)>) -> anyhow::Result<()> {
    anyhow::ensure!(!members.is_empty(), "a group of no nodes");
    // Several readers of one sample here: they share its decode.
    crate::decoded::share(members.len() > 1);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    runtime.block_on(async move {
        for (spec, env) in &members {
            (spec.check_params)(&env.params).map_err(|e| {
                anyhow::anyhow!(
                    "node `{}` ({}): parameter `{}`: {}",
                    env.id,
                    spec.kind,
                    e.field_path(),
                    e.message
                )
            })?;
        }
        let session = open_session(&members[0].1.zenoh).await?;
        let process = Shutdown::new();
        process.install(members[0].1.launcher_pid)?;
        let mut nodes = Vec::new();
        for (spec, env) in members {
            let node = Node {
                spec,
                env: Arc::new(env),
                session: session.clone(),
                shutdown: Shutdown::new(),
                ports: Arc::default(),
                tokens: Arc::default(),
                clock: WallClock::new(),
            };
            let (from, to) = (process.clone(), node.shutdown.clone());
            tokio::spawn(async move {
                from.wait().await;
                to.trigger(from.reason().unwrap_or_default());
            });
            // A member that fails stops the group, as a crash stops a process: the launcher's
            // restart policy then applies to the group as a whole.
            let (id, group) = (node.env.id.clone(), process.clone());
            nodes.push((
                id.clone(),
                tokio::spawn(async move {
                    let result = drive(node).await;
                    if result.is_err() {
                        group.trigger(format!("node `{id}` failed"));
                    }
                    result
                }),
            ));
        }
        let grouped = nodes.len() > 1;
        let mut first_error = None;
        for (id, task) in nodes {
            let result = match task.await {
                Ok(r) => r,
                Err(join) => Err(anyhow::anyhow!("node task failed: {join}")),
            };
            if let Err(e) = result {
                if grouped {
                    tracing::error!("node `{id}` failed: {e:#}");
                }
                first_error.get_or_insert(e);
            }
        }
        let _ = session.close().await;
        first_error.map_or(Ok(()), Err)
    })
}

/// Runs `node`'s kind on it, with its stats task, until it finishes or its stop flag is set
/// (then it has [`STOP_GRACE`] to finish); publishes its final stats.
async fn drive(node: Node) -> anyhow::Result<()> {
    let stats_node = node.clone();
    let stats_task = tokio::spawn(async move {
        let mut tick = tokio::time::interval(STATS_PERIOD);
        tick.tick().await;
        let mut seq = 0;
        loop {
            tokio::select! {
                _ = tick.tick() => {}
                _ = stats_node.shutdown.wait() => break,
            }
            stats_node.publish_stats(seq, false).await;
            seq += 1;
        }
        seq
    });

    let mut run = tokio::spawn((node.spec.run)(node.clone()));
    let result = tokio::select! {
        r = &mut run => r,
        _ = node.shutdown.wait() => {
            match tokio::time::timeout(STOP_GRACE, &mut run).await {
                Ok(r) => r,
                Err(_) => {
                    tracing::warn!("{}: did not stop within {STOP_GRACE:?}; aborting", node.id());
                    run.abort();
                    Ok(Ok(()))
                }
            }
        }
    };
    node.shutdown.trigger("the node finished");
    let seq = stats_task.await.unwrap_or(0);
    node.publish_stats(seq, true).await;
    if let Some(reason) = node.shutdown.reason() {
        tracing::debug!("{}: stopping: {reason}", node.id());
    }
    match result {
        Ok(r) => r,
        Err(join) => Err(anyhow::anyhow!("node task failed: {join}")),
    }
}
