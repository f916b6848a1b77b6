//! Deterministic lockstep (issue 12, in part), the same summaries but for what measures the
//! wall clock:
//! - the ACES replay (carmen-replay waits for the mapper's pose after each scan), twice as
//!   processes, twice in one process (`--one-process`), and the one against the other: a
//!   byte-identical trajectory and map;
//! - the tracking loop, twice as processes, twice in one process, and the one against the
//!   other (the tracker applies target samples at ticks their stamps fix, `Scheduled`);
//! - a treatment, twice as processes and once in one process: the same dose grid, record and
//!   dose scores, with no lockstep wait run out;
//! - the house mapping, twice as processes, twice in one process, and the one against the
//!   other: trajectories, map and summaries byte for byte (the explorer applies scans, poses
//!   and maps at ticks their stamps fix, `ExplorerCore`).

mod common;

use std::time::Duration;

use common::*;

/// Runs the shipped `name` in a new scratch folder with `args`; returns the folder.
fn run(name: &str, args: &[&str]) -> Scratch {
    run_edited(name, args, |t| t)
}

/// [`run`] with `edit` applied to the dataflow's text.
fn run_edited(name: &str, args: &[&str], edit: impl Fn(String) -> String) -> Scratch {
    let s = Scratch::new();
    let file = s.write(name, &edit(shipped_dataflow_in(&s, name)));
    let mut all = vec!["--timeout", "600s"];
    all.extend_from_slice(args);
    let mut run = Running::start(&file, &all);
    assert_eq!(
        run.wait(Duration::from_secs(600)),
        Some(0),
        "{}",
        run.stderr()
    );
    s.write("stdout.log", &run.stdout());
    s
}

/// Runs the shipped `name` twice as processes and twice in one process, and compares `files`
/// ([`the_same`]) between the two of each kind and between the kinds; returns the first run.
fn the_same_each_way(what: &str, name: &str, files: &[&str]) -> Scratch {
    let procs = [run(name, &[]), run(name, &[])];
    let one = [run(name, &["--one-process"]), run(name, &["--one-process"])];
    let n = the_same(
        &format!("{what} as processes, twice"),
        &procs[0],
        &procs[1],
        files,
    );
    assert_eq!(n, files.len());
    the_same(
        &format!("{what} in one process, twice"),
        &one[0],
        &one[1],
        files,
    );
    the_same(
        &format!("{what} as processes and in one process"),
        &procs[0],
        &one[0],
        files,
    );
    let [first, _] = procs;
    first
}

#[test]
fn the_aces_replay_is_the_same_twice_as_processes_and_in_one_process() {
    let files = [
        "aces-estimate.tum",
        "aces-map.pgm",
        "aces-map.yaml",
        "aces-mapper-summary.json",
    ];
    the_same_each_way("ACES replay", "replay-carmen.yaml", &files);
}

/// The house mapping (`dataflows/mapping.yaml`): the explorer applies the lidar's scans and
/// the mapper's poses and maps at ticks their stamps fix, and waits for what their schedules
/// owe (`ExplorerCore`), so the trajectory, the map and the summaries are the same byte for
/// byte twice as processes, twice in one process, and the one against the other. Before, the
/// explorer drove on whatever map and pose had come by each tick: one CI run explored the
/// house in 316.6 s of simulated time where others took 130 s.
#[test]
fn the_house_mapping_is_the_same_twice_as_processes_and_in_one_process() {
    let files = [
        "truth.tum",
        "odom.tum",
        "estimate.tum",
        "map.pgm",
        "map.yaml",
        "base-summary.json",
        "mapper-summary.json",
        "explorer-summary.json",
    ];
    let first = the_same_each_way("mapping", "mapping.yaml", &files);
    // No tick waited out a schedule, and the explorer finished: the sameness is the
    // lockstep's, not luck.
    let e = first.json("explorer-summary.json");
    assert_eq!(e["done"], true, "{e}");
    assert_eq!(
        e["schedule_waits_given_up"],
        serde_json::json!({"scan": 0, "pose": 0, "map": 0}),
        "{e}"
    );
}

/// The tracking loop's scores are full-precision sums over every tick (the tracker's own, the
/// evaluator's from the streams, the plant's counters): one tick that differs shows.
#[test]
fn the_tracking_loop_is_the_same_twice_as_processes_and_in_one_process() {
    let files = [
        "tracking-summary.json",
        "evaluation.json",
        "plant-summary.json",
    ];
    let first = the_same_each_way("tracking", "tracking.yaml", &files);
    // No state waited out its schedule: the sameness is the lockstep's, not luck.
    let s = first.json("tracking-summary.json");
    assert_eq!(
        s["schedule_waits_given_up"],
        serde_json::json!({"target": 0, "truth": 0, "aim": 0, "proximity": 0}),
        "{s}"
    );
}

/// A treatment (issue 14): a 4-beam plan from `beamflow plan` delivered twice as processes and
/// once in one process, each as in `dataflows/treatment.yaml` (the tracker, the PID and the
/// sequencer take the monitor's words, the requests and the statuses at states their stamps
/// fix). The dose grid is the same byte for byte, and so are the treatment record and the
/// dose scores; the summaries that count states do not enter: how many states the plant steps
/// between the plan's end and the stop is the wall clock's.
///
/// Until the PID waited for the tracker's first setpoint, a tracker slow to start under load
/// decided how many states were held without one, and 2 of 9 loaded runs differed in the
/// ninth digit (ARCHITECTURE.md, "Determinism").
#[test]
fn a_treatment_gives_the_same_dose_grid_twice_and_in_one_process() {
    let plans = Scratch::new();
    let (plan, nodes) = (plans.path("plan.yaml"), plans.path("nodes.yaml"));
    let out = beamflow_cmd(&[
        "plan",
        "--dose-gy",
        "3",
        "--beams",
        "4",
        "--plan-out",
        plan.to_str().expect("utf-8"),
        "--out",
        nodes.to_str().expect("utf-8"),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let root = env!("CARGO_MANIFEST_DIR");
    // The lockstep waits are fault detection on the wall clock (a node dead or frozen): 1 s
    // each instead of 100 ms (and the plant's 5 s instead of 200 ms, longer than any of them),
    // so that a loaded CI machine does not look like a fault. That none ran out is asserted
    // below: the sameness is the schedule's, not luck.
    let longer_waits = |text: String| -> String {
        let mut text = text.replace(
            &format!("{root}/plans/cyberknife-example.yaml"),
            plan.to_str().expect("utf-8"),
        );
        for (anchor, wait) in [
            ("time: lockstep", "effort_timeout_ms: 5000"),
            ("omega_rad_s: 100", "lockstep_wait_ms: 1000"),
            ("position_gain: 30", "lockstep_wait_ms: 1000"),
            ("gate_mm: 1.0", "lockstep_wait_ms: 1000"),
        ] {
            let at = text.find(anchor).unwrap_or_else(|| panic!("no `{anchor}`"));
            let indent = text[..at].rsplit('\n').next().unwrap_or("").to_owned();
            text.insert_str(at, &format!("{wait}\n{indent}"));
        }
        text
    };
    let run_plan = |args: &[&str]| run_edited("treatment.yaml", args, longer_waits);
    let runs = [run_plan(&[]), run_plan(&[]), run_plan(&["--one-process"])];
    let record = runs[0].json("record.json");
    assert_eq!(record["delivered"], true, "{record}");
    // No state waited out its schedule: the sameness is the lockstep's, not luck.
    for s in &runs {
        let (r, t) = (s.json("record.json"), s.json("tracking-summary.json"));
        assert_eq!(
            r["schedule_waits_given_up"],
            serde_json::json!({"tracking": 0, "proximity": 0}),
            "{r}"
        );
        assert_eq!(
            t["schedule_waits_given_up"],
            serde_json::json!({"target": 0, "truth": 0, "aim": 0, "proximity": 0}),
            "{t}"
        );
        let log = std::fs::read_to_string(s.path("stdout.log")).expect("stdout");
        let pid = log
            .lines()
            .find_map(|l| l.split_once("joint-pid summary: ").map(|(_, j)| j))
            .unwrap_or_else(|| panic!("no joint-pid summary in\n{log}"));
        let pid: serde_json::Value = serde_json::from_str(pid).expect("json");
        for k in ["setpoint_waits_timed_out", "proximity_waits_given_up"] {
            assert_eq!(pid[k], 0, "{pid}");
        }
        let plant = s.json("plant-summary.json");
        assert_eq!(plant["counters"]["missed"], 0, "{plant}");
    }
    for (what, other) in [
        ("treatment as processes, twice", &runs[1]),
        ("treatment as processes and in one process", &runs[2]),
    ] {
        the_same(what, &runs[0], other, &["dose.nrrd", "record.json"]);
        assert_eq!(
            runs[0].json("dose-summary.json")["delivered"],
            other.json("dose-summary.json")["delivered"],
            "{what}: the dose scores differ"
        );
    }
}
