//! `mcap-recorder`: every stream of the namespace into one MCAP file, as `ros2 bag record` and
//! `dora record` do. `beamflow run FILE --record out/run.mcap` adds one to any dataflow.
//!
//! It is a recorder (`KindSpec::recorder`): the launcher starts it first and the other nodes
//! only once it has said it is subscribed, and stops it last, once every other node has exited
//! and published its final stats. So the recording holds every sample from the first, and at
//! the end it sets what it recorded on each key against what the key's publisher says it
//! published (`NodeStats`), prints it and writes it to the summary. Once stopped it waits (up
//! to 3 s) for what is still on its way: until every key has what its publisher says it
//! published and nothing has arrived for 300 ms. In a lockstep run the
//! outputs block on a full link queue rather than drop (`kit::session`), so a recorder that
//! falls behind slows the loop and loses nothing; in realtime a loss is counted, never silent.
//!
//! The file's layout is [`recorder`]'s.

pub mod recorder;

use std::collections::BTreeMap;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use beamflow_kit::{KindSpec, Node, ParamError, parse_params};
use beamflow_messages::{NodeStats, decode};
use serde::Deserialize;

pub use recorder::{Compression, KeyCount, Recorder};

/// Parameters.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// The MCAP file (relative to the dataflow folder); its folder is made if missing.
    pub path: String,
    /// Keys to record, relative to the namespace (Zenoh key expressions: `plant/state`,
    /// `plant/*`); empty: every key of the namespace.
    #[serde(default)]
    pub topics: Vec<String>,
    /// Chunk compression: `zstd` (default), `lz4` or `none`.
    #[serde(default = "default_compression")]
    pub compression: String,
    /// The dataflow file, stored in the recording as the attachment `dataflow.yaml` (relative
    /// to the dataflow folder; `--record` sets it).
    #[serde(default)]
    pub dataflow_file: Option<String>,
    /// Run summary (JSON), if anywhere.
    #[serde(default)]
    pub summary_path: Option<String>,
}

fn default_compression() -> String {
    "zstd".into()
}

impl Params {
    /// Parses and checks.
    pub fn parse(value: &serde_json::Value) -> Result<Self, ParamError> {
        let p: Params = parse_params(value)?;
        if p.path.is_empty() {
            return Err(ParamError::at("path", "must name a file"));
        }
        p.compression()?;
        if let Some(t) = p.topics.iter().find(|t| t.is_empty() || t.starts_with('/')) {
            return Err(ParamError::at(
                "topics",
                format!("`{t}`: a key relative to the namespace (`plant/state`)"),
            ));
        }
        Ok(p)
    }

    fn compression(&self) -> Result<Compression, ParamError> {
        match self.compression.as_str() {
            "zstd" => Ok(Compression::Zstd),
            "lz4" => Ok(Compression::Lz4),
            "none" => Ok(Compression::None),
            other => Err(ParamError::at(
                "compression",
                format!("`{other}`: expected zstd, lz4 or none"),
            )),
        }
    }
}

/// The kind.
pub static SPEC: KindSpec = KindSpec {
    kind: "mcap-recorder",
    summary: "records every stream of the namespace (or `topics`) to an MCAP file",
    inputs: &[],
    outputs: &[],
    clock: None,
    recorder: true,
    terminal: false,
    hardware: false,
    open_ports: false,
    finite_source: false,
    check_params,
    run,
};

beamflow_kit::kind_entry_points!(Params, run_node);

fn wall_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// How long the recorder waits, once stopped, for samples its publishers say they sent.
const STOP_GRACE: Duration = Duration::from_secs(3);
/// ... and for a quiet stream (no sample, no stats) for this long before it ends.
const STOP_QUIET: Duration = Duration::from_millis(300);

/// What each key's publisher says it published, from the nodes' last stats.
fn published_of(stats: &BTreeMap<String, NodeStats>) -> BTreeMap<String, u64> {
    stats
        .values()
        .flat_map(|s| s.ports.iter())
        .filter(|port| port.direction == "output")
        .map(|port| (port.key.clone(), port.published))
        .collect()
}

async fn run_node(node: Node) -> anyhow::Result<()> {
    let p = Params::parse(&node.env().params).map_err(|e| anyhow::anyhow!("{e}"))?;
    let compression = p.compression().map_err(|e| anyhow::anyhow!("{e}"))?;
    let path = node.env().resolve_path(&p.path);
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
    }
    let file = std::fs::File::create(&path)
        .map_err(|e| anyhow::anyhow!("creating {}: {e}", path.display()))?;
    let ns = node.env().namespace.clone();
    let mut rec = Recorder::new(std::io::BufWriter::new(file), &ns, compression)?;
    // What a replay needs (`beamflow replay`): the namespace, the time mode, the run's length
    // and where the dataflow file was (its relative paths resolve against its folder).
    let mode = if node.env().reliable {
        "lockstep"
    } else {
        "realtime"
    };
    let mut meta = BTreeMap::from([
        ("namespace".to_owned(), ns.clone()),
        ("time".to_owned(), mode.to_owned()),
    ]);
    if let Some(until) = node.env().run_until_ns {
        meta.insert("run_until_ns".to_owned(), until.to_string());
    }
    let dataflow = p.dataflow_file.as_ref().map(|f| node.env().resolve_path(f));
    if let Some(f) = &dataflow {
        meta.insert("dataflow_file".to_owned(), f.display().to_string());
    }
    rec.metadata("beamflow", meta)?;
    if let Some(f) = &dataflow {
        let text = std::fs::read(f).map_err(|e| anyhow::anyhow!("{}: {e}", f.display()))?;
        rec.attach("dataflow.yaml", "application/yaml", &text, wall_ns())?;
    }

    let session = node.session().clone();
    let exprs: Vec<String> = if p.topics.is_empty() {
        vec![format!("{ns}/**")]
    } else {
        p.topics.iter().map(|t| format!("{ns}/{t}")).collect()
    };
    let mut subs = Vec::new();
    for e in &exprs {
        subs.push(
            session
                .declare_subscriber(e.clone())
                .await
                .map_err(|err| anyhow::anyhow!("subscribing to {e}: {err}"))?,
        );
    }
    // Each node's last stats: what it says it published on each key.
    let stats_sub = session
        .declare_subscriber(format!("{ns}/@beamflow/*/stats"))
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to stats: {e}"))?;
    let mut stats: BTreeMap<String, NodeStats> = BTreeMap::new();
    node.announce_ready().await;
    let stop = node.shutdown().clone();
    // The subscriptions end once the recording does (after the stop and its grace below).
    let (end_tx, end_rx) = tokio::sync::watch::channel(false);
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    // One task per subscription feeds one queue, in arrival order per key.
    let mut tasks = Vec::new();
    for sub in subs {
        let tx = tx.clone();
        let mut end = end_rx.clone();
        tasks.push(tokio::spawn(async move {
            loop {
                let s = tokio::select! {
                    s = sub.recv_async() => s,
                    _ = end.wait_for(|e| *e) => break,
                };
                let Ok(s) = s else { break };
                if tx.send(s).is_err() {
                    break;
                }
            }
            // What is still queued is recorded too.
            while let Ok(Some(s)) = sub.try_recv() {
                let _ = tx.send(s);
            }
        }));
    }
    drop(tx);
    // After the stop, the samples still on their way (a 160 kB map crosses the router in
    // fragments, and on a loaded machine it may still be in flight when the launcher's grace is
    // over) are waited for: until every key has what its publisher's final stats say it
    // published, for up to `STOP_GRACE`.
    // The last stats may be in flight too, so the stream must also have been quiet a moment.
    let mut grace_until: Option<tokio::time::Instant> = None;
    let mut last_arrival = tokio::time::Instant::now();
    let all_in = |rec: &Recorder<_>, stats: &BTreeMap<String, NodeStats>| {
        rec.counts(&published_of(stats))
            .values()
            .all(|c| c.published.is_none_or(|n| c.recorded >= n))
    };
    loop {
        let now = tokio::time::Instant::now();
        if let Some(until) = grace_until
            && ((now >= last_arrival + STOP_QUIET && all_in(&rec, &stats)) || now >= until)
        {
            break;
        }
        let until = grace_until.unwrap_or(now + STOP_GRACE);
        let wake = until
            .min(last_arrival + STOP_QUIET)
            .max(now + Duration::from_millis(10));
        tokio::select! {
            s = rx.recv() => match s {
                Some(s) => {
                    last_arrival = tokio::time::Instant::now();
                    rec.record(
                        s.key_expr().as_str(),
                        &s.encoding().to_string(),
                        &s.payload().to_bytes(),
                        wall_ns(),
                    )?
                }
                None => break,
            },
            s = stats_sub.recv_async() => {
                last_arrival = tokio::time::Instant::now();
                if let Ok(s) = s
                    && let Ok(st) = decode::<NodeStats>(&s.encoding().to_string(), &s.payload().to_bytes())
                {
                    stats.insert(st.node.clone(), st);
                }
            }
            _ = stop.wait(), if grace_until.is_none() => grace_until = Some(until),
            _ = tokio::time::sleep_until(wake), if grace_until.is_some() => {}
        }
    }
    let _ = end_tx.send(true);
    // What the subscriptions still had queued is recorded too.
    while let Some(s) = rx.recv().await {
        rec.record(
            s.key_expr().as_str(),
            &s.encoding().to_string(),
            &s.payload().to_bytes(),
            wall_ns(),
        )?;
    }
    while let Ok(Some(s)) = stats_sub.try_recv() {
        if let Ok(st) = decode::<NodeStats>(&s.encoding().to_string(), &s.payload().to_bytes()) {
            stats.insert(st.node.clone(), st);
        }
    }
    let counts = rec.counts(&published_of(&stats));
    let (messages, unknown) = (rec.messages, rec.unknown_schema);
    rec.finish()?
        .into_inner()
        .map_err(|e| anyhow::anyhow!("writing {}: {}", path.display(), e.error()))?
        .sync_all()?;
    let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    let short: Vec<String> = counts
        .iter()
        .filter_map(|(k, c)| match c.published {
            Some(n) if n != c.recorded => Some(format!("{k}: {} of {n}", c.recorded)),
            _ => None,
        })
        .collect();
    println!(
        "mcap-recorder: {messages} messages on {} keys to {} ({:.1} MB); {}",
        counts.len(),
        path.display(),
        bytes as f64 / 1e6,
        if short.is_empty() {
            "every key with a known publisher: recorded = published".to_owned()
        } else {
            format!("recorded short of published on {}", short.join(", "))
        }
    );
    let summary = serde_json::json!({
        "node": node.id(),
        "path": path.display().to_string(),
        "messages": messages,
        "bytes": bytes,
        "unknown_schema": unknown,
        "keys": counts,
        "short": short.len(),
    });
    println!("mcap-recorder summary: {summary}");
    if let Some(s) = &p.summary_path {
        node.write_summary(s, &summary)?;
    }
    for t in tasks {
        let _ = t.await;
    }
    Ok(())
}
