//! End to end: `target-motion` publishes over a real Zenoh scope to a `command:` node (the probe,
//! which knows nothing of beamflow but its environment contract) that records what it received.

mod common;

use std::time::Duration;

use common::*;

const RATE_HZ: f64 = 200.0;
const CENTER: [f64; 3] = [0.4, 0.1, 0.6];

#[test]
fn circle_reaches_a_command_node_at_the_configured_rate_and_radius() {
    let s = Scratch::new();
    let out = s.path("received.jsonl");
    let file = s.write(
        "flow.yaml",
        &format!(
            r#"
namespace: e2e
nodes:
  - id: target
    node: target-motion
    params:
      rate_hz: {RATE_HZ}
      motion: {{ mode: circle, center_m: [0.4, 0.1, 0.6], radius_m: 0.1, period_s: 5.0 }}
  - id: probe
    command: ["{{probe}}", "{}"]
    inputs:
      target: {{ from: target/truth, schema: beamflow/Target/v1 }}
"#,
            out.display()
        ),
    );
    let mut run = Running::start(&file, &["--for", "4s", "--timeout", "60s"]);
    assert_eq!(
        run.wait(Duration::from_secs(60)),
        Some(0),
        "{}",
        run.stderr()
    );

    let samples = read_jsonl(&out);
    assert!(
        samples.len() > 400,
        "only {} samples in ~4 s at 200 Hz",
        samples.len()
    );
    let mut last: Option<(u64, u64)> = None;
    for s in &samples {
        assert_eq!(s["key"], "e2e/target/truth");
        assert_eq!(s["encoding"], "application/cbor;beamflow/Target/v1");
        let v = &s["value"];
        let (seq, stamp) = (
            v["header"]["seq"].as_u64().expect("seq"),
            v["header"]["stamp_ns"].as_u64().expect("stamp"),
        );
        // Sample k is stamped at exactly k / rate.
        assert_eq!(stamp, seq * 5_000_000, "stamp of sample {seq}");
        if let Some((prev_seq, _)) = last {
            assert_eq!(seq, prev_seq + 1, "no sample lost or reordered once linked");
        }
        last = Some((seq, stamp));
        let p = vec3(&v["position"]);
        let d = [p[0] - CENTER[0], p[1] - CENTER[1], p[2] - CENTER[2]];
        let r = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        assert!((r - 0.1).abs() <= 1e-9, "radius {r} m at sample {seq}");
        assert!(d[1].abs() <= 1e-12, "stays in the XZ plane");
    }
    // Rate as received (wall clock of the probe), first to last sample.
    let t0 = samples[0]["recv_ns"].as_u64().expect("t") as f64;
    let t1 = samples[samples.len() - 1]["recv_ns"].as_u64().expect("t") as f64;
    let rate = (samples.len() - 1) as f64 / ((t1 - t0) * 1e-9);
    assert!(
        (rate - RATE_HZ).abs() <= 0.05 * RATE_HZ,
        "received rate {rate:.1} Hz vs {RATE_HZ} Hz configured"
    );
    // The launcher's summary counts what target published.
    assert!(run.stdout().contains("truth →"), "{}", run.stdout());
}
