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
    let mut pids = std::collections::HashMap::new();
    while pids.len() < 4 {
        let line = run.wait_line(Duration::from_secs(30), |l| {
            l.starts_with("beamflow: started node")
        });
        let id = line.split('`').nth(1).expect("id").to_owned();
        pids.insert(
            id,
            line.rsplit(' ')
                .next()
                .and_then(|p| p.parse::<i32>().ok())
                .expect("pid"),
        );
    }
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
    let drift = v["max_drift_while_stale_mm"].as_f64().expect("drift");
    println!(
        "target killed: stale for {stale:.1} s, the beam point drifted {drift:.4} mm while holding"
    );
    assert!(drift < 1.0, "the arm moved {drift} mm while holding");
    assert_eq!(v["limit_violations"], 0, "{v}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_and_nan_on_effort_and_target_are_counted_and_ignored() {
    let _guard = SERIAL.lock().await;
    let s = Scratch::new();
    let run = Running::start(&flow(&s), &["--for", "20s", "--timeout", "300s"]);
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
