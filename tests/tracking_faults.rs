//! End to end: faults of the tracking loop. The target stream stops (its node is killed): the
//! tracker goes stale and the arm holds still. Garbage and NaN on `effort` and `target`: counted
//! by the receiving nodes and ignored; tracking goes on.

mod common;

use std::time::Duration;

use beamflow_messages::{Header, JointEffort, NodeStats, Target, decode, encode};
use common::*;

/// One run at a time (an async lock: the second test holds it across awaits).
static SERIAL: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

fn flow(s: &Scratch) -> std::path::PathBuf {
    s.write("flow.yaml", &shipped_dataflow_in(s, "tracking.yaml"))
}

fn summary(s: &Scratch) -> serde_json::Value {
    serde_json::from_str(
        &std::fs::read_to_string(s.path("tracking-summary.json")).expect("summary"),
    )
    .expect("json")
}

#[test]
fn when_the_target_stream_stops_the_tracker_goes_stale_and_the_arm_holds() {
    let _guard = SERIAL.blocking_lock();
    let s = Scratch::new();
    let mut run = Running::start(&flow(&s), &["--for", "30s", "--timeout", "300s"]);
    let pids = run.wait_started(5);
    // Let it track for a while (~5 s of simulated time at ≥ 3× real time), then kill the target.
    std::thread::sleep(Duration::from_secs(2));
    // SAFETY: kill has no memory-safety preconditions.
    unsafe { libc::kill(pids["target"], libc::SIGKILL) };
    // The run goes on to its end and then reports the node that died.
    assert_eq!(run.wait(Duration::from_secs(300)), Some(1));
    assert!(
        run.stderr().contains("node(s) failed: target"),
        "{}",
        run.stderr()
    );
    let v = summary(&s);
    let stale = v["status_s"]["stale"].as_f64().expect("stale");
    assert!(stale > 10.0, "stale for {stale} s of 30 s: {v}");
    // How still the arm held, from the evaluator (the streams), not from the tracker.
    let eval: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(s.path("evaluation.json")).expect("evaluation"),
    )
    .expect("json");
    let holds = &eval["holds"];
    let longest = holds["longest_s"].as_f64().expect("longest hold");
    let drift = holds["max_drift_mm"].as_f64().expect("drift");
    println!(
        "target killed: stale for {stale:.1} s, the longest hold {longest:.1} s, the beam point \
         drifted {drift:.4} mm while holding"
    );
    assert!(longest > 10.0, "{holds}");
    assert!(
        drift < 1.0,
        "the arm moved {drift} mm while holding: {holds}"
    );
    assert_eq!(holds["at_limit_states"], 0, "{holds}");
    assert_eq!(eval["beam"]["beam_on_over_limit"], 0, "{}", eval["beam"]);
    assert_eq!(v["limit_violations"], 0, "{v}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_and_nan_on_effort_and_target_are_counted_and_ignored() {
    let _guard = SERIAL.lock().await;
    let s = Scratch::new();
    // Open: the test plays a stranger on the plant's and the tracker's keys, which a closed
    // scope (the default) would refuse (tests/security.rs).
    let run = Running::start(
        &flow(&s),
        &["--for", "20s", "--timeout", "300s", "--open-scope"],
    );
    let session = join_scope(&run.endpoint()).await;
    let plant_stats = session
        .declare_subscriber("tracking/@beamflow/plant/stats")
        .await
        .expect("sub");
    let tracker_stats = session
        .declare_subscriber("tracking/@beamflow/tracker/stats")
        .await
        .expect("sub");
    // Wait until both nodes are up (their first stats).
    for sub in [&plant_stats, &tracker_stats] {
        tokio::time::timeout(Duration::from_secs(60), sub.recv_async())
            .await
            .expect("stats")
            .expect("sample");
    }
    let effort_enc = "application/cbor;beamflow/JointEffort/v1".to_owned();
    let target_enc = "application/cbor;beamflow/Target/v1".to_owned();
    let nan_effort = encode(&JointEffort {
        header: Header::new(0, "world"),
        effort: vec![f64::NAN; 6],
    })
    .expect("e");
    let nan_target = encode(&Target {
        header: Header::new(0, "world"),
        position: [f64::NAN, 0.0, 0.0],
        velocity: [0.0; 3],
        ..Default::default()
    })
    .expect("e");
    for _ in 0..20 {
        for (key, bytes, enc) in [
            (
                "tracking/pid/effort",
                b"\xff\x00junk".to_vec(),
                effort_enc.clone(),
            ),
            (
                "tracking/pid/effort",
                nan_effort.clone(),
                effort_enc.clone(),
            ),
            (
                "tracking/target/observed",
                b"\x81\x82".to_vec(),
                target_enc.clone(),
            ),
            (
                "tracking/target/observed",
                nan_target.clone(),
                target_enc.clone(),
            ),
        ] {
            session.put(key, bytes).encoding(enc).await.expect("put");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // Both nodes count exactly the bad samples aimed at them.
    let rejected =
        |stats: &NodeStats, port: &str| stats.port(port).map(|p| p.rejected).unwrap_or(0);
    for (sub, port) in [(&plant_stats, "effort"), (&tracker_stats, "target")] {
        let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
        loop {
            let sample = tokio::time::timeout_at(deadline, sub.recv_async())
                .await
                .expect("stats in time")
                .expect("sample");
            let st: NodeStats =
                decode(&sample.encoding().to_string(), &sample.payload().to_bytes())
                    .expect("stats");
            if rejected(&st, port) >= 40 {
                assert_eq!(rejected(&st, port), 40, "{port}: {:?}", st.port(port));
                break;
            }
        }
    }
    let mut run = run;
    assert_eq!(
        run.wait(Duration::from_secs(300)),
        Some(0),
        "{}",
        run.stderr()
    );
    // Tracking went on, unharmed.
    let v = summary(&s);
    assert!(
        v["error_to_truth_mm"]["rms"].as_f64().expect("rms") <= 0.5,
        "{v}"
    );
    assert_eq!(v["limit_violations"], 0, "{v}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_torque_over_its_limit_is_caught_on_the_command_though_the_plant_clamped_it() {
    // The test takes the PID's place (`external: true`, same key): it answers every lockstep
    // state with gravity compensation and damping, and 20 answers carry ±1.2× joint 2's torque
    // limit. The plant saturates (clamps) each, so its state never shows one; the evaluator
    // checks what was commanded and must catch exactly those 20.
    let _guard = SERIAL.lock().await;
    let s = Scratch::new();
    let text = shipped_dataflow_in(&s, "tracking.yaml");
    let (a, b) = (
        text.find("  - id: pid\n").expect("pid"),
        text.find("  - id: tracker\n").expect("tracker"),
    );
    let text = format!(
        "{}  - id: pid\n    external: true\n    inputs: {{ state: plant/state }}\n    outputs: {{ effort: beamflow/JointEffort/v1 }}\n{}",
        &text[..a],
        &text[b..]
    );
    let run = Running::start(
        &s.write("flow.yaml", &text),
        &["--for", "2s", "--timeout", "120s"],
    );
    let session = join_with(&run.external_config("pid")).await;
    let states = session
        .declare_subscriber("tracking/plant/state")
        .await
        .expect("sub");
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let model =
        beamflow_robots::arm::load_model(&root.join("models/lbr-iiwa-report.yaml")).expect("model");
    let n = model.dof();
    let limit = model.joints[1].limits.effort_nm;
    const INJECTED: u64 = 20;
    let (mut answered, mut injected) = (0u64, 0u64);
    let encoding = "application/cbor;beamflow/JointEffort/v1";
    loop {
        let Ok(Ok(sample)) =
            tokio::time::timeout(Duration::from_secs(5), states.recv_async()).await
        else {
            break; // the run is over: no more states
        };
        let st: beamflow_messages::JointState =
            decode(&sample.encoding().to_string(), &sample.payload().to_bytes()).expect("state");
        let (q, qd) = (
            model.jvec(&st.position).expect("q"),
            model.jvec(&st.velocity).expect("qd"),
        );
        // 2 N·m·s/rad: stable at 1 ms on the light wrist (20 was not).
        let tau = beamflow_robots::arm::gravity_torques(&model, &q) - qd * 2.0;
        let mut effort = tau.as_slice()[..n].to_vec();
        let k = st.header.stamp_ns / 1_000_000;
        if k >= 500 && k.is_multiple_of(50) && injected < INJECTED {
            // Alternating signs: the kicks cancel, and the arm stays near where it was.
            effort[1] = if injected % 2 == 0 { 1.2 } else { -1.2 } * limit;
            injected += 1;
        }
        let bytes = encode(&JointEffort {
            header: Header::new(st.header.stamp_ns, "world"),
            effort,
        })
        .expect("encode");
        session
            .put("tracking/pid/effort", bytes)
            .encoding(encoding)
            .await
            .expect("put");
        answered += 1;
    }
    assert_eq!(injected, INJECTED, "answered {answered} states");
    let mut run = run;
    assert_eq!(
        run.wait(Duration::from_secs(120)),
        Some(0),
        "{}",
        run.stderr()
    );
    let read = |name: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(s.path(name)).expect(name)).expect("json")
    };
    let (ev, plant) = (read("evaluation.json"), read("plant-summary.json"));
    println!(
        "answered {answered} states; commanded: {}",
        ev["commanded_effort"]
    );
    println!(
        "state: {}, plant counters {}",
        ev["state_limits"], plant["counters"]
    );
    // The plant clamped every one, and its state stayed within the limits…
    assert_eq!(
        plant["counters"]["saturated"].as_u64(),
        Some(INJECTED),
        "{plant}"
    );
    assert_eq!(ev["state_limits"]["violations"], 0, "{ev}");
    assert!(
        ev["state_limits"]["max_fraction_of_limit"]
            .as_f64()
            .expect("f")
            <= 1.0 + 1e-9
    );
    // …and the evaluator caught every one on the command stream, and nothing else.
    let c = &ev["commanded_effort"];
    assert_eq!(c["violations"].as_u64(), Some(INJECTED), "{c}");
    assert!(c["samples"].as_u64().expect("n") >= 1_900, "{c}");
    let worst = c["max_fraction_of_limit"].as_f64().expect("f");
    assert!((worst - 1.2).abs() < 1e-9, "{c}");
    assert!(
        c["first"].as_str().expect("first").contains("torque of"),
        "{c}"
    );
}

/// The plant's speed monitor set to 5 % of every speed limit, below the ~10 % the breathing
/// run reaches with it at 100 % (`dataflow.yaml`: `max_speed_fraction_of_limit` 0.095): each
/// step that would pass it is not taken, the arm stops, braked, and the PID takes it over
/// again. Scored from outside the plant: no state the tracker saw passed 5 %, the evaluator
/// finds every stop as an arm stop with the beam off at it and never on while stopped.
#[test]
fn a_speed_monitor_set_low_stops_the_arm_before_any_joint_passes_it() {
    let _guard = SERIAL.blocking_lock();
    let s = Scratch::new();
    let text = shipped_dataflow_in(&s, "tracking.yaml").replace(
        "time: lockstep",
        "time: lockstep\n      speed_monitor_fraction: 0.05",
    );
    let mut run = Running::start(
        &s.write("flow.yaml", &text),
        &["--for", "6s", "--timeout", "120s"],
    );
    assert_eq!(
        run.wait(Duration::from_secs(120)),
        Some(0),
        "{}",
        run.stderr()
    );
    let (plant, eval) = (s.json("plant-summary.json"), s.json("evaluation.json"));
    let tracker = summary(&s);
    let stops = plant["safety"]["overspeed_stops"]
        .as_u64()
        .expect("overspeed_stops");
    let losses = eval["controller_losses"].as_array().expect("losses");
    let speed = tracker["max_speed_fraction_of_limit"]
        .as_f64()
        .expect("speed");
    println!(
        "monitor at 5 %: {stops} stops, {} arm stops scored, the fastest state at {:.4} of a limit",
        losses.len(),
        speed
    );
    assert!(stops >= 10, "{plant}");
    assert_eq!(
        plant["safety"]["stops"], stops,
        "only the monitor stopped it: {plant}"
    );
    assert!(speed <= 0.05, "a state passed the monitor: {speed}");
    assert_eq!(eval["state_limits"]["violations"], 0, "{eval}");
    assert_eq!(losses.len() as u64, stops, "{eval}");
    for l in losses {
        assert_eq!(l["kind"], "arm stop", "{l}");
        assert_eq!(l["beam_on_while_stopped"], 0, "{l}");
        assert!(l["beam_off_after_ms"].as_f64() <= Some(1.0), "{l}");
    }
}
