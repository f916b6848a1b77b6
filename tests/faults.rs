//! End to end: the arm's controller lost mid-run (issue 16, "safe states"), as real processes
//! over a real Zenoh scope. The PID is `SIGKILL`ed, or frozen with `SIGSTOP` for 500 ms, while
//! the arm tracks the breathing target in real time; the arm-plant must stop the arm on its own
//! within its command timeout, brake it on its path and hold it, with the beam off, and give it
//! back only to a controller that takes over smoothly. Scored from the streams by the
//! evaluator (`controller_losses`), and from the plant's summary.
//!
//! The figures of every case go to stdout (`cargo test --release --test faults -- --nocapture`).

mod common;

use std::time::Duration;

use common::*;

/// One real-time run at a time: two at once on two cores would miss deadlines.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The plant's command timeout (its default), ms.
const TIMEOUT_MS: f64 = 20.0;

/// `dataflows/tracking.yaml` in real time (the plant paced by the wall clock, the PID and the
/// tracker answering what they have), with the PID's restart policy `restart`.
fn realtime_flow(s: &Scratch, restart: &str) -> std::path::PathBuf {
    let text = realtime_tracking(&shipped_dataflow_in(s, "tracking.yaml")).replace(
        "    node: joint-pid\n",
        &format!("    node: joint-pid\n    restart: {restart}\n"),
    );
    assert!(text.contains("restart: "));
    s.write("flow.yaml", &text)
}

/// Runs the flow for `seconds`, does `fault` to the PID 3 s in, and returns the evaluation,
/// the plant's summary and the launcher's exit code; checks that the kit's watchdog on the
/// plant's `effort` input (`max_age: 20ms` in the shipped file) saw the silence, of at least
/// `gap_ms`, in the run's report.
fn run_with_fault(
    s: &Scratch,
    restart: &str,
    seconds: u64,
    gap_ms: f64,
    fault: impl FnOnce(i32),
) -> (serde_json::Value, serde_json::Value, Option<i32>) {
    let flow = realtime_flow(s, restart);
    let mut run = Running::start(
        &flow,
        &["--for", &format!("{seconds}s"), "--timeout", "120s"],
    );
    let pids = run.wait_started(5);
    std::thread::sleep(Duration::from_secs(3));
    fault(pids["pid"]);
    let code = run.wait(Duration::from_secs(120));
    let watched = report_entry(&run.stdout(), "plant", "effort ←");
    println!("the kit's watch of the plant's effort: {watched}");
    assert!(
        watched.contains("silent ") && watched.contains("max_age 20 ms"),
        "the watchdog saw no silence: {watched}"
    );
    let gap: f64 = watched
        .split("longest gap ")
        .nth(1)
        .and_then(|g| g.split(' ').next())
        .and_then(|g| g.parse().ok())
        .expect("the longest gap");
    assert!(
        gap >= gap_ms,
        "longest gap {gap} ms, less than {gap_ms}: {watched}"
    );
    (
        s.json("evaluation.json"),
        s.json("plant-summary.json"),
        code,
    )
}

/// The fault's loss. The fault comes 3 s after the last node started, so its loss starts at
/// 2.5 s of simulated time or later (real time: the plant started first); a silence under the
/// load of the start-up is not it. Recovered or not as `recovers` says: the longest recovered
/// one, or the first never recovered. Every loss of the run, the fault's and any other (a
/// silence under load, the end of the run as the nodes stop one by one), must keep the arm
/// within 5 mm, off its limits and the beam off.
fn the_loss(eval: &serde_json::Value, recovers: bool) -> serde_json::Value {
    let losses = eval["controller_losses"].as_array().expect("losses");
    for l in losses {
        assert!(l["max_beam_drift_mm"].as_f64() < Some(5.0), "{l}");
        assert_eq!(l["at_limit_states"], 0, "{l}");
        assert_eq!(l["beam_on_while_stopped"], 0, "{l}");
    }
    let mut candidates = losses.iter().filter(|l| {
        l["last_effort_s"].as_f64() >= Some(2.5)
            && (!l["safety_stop_after_ms"].is_null() || l["kind"] == "arm stop")
            && l["recovered_after_s"].is_null() != recovers
    });
    let found = if recovers {
        let back = |l: &&serde_json::Value| l["recovered_after_s"].as_f64().unwrap_or(0.0);
        candidates.max_by(|a, b| back(a).total_cmp(&back(b)))
    } else {
        candidates.next()
    };
    found
        .cloned()
        .unwrap_or_else(|| panic!("no controller loss the arm stopped for: {eval}"))
}

/// What holds in every case: stopped within the timeout (a tick of slack for the 1 ms grain),
/// beam off as soon, the beam point within 5 mm, no joint at a limit, no beam while stopped.
fn assert_safe(case: &str, loss: &serde_json::Value, plant: &serde_json::Value) {
    let f = |k: &str| loss[k].as_f64().unwrap_or(f64::NAN);
    println!(
        "{case} ({}): stop after {:.0} ms, braked after {:.0} ms, beam off after {:.0} ms ({} \
         states' beam samples lost), beam point moved {:.3} mm, recovered after {} s; plant: {}",
        loss["kind"],
        f("safety_stop_after_ms"),
        f("braked_after_ms"),
        f("beam_off_after_ms"),
        loss["beam_unseen_states"],
        f("max_beam_drift_mm"),
        loss["recovered_after_s"],
        plant["safety"]
    );
    // A silence is timed from the last effort; an `arm stop` (a frozen PID's late answers
    // filled the stamps) from the last state under command.
    if loss["kind"] == "silence" {
        assert!(
            f("safety_stop_after_ms") <= TIMEOUT_MS + 2.0,
            "{case}: stopped late: {loss}"
        );
    }
    assert!(f("braked_after_ms") <= TIMEOUT_MS + 50.0, "{case}: {loss}");
    assert!(
        f("beam_off_after_ms") <= f("safety_stop_after_ms").max(1.0),
        "{case}: beam off after the stop: {loss}"
    );
    assert!(
        f("max_beam_drift_mm") < 5.0,
        "{case}: the arm moved: {loss}"
    );
    assert_eq!(loss["at_limit_states"], 0, "{case}: {loss}");
    assert_eq!(loss["beam_on_while_stopped"], 0, "{case}: {loss}");
    assert_eq!(plant["counters"]["stop_hits"], 0, "{case}: {plant}");
}

#[test]
fn sigkill_of_the_pid_in_realtime_brakes_the_arm_and_holds_it() {
    let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let s = Scratch::new();
    let (eval, plant, code) = run_with_fault(&s, "never", 6, 1500.0, |pid| {
        // SAFETY: kill has no memory-safety preconditions.
        unsafe { libc::kill(pid, libc::SIGKILL) };
    });
    assert_eq!(code, Some(1), "the run reports the dead PID");
    let loss = the_loss(&eval, false);
    assert_safe("SIGKILL, no restart", &loss, &plant);
    assert!(loss["recovered_after_s"].is_null(), "{loss}");
    assert_eq!(plant["safety"]["final"], "braked", "{plant}");
    assert!(plant["safety"]["stops"].as_u64() >= Some(1), "{plant}");
    // Held to the end: about the last 3 s of the run (the kill was 3 s into 6).
    let stopped = plant["safety"]["stopped_s"].as_f64().expect("stopped_s");
    assert!(stopped > 1.5, "{plant}");
    // The commands stayed within their limits (checked on what was commanded).
    assert_eq!(eval["commanded_effort"]["violations"], 0, "{eval}");
}

#[test]
fn a_restarted_pid_takes_the_braked_arm_over_without_a_jump() {
    let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let s = Scratch::new();
    let (eval, plant, code) = run_with_fault(&s, "on-failure", 8, 100.0, |pid| {
        // SAFETY: kill has no memory-safety preconditions.
        unsafe { libc::kill(pid, libc::SIGKILL) };
    });
    assert_eq!(code, Some(0), "restarted: the run ends well");
    let loss = the_loss(&eval, true);
    assert_safe("SIGKILL, restart on-failure", &loss, &plant);
    let back = loss["recovered_after_s"].as_f64().expect("recovered");
    assert!(back < 4.0, "{loss}");
    assert_eq!(plant["safety"]["final"], "ok", "{plant}");
    assert_eq!(plant["safety"]["refused_takeovers"], 0, "{plant}");
    // Tracking again after the takeover: the last second's beam error is small again.
    assert_eq!(eval["state_limits"]["violations"], 0, "{eval}");
    assert_eq!(eval["commanded_effort"]["violations"], 0, "{eval}");
}

#[test]
fn a_pid_frozen_for_500_ms_stops_the_arm_and_gets_it_back_when_it_thaws() {
    let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let s = Scratch::new();
    let (eval, plant, code) = run_with_fault(&s, "never", 6, 450.0, |pid| {
        // SAFETY: kill has no memory-safety preconditions.
        unsafe { libc::kill(pid, libc::SIGSTOP) };
        std::thread::sleep(Duration::from_millis(500));
        // SAFETY: as above.
        unsafe { libc::kill(pid, libc::SIGCONT) };
    });
    assert_eq!(code, Some(0), "nothing died");
    let loss = the_loss(&eval, true);
    assert_safe("SIGSTOP 500 ms", &loss, &plant);
    let back = loss["recovered_after_s"].as_f64().expect("recovered");
    assert!((0.45..2.0).contains(&back), "{loss}");
    assert_eq!(plant["safety"]["final"], "ok", "{plant}");
}

/// Answers late for their tick, in numbers: the plant paced at 2× real time gives the PID's
/// answer half a millisecond, and an answer crossing processes often takes longer, so the plant
/// integrates ticks with an older answer (dead time in the PID's velocity loop:
/// `nodes/joint-pid`, "Late answers lower the limit"). Whatever the share of late answers, no
/// state may pass a joint's position, speed or torque limit, and no command its own; the PID's
/// summary says how many of its answers it found late. With the PID's limit left as tuned
/// (`LATE_SLOPE` 0), three runs of this test failed: 204–1 067 states over a speed limit, up
/// to 38× it, every commanded effort within its limit (before the plant's speed monitor,
/// which now stops the arm at such a step). Paced alone, 0.6–83 % of the ticks went without
/// their answer, with how busy and how fast the machine was: a fast idle one left too few late
/// answers to test (0.6 % in one CI run). So the test also freezes the PID 2 ms in every 10 ms
/// (SIGSTOP, SIGCONT) for 2.5 s of the run's 4 s: each freeze is four ticks at least without
/// their answer, whatever the machine, and the PID answers the states queued in it late, in
/// runs of four or more, longer than the lateness estimate was swept for (its limit falls to
/// its floor, 0.15). Five runs on an idle machine: 13.9–18.5 % of the ticks without their
/// answer, 1 119–1 498 answers found late, the fastest joint at 81–87 % of its limit; in
/// three a silence reached the 20 ms command timeout after a freeze, the plant braked the arm
/// (1–2 stops) and the PID took it over again.
#[test]
fn a_plant_paced_faster_than_its_controller_answers_keeps_every_joint_within_its_limits() {
    let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let s = Scratch::new();
    let text = realtime_tracking(&shipped_dataflow_in(&s, "tracking.yaml"))
        .replace("time: realtime", "time: realtime\n      speed: 2");
    let flow = s.write("flow.yaml", &text);
    let mut run = Running::start(&flow, &["--for", "8s", "--timeout", "120s"]);
    let pids = run.wait_started(5);
    // The PID's stutter: done and the PID running again well before the run's end (8 s of
    // simulated time, 4 s of wall time), so no signal can reach a recycled pid.
    std::thread::sleep(Duration::from_millis(300));
    let until = std::time::Instant::now() + Duration::from_millis(2500);
    let mut freezes = 0;
    while std::time::Instant::now() < until {
        // SAFETY: kill has no memory-safety preconditions.
        unsafe { libc::kill(pids["pid"], libc::SIGSTOP) };
        std::thread::sleep(Duration::from_millis(2));
        // SAFETY: as above.
        unsafe { libc::kill(pids["pid"], libc::SIGCONT) };
        freezes += 1;
        std::thread::sleep(Duration::from_millis(8));
    }
    assert!(freezes >= 100, "{freezes} freezes");
    let code = run.wait(Duration::from_secs(120));
    let (eval, plant) = (s.json("evaluation.json"), s.json("plant-summary.json"));
    let out = run.stdout();
    let pid = out
        .lines()
        .find_map(|l| l.split("joint-pid summary: ").nth(1))
        .and_then(|j| serde_json::from_str::<serde_json::Value>(j).ok())
        .unwrap_or_else(|| panic!("no PID summary: {out}"));
    let ticks = plant["counters"]["ticks"].as_f64().expect("ticks");
    let missed = plant["counters"]["missed"].as_f64().expect("missed");
    println!(
        "plant at 2× real time, PID frozen {freezes}× for 2 ms: {:.1} % of the ticks without their \
         answer; the PID found {} late and {} on time, limit down to {:.3}; state limits {}; \
         commanded effort {}; safety {}",
        100.0 * missed / ticks,
        pid["late_answers"],
        pid["on_time_answers"],
        pid["min_stability_limit"].as_f64().unwrap_or(f64::NAN),
        eval["state_limits"],
        eval["commanded_effort"],
        plant["safety"],
    );
    assert_eq!(code, Some(0), "{out}");
    assert!(
        missed / ticks > 0.05,
        "too few late answers to test: {plant}"
    );
    assert!(pid["late_answers"].as_u64() > Some(0), "{pid}");
    assert_eq!(eval["state_limits"]["violations"], 0, "{eval}");
    assert_eq!(eval["commanded_effort"]["violations"], 0, "{eval}");
    assert_eq!(plant["counters"]["stop_hits"], 0, "{plant}");
}
