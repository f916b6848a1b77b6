//! Deterministic lockstep (issue 12, in part): the ACES replay (carmen-replay waits for the
//! mapper's pose after each scan), run twice with its nodes in one process (`--one-process`),
//! gives a byte-identical trajectory and map, and the same summary but for what measures the
//! wall clock.
//!
//! Not deterministic yet, so not tested here (ARCHITECTURE.md, "Determinism"):
//! - the tracking loop at start-up: in one process 1 run in 4 differs (a start-up setpoint at
//!   0.50 of a speed limit instead of 0.10), the rest are bit-identical, though the plant now
//!   waits for its readers before state 0; as separate processes, which tick first sees an
//!   imaging observation also varies;
//! - the house mapping, in any mode: the explorer drives on the mapper's latest map and pose,
//!   which are not part of the base's lockstep (one process: explored in 132.8 s and 134.2 s
//!   of simulated time in two runs).

mod common;

use std::time::Duration;

use common::*;

/// Summary fields that measure the wall clock (or name a scratch path), not the run.
const WALL: &[&str] = &[
    "wall_s",
    "real_time_factor",
    "tick_latency_us",
    "elapsed_s",
    "wall_time_s",
    "saved",
    "path",
];

fn sim_only(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(m) => {
            m.retain(|k, _| !WALL.contains(&k.as_str()));
            m.values_mut().for_each(sim_only);
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(sim_only),
        _ => {}
    }
}

/// Runs the shipped `name` in a new scratch folder with `args`; returns the folder.
fn run(name: &str, args: &[&str]) -> Scratch {
    let s = Scratch::new();
    let file = s.write(name, &shipped_dataflow_in(&s, name));
    let mut all = vec!["--one-process", "--timeout", "600s"];
    all.extend_from_slice(args);
    let mut run = Running::start(&file, &all);
    assert_eq!(
        run.wait(Duration::from_secs(600)),
        Some(0),
        "{}",
        run.stderr()
    );
    s
}

/// Runs `name` twice and compares every output file: `.tum`, `.pgm` and map `.yaml` byte for
/// byte, `.json` summaries without their wall-clock fields. Returns how many were compared.
fn twice_the_same(name: &str, args: &[&str], expect: &[&str]) -> usize {
    let (a, b) = (run(name, args), run(name, args));
    let mut compared = 0;
    for file in expect {
        let (x, y) = (a.path(file), b.path(file));
        let (bx, by) = (
            std::fs::read(&x).unwrap_or_else(|e| panic!("{}: {e}", x.display())),
            std::fs::read(&y).unwrap_or_else(|e| panic!("{}: {e}", y.display())),
        );
        assert!(!bx.is_empty(), "{file} is empty");
        if file.ends_with(".json") {
            let mut jx: serde_json::Value = serde_json::from_slice(&bx).expect("json");
            let mut jy: serde_json::Value = serde_json::from_slice(&by).expect("json");
            sim_only(&mut jx);
            sim_only(&mut jy);
            assert_eq!(jx, jy, "{name}: {file} differs between two runs");
        } else {
            assert!(bx == by, "{name}: {file} differs between two runs");
        }
        compared += 1;
    }
    compared
}

#[test]
fn the_aces_replay_in_one_process_is_the_same_twice() {
    let n = twice_the_same(
        "replay-carmen.yaml",
        &[],
        &[
            "aces-estimate.tum",
            "aces-map.pgm",
            "aces-map.yaml",
            "aces-mapper-summary.json",
        ],
    );
    assert_eq!(n, 4);
}
