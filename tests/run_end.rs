//! End to end: the default dataflow's two clocks, the arm (1 kHz, a few times real time) and the
//! base (50 Hz, tens of times real time), both in lockstep. With `--for 10s` the run ends when
//! both reach 10 s of simulated time; the base, much faster, must stop there and wait rather than
//! run on as fast as it can (it used to, to ~100 s, while the arm caught up: CPU taken from the
//! arm's loop and streams past the run's end).

mod common;

use std::time::Duration;

use common::*;

#[test]
fn every_clock_stops_at_the_runs_end() {
    let s = Scratch::new();
    let file = s.write("flow.yaml", &default_dataflow_in(&s));
    let mut run = Running::start(
        &file,
        &["--for", "10s", "--rerun", "off", "--timeout", "300s"],
    );
    assert_eq!(
        run.wait(Duration::from_secs(300)),
        Some(0),
        "{}",
        run.stderr()
    );
    let read = |n: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(s.path(n)).expect(n)).expect("json")
    };
    let base = read("mapping/base-summary.json");
    let plant = read("plant-summary.json");
    let (base_t, arm_t) = (
        base["sim_time_s"].as_f64().expect("base time"),
        plant["sim_s"].as_f64().expect("arm time"),
    );
    println!("base {base_t} s ({} ticks), arm {arm_t} s", base["ticks"]);
    // The last tick is the one at 10 s: 500 steps of 20 ms, 10 000 of 1 ms.
    assert!((base_t - 10.0).abs() < 1e-9, "the base ran to {base_t} s");
    assert!((arm_t - 10.0).abs() < 1e-9, "the arm ran to {arm_t} s");
}
