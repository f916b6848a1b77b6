//! What a recording costs and gives, end to end (issue 18), as real runs of the `beamflow`
//! binary:
//!
//! `cargo bench --bench recording`
//!
//! - **Cost on the loop**: the default dataflow (`dataflow.yaml`: the tracking loop at 1 kHz,
//!   the mapping, the Rerun mirror), 10 s simulated in lockstep, without and with `--record`,
//!   back to back. The figure is the arm plant's own real-time factor (simulated ÷ wall time
//!   between its first and last tick, from its summary), median [min, max] over runs.
//! - **Size**: the recording's MB per minute of simulated time, and per key the share of it.
//! - **Replay speed**: 30 s of `dataflows/mapping.yaml`, recorded once, then replayed with its
//!   base, lidar and explorer replaced by players at `--speed 0` (as fast as the mapper takes
//!   them): recorded simulated time ÷ the replay's wall time, start-up and shutdown included.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use criterion::Criterion;

const SIM_S: u32 = 10;
const MAPPING_S: u32 = 30;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The default dataflow in `dir` (its outputs under `dir/out`).
fn default_dataflow(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(root().join("dataflow.yaml")).expect("dataflow.yaml");
    let text = text
        .replace(" models/", &format!(" {}/models/", root().display()))
        .replace(" worlds/", &format!(" {}/worlds/", root().display()));
    let path = dir.join("dataflow.yaml");
    std::fs::write(&path, text).expect("write dataflow");
    path
}

/// `dataflows/mapping.yaml` in `dir` (its outputs in `dir`).
fn mapping_dataflow(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(root().join("dataflows/mapping.yaml")).expect("mapping");
    let text = text
        .replace("../worlds/", &format!("{}/worlds/", root().display()))
        .replace("../out/mapping/", "");
    let path = dir.join("mapping.yaml");
    std::fs::write(&path, text).expect("write dataflow");
    path
}

fn beamflow(args: &[&std::ffi::OsStr]) {
    let out = Command::new(env!("CARGO_BIN_EXE_beamflow"))
        .args(args)
        .output()
        .expect("beamflow");
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn run(file: &Path, sim_s: u32, extra: &[&std::ffi::OsStr]) {
    let for_ = format!("{sim_s}s");
    let mut args: Vec<&std::ffi::OsStr> = vec!["run".as_ref(), file.as_os_str()];
    for a in ["--for", for_.as_str(), "--timeout", "300s"] {
        args.push(a.as_ref());
    }
    args.extend_from_slice(extra);
    beamflow(&args);
}

fn plant_rtf(dir: &Path) -> f64 {
    let text = std::fs::read_to_string(dir.join("out/plant-summary.json")).expect("summary");
    let s: serde_json::Value = serde_json::from_str(&text).expect("json");
    s["real_time_factor"].as_f64().expect("rtf")
}

fn median_range(mut v: Vec<f64>) -> String {
    v.sort_by(f64::total_cmp);
    format!("{:.2} [{:.2}, {:.2}]", v[v.len() / 2], v[0], v[v.len() - 1])
}

fn main() {
    let dir = tempfile::tempdir().expect("scratch");
    let file = default_dataflow(dir.path());
    let mcap = dir.path().join("run.mcap");
    let mut c = Criterion::default()
        .configure_from_args()
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(60));
    for (name, record) in [("without the recorder", false), ("with --record", true)] {
        let mut rtf = Vec::new();
        c.bench_function(
            &format!("default dataflow, {SIM_S} s simulated, lockstep, {name}"),
            |b| {
                b.iter_custom(|iters| {
                    let mut total = Duration::ZERO;
                    for _ in 0..iters {
                        let t = Instant::now();
                        let extra: Vec<&std::ffi::OsStr> = if record {
                            vec!["--record".as_ref(), mcap.as_os_str()]
                        } else {
                            vec![]
                        };
                        run(&file, SIM_S, &extra);
                        total += t.elapsed();
                        rtf.push(plant_rtf(dir.path()));
                    }
                    total
                })
            },
        );
        println!(
            "\n{name}: the arm plant's real-time factor {}× over {} runs",
            median_range(rtf.clone()),
            rtf.len()
        );
    }
    let bytes = std::fs::metadata(&mcap).expect("the recording").len() as f64;
    println!(
        "\nthe default dataflow's recording: {:.2} MB for {SIM_S} s simulated = {:.1} MB per simulated minute",
        bytes / 1e6,
        bytes / 1e6 * 60.0 / f64::from(SIM_S)
    );

    // Replay speed: one mapping recording, replayed as fast as the mapper takes it.
    let mapping = mapping_dataflow(dir.path());
    let recorded = dir.path().join("mapping.mcap");
    run(
        &mapping,
        MAPPING_S,
        &["--record".as_ref(), recorded.as_os_str()],
    );
    let mut speed = Vec::new();
    c.bench_function(
        &format!(
            "mapping replay of {MAPPING_S} s simulated, base + lidar + explorer replaced, --speed 0"
        ),
        |b| {
            b.iter_custom(|iters| {
                let mut total = Duration::ZERO;
                for _ in 0..iters {
                    let t = Instant::now();
                    beamflow(&[
                        "replay".as_ref(),
                        recorded.as_os_str(),
                        "--replace".as_ref(),
                        "base,lidar,explorer".as_ref(),
                        "--speed".as_ref(),
                        "0".as_ref(),
                        "--timeout".as_ref(),
                        "300s".as_ref(),
                    ]);
                    let wall = t.elapsed();
                    total += wall;
                    speed.push(f64::from(MAPPING_S) / wall.as_secs_f64());
                }
                total
            })
        },
    );
    println!(
        "\nmapping replay at --speed 0: {}× real time (recorded simulated ÷ replay wall time, start-up included) over {} runs",
        median_range(speed.clone()),
        speed.len()
    );
    c.final_summary();
}
