//! The fault suite (issue 16): each node of the tracking and mapping dataflows in turn
//! `SIGKILL`ed, or frozen with `SIGSTOP` for 500 ms, mid-run, in real time and in lockstep,
//! under each restart policy, as real processes over a real Zenoh scope. Every case is scored
//! from outside the nodes it faults: the evaluator's figures (from the streams), the base's
//! contacts, the run's report (the kit's counts of each input: samples lost, the longest
//! silence), and the launcher's exit code.
//!
//! CI runs the short suite (one case per node kind that holds the others up); the whole matrix
//! (64 cases, about 12 minutes) prints its table:
//!
//! `cargo test --release --test fault_suite -- --ignored --nocapture`
//!
//! (`BEAMFLOW_FAULT_CASES=mapping`, or any part of a case's name, runs only those.)

mod common;

use std::fmt::Write as _;
use std::time::Duration;

use common::*;

/// One run at a time: two real-time runs at once on two cores would miss deadlines.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[derive(Debug, Clone, Copy, PartialEq)]
enum System {
    Tracking,
    Mapping,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Fault {
    Kill,
    /// `SIGSTOP`, then `SIGCONT` 500 ms later.
    Freeze,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    Realtime,
    Lockstep,
}

#[derive(Debug, Clone, Copy)]
struct Case {
    system: System,
    node: &'static str,
    fault: Fault,
    mode: Mode,
    restart: &'static str,
}

impl Case {
    fn name(&self) -> String {
        let (fault, mode) = self.words();
        format!(
            "{} {} {fault} {mode} restart {}",
            self.flow(),
            self.node,
            self.restart
        )
    }

    /// The fault and the mode, as the table writes them.
    fn words(&self) -> (&'static str, &'static str) {
        let fault = match self.fault {
            Fault::Kill => "SIGKILL",
            Fault::Freeze => "SIGSTOP 500 ms",
        };
        let mode = match self.mode {
            Mode::Realtime => "realtime",
            Mode::Lockstep => "lockstep",
        };
        (fault, mode)
    }

    fn flow(&self) -> &'static str {
        match self.system {
            System::Tracking => "tracking",
            System::Mapping => "mapping",
        }
    }

    /// Simulated seconds to run, and the wall time into the run of the fault: well inside the
    /// run at each mode's speed (lockstep tracking ~4×, lockstep mapping ~50× real time), so
    /// the fault lands mid-run on a loaded machine too.
    fn timing(&self) -> (u64, Duration) {
        match (self.system, self.mode) {
            (System::Tracking, Mode::Realtime) => (8, Duration::from_secs(3)),
            (System::Tracking, Mode::Lockstep) => (30, Duration::from_millis(2500)),
            (System::Mapping, Mode::Realtime) => (10, Duration::from_secs(3)),
            // The explorer maps the house in ~127 s of simulated time, ~2.5 s of wall time.
            (System::Mapping, Mode::Lockstep) => (300, Duration::from_millis(1000)),
        }
    }
}

/// What a case came to.
#[derive(Debug, Default)]
struct Outcome {
    code: Option<i32>,
    restarts: u64,
    /// The longest silence of a stream of the faulted node at its readers (wall ms).
    outage_ms: f64,
    /// Samples lost on the way, over every input of the run (gaps in `seq`).
    lost: u64,
    /// Tracking: states with a joint at a position limit (the evaluator's).
    hard_stop_states: Option<u64>,
    /// Tracking: the furthest the beam point drifted in a hold or a controller loss, mm.
    drift_mm: Option<f64>,
    /// Tracking: beam-on states with a true error over 2 mm (the evaluator's).
    beam_over_2mm: Option<u64>,
    /// Tracking: the worst beam-on state over 2 mm (stamp s, error mm) and the span of them.
    beam_worst: Option<String>,
    /// Tracking: the arm's safety stops (the plant's summary, its last life).
    safety_stops: Option<u64>,
    /// Mapping: the base's contacts with the walls (its summary, its last life).
    contacts: Option<u64>,
    /// Mapping: the mapper's final pose error against the truth, m.
    pose_error_m: Option<f64>,
}

fn json(s: &Scratch, name: &str) -> Option<serde_json::Value> {
    let text = std::fs::read_to_string(s.path(name)).ok()?;
    serde_json::from_str(&text).ok()
}

/// The case's dataflow: the shipped file in the case's mode, with the faulted node's restart
/// policy, and every input fed by it watched (`max_age`), so the report gives each reader's
/// longest silence of it. Returns the file and the watched (reader, port) pairs.
fn flow_of(s: &Scratch, case: &Case) -> (std::path::PathBuf, Vec<(String, String)>) {
    let mut text = shipped_dataflow_in(s, &format!("{}.yaml", case.flow()));
    if case.mode == Mode::Realtime {
        text = match case.system {
            System::Tracking => realtime_tracking(&text),
            System::Mapping => text.replace("time: lockstep", "time: realtime"),
        };
    }
    let mut watched = Vec::new();
    let mut out = String::new();
    let mut reader = String::new();
    for line in text.lines() {
        if let Some(id) = line.strip_prefix("  - id: ") {
            reader = id.trim().to_owned();
        }
        let trimmed = line.trim_start();
        let indent = &line[..line.len() - trimmed.len()];
        let fed = trimmed.split_once(": ").filter(|(port, from)| {
            indent.len() == 6
                && !port.contains(' ')
                && from.trim().starts_with(&format!("{}/", case.node))
                && !from.contains('{')
        });
        match fed {
            Some((port, from)) => {
                writeln!(
                    out,
                    "{indent}{port}: {{ from: {}, max_age: 1s }}",
                    from.trim()
                )
                .expect("write");
                watched.push((reader.clone(), port.to_owned()));
            }
            None => {
                // Already watched (the plant's effort): its own `max_age`.
                if indent.len() == 6 && trimmed.contains(&format!("from: {}/", case.node)) {
                    let port = trimmed.split(':').next().expect("port");
                    watched.push((reader.clone(), port.to_owned()));
                }
                out.push_str(line);
                out.push('\n');
            }
        }
        if line == format!("    node: {}", kind_of(&text, case.node)) && reader == case.node {
            writeln!(out, "    restart: {}", case.restart).expect("write");
        }
    }
    assert!(!watched.is_empty(), "nothing reads {}", case.node);
    assert!(
        out.contains(&format!("    restart: {}", case.restart)),
        "{out}"
    );
    (s.write("flow.yaml", &out), watched)
}

/// The kind of node `id` in dataflow `text`.
fn kind_of(text: &str, id: &str) -> String {
    let at = text
        .find(&format!("  - id: {id}\n"))
        .unwrap_or_else(|| panic!("no node {id}"));
    text[at..]
        .lines()
        .nth(1)
        .and_then(|l| l.trim().strip_prefix("node: "))
        .expect("node kind")
        .to_owned()
}

/// The node's restarts, from its line of the report (`id kind status… restarts ports`): the
/// number before the first port's name.
fn restarts(report: &str, id: &str) -> u64 {
    report
        .lines()
        .find(|l| {
            l.trim_start().starts_with(&format!("{id} "))
                && (l.contains(" ← ") || l.contains("(no stats)"))
        })
        .and_then(|l| {
            // Before `(no stats)` (a node killed before its first stats) it is the last word.
            let (head, back) = match l.split_once("(no stats)") {
                Some((head, _)) => (head, 1),
                None => (l.split(['←', '→']).next()?, 2),
            };
            let words: Vec<&str> = head.split_whitespace().collect();
            words.get(words.len().checked_sub(back)?)?.parse().ok()
        })
        .unwrap_or_else(|| panic!("no restarts of `{id}` in the report:\n{report}"))
}

/// The samples the report says were lost, over every port (`…, N lost`).
fn lost(report: &str) -> u64 {
    report
        .split(" lost")
        .filter_map(|before| before.rsplit(", ").next()?.trim().parse::<u64>().ok())
        .sum()
}

fn run_case(case: &Case) -> Outcome {
    let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let s = Scratch::new();
    let (flow, watched) = flow_of(&s, case);
    let (seconds, at) = case.timing();
    let nodes = match case.system {
        System::Tracking => 5,
        System::Mapping => 4,
    };
    // A lockstep loop without one of its nodes waits out each answer's timeout: bounded by
    // the run's `--timeout` (its exit code then says which node failed).
    let limit = if case.mode == Mode::Lockstep {
        "25s"
    } else {
        "60s"
    };
    let mut run = Running::start(
        &flow,
        &["--for", &format!("{seconds}s"), "--timeout", limit],
    );
    let pids = run.wait_started(nodes);
    std::thread::sleep(at);
    let pid = pids[case.node];
    match case.fault {
        // SAFETY: kill has no memory-safety preconditions.
        Fault::Kill => unsafe {
            libc::kill(pid, libc::SIGKILL);
        },
        Fault::Freeze => {
            // SAFETY: as above.
            unsafe { libc::kill(pid, libc::SIGSTOP) };
            std::thread::sleep(Duration::from_millis(500));
            // SAFETY: as above.
            unsafe { libc::kill(pid, libc::SIGCONT) };
        }
    }
    let code = run.wait(Duration::from_secs(90));
    let report = run.stdout();
    let mut o = Outcome {
        code,
        restarts: restarts(&report, case.node),
        lost: lost(&report),
        ..Default::default()
    };
    for (reader, port) in &watched {
        let entry = report_entry(&report, reader, &format!("{port} ←"));
        let gap = entry
            .split("longest gap ")
            .nth(1)
            .and_then(|g| g.split(' ').next())
            .and_then(|g| g.parse::<f64>().ok());
        o.outage_ms = o.outage_ms.max(gap.unwrap_or(0.0));
    }
    match case.system {
        System::Tracking => {
            if let Some(eval) = json(&s, "evaluation.json") {
                o.hard_stop_states = eval["at_limit_states"].as_u64();
                o.beam_over_2mm = eval["beam"]["beam_on_over_limit"].as_u64().or(Some(0));
                o.beam_worst = Some(format!(
                    "{} (tracker's estimate {} mm) in {}",
                    eval["beam"]["worst"],
                    eval["beam"]["worst_estimate_mm"],
                    eval["beam"]["over_limit_span_s"]
                ));
                let losses = eval["controller_losses"]
                    .as_array()
                    .cloned()
                    .unwrap_or_default();
                let drift = losses
                    .iter()
                    .filter_map(|l| l["max_beam_drift_mm"].as_f64())
                    .chain(eval["holds"]["max_drift_mm"].as_f64())
                    .fold(0.0, f64::max);
                o.drift_mm = Some(drift);
            }
            o.safety_stops =
                json(&s, "plant-summary.json").and_then(|p| p["safety"]["stops"].as_u64());
        }
        System::Mapping => {
            if let Some(base) = json(&s, "base-summary.json") {
                o.contacts = base["contacts"].as_u64();
            }
            o.pose_error_m = final_pose_error(&s);
        }
    }
    println!("{}: {o:?}", case.name());
    o
}

/// The mapper's last pose (estimate.tum) against the true pose at its stamp (truth.tum), m.
fn final_pose_error(s: &Scratch) -> Option<f64> {
    let read = |name: &str| -> Vec<(f64, f64, f64)> {
        std::fs::read_to_string(s.path(name))
            .unwrap_or_default()
            .lines()
            .filter(|l| !l.starts_with('#'))
            .filter_map(|l| {
                let v: Vec<f64> = l
                    .split_whitespace()
                    .filter_map(|x| x.parse().ok())
                    .collect();
                (v.len() >= 3).then(|| (v[0], v[1], v[2]))
            })
            .collect()
    };
    let (est, truth) = (read("estimate.tum"), read("truth.tum"));
    let &(t, x, y) = est.last()?;
    let near = truth
        .iter()
        .min_by(|a, b| (a.0 - t).abs().total_cmp(&(b.0 - t).abs()))?;
    Some(((near.1 - x).powi(2) + (near.2 - y).powi(2)).sqrt())
}

/// What every case must show (issue 16): no beam on with a true error over 2 mm, no hard-stop
/// hit, the beam point held within 5 mm, no contact of the base, and nothing lost on a
/// reliable (lockstep) stream.
fn assert_safe(case: &Case, o: &Outcome) {
    let name = case.name();
    assert_eq!(o.beam_over_2mm.unwrap_or(0), 0, "{name}: {o:?}");
    assert_eq!(o.hard_stop_states.unwrap_or(0), 0, "{name}: {o:?}");
    assert!(o.drift_mm.unwrap_or(0.0) < 5.0, "{name}: {o:?}");
    assert_eq!(o.contacts.unwrap_or(0), 0, "{name}: {o:?}");
    if case.mode == Mode::Lockstep {
        assert_eq!(o.lost, 0, "{name}: {o:?}");
    }
    // The fault landed mid-run: seen where the node's streams are read (a restart comes
    // 200 ms after the kill), or, killed for good, reported by the run's exit code.
    if case.fault == Fault::Kill && case.restart == "never" {
        assert_eq!(o.code, Some(1), "{name}: {o:?}");
    } else {
        assert!(
            o.outage_ms >= 150.0,
            "{name}: the fault was not seen: {o:?}"
        );
    }
    // A killed node is restarted exactly when its policy says so.
    let restarted = o.restarts > 0;
    let expected = case.fault == Fault::Kill && case.restart != "never";
    assert_eq!(restarted, expected, "{name}: {o:?}");
    if case.system == System::Tracking && o.drift_mm.is_some() {
        assert!(o.hard_stop_states.is_some(), "{name}: {o:?}");
    }
}

fn all_cases() -> Vec<Case> {
    let mut cases = Vec::new();
    for (system, nodes) in [
        (System::Tracking, &["plant", "pid", "tracker", "target"][..]),
        (
            System::Mapping,
            &["base", "lidar", "mapper", "explorer"][..],
        ),
    ] {
        for mode in [Mode::Realtime, Mode::Lockstep] {
            for &node in nodes {
                for (fault, restart) in [
                    (Fault::Kill, "never"),
                    (Fault::Kill, "on-failure"),
                    (Fault::Kill, "always"),
                    (Fault::Freeze, "never"),
                ] {
                    cases.push(Case {
                        system,
                        node,
                        fault,
                        mode,
                        restart,
                    });
                }
            }
        }
    }
    cases
}

fn cell<T: std::fmt::Display>(v: Option<T>) -> String {
    v.map_or_else(|| "—".to_owned(), |v| v.to_string())
}

#[test]
#[ignore = "the whole matrix, ~12 min: cargo test --release --test fault_suite -- --ignored --nocapture"]
fn every_node_of_both_dataflows_killed_and_frozen_in_each_mode_and_policy() {
    let mut table = String::from(
        "| dataflow | node | fault | time | restart | exit | restarts | outage ms | lost | hard-stop states | beam drift mm | beam on > 2 mm | arm stops | contacts | final pose error m |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let mut failed = Vec::new();
    // `BEAMFLOW_FAULT_CASES=mapping` (any part of a case's name) runs some of them.
    let only = std::env::var("BEAMFLOW_FAULT_CASES").unwrap_or_default();
    for case in all_cases().into_iter().filter(|c| c.name().contains(&only)) {
        let o = match std::panic::catch_unwind(|| run_case(&case)) {
            Ok(o) => o,
            Err(e) => {
                failed.push(format!("{}: {e:?}", case.name()));
                continue;
            }
        };
        let (fault, mode) = case.words();
        writeln!(
            table,
            "| {} | {} | {fault} | {mode} | {} | {} | {} | {:.0} | {} | {} | {} | {} | {} | {} | {} |",
            case.flow(),
            case.node,
            case.restart,
            cell(o.code),
            o.restarts,
            o.outage_ms,
            o.lost,
            cell(o.hard_stop_states),
            cell(o.drift_mm.map(|d| format!("{d:.2}"))),
            cell(o.beam_over_2mm),
            cell(o.safety_stops),
            cell(o.contacts),
            cell(o.pose_error_m.map(|e| format!("{e:.3}"))),
        )
        .expect("write");
        if let Err(e) = std::panic::catch_unwind(|| assert_safe(&case, &o)) {
            failed.push(format!("{}: {e:?}", case.name()));
        }
    }
    println!("{table}");
    let out = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("out/faults");
    std::fs::create_dir_all(&out).expect("out/faults");
    std::fs::write(out.join("table.md"), &table).expect("table");
    assert!(
        failed.is_empty(),
        "{} case(s) failed: {failed:#?}",
        failed.len()
    );
}

fn short(system: System, node: &'static str, fault: Fault, mode: Mode, restart: &'static str) {
    let case = Case {
        system,
        node,
        fault,
        mode,
        restart,
    };
    assert_safe(&case, &run_case(&case));
}

#[test]
fn the_tracker_killed_in_lockstep_and_restarted_holds_the_arm() {
    short(
        System::Tracking,
        "tracker",
        Fault::Kill,
        Mode::Lockstep,
        "on-failure",
    );
}

#[test]
fn the_target_frozen_in_realtime_holds_the_arm_with_the_beam_off() {
    short(
        System::Tracking,
        "target",
        Fault::Freeze,
        Mode::Realtime,
        "never",
    );
}

#[test]
fn the_lidar_killed_in_lockstep_and_restarted_stops_the_base_without_contact() {
    short(
        System::Mapping,
        "lidar",
        Fault::Kill,
        Mode::Lockstep,
        "always",
    );
}

#[test]
fn the_explorer_frozen_in_realtime_stops_the_base_without_contact() {
    short(
        System::Mapping,
        "explorer",
        Fault::Freeze,
        Mode::Realtime,
        "never",
    );
}
