//! End to end: a node written in Python (`examples/python/target_circle.py`, plain `zenoh` and
//! `cbor2`) takes the place of `target-motion`; its samples pass beamflow's typed, checked
//! decoder. Needs the Python packages of `tests/python-requirements.txt`: `./scripts/test`
//! installs them in a venv and sets `BEAMFLOW_PYTHON`.

mod common;

use std::time::Duration;

use beamflow_messages::{Target, decode};
use common::*;

fn python() -> String {
    let python = std::env::var("BEAMFLOW_PYTHON").unwrap_or_else(|_| "python3".to_owned());
    let ok = std::process::Command::new(&python)
        .args(["-c", "import zenoh, cbor2"])
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "{python} lacks eclipse-zenoh or cbor2: run the tests with ./scripts/test, which installs \
         tests/python-requirements.txt in a venv (or set BEAMFLOW_PYTHON)"
    );
    python
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_python_node_replaces_a_builtin_one_on_the_same_key_and_schema() {
    let python = python();
    let s = Scratch::new();
    let script =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/python/target_circle.py");
    let file = s.write(
        "flow.yaml",
        &format!(
            r#"
namespace: py
nodes:
  - id: target
    command: ["{python}", "{}"]
    outputs: {{ truth: beamflow/Target/v1 }}
    params: {{ rate_hz: 50, center_m: [0.5, 0.0, 0.5], radius_m: 0.1, period_s: 5.0 }}
"#,
            script.display()
        ),
    );
    let run = Running::start(&file, &["--for", "60s", "--timeout", "90s"]);
    let session = join_with(&run.tools_config()).await;
    let sub = session
        .declare_subscriber("py/target/truth")
        .await
        .expect("sub");
    let mut n = 0;
    while n < 25 {
        let sample = tokio::time::timeout(Duration::from_secs(30), sub.recv_async())
            .await
            .expect("a sample from the Python node within 30 s")
            .expect("sample");
        let t: Target = decode(&sample.encoding().to_string(), &sample.payload().to_bytes())
            .expect("the Python node's sample decodes with beamflow's checked decoder");
        let d = [t.position[0] - 0.5, t.position[1], t.position[2] - 0.5];
        let r = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        assert!((r - 0.1).abs() < 1e-9, "radius {r}");
        assert_eq!(t.header.stamp_ns, t.header.seq * 20_000_000);
        n += 1;
    }
    run.signal(libc::SIGINT);
}
