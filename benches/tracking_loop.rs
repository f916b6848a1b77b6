//! The tumour-tracking loop over Zenoh in lockstep, end to end, as shipped (four loop nodes and
//! the passive evaluator), each node its own process in an open scope (`--open-scope`: no
//! credentials, the nodes linked peer to peer), then the same in the default closed scope (a
//! password per process and access control, every node a client of the launcher's router),
//! then all in one process (`--one-process`, closed), back to back.
//!
//! `cargo bench --bench tracking_loop`
//!
//! Each iteration runs the shipped `dataflows/tracking.yaml` (arm-plant, joint-pid, ik-tracker,
//! target-motion, evaluator; 1 kHz) with `beamflow run --for 10s` in a scratch folder, so
//! criterion's time is the wall time of 10 s of simulated tracking, start-up and shutdown
//! included. After each criterion run the plant's own summaries are aggregated into the figures
//! the README quotes: the real-time factor of the loop (simulated ÷ wall time between the first
//! and last tick) and the per-tick latency (state k published → effort k received, in the plant)
//! p50 / p99.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use criterion::Criterion;

const SIM_S: u32 = 10;

fn dataflow(dir: &Path) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text =
        std::fs::read_to_string(root.join("dataflows/tracking.yaml")).expect("tracking.yaml");
    let text = text
        .replace("../models/", &format!("{}/models/", root.display()))
        .replace("../out/tracking/", "");
    let path = dir.join("tracking.yaml");
    std::fs::write(&path, text).expect("write dataflow");
    path
}

/// One run (`extra` added to `beamflow run`); returns the plant's summary.
fn run(file: &Path, extra: &[&str]) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_beamflow"))
        .args(["run"])
        .arg(file)
        .args(["--for", &format!("{SIM_S}s"), "--timeout", "300s"])
        .args(extra)
        .output()
        .expect("beamflow run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let dir = file.parent().expect("dir");
    let text = std::fs::read_to_string(dir.join("plant-summary.json")).expect("plant summary");
    serde_json::from_str(&text).expect("json")
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    let dir = tempfile::tempdir().expect("scratch");
    let file = dataflow(dir.path());
    let mut c = Criterion::default()
        .configure_from_args()
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(30));
    for (name, extra) in [
        (
            "4 processes + evaluator, open scope (--open-scope)",
            &["--open-scope"][..],
        ),
        ("4 processes + evaluator, closed scope (default)", &[][..]),
        ("one process (--one-process)", &["--one-process"][..]),
    ] {
        let mut summaries = Vec::new();
        c.bench_function(
            &format!("tracking loop, 10 s simulated, {name}, lockstep"),
            |b| {
                b.iter_custom(|iters| {
                    let mut total = Duration::ZERO;
                    for _ in 0..iters {
                        let t = Instant::now();
                        summaries.push(run(&file, extra));
                        total += t.elapsed();
                    }
                    total
                })
            },
        );
        report(name, &summaries);
    }
    c.final_summary();
}

/// Prints the figures of `summaries` (median [min, max] over runs).
fn report(name: &str, summaries: &[serde_json::Value]) {
    if summaries.is_empty() {
        return;
    }
    let mut rtf: Vec<f64> = summaries
        .iter()
        .map(|s| s["real_time_factor"].as_f64().expect("rtf"))
        .collect();
    let mut p50: Vec<f64> = summaries
        .iter()
        .map(|s| s["tick_latency_us"]["p50"].as_f64().expect("p50"))
        .collect();
    let mut p99: Vec<f64> = summaries
        .iter()
        .map(|s| s["tick_latency_us"]["p99"].as_f64().expect("p99"))
        .collect();
    let missed: u64 = summaries
        .iter()
        .map(|s| s["counters"]["missed"].as_u64().unwrap_or(0))
        .sum();
    for v in [&mut rtf, &mut p50, &mut p99] {
        v.sort_by(f64::total_cmp);
    }
    println!();
    println!(
        "{name}: {} runs of {SIM_S} s simulated (median [min, max] over runs):",
        rtf.len()
    );
    println!(
        "  real-time factor            {:.2}× [{:.2}, {:.2}]",
        percentile(&rtf, 0.5),
        rtf[0],
        rtf[rtf.len() - 1]
    );
    println!(
        "  per-tick latency p50        {:.0} µs [{:.0}, {:.0}]",
        percentile(&p50, 0.5),
        p50[0],
        p50[p50.len() - 1]
    );
    println!(
        "  per-tick latency p99        {:.0} µs [{:.0}, {:.0}]",
        percentile(&p99, 0.5),
        p99[0],
        p99[p99.len() - 1]
    );
    println!("  missed ticks (all runs)     {missed}");
}
