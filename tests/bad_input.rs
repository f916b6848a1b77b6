//! End to end: garbage, a wrong schema and NaN published on a node's input key are rejected and
//! counted in that node's stats, and the node keeps working.
//!
//! The test itself plays an `external: true` node (the arm's clock) over the run's Zenoh scope.

mod common;

use std::time::Duration;

use beamflow_messages::{JointState, Message, NodeStats, Target, decode, encode};
use common::*;

fn clock(stamp_ns: u64, position: f64) -> Vec<u8> {
    encode(&JointState {
        header: beamflow_messages::Header::new(stamp_ns, "world"),
        position: vec![position; 7],
        velocity: vec![0.0; 7],
        effort: vec![0.0; 7],
        safety: None,
    })
    .expect("encode")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_samples_are_counted_and_the_node_keeps_working() {
    let s = Scratch::new();
    let file = s.write(
        "flow.yaml",
        r#"
namespace: bad
nodes:
  - id: arm
    external: true
    outputs: { state: beamflow/JointState/v1 }
  - id: target
    node: target-motion
    params: { rate_hz: 100, motion: { mode: static, position_m: [1.0, 2.0, 3.0] } }
    inputs: { clock: arm/state }
"#,
    );
    let run = Running::start(&file, &["--for", "60s", "--timeout", "90s"]);
    // In the (default) closed scope the test puts with the external arm's credentials and
    // reads with the tools'.
    let session = join_with(&run.tools_config()).await;
    let arm = join_with(&run.external_config("arm")).await;
    let targets = session
        .declare_subscriber("bad/target/truth")
        .await
        .expect("sub");
    let stats = session
        .declare_subscriber("bad/@beamflow/target/stats")
        .await
        .expect("sub");
    let good = format!("application/cbor;{}", JointState::SCHEMA);
    let put = |bytes: Vec<u8>, encoding: String| {
        let arm = arm.clone();
        async move {
            arm.put("bad/arm/state", bytes)
                .encoding(encoding)
                .await
                .expect("put")
        }
    };

    // Drive the clock until the node answers (its subscription has reached us).
    let mut t_ns = 0;
    let first = loop {
        put(clock(t_ns, 0.0), good.clone()).await;
        t_ns += 10_000_000;
        if let Ok(Some(sample)) = targets.try_recv() {
            break sample;
        }
        assert!(
            t_ns < 30_000_000_000,
            "target-motion never answered the clock"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    };
    let t: Target = decode(&first.encoding().to_string(), &first.payload().to_bytes()).expect("t");
    assert_eq!(t.position, [1.0, 2.0, 3.0]);

    // Three bad samples: garbage bytes, a valid payload of another schema, and NaN.
    put(b"\xff\x00garbage".to_vec(), good.clone()).await;
    put(
        encode(&Target::default()).expect("e"),
        format!("application/cbor;{}", Target::SCHEMA),
    )
    .await;
    put(clock(t_ns, f64::NAN), good.clone()).await;

    // The node keeps working: good clock samples after the bad ones still produce targets.
    let after_bad = t_ns;
    let mut answered_after = false;
    for _ in 0..50 {
        t_ns += 10_000_000;
        put(clock(t_ns, 0.0), good.clone()).await;
        tokio::time::sleep(Duration::from_millis(5)).await;
        while let Ok(Some(sample)) = targets.try_recv() {
            let t: Target =
                decode(&sample.encoding().to_string(), &sample.payload().to_bytes()).expect("t");
            answered_after |= t.header.stamp_ns > after_bad;
        }
    }
    assert!(answered_after, "no target after the bad samples");

    // Its stats count exactly the three rejections, with the last reason.
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    loop {
        let sample = tokio::time::timeout_at(deadline, stats.recv_async())
            .await
            .expect("stats within 10 s")
            .expect("stats");
        let st: NodeStats =
            decode(&sample.encoding().to_string(), &sample.payload().to_bytes()).expect("stats");
        let Some(port) = st.port("clock") else {
            continue;
        };
        if port.received < 50 {
            continue;
        }
        assert_eq!(port.rejected, 3, "{port:?}");
        let reason = port.last_error.clone().unwrap_or_default();
        assert!(
            reason.contains("position[0]") && reason.contains("NaN"),
            "{reason}"
        );
        assert!(st.port("truth").expect("truth").published >= 50);
        break;
    }
    run.signal(libc::SIGINT);
    drop(run);
}
