//! A minimal third-party node: what a hardware driver or a tool in another language does, with
//! nothing of beamflow but its environment contract and plain CBOR.
//!
//! It reads `BEAMFLOW_INPUTS` (port → key) and `BEAMFLOW_ZENOH_CONFIG` (a Zenoh config file
//! with its credentials, in a closed scope) or `BEAMFLOW_ZENOH_CONNECT`, subscribes to every
//! input key with plain `zenoh`, and writes one JSON line per sample to the file given as its
//! argument: `{"port", "key", "encoding", "recv_ns", "value"}` where `value` is the CBOR payload
//! as JSON and `recv_ns` the arrival time (monotonic, since the probe started). It stops on
//! SIGTERM or SIGINT. Once subscribed it puts `<BEAMFLOW_NAMESPACE>/@beamflow/<id>/ready`, so
//! with `recorder: true` the other nodes start only after it and it misses no sample. The
//! end-to-end tests use it as a `command:` node:
//!
//! ```yaml
//! - id: probe
//!   command: ["../../target/release/examples/probe", "received.jsonl"]
//!   recorder: true
//!   inputs: { target: { from: target/truth, schema: beamflow/Target/v1 } }
//! ```

use std::collections::BTreeMap;
use std::io::Write;
use std::time::Instant;

/// One sample as it arrived.
struct Received {
    port: String,
    key: String,
    encoding: String,
    recv_ns: u64,
    bytes: Vec<u8>,
}

impl Received {
    /// The JSON line: the CBOR payload as JSON (`null` if it is not CBOR).
    fn line(&self) -> String {
        let value = ciborium::from_reader::<ciborium::Value, _>(&self.bytes[..])
            .ok()
            .and_then(|v| serde_json::to_value(&v).ok())
            .unwrap_or(serde_json::Value::Null);
        serde_json::json!({
            "port": self.port,
            "key": self.key,
            "encoding": self.encoding,
            "recv_ns": self.recv_ns,
            "value": value,
        })
        .to_string()
    }
}

fn config() -> zenoh::Result<zenoh::Config> {
    if let Ok(path) = std::env::var("BEAMFLOW_ZENOH_CONFIG") {
        return zenoh::Config::from_file(path);
    }
    let mut config = zenoh::Config::default();
    if let Ok(endpoints) = std::env::var("BEAMFLOW_ZENOH_CONNECT") {
        let list: Vec<&str> = endpoints.split(',').collect();
        config.insert_json5("mode", "\"peer\"")?;
        config.insert_json5("connect/endpoints", &serde_json::to_string(&list)?)?;
        config.insert_json5("scouting/multicast/enabled", "false")?;
    }
    Ok(config)
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let out_path = std::env::args().nth(1).ok_or("usage: probe OUTPUT.jsonl")?;
    let inputs: BTreeMap<String, String> =
        serde_json::from_str(&std::env::var("BEAMFLOW_INPUTS").unwrap_or_else(|_| "{}".into()))?;
    let session = zenoh::open(config()?).await?;
    let started = Instant::now();
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    let mut subscribers = Vec::new();
    for (port, key) in inputs {
        let tx = tx.clone();
        let sub = session
            .declare_subscriber(key.clone())
            // Only stamp and queue here, on Zenoh's receive thread: a subscriber that decodes
            // on it falls behind a fast loop, and Zenoh then drops samples at the publisher.
            .callback(move |sample| {
                let _ = tx.send(Received {
                    port: port.clone(),
                    key: sample.key_expr().as_str().to_owned(),
                    encoding: sample.encoding().to_string(),
                    recv_ns: started.elapsed().as_nanos() as u64,
                    bytes: sample.payload().to_bytes().into_owned(),
                });
            })
            .await?;
        subscribers.push(sub);
    }
    drop(tx);
    // Subscribed: say so, for a run that has it as a recorder (`recorder: true`), whose other
    // nodes start only then, so the first samples are not lost.
    if let (Ok(ns), Ok(id)) = (
        std::env::var("BEAMFLOW_NAMESPACE"),
        std::env::var("BEAMFLOW_NODE_ID"),
    ) {
        session
            .put(format!("{ns}/@beamflow/{id}/ready"), "ready")
            .await?;
    }
    println!(
        "probe: recording {} input(s) to {out_path}",
        subscribers.len()
    );
    let mut out = std::io::BufWriter::new(std::fs::File::create(&out_path)?);
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    loop {
        tokio::select! {
            got = rx.recv() => match got {
                Some(r) => {
                    writeln!(out, "{}", r.line())?;
                    // Everything queued meanwhile, then one write to the file.
                    while let Ok(r) = rx.try_recv() {
                        writeln!(out, "{}", r.line())?;
                    }
                    out.flush()?;
                }
                None => break,
            },
            _ = term.recv() => break,
            _ = tokio::signal::ctrl_c() => break,
        }
    }
    while let Ok(r) = rx.try_recv() {
        writeln!(out, "{}", r.line())?;
    }
    out.flush()?;
    drop(subscribers);
    session.close().await?;
    Ok(())
}
