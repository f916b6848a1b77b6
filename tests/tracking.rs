//! End to end: the tracking loop of four processes over Zenoh in lockstep (arm-plant, joint-pid,
//! ik-tracker, target-motion), scored by the tracker's summary.
//!
//! The runs take the shipped `dataflows/tracking.yaml` (breathing 20 mm peak to peak, τ = 4 s,
//! n = 2, 115 ms latency, 26 Hz observations, σ = 0.1 mm noise, beam at 800 mm) and run them
//! one at a time: lockstep makes a run independent of machine load, but two 1 kHz loops at once
//! on 2 cores would only make both slower.

mod common;

use std::path::Path;
use std::sync::Mutex;
use std::time::Duration;

use common::*;

static SERIAL: Mutex<()> = Mutex::new(());

/// Runs the shipped tracking dataflow for `seconds` of simulated time, with `edit` applied to
/// its text, and returns the tracker's summary.
fn run_tracking(
    s: &Scratch,
    name: &str,
    seconds: u32,
    edit: impl Fn(String) -> String,
) -> serde_json::Value {
    let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text =
        std::fs::read_to_string(root.join("dataflows/tracking.yaml")).expect("tracking.yaml");
    let text = text.replace("../models/", &format!("{}/models/", root.display()));
    let file = s.write(&format!("{name}.yaml"), &edit(text));
    let mut run = Running::start(
        &file,
        &["--for", &format!("{seconds}s"), "--timeout", "600s"],
    );
    assert_eq!(
        run.wait(Duration::from_secs(600)),
        Some(0),
        "{}",
        run.stderr()
    );
    let summary =
        std::fs::read_to_string(s.path("tracking-summary.json")).expect("tracker summary");
    serde_json::from_str(&summary).expect("json")
}

fn mm(v: &serde_json::Value, key: &str) -> f64 {
    v["error_to_truth_mm"][key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} in {v}"))
}

#[test]
fn breathing_meets_the_clinical_bar_and_prediction_is_what_gets_it_there() {
    let s = Scratch::new();
    let with = run_tracking(&s, "with", 60, |t| t);
    let without = run_tracking(&s, "without", 60, |t| {
        t.replace(
            "      sad_m: 0.8 ",
            "      prediction: false\n      sad_m: 0.8 ",
        )
    });
    println!("with prediction: {}", with["error_to_truth_mm"]);
    println!("without prediction: {}", without["error_to_truth_mm"]);
    // 60 s at 1 kHz, scored from 2 s on.
    assert!(with["samples"].as_u64().expect("n") >= 57_000, "{with}");
    assert!(with["states"].as_u64().expect("n") >= 59_990, "{with}");
    // The design's targets (Synchrony phantom tests: ~0.4 ± 0.6 mm, 1.4 mm at the 5 % tail).
    assert!(mm(&with, "rms") <= 0.5, "RMS {} mm", mm(&with, "rms"));
    assert!(mm(&with, "p95") <= 1.0, "p95 {} mm", mm(&with, "p95"));
    // Without prediction the arm lags the imaging latency: clearly worse.
    assert!(
        mm(&without, "rms") >= 3.0 * mm(&with, "rms"),
        "{} vs {}",
        mm(&without, "rms"),
        mm(&with, "rms")
    );
    // Over every state sample of both runs: no joint beyond its position, speed or torque limit.
    for v in [&with, &without] {
        assert_eq!(v["limit_violations"], 0, "{v}");
        assert!(v["max_speed_fraction_of_limit"].as_f64().expect("f") <= 1.0);
        assert!(v["max_torque_fraction_of_limit"].as_f64().expect("f") <= 1.0);
    }
    assert_eq!(with["prediction"], true);
    assert_eq!(without["prediction"], false);
}

#[test]
fn a_recorded_trace_is_tracked_within_limits() {
    // `tests/fixtures/breathing_trace.csv` (synthetic, irregular cycles, drift and hysteresis;
    // its script says how it was made), offset to 800 mm along the beam.
    let s = Scratch::new();
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/breathing_trace.csv");
    let v = run_tracking(&s, "trace", 30, |t| {
        let start = t.find("      motion:\n").expect("motion");
        let end = t.find("      observed:").expect("observed");
        format!(
            "{}      motion: {{ mode: trace, file: \"{}\", offset_m: [1.0986374, 0.0, -0.0436597], looped: true }}\n{}",
            &t[..start],
            fixture.display(),
            &t[end..]
        )
    });
    println!("trace: {}", v["error_to_truth_mm"]);
    assert!(v["samples"].as_u64().expect("n") >= 27_000, "{v}");
    assert_eq!(v["limit_violations"], 0, "{v}");
    // No bar is given for traces: the error must stay within 10 % of the motion's 15 mm peak to
    // peak (measured: 1.06 mm RMS, 1.63 mm p95; irregular cycles and a 30 Hz piecewise-linear
    // truth are harder than the regular Lujan cycle's 0.48 mm).
    assert!(mm(&v, "rms") <= 1.5, "RMS {} mm", mm(&v, "rms"));
    assert!(v["status_s"]["tracking"].as_f64().expect("t") > 29.0, "{v}");
}
