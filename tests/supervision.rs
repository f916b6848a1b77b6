//! End to end: restart policies, failure reporting, Ctrl-C and the death of the launcher.

mod common;

use std::time::{Duration, Instant};

use common::*;

#[test]
fn a_failing_node_is_restarted_per_policy_then_reported() {
    let s = Scratch::new();
    let file = s.write(
        "flow.yaml",
        r#"
namespace: sup
nodes:
  - id: flaky
    command: ["sh", "-c", "echo attempt; exit 1"]
    restart: on-failure
    max_restarts: 2
"#,
    );
    let mut run = Running::start(&file, &["--for", "30s", "--timeout", "60s"]);
    assert_eq!(run.wait(Duration::from_secs(60)), Some(1));
    let attempts = run.stdout().matches("[flaky] attempt").count();
    assert_eq!(attempts, 3, "first run + 2 restarts:\n{}", run.stdout());
    let err = run.stderr();
    assert!(
        err.contains("restart 1/2") && err.contains("restart 2/2"),
        "{err}"
    );
    assert!(err.contains("node `flaky` failed for good"), "{err}");
    assert!(err.contains("node(s) failed: flaky"), "{err}");
}

#[test]
fn policy_always_restarts_a_node_that_exits_cleanly() {
    let s = Scratch::new();
    let file = s.write(
        "flow.yaml",
        r#"
namespace: sup
nodes:
  - id: oneshot
    command: ["sh", "-c", "echo tick"]
    restart: always
    max_restarts: 2
"#,
    );
    let mut run = Running::start(&file, &["--for", "30s", "--timeout", "60s"]);
    // `always` restarts even on success; once out of restarts a clean exit ends it, no failure.
    let code = run.wait(Duration::from_secs(60));
    assert_eq!(
        run.stdout().matches("[oneshot] tick").count(),
        3,
        "{}",
        run.stdout()
    );
    assert!(
        run.stdout().contains("no restarts left (2 used)"),
        "{}",
        run.stdout()
    );
    assert_eq!(
        code,
        Some(0),
        "a clean exit is no failure: {}",
        run.stderr()
    );
}

#[test]
fn with_policy_never_run_exits_non_zero_naming_the_node_while_others_keep_running() {
    let s = Scratch::new();
    let file = s.write(
        "flow.yaml",
        r#"
namespace: sup
nodes:
  - id: target
    node: target-motion
  - id: broken-driver
    command: ["sh", "-c", "exit 3"]
"#,
    );
    let mut run = Running::start(&file, &["--for", "3s", "--timeout", "60s"]);
    assert_eq!(run.wait(Duration::from_secs(60)), Some(1));
    let err = run.stderr();
    assert!(
        err.contains("node `broken-driver` failed (exit status: 3)"),
        "{err}"
    );
    assert!(err.contains("node(s) failed: broken-driver"), "{err}");
    // The other node kept publishing until the end of the run.
    let out = run.stdout();
    let line = out
        .lines()
        .find(|l| l.trim_start().starts_with("target "))
        .expect("row");
    let published: u64 = line
        .split("truth → ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|n| n.parse().ok())
        .expect("published count");
    assert!(
        published >= 200,
        "target published {published} in 3 s at 100 Hz"
    );
}

/// A node that fails in a shared process stops its group, as a crash stops a process; the run
/// names every member as failed, and the nodes outside the group run on to the end.
#[test]
fn a_failing_member_stops_its_group_and_the_others_run_on() {
    let s = Scratch::new();
    let model =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/lbr-iiwa-report.yaml");
    let file = s.write(
        "flow.yaml",
        &format!(
            r#"
namespace: grp
nodes:
  - id: target
    node: target-motion
    group: two
  - id: tracker
    node: ik-tracker
    group: two
    params: {{ model: /nonexistent/model.yaml }}
    inputs: {{ state: plant/state, target: target/observed }}
  - id: plant
    node: arm-plant
    params: {{ model: {m} }}
    inputs: {{ effort: pid/effort }}
  - id: pid
    node: joint-pid
    params: {{ model: {m} }}
    inputs: {{ state: plant/state, setpoint: tracker/setpoint }}
"#,
            m = model.display()
        ),
    );
    let mut run = Running::start(&file, &["--for", "3s", "--timeout", "60s"]);
    assert_eq!(
        run.wait(Duration::from_secs(60)),
        Some(1),
        "{}",
        run.stdout()
    );
    let out = run.stdout();
    assert!(
        out.contains("group `two` runs target, tracker in one process"),
        "{out}"
    );
    let err = run.stderr();
    assert!(
        err.contains("[two    ] beamflow: error: /nonexistent/model.yaml"),
        "the member's error: {err}"
    );
    assert!(err.contains("node(s) failed: target, tracker"), "{err}");
    // The plant and the PID ran their 3 s: 3 000 ticks.
    assert!(out.contains("\"ticks\":3000"), "{out}");
}

fn two_node_flow(s: &Scratch) -> std::path::PathBuf {
    let out = s.path("probe.jsonl");
    s.write(
        "flow.yaml",
        &format!(
            r#"
namespace: sig
nodes:
  - id: target
    node: target-motion
  - id: probe
    command: ["{{probe}}", "{}"]
    inputs:
      target: target/truth
"#,
            out.display()
        ),
    )
}

#[test]
fn sigint_stops_every_node_and_exits_zero() {
    let s = Scratch::new();
    let mut run = Running::start(&two_node_flow(&s), &["--timeout", "60s"]);
    let pids = run.wait_pids(2);
    assert!(pids.iter().all(|&p| alive(p)));
    std::thread::sleep(Duration::from_millis(1500));
    run.signal(libc::SIGINT);
    assert_eq!(
        run.wait(Duration::from_secs(20)),
        Some(0),
        "{}",
        run.stderr()
    );
    for pid in pids {
        assert!(!alive(pid), "node pid {pid} outlived the run");
    }
    // The probe flushed on SIGTERM: it saw samples.
    assert!(!read_jsonl(&s.path("probe.jsonl")).is_empty());
}

#[test]
fn sigkill_of_the_launcher_leaves_no_node_alive_within_two_seconds() {
    let s = Scratch::new();
    let mut run = Running::start(&two_node_flow(&s), &["--timeout", "60s"]);
    let pids = run.wait_pids(2);
    std::thread::sleep(Duration::from_millis(1000));
    run.signal(libc::SIGKILL);
    let _ = run.wait(Duration::from_secs(5));
    let killed = Instant::now();
    while pids.iter().any(|&p| alive(p)) {
        assert!(
            killed.elapsed() < Duration::from_secs(2),
            "nodes still alive 2 s after the launcher died: {:?}",
            pids.iter().filter(|&&p| alive(p)).collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}
