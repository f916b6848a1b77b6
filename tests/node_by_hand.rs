//! End to end: a node started by hand (`beamflow node KIND --dataflow FILE --id ID
//! --zenoh-config FILE`), as on another machine, feeds a run that marks it `external: true`.

mod common;

use std::process::{Command, Stdio};
use std::time::Duration;

use common::*;

#[test]
fn a_hand_started_node_joins_a_run_through_a_zenoh_config_file() {
    let s = Scratch::new();
    let out = s.path("probe.jsonl");
    let file = s.write(
        "flow.yaml",
        &format!(
            r#"
namespace: hand
nodes:
  - id: target
    external: true
    outputs: {{ truth: beamflow/Target/v1 }}
  - id: probe
    command: ["{{probe}}", "{}"]
    inputs: {{ target: target/truth }}
"#,
            out.display()
        ),
    );
    // The node's own view of the same dataflow: the built-in kind with its parameters.
    let node_file = s.write(
        "node.yaml",
        r#"
namespace: hand
nodes:
  - id: target
    node: target-motion
    params: { rate_hz: 100, motion: { mode: circle, center_m: [0.0, 0.0, 1.0], radius_m: 0.1 } }
"#,
    );
    let mut run = Running::start(&file, &["--for", "5s", "--timeout", "60s"]);
    // The external node's Zenoh config file, with its credentials, as the launcher prints it.
    let config = run.external_config("target");
    let mut node = Command::new(beamflow())
        .args(["node", "target-motion", "--dataflow"])
        .arg(&node_file)
        .args(["--id", "target", "--zenoh-config"])
        .arg(&config)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn node");
    assert_eq!(
        run.wait(Duration::from_secs(60)),
        Some(0),
        "{}",
        run.stderr()
    );
    // SAFETY: kill has no memory-safety preconditions.
    unsafe { libc::kill(node.id() as i32, libc::SIGTERM) };
    let status = node.wait().expect("wait");
    assert!(
        status.success(),
        "the hand-run node stops cleanly on SIGTERM: {status}"
    );
    let samples = read_jsonl(&out);
    assert!(samples.len() > 200, "{} samples", samples.len());
    for smp in &samples {
        let p = vec3(&smp["value"]["position"]);
        let r = (p[0] * p[0] + p[1] * p[1] + (p[2] - 1.0) * (p[2] - 1.0)).sqrt();
        assert!((r - 0.1).abs() < 1e-9);
    }
}
