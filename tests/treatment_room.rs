//! End to end: the proximity monitor in the treatment room (`dataflows/treatment-room.yaml`),
//! as real processes over a real Zenoh scope. On a healthy breathing run it answers every arm
//! state, keeps its interlock off and reports the arm's clearance; when the plant is killed the
//! state goes stale and the monitor raises its interlock.

mod common;

use std::time::Duration;

use common::*;

fn flow(s: &Scratch) -> std::path::PathBuf {
    s.write("flow.yaml", &shipped_dataflow_in(s, "treatment-room.yaml"))
}

#[test]
fn the_monitor_answers_every_state_and_keeps_the_interlock_off_on_a_clear_run() {
    let s = Scratch::new();
    let mut run = Running::start(&flow(&s), &["--for", "3s", "--timeout", "300s"]);
    assert_eq!(
        run.wait(Duration::from_secs(300)),
        Some(0),
        "{}",
        run.stderr()
    );
    let monitor = s.json("proximity-summary.json");
    let plant = s.json("plant-summary.json");
    let ticks = plant["ticks"].as_u64().expect("ticks");
    // Every state the plant published (state 0 and one per tick) that reached the monitor was
    // answered. Zenoh drops a sample whose link queue stays full for 10 ms
    // (`kit::session::tx_queue`); one CI run on 2 cores lost 1 of 3001 here. Allow 0.1 %.
    let states = monitor["states"].as_u64().expect("states");
    assert!(
        states <= ticks + 1 && (ticks + 1 - states) * 1000 <= ticks + 1,
        "{states} of {} states answered: {monitor}",
        ticks + 1
    );
    assert_eq!(monitor["invalid_states"], 0);
    assert_eq!(monitor["stale_events"], 0, "{monitor}");
    assert_eq!(monitor["interlocks"], 0, "{monitor}");
    assert_eq!(monitor["interlock_at_end"], false);
    let min = monitor["min_distance_m"].as_f64().expect("min");
    // The arm tracks near its home pose: clear of everything by tens of centimetres.
    assert!(min > 0.1 && min < 1.0, "closest approach {min} m");
    let pair = &monitor["min_pair"];
    let a = pair[0].as_str().expect("body");
    assert!(a.starts_with("link") || a == "linac", "{pair}");
    // One proximity word for each state that arrived.
    assert!(
        run.stdout().lines().any(|l| l.contains("proximity-monitor")
            && l.contains(&format!("proximity → {states} published"))),
        "{}",
        run.stdout()
    );
}

#[test]
fn when_the_plant_dies_the_state_goes_stale_and_the_interlock_rises() {
    let s = Scratch::new();
    let mut run = Running::start(&flow(&s), &["--for", "60s", "--timeout", "12s"]);
    let pids = run.wait_started(6);
    std::thread::sleep(Duration::from_secs(3));
    let pid = pids["plant"];
    // The plant freezes, then dies: its state goes stale past the monitor's lockstep watchdog
    // (`lockstep_stale_ms`, 2 s of wall time), then the loop's clock is gone for good and the
    // run ends at once (a dead clock ends it), reporting the dead plant.
    // SAFETY: kill has no memory-safety preconditions.
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    std::thread::sleep(Duration::from_millis(2600));
    // SAFETY: as above.
    unsafe { libc::kill(pid, libc::SIGKILL) };
    assert_eq!(run.wait(Duration::from_secs(120)), Some(1));
    assert!(
        run.stdout().contains("the clock `plant` failed"),
        "{}",
        run.stdout()
    );
    let monitor = s.json("proximity-summary.json");
    println!("plant killed: {monitor}");
    assert!(
        monitor["states"].as_u64().expect("states") > 100,
        "{monitor}"
    );
    assert_eq!(monitor["stale_events"], 1, "{monitor}");
    assert_eq!(monitor["interlocks"], 1, "{monitor}");
    assert_eq!(monitor["interlock_at_end"], true, "{monitor}");
}
