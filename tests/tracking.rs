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
    run_tracking_with(s, name, seconds, &[], edit).0
}

/// [`run_tracking`] with `extra` arguments to `beamflow run`; also returns its standard output.
fn run_tracking_with(
    s: &Scratch,
    name: &str,
    seconds: u32,
    extra: &[&str],
    edit: impl Fn(String) -> String,
) -> (serde_json::Value, String) {
    let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let text = shipped_dataflow_in(s, "tracking.yaml");
    let file = s.write(&format!("{name}.yaml"), &edit(text));
    let seconds = format!("{seconds}s");
    let mut args = vec!["--for", &seconds, "--timeout", "600s"];
    args.extend_from_slice(extra);
    let mut run = Running::start(&file, &args);
    assert_eq!(
        run.wait(Duration::from_secs(600)),
        Some(0),
        "{}",
        run.stderr()
    );
    let summary =
        std::fs::read_to_string(s.path("tracking-summary.json")).expect("tracker summary");
    let mut v: serde_json::Value = serde_json::from_str(&summary).expect("json");
    // The evaluator's scores of the same run, from the streams (nodes/evaluator), when the run
    // had one; a stale file from an earlier run in `s` is removed first.
    let evaluation = s.path("evaluation.json");
    if let Ok(text) = std::fs::read_to_string(&evaluation) {
        v["evaluator"] = serde_json::from_str(&text).expect("json");
        std::fs::remove_file(&evaluation).expect("remove");
    }
    (v, run.stdout())
}

/// The evaluator's beam-point error statistic `key`, mm.
fn evaluated_mm(v: &serde_json::Value, key: &str) -> f64 {
    v["evaluator"]["beam_point_error_mm"][key]
        .as_f64()
        .unwrap_or_else(|| panic!("evaluator {key}: {v}"))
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
    println!(
        "with prediction: evaluator {}",
        with["evaluator"]["beam_point_error_mm"]
    );
    println!("with prediction: tracker {}", with["error_to_truth_mm"]);
    println!(
        "without prediction: evaluator {}",
        without["evaluator"]["beam_point_error_mm"]
    );
    // 60 s at 1 kHz, scored from 2 s on.
    let ev = &with["evaluator"];
    assert!(ev["scored"].as_u64().expect("n") >= 57_000, "{ev}");
    assert!(ev["states"].as_u64().expect("n") >= 59_990, "{ev}");
    assert_eq!(ev["states_missing"], 0, "{ev}");
    // The design's targets (Synchrony phantom tests: ~0.4 ± 0.6 mm, 1.4 mm at the 5 % tail),
    // scored by the evaluator, from the streams.
    assert!(
        evaluated_mm(&with, "rms") <= 0.5,
        "RMS {} mm",
        evaluated_mm(&with, "rms")
    );
    assert!(
        evaluated_mm(&with, "p95") <= 1.0,
        "p95 {} mm",
        evaluated_mm(&with, "p95")
    );
    // The tracker's own figures agree with the evaluator's within 0.01 mm.
    for v in [&with, &without] {
        for key in ["rms", "p95", "max"] {
            let (own, outside) = (mm(v, key), evaluated_mm(v, key));
            assert!(
                (own - outside).abs() < 0.01,
                "{key}: tracker {own} mm, evaluator {outside} mm"
            );
        }
    }
    // Without prediction the arm lags the imaging latency: clearly worse.
    assert!(
        evaluated_mm(&without, "rms") >= 3.0 * evaluated_mm(&with, "rms"),
        "{} vs {}",
        evaluated_mm(&without, "rms"),
        evaluated_mm(&with, "rms")
    );
    // Over every state sample of both runs: no joint beyond its position, speed or torque limit,
    // and none commanded beyond one (every PID effort, every tracker setpoint).
    for v in [&with, &without] {
        let ev = &v["evaluator"];
        for check in [
            "commanded_effort",
            "setpoint_position",
            "setpoint_velocity",
            "state_limits",
        ] {
            assert!(
                ev[check]["samples"].as_u64().expect("n") >= 59_000,
                "{check}: {ev}"
            );
            assert_eq!(ev[check]["violations"], 0, "{check}: {ev}");
        }
        assert_eq!(v["limit_violations"], 0, "{v}");
        assert!(v["max_speed_fraction_of_limit"].as_f64().expect("f") <= 1.0);
        assert!(v["max_torque_fraction_of_limit"].as_f64().expect("f") <= 1.0);
    }
    assert_eq!(with["prediction"], true);
    assert_eq!(without["prediction"], false);
}

#[test]
fn in_one_process_the_same_nodes_meet_the_same_bar() {
    let s = Scratch::new();
    let (v, out) = run_tracking_with(&s, "one", 30, &["--one-process"], |t| t);
    assert!(
        out.contains(
            "group `one-process` runs plant, pid, tracker, target, evaluator in one process"
        ),
        "{out}"
    );
    assert_eq!(
        out.matches("beamflow: started node").count(),
        1,
        "one process: {out}"
    );
    println!(
        "one process: evaluator {}",
        v["evaluator"]["beam_point_error_mm"]
    );
    let ev = &v["evaluator"];
    assert!(ev["states"].as_u64().expect("n") >= 29_990, "{ev}");
    assert_eq!(ev["states_missing"], 0, "{ev}");
    assert!(evaluated_mm(&v, "rms") <= 0.5, "{ev}");
    assert!(evaluated_mm(&v, "p95") <= 1.0, "{ev}");
    for key in ["rms", "p95", "max"] {
        let (own, outside) = (mm(&v, key), evaluated_mm(&v, key));
        assert!((own - outside).abs() < 0.01, "{key}: {own} vs {outside}");
    }
    for check in [
        "commanded_effort",
        "setpoint_position",
        "setpoint_velocity",
        "state_limits",
    ] {
        assert_eq!(ev[check]["violations"], 0, "{check}: {ev}");
    }
    // The plant waited for its readers to subscribe (their liveliness tokens), so state 0
    // went out once and was answered: 30 001 states, none offered again.
    assert!(
        out.lines()
            .any(|l| l.trim_start().starts_with("plant ") && l.contains("state → 30001 published")),
        "{out}"
    );
    // Each node still counts its own ports in the run's report.
    for row in ["plant ", "pid ", "tracker ", "target ", "evaluator "] {
        assert!(
            out.lines()
                .any(|l| l.trim_start().starts_with(row) && l.contains("received")),
            "{row}: {out}"
        );
    }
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

/// The run's states and statuses recorded by the probe (a `command:` node on the plant's
/// `state` and the tracker's `status`), each sorted by stamp.
fn recorded(s: &Scratch) -> (Vec<serde_json::Value>, Vec<serde_json::Value>) {
    let rows = read_jsonl(&s.path("recorded.jsonl"));
    let by_port = |port: &str| {
        let mut v: Vec<serde_json::Value> = rows
            .iter()
            .filter(|r| r["port"] == port)
            .map(|r| r["value"].clone())
            .collect();
        v.sort_by_key(|x| x["header"]["stamp_ns"].as_u64().expect("stamp"));
        v
    };
    (by_port("state"), by_port("status"))
}

/// The dataflow text with `motion` (a YAML flow map) and `observed` replaced, and the probe
/// recording `plant/state` and `tracker/status`. The probe is these tests' own evaluator and a
/// recorder (`recorder: true`): the other nodes start once it has subscribed. Started with the
/// others, it once subscribed ~0.9 s of wall time late in CI, and the lockstep loop had run
/// 4.3 s of simulated time by then (3 734 of 8 000 statuses). The evaluator node is left out.
fn with_motion(s: &Scratch, t: String, motion: &str, observed: &str) -> String {
    let t = without_node(&t, "evaluator");
    let start = t.find("      motion:\n").expect("motion");
    let end = t.find("    inputs:\n      clock:").expect("target inputs");
    format!(
        "{}      motion: {motion}\n      observed: {observed}\n{}  - id: probe\n    command: [\"{}\", \"{}\"]\n    recorder: true\n    inputs:\n      state: {{ from: plant/state, schema: beamflow/JointState/v1 }}\n      status: {{ from: tracker/status, schema: beamflow/TrackingStatus/v1 }}\n",
        &t[..start],
        &t[end..],
        probe().display(),
        s.path("recorded.jsonl").display()
    )
}

fn positions(state: &serde_json::Value) -> Vec<f64> {
    state["position"]
        .as_array()
        .expect("position")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

#[test]
fn the_report_circle_is_drawn_within_a_tenth_of_a_millimetre() {
    // The report's validation: r = 100 mm, 5 s per turn, XZ plane, starting at the top (θ = π/2),
    // so the circle's top is the beam point of the start pose. As in the report, the target is
    // known exactly (no imaging latency, no noise), here at 100 Hz.
    let s = Scratch::new();
    let beam0 = [1.0986374, 0.0, -0.0436597];
    let center = [beam0[0], beam0[1], beam0[2] - 0.1];
    let v = run_tracking(&s, "circle", 15, |t| {
        with_motion(
            &s,
            t,
            &format!(
                "{{ mode: circle, center_m: [{}, {}, {}], radius_m: 0.1, period_s: 5.0 }}",
                center[0], center[1], center[2]
            ),
            "{ latency_s: 0.0, rate_hz: 100, noise_m: 0.0, seed: 1 }",
        )
    });
    println!("circle: tracker breakdown {}", v["breakdown_mm"]);
    assert_eq!(v["limit_violations"], 0, "{v}");
    let (states, _) = recorded(&s);
    assert!(states.len() >= 14_900, "{} states recorded", states.len());
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let model =
        beamflow_robots::arm::load_model(&root.join("models/lbr-iiwa-report.yaml")).expect("model");
    let tool = |st: &serde_json::Value| {
        let q = model.jvec(&positions(st)).expect("q");
        beamflow_robots::arm::forward(&model, &q).world_from_tool
    };
    // The tool translates with the target, orientation held: its path is the target circle
    // shifted back along the start pose's beam axis by the 800 mm source-to-target distance.
    // The start pose is the model's home (where the plant starts), not the first state the
    // probe happened to record: a probe that subscribed a few ticks late took a pose already
    // moving, and the circle came out 0.18 mm RMS off in one CI run (0.059 mm here).
    let home = model
        .jvec(model.home_rad.as_ref().expect("the model's home pose"))
        .expect("home");
    let start = beamflow_robots::arm::forward(&model, &home).world_from_tool;
    let axis = start.rotation.column(2).into_owned();
    let c = nalgebra::Vector3::from(center) - axis * 0.8;
    let (mut se, mut n, mut worst) = (0.0, 0usize, 0.0f64);
    let (mut xmin, mut xmax, mut zmin, mut zmax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for st in &states {
        let t = st["header"]["stamp_ns"].as_u64().expect("stamp") as f64 * 1e-9;
        if t < 5.0 {
            continue;
        }
        let d = tool(st).translation - c;
        let radial = (d.x * d.x + d.z * d.z).sqrt() - 0.1;
        se += radial * radial + d.y * d.y;
        worst = worst.max((radial * radial + d.y * d.y).sqrt());
        n += 1;
        (xmin, xmax) = (xmin.min(d.x), xmax.max(d.x));
        (zmin, zmax) = (zmin.min(d.z), zmax.max(d.z));
    }
    let rms_mm = (se / n as f64).sqrt() * 1e3;
    println!(
        "circle: tool-path radius error {rms_mm:.4} mm RMS, {:.4} mm max over {n} states; \
         span x {:.1} mm, z {:.1} mm",
        worst * 1e3,
        (xmax - xmin) * 1e3,
        (zmax - zmin) * 1e3
    );
    // The arm really drew the circle: two full turns, 200 mm across in both axes.
    assert!(n >= 9_900, "{n} states after the first period");
    assert!((xmax - xmin - 0.2).abs() < 0.002, "x span {}", xmax - xmin);
    assert!((zmax - zmin - 0.2).abs() < 0.002, "z span {}", zmax - zmin);
    assert!(rms_mm <= 0.1, "radius error {rms_mm} mm RMS");
}

/// A 200 mm step of the target at 3 s (a trace with the step in it), along `step_mm`.
fn jump_run(s: &Scratch, name: &str, step_mm: [f64; 3]) -> (serde_json::Value, Vec<(f64, f64)>) {
    let [x, y, z] = step_mm;
    let csv = s.write(
        &format!("{name}.csv"),
        &format!("t_s,x_mm,y_mm,z_mm\n0,0,0,0\n2.999,0,0,0\n3.0,{x},{y},{z}\n60,{x},{y},{z}\n"),
    );
    let v = run_tracking(s, name, 8, |t| {
        with_motion(
            s,
            t,
            &format!(
                "{{ mode: trace, file: \"{}\", offset_m: [1.0986374, 0.0, -0.0436597], looped: false }}",
                csv.display()
            ),
            "{ latency_s: 0.115, rate_hz: 26, noise_m: 0.0001, seed: 1 }",
        )
    });
    let (_, statuses) = recorded(s);
    let errors = statuses
        .iter()
        .filter_map(|st| {
            let t = st["header"]["stamp_ns"].as_u64()? as f64 * 1e-9;
            Some((t, st["error_to_truth_m"].as_f64()? * 1e3))
        })
        .collect();
    (v, errors)
}

#[test]
fn a_200_mm_target_jump_is_caught_within_limits_and_without_overshoot() {
    // Down and toward the base. (Up or sideways by 200 mm the report's arm cannot hold the tool
    // at all: joint 2 or 4 sits at its torque limit against gravity; see nodes/ik-tracker.)
    for (name, step) in [("down", [0.0, 0.0, -200.0]), ("back", [-200.0, 0.0, 0.0])] {
        let s = Scratch::new();
        let (v, errors) = jump_run(&s, name, step);
        assert!(errors.len() >= 7_900, "{name}: {} statuses", errors.len());
        // Before the jump: a still target, held to the noise level. The window stops 50 ms
        // short of the jump at 3 s: the tracker scores each state against the newest truth
        // (100 Hz, extrapolated by its velocity), and a loaded machine can deliver the truth
        // stamped 3.0 s before the state stamped 2.99x, which then sees the jump (CI saw
        // 199.99 mm there once).
        let before = errors
            .iter()
            .filter(|(t, _)| (1.0..2.95).contains(t))
            .map(|e| e.1)
            .fold(0.0, f64::max);
        // The jump is seen 115 ms late; the arm then runs to it.
        let peak = errors
            .iter()
            .filter(|(t, _)| *t > 3.0)
            .map(|e| e.1)
            .fold(0.0, f64::max);
        let caught = errors
            .iter()
            .find(|(t, e)| *t > 3.2 && *e < 1.0)
            .map(|e| e.0)
            .unwrap_or_else(|| panic!("{name}: never caught up: {v}"));
        let after = errors
            .iter()
            .filter(|(t, _)| *t >= caught)
            .map(|e| e.1)
            .fold(0.0, f64::max);
        println!(
            "jump {name}: error before {before:.3} mm, peak {peak:.1} mm, caught at {caught:.3} s, \
             max after {after:.3} mm, speed {:.3} of limit",
            v["max_speed_fraction_of_limit"]
        );
        assert!(before < 0.5, "{name}: {before} mm on a still target");
        assert!(peak > 190.0, "{name}: the jump was not seen ({peak} mm)");
        assert!(caught < 4.5, "{name}: caught only at {caught} s");
        assert!(after <= 1.0, "{name}: {after} mm after catching up");
        assert_eq!(v["limit_violations"], 0, "{name}: {v}");
        assert!(v["max_speed_fraction_of_limit"].as_f64().expect("f") <= 1.0);
    }
}

#[test]
fn the_7_dof_iiwa_is_a_one_line_switch_and_meets_the_same_bar() {
    // The only edit: the `model` anchor (the plant starts at the model's home pose and the PID
    // tunes its gains from the model).
    let s = Scratch::new();
    let v = run_tracking(&s, "iiwa7", 30, |t| {
        let switched = t.replacen("models/lbr-iiwa-report.yaml", "models/lbr-iiwa7.yaml", 1);
        assert_ne!(switched, t, "the model line moved");
        switched
    });
    println!("iiwa 7: {}", v["error_to_truth_mm"]);
    assert_eq!(v["limit_violations"], 0, "{v}");
    assert!(mm(&v, "rms") <= 0.5, "RMS {} mm", mm(&v, "rms"));
    assert!(mm(&v, "p95") <= 1.0, "p95 {} mm", mm(&v, "p95"));
}
