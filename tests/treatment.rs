//! End to end: a whole treatment (`dataflows/treatment.yaml`) as real processes over a real
//! Zenoh scope — a plan of 20 beams on 12 nodes delivered to a breathing target, the arm moved
//! node to node, the beam gated — scored from outside the sequencer: the evaluator's true
//! beam-to-target error on every beam-on state and its own MU integration of the beam stream.
//!
//! The dose node reconstructs the dose from the same streams; the test reads its summary and
//! its NRRD grid back.
//!
//! In CI the plan is the shipped one's nodes and beams prescribed 4 Gy in 5 fractions
//! (`beamflow plan --dose-gy 4`: about 120 MU, every move, a twelfth of the beam-on time; the
//! fault cases on 6 of its beams); `BEAMFLOW_TEST_FULL_TREATMENT=1` delivers the shipped plan
//! (50 Gy in 5, 1521 MU).

mod common;

use std::collections::BTreeSet;
use std::time::Duration;

use common::*;

fn full() -> bool {
    std::env::var("BEAMFLOW_TEST_FULL_TREATMENT").is_ok_and(|v| v == "1")
}

/// The treatment dataflow for `s`, with the plan of this suite.
fn flow(s: &Scratch) -> std::path::PathBuf {
    let text = flow_text(s, (!full()).then_some(&["--dose-gy", "4"]));
    s.write("flow.yaml", &text)
}

/// The treatment dataflow's text for `s`, with the shipped plan or one from `beamflow plan`
/// with `plan_args`.
fn flow_text(s: &Scratch, plan_args: Option<&[&str]>) -> String {
    let mut text = shipped_dataflow_in(s, "treatment.yaml");
    if let Some(args) = plan_args {
        let plan = s.path("plan.yaml");
        let nodes = s.path("nodes.yaml");
        let mut all = vec!["plan"];
        all.extend_from_slice(args);
        all.extend_from_slice(&[
            "--plan-out",
            plan.to_str().expect("utf-8"),
            "--out",
            nodes.to_str().expect("utf-8"),
        ]);
        let out = beamflow_cmd(&all);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let root = env!("CARGO_MANIFEST_DIR");
        text = text.replace(
            &format!("{root}/plans/cyberknife-example.yaml"),
            plan.to_str().expect("utf-8"),
        );
    }
    text
}

#[test]
fn a_whole_plan_is_delivered_with_every_beam_on_state_within_2_mm_of_the_true_target() {
    let s = Scratch::new();
    let mut run = Running::start(&flow(&s), &["--timeout", "900s"]);
    assert_eq!(
        run.wait(Duration::from_secs(900)),
        Some(0),
        "{}",
        run.stderr()
    );
    assert!(
        run.stdout()
            .contains("node `treatment` is done: plan `cyberknife-example` delivered"),
        "the treatment ends the run: {}",
        run.stdout()
    );
    let record = s.json("record.json");
    let eval = s.json("evaluation.json");
    let monitor = s.json("proximity-summary.json");
    let beams = record["beams"].as_array().expect("beams");
    assert_eq!(record["delivered"], true, "{record}");
    assert!(beams.len() >= 20, "{} beams", beams.len());
    let nodes: BTreeSet<u64> = beams
        .iter()
        .map(|b| b["node"].as_u64().expect("node"))
        .collect();
    assert!(nodes.len() >= 10, "beams on {} nodes", nodes.len());

    // MU: the sequencer's count, and the evaluator's own integration of the beam stream.
    let ev_beam = &eval["beam"];
    for (i, b) in beams.iter().enumerate() {
        let planned = b["mu_planned"].as_f64().expect("planned");
        let delivered = b["mu_delivered"].as_f64().expect("delivered");
        let outside = ev_beam["mu_by_beam"][i.to_string()]
            .as_f64()
            .expect("evaluator MU");
        for (who, mu) in [("record", delivered), ("evaluator", outside)] {
            assert!(
                (mu - planned).abs() <= 0.01 * planned,
                "beam {i}: {who} says {mu} MU of {planned}"
            );
        }
    }

    // No beam-on state more than 2 mm from the true target, from the measured joints and the
    // truth (the evaluator), with every beam-on state scored.
    let on_samples = ev_beam["beam_on_samples"].as_u64().expect("on") as f64;
    let on_s_record = record["beam_on_s"].as_f64().expect("beam on");
    assert!(
        on_samples > 5_000.0 && on_samples >= 0.99 * on_s_record * 1000.0,
        "a 1 kHz state for every beam-on millisecond: {ev_beam}"
    );
    // A beam-on state the evaluator cannot score is one it never received: Zenoh drops a
    // sample whose link queue stays full for 10 ms (`kit::session::tx_queue`), which a 2-core
    // machine running the nine nodes and the viewer's mirror did 5 times in 18 000 beam-on
    // states in one CI run. Such a loss is counted (by sequence gaps), never silent: every
    // unscored beam-on state must be one of the evaluator's missing states, and those stay
    // under 0.1 % of the states.
    let unscored = ev_beam["beam_on_unscored"].as_u64().expect("unscored");
    let missing = eval["states_missing"].as_u64().expect("missing");
    let states = eval["states"].as_u64().expect("states");
    assert!(
        unscored <= missing && missing * 1000 <= states,
        "{unscored} beam-on states unscored, {missing} of {states} states missing: {ev_beam}"
    );
    assert_eq!(ev_beam["beam_on_over_limit"], 0, "{ev_beam}");
    let worst = ev_beam["beam_on_error_mm"]["max"].as_f64().expect("max");
    assert!(worst < 2.0, "worst beam-on error {worst} mm");
    let on_s = record["beam_on_s"].as_f64().expect("beam on");
    let ev_on_s = ev_beam["beam_on_s"].as_f64().expect("beam on");
    assert!(
        (on_s - ev_on_s).abs() < 0.01 * on_s,
        "beam on {on_s} s vs {ev_on_s} s"
    );

    // No collision: the monitor's closest approach is above its interlock threshold, and it
    // never raised the interlock; the moves' own clearances are positive.
    let min = monitor["min_distance_m"].as_f64().expect("min");
    assert!(min > 0.03, "closest approach {min} m");
    assert_eq!(monitor["interlocks"], 0, "{monitor}");
    for t in record["transits"].as_array().expect("transits") {
        assert!(t["clearance_m"].as_f64().expect("clearance") > 0.03, "{t}");
        let (planned, took) = (
            t["planned_s"].as_f64().expect("p"),
            t["took_s"].as_f64().expect("t"),
        );
        // The tracker moves from where tracking left its command (up to the breathing's 10 mm
        // off the node the plan moves from), so a move may differ a little; and the first is
        // longer by the hold while the tracker waits for the monitor's first word.
        assert!(
            took > planned - 0.1 && took < planned + 0.5,
            "a move took {took} s, planned {planned} s"
        );
    }
    // Limits on what was commanded.
    for k in [
        "commanded_effort",
        "setpoint_position",
        "setpoint_velocity",
        "state_limits",
    ] {
        assert_eq!(eval[k]["violations"], 0, "{k}: {}", eval[k]);
    }
    // The dose (the dose node, from the beam log): with tracking and gating the GTV gets its
    // prescription (D95 ≥ 98 %) and the dose matches the planned one (gamma 3 %/1 mm ≥ 95 %
    // over the GTV); every MU of the record is in it.
    let dose = s.json("dose-summary.json");
    let rx = dose["scoring"]["rx_gy"].as_f64().expect("rx");
    let expected_rx = if full() { 10.0 } else { 0.8 };
    assert!((rx - expected_rx).abs() < 1e-9, "{dose}");
    let d95 = dose["delivered"]["gtv"]["d95_gy"].as_f64().expect("d95");
    assert!(d95 >= 0.98 * rx, "GTV D95 {d95} Gy of {rx}: {dose}");
    let gamma = dose["gamma_pass_gtv"].as_f64().expect("gamma");
    assert!(gamma >= 0.95, "gamma pass {gamma}");
    let record_mu: f64 = beams
        .iter()
        .map(|b| b["mu_delivered"].as_f64().expect("mu"))
        .sum();
    let counts = &dose["counts"];
    let dose_mu = counts["mu"].as_f64().expect("mu");
    assert!(
        (dose_mu - record_mu).abs() < 0.01 * record_mu,
        "dose from {dose_mu} MU, record {record_mu}"
    );
    assert_eq!(counts["mu_unplaced"], 0.0, "{counts}");
    assert!(counts["poses"].as_u64().expect("poses") >= 20, "{counts}");
    // The grid file, read back: NRRD header and float32 voxels, its maximum the summary's.
    let nrrd = std::fs::read(s.path("dose.nrrd")).expect("nrrd");
    let split = nrrd.windows(2).position(|w| w == b"\n\n").expect("header") + 2;
    let header = String::from_utf8_lossy(&nrrd[..split]);
    assert!(
        header.starts_with("NRRD0004") && header.contains("sizes: 51 51 51"),
        "{header}"
    );
    let max = nrrd[split..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .fold(0.0f32, f32::max);
    let summary_max = dose["delivered"]["max_gy"].as_f64().expect("max");
    assert!((f64::from(max) - summary_max).abs() < 1e-4 * summary_max);
    assert!(std::fs::metadata(s.path("dvh.png")).expect("dvh").len() > 10_000);

    // The recording: the beam's MU and the gate read back from the .rrd with Rerun's SDK.
    let mut parts: Vec<String> = std::fs::read_dir(s.path("x").parent().expect("dir"))
        .expect("scratch")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.to_string_lossy().contains("treatment.") && p.extension().is_some_and(|x| x == "rrd")
        })
        .map(|p| p.display().to_string())
        .collect();
    parts.sort();
    assert!(!parts.is_empty(), "no recording");
    let logged: serde_json::Value = serde_json::from_slice(&python_tool(
        "rrd_last.py",
        &[
            parts.join(",").as_ref(),
            "/treatment/beam/".as_ref(),
            "/tracker/status/gate_mm".as_ref(),
        ],
    ))
    .expect("json");
    let last = beams.last().expect("a beam");
    let mu = logged["/treatment/beam/mu_delivered"]["value"]
        .as_f64()
        .expect("mu in the rrd");
    assert!(
        (mu - last["mu_delivered"].as_f64().expect("mu")).abs() < 1e-6,
        "the recording ends on the last beam's MU: {mu} vs {last}"
    );
    assert_eq!(
        logged["/tracker/status/gate_mm"]["value"].as_f64(),
        Some(1.0),
        "{logged}"
    );
    let total = record["total_s"].as_f64().expect("total");
    let duty = record["duty_cycle"].as_f64().expect("duty");
    assert!(duty > 0.0 && duty < 1.0 && (duty - on_s / total).abs() < 1e-9);
    println!(
        "treatment: {} beams on {} nodes, {:.1} s total, {on_s:.1} s beam on (duty {duty:.2}); worst beam-on error {worst:.2} mm, RMS {:.2} mm; closest approach {:.0} mm; pauses {}",
        beams.len(),
        nodes.len(),
        total,
        ev_beam["beam_on_error_mm"]["rms"]
            .as_f64()
            .unwrap_or(f64::NAN),
        min * 1e3,
        record["pauses_by_reason"]
    );
}

/// The proximity monitor is killed mid-treatment: its silence turns the beam off and holds the
/// arm within 50 ms of simulated time; the launcher restarts it, and the plan is completed
/// with the pause recorded and no beam-on state off target.
#[test]
fn when_the_proximity_monitor_dies_the_beam_goes_off_the_arm_holds_and_the_plan_resumes() {
    let s = Scratch::new();
    let file = match full() {
        true => flow(&s),
        false => s.write(
            "flow.yaml",
            &flow_text(&s, Some(&["--dose-gy", "4", "--beams", "6"])),
        ),
    };
    // No viewer's mirror in the fault cases: they read the streams' summaries, not a recording.
    let mut run = Running::start(&file, &["--timeout", "900s", "--rerun", "off"]);
    let pids = run.wait_started(9);
    // A few seconds of wall time: the first beams are being delivered.
    std::thread::sleep(Duration::from_secs(6));
    let pid = pids["monitor"];
    // SAFETY: kill has no memory-safety preconditions.
    unsafe { libc::kill(pid, libc::SIGKILL) };
    assert_eq!(
        run.wait(Duration::from_secs(900)),
        Some(0),
        "{}",
        run.stderr()
    );
    let record = s.json("record.json");
    let eval = s.json("evaluation.json");
    let tracker = s.json("tracking-summary.json");
    println!(
        "monitor killed: pauses {}, tracker status {}",
        record["pauses_by_reason"], tracker["status_s"]
    );
    assert_eq!(
        record["delivered"], true,
        "the plan resumes and completes: {record}"
    );
    let stale = record["pauses_by_reason"]["proximity stale"]
        .as_u64()
        .unwrap_or(0);
    let moving = tracker["status_s"]["holding"].as_f64().unwrap_or(0.0);
    // Killed during a beam or a move: either the beam paused for it, or the arm held in a move.
    assert!(
        stale >= 1 || moving > 0.1,
        "the monitor's silence was not felt: {record}"
    );
    assert!(
        moving > 0.05,
        "the arm held while the monitor was away: {tracker}"
    );
    assert!(
        run.stdout().lines().any(|l| l.contains("monitor")
            && l.contains("proximity-monitor")
            && l.contains(" 1  ")),
        "restarted once: {}",
        run.stdout()
    );
    assert_eq!(eval["beam"]["beam_on_over_limit"], 0, "{}", eval["beam"]);
    for k in ["commanded_effort", "setpoint_velocity"] {
        assert_eq!(eval[k]["violations"], 0, "{k}: {}", eval[k]);
    }
    for (i, b) in record["beams"]
        .as_array()
        .expect("beams")
        .iter()
        .enumerate()
    {
        let (p, d) = (
            b["mu_planned"].as_f64().expect("p"),
            b["mu_delivered"].as_f64().expect("d"),
        );
        assert!((d - p).abs() <= 0.01 * p, "beam {i}: {d} of {p} MU");
    }
}

/// The couch is commanded toward the arm mid-treatment (a `command:` node puts the couch's
/// shoulder 0.6 rad round and its lift 0.15 m up): the monitor raises its interlock before
/// contact, the couch and the arm stop, and the beam stays off.
#[test]
fn when_the_couch_is_commanded_toward_the_arm_the_monitor_stops_both_before_contact() {
    let s = Scratch::new();
    let python = std::env::var("BEAMFLOW_PYTHON").unwrap_or_else(|_| "python3".to_owned());
    let root = env!("CARGO_MANIFEST_DIR");
    let home = [0.25, -2.0, 1.6, 0.4, 0.0, 0.0];
    let mut q = home;
    q[0] += 0.15;
    q[1] -= 0.6;
    let q = q.map(|v| v.to_string()).join(",");
    let text = std::fs::read_to_string(flow(&s)).expect("flow");
    assert!(text.contains("command: treatment/couch_command"));
    let text = text.replace("command: treatment/couch_command", "command: fault/command");
    let text = format!(
        "{text}  - id: fault\n    command: [\"{python}\", \"{root}/tests/py/couch_command.py\", \"4\", \"{q}\"]\n    outputs:\n      command: beamflow/JointSetpoint/v1\n"
    );
    let file = s.write("couch-fault.yaml", &text);
    let mut run = Running::start(
        &file,
        &["--for", "40s", "--timeout", "600s", "--rerun", "off"],
    );
    assert_eq!(
        run.wait(Duration::from_secs(600)),
        Some(0),
        "{}",
        run.stderr()
    );
    let monitor = s.json("proximity-summary.json");
    let couch = s.json("couch-summary.json");
    let record = s.json("record.json");
    println!(
        "couch toward the arm: monitor {monitor}\ncouch {couch}\npauses {}",
        record["pauses_by_reason"]
    );
    assert!(
        couch["commands"].as_u64().expect("commands") >= 1,
        "{couch}"
    );
    assert!(
        monitor["couch_states"].as_u64().expect("couch states") > 1000,
        "{monitor}"
    );
    // Stopped before contact: the interlock rose (at 30 mm), the closest approach stayed
    // clear, and it was the couch or the patient that came close.
    assert!(
        monitor["interlocks"].as_u64().expect("interlocks") >= 1,
        "{monitor}"
    );
    let min = monitor["min_distance_m"].as_f64().expect("min");
    assert!(min > 0.0 && min < 0.03, "closest approach {min} m");
    let pair = monitor["min_pair"][1].as_str().expect("pair");
    assert!(
        pair.starts_with("couch") || pair.starts_with("patient"),
        "{monitor}"
    );
    assert_eq!(monitor["interlock_at_end"], true, "{monitor}");
    // Both stopped: the couch held from the interlock to the end, and the plan is not done.
    assert!(couch["held_s"].as_f64().expect("held") > 5.0, "{couch}");
    assert_eq!(record["delivered"], false);
    // The beam is off from the interlock on: no beam came on or completed after the closest
    // approach (the interlock rose on the first state under 30 mm, at or before it), and a
    // beam that was on then paused for the interlock.
    let t_min = monitor["min_stamp_ns"].as_f64().expect("stamp") * 1e-9;
    for b in record["beams"].as_array().expect("beams") {
        for k in ["first_on_s", "done_s"] {
            assert!(
                b[k].as_f64().is_none_or(|t| t < t_min),
                "{k} after the interlock: {b}"
            );
        }
        for p in b["pauses"].as_array().expect("pauses") {
            if p["at_s"].as_f64().expect("at") >= t_min - 0.05 {
                let why = p["reason"].as_str().expect("reason");
                assert!(why.starts_with("interlock"), "{p}");
            }
        }
    }
    let eval = s.json("evaluation.json");
    assert_eq!(eval["beam"]["beam_on_over_limit"], 0, "{}", eval["beam"]);
    // The offsets the images showed once the couch moved were not "corrected" by the
    // treatment: beyond its automatic range, no couch command of its own. (Whether a beam was on
    // when the couch started, and so paused for it, depends on the fault node's wall-clock delay
    // against simulated time: not asserted; the unit tests cover that pause.)
    for c in record["corrections"].as_array().expect("corrections") {
        assert!(c["couch_to"].is_null(), "a correction was commanded: {c}");
    }
}

/// A 5 mm patient shift mid-beam (the target's `shift` at 4.3 s, while the first beam of a
/// two-beam plan is on): the next image pair (1 s period, 115 ms latency) turns the beam off,
/// the treatment commands the couch correction, the couch carries the target back to the
/// machine centre, an image after the couch's arrival confirms it, and the beam resumes; the
/// record says why. Scored from outside: the couch's final joints put the shifted target back
/// on the planned one (couch kinematics in `beamflow_treatment`), and the evaluator's true
/// errors on beam-on states.
#[test]
fn a_5_mm_patient_shift_mid_beam_turns_the_beam_off_the_couch_corrects_and_the_beam_resumes() {
    use beamflow_treatment::couch::{CouchModel, HOME};
    let s = Scratch::new();
    let (at_s, shift) = (4.3, [0.005, 0.0, 0.0]);
    let text = flow_text(&s, Some(&["--beams", "2", "--total-mu", "200"]));
    let marker = "      imaging: { period_s: 1.0";
    assert!(
        text.contains(marker),
        "the shipped imaging parameters moved"
    );
    let text = text.replacen(
        marker,
        &format!("      shift: {{ at_s: {at_s}, offset_m: {shift:?} }}\n{marker}"),
        1,
    );
    let file = s.write("shift.yaml", &text);
    let mut run = Running::start(&file, &["--timeout", "600s", "--rerun", "off"]);
    assert_eq!(
        run.wait(Duration::from_secs(600)),
        Some(0),
        "{}",
        run.stderr()
    );
    let record = s.json("record.json");
    let eval = s.json("evaluation.json");
    let couch = s.json("couch-summary.json");
    assert_eq!(record["delivered"], true, "{record}");

    // One correction, from the first image acquired after the shift.
    let corrections = record["corrections"].as_array().expect("corrections");
    assert_eq!(corrections.len(), 1, "{corrections:?}");
    let c = &corrections[0];
    let f = |k: &str| c[k].as_f64().unwrap_or_else(|| panic!("{k}: {c}"));
    let (period, latency) = (1.0, 0.115);
    assert!(
        f("acquired_s") >= at_s && f("acquired_s") < at_s + period,
        "{c}"
    );
    assert!(
        f("detected_s") - at_s <= period + latency + 0.005,
        "detected {} s after the shift: {c}",
        f("detected_s") - at_s
    );
    assert!((f("offset_norm_mm") - 5.0).abs() < 0.5, "{c}");
    assert!(
        f("arrived_s") > f("detected_s") && f("confirmed_s") >= f("arrived_s"),
        "{c}"
    );
    assert!(f("residual_mm") < 2.0, "{c}");

    // The beam on at the shift went off by the time the image was had, for the shift, and came
    // back on after the confirmation: its MU are complete.
    let beam = record["beams"]
        .as_array()
        .expect("beams")
        .iter()
        .find(|b| {
            b["first_on_s"].as_f64().is_some_and(|t| t < at_s)
                && b["done_s"].as_f64().is_some_and(|t| t > at_s)
        })
        .unwrap_or_else(|| panic!("no beam on at {at_s} s: {record}"));
    let pause = beam["pauses"]
        .as_array()
        .expect("pauses")
        .iter()
        .find(|p| {
            p["kinds"]
                .as_array()
                .expect("kinds")
                .iter()
                .any(|k| k == "patient shift")
        })
        .unwrap_or_else(|| panic!("no pause for the shift: {beam}"));
    let (p_at, p_for) = (
        pause["at_s"].as_f64().expect("at"),
        pause["for_s"].as_f64().expect("for"),
    );
    assert!(p_at <= f("detected_s") + 0.002, "{pause}");
    assert!(
        p_at + p_for >= f("confirmed_s"),
        "resumed before the confirmation: {pause}"
    );
    let (planned, delivered) = (
        beam["mu_planned"].as_f64().expect("p"),
        beam["mu_delivered"].as_f64().expect("d"),
    );
    assert!((delivered - planned).abs() <= 0.01 * planned, "{beam}");

    // The couch's final joints put the patient back: the shifted target on the planned one.
    let q: Vec<f64> = couch["final_q"]
        .as_array()
        .expect("final_q")
        .iter()
        .map(|v| v.as_f64().expect("q"))
        .collect();
    let q: [f64; 6] = q.try_into().expect("6 joints");
    let motion = CouchModel::default().motion(&HOME, &q);
    let planned_m = nalgebra::Vector3::new(1.0986374, 0.0, -0.0436597);
    let now = motion.transform(&(planned_m + nalgebra::Vector3::from(shift)));
    let residual_mm = (now - planned_m).norm() * 1e3;
    // Imaging's noise (0.1 mm per axis) is all that is left: the correction is exact (unit
    // tests of `CouchModel::realign`).
    assert!(
        residual_mm < 0.5,
        "the target is {residual_mm} mm from the machine centre"
    );
    assert!(motion.angle().to_degrees() < 0.1, "{}", motion.angle());

    // Beam-on states over 2 mm only before the fast target stream could show the shift (its
    // 115 ms latency and a few ms to react); none after.
    let ev_beam = &eval["beam"];
    if let Some(span) = ev_beam["over_limit_span_s"].as_array() {
        let (first, last) = (span[0].as_f64().expect("f"), span[1].as_f64().expect("l"));
        assert!(
            first >= at_s - 0.011 && last <= at_s + latency + 0.03,
            "beam-on states over 2 mm from {first} to {last} s: {ev_beam}"
        );
    }
}
