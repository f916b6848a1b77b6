//! End to end: `beamflow topic` against a live realtime tracking run, as real processes over a
//! real Zenoh scope, found through the registry of running dataflows (one per test here:
//! `BEAMFLOW_RUNS_DIR` in the test's scratch folder).

mod common;

use std::process::Command;
use std::time::Duration;

use common::*;

fn topic(runs: &str, args: &[&str]) -> std::process::Output {
    Command::new(beamflow())
        .env("BEAMFLOW_RUNS_DIR", runs)
        .arg("topic")
        .args(args)
        .output()
        .expect("beamflow topic")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[test]
fn topic_hz_echo_info_and_list_read_a_live_realtime_run() {
    let s = Scratch::new();
    let runs = s.path("runs");
    let runs = runs.to_str().expect("utf-8");
    let flow = shipped_dataflow_in(&s, "tracking.yaml").replace("time: lockstep", "time: realtime");
    assert!(flow.contains("time: realtime"));
    let flow = s.write("flow.yaml", &flow);
    let mut run = Running::start_env(
        &flow,
        &["--for", "60s", "--timeout", "120s"],
        &[("BEAMFLOW_RUNS_DIR", runs)],
    );
    run.wait_started(5);
    // The loop running, and a round of stats out.
    std::thread::sleep(Duration::from_secs(3));
    // `beamflow record` joins the running dataflow, for the plant's state only.
    let live = s.path("live.mcap");
    let mut recorder = Command::new(beamflow())
        .env("BEAMFLOW_RUNS_DIR", runs)
        .arg("record")
        .arg(&live)
        .args(["--topics", "plant/state"])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("beamflow record");

    // hz: the plant's 1 kHz state, on the wall clock, within 1 %.
    let out = topic(runs, &["hz", "plant/state", "--window", "3"]);
    let hz_text = text(&out.stdout);
    assert!(out.status.success(), "{hz_text}{}", text(&out.stderr));
    let hz: f64 = hz_text
        .lines()
        .find_map(|l| l.strip_prefix("average rate: "))
        .and_then(|r| r.split_whitespace().next())
        .and_then(|r| r.parse().ok())
        .unwrap_or_else(|| panic!("{hz_text}"));
    assert!((hz - 1000.0).abs() <= 10.0, "{hz_text}");

    // echo --count 3: three decodable states, one per line, a tick apart.
    let out = topic(runs, &["echo", "plant/state", "--count", "3"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let lines: Vec<serde_json::Value> = text(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect();
    assert_eq!(lines.len(), 3, "{lines:?}");
    for l in &lines {
        assert_eq!(l["position"].as_array().map(Vec::len), Some(6), "{l}");
    }
    let stamps: Vec<u64> = lines
        .iter()
        .map(|l| l["header"]["stamp_ns"].as_u64().expect("stamp"))
        .collect();
    assert!(stamps.windows(2).all(|w| w[1] > w[0]), "{stamps:?}");
    let out = topic(
        runs,
        &[
            "echo",
            "target/truth",
            "--count",
            "2",
            "--field",
            "header.stamp_ns",
        ],
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    let fields: Vec<u64> = text(&out.stdout)
        .lines()
        .map(|l| l.parse().expect("a stamp"))
        .collect();
    assert_eq!(fields.len(), 2);

    // An unknown key: a clear error naming the keys there are.
    let out = topic(runs, &["echo", "plant/nothing", "--count", "1"]);
    assert_eq!(out.status.code(), Some(2));
    let err = text(&out.stderr);
    assert!(
        err.contains("no node of `tracking` publishes or reads `plant/nothing`")
            && err.contains("plant/state"),
        "{err}"
    );

    // info: the schema, the one publisher and the nodes that read it.
    let out = topic(runs, &["info", "plant/state"]);
    let info = text(&out.stdout);
    assert!(out.status.success(), "{info}");
    assert!(info.contains("schema: beamflow/JointState/v1"), "{info}");
    assert!(info.contains("publishers: 1 (plant)"), "{info}");
    for reader in ["pid", "tracker", "evaluator"] {
        assert!(
            info.lines()
                .any(|l| l.starts_with("subscribers:") && l.contains(reader)),
            "{info}"
        );
    }

    // list: every key with its schema and rate.
    let out = topic(runs, &["list", "--window", "1"]);
    let list = text(&out.stdout);
    assert!(out.status.success(), "{list}");
    let state = list
        .lines()
        .find(|l| l.starts_with("plant/state "))
        .unwrap_or_else(|| panic!("{list}"));
    assert!(state.contains("beamflow/JointState/v1"), "{state}");
    let rate: f64 = state
        .split_whitespace()
        .nth(2)
        .and_then(|r| r.parse().ok())
        .expect("Hz");
    assert!(rate > 900.0 && rate < 1100.0, "{state}");
    assert!(
        list.lines().any(|l| l.starts_with("tracker/setpoint ")),
        "{list}"
    );

    // The run ends: it leaves the registry, and the tool says nothing is running.
    run.signal(libc::SIGINT);
    assert_eq!(
        run.wait(Duration::from_secs(60)),
        Some(0),
        "{}",
        run.stderr()
    );
    let out = topic(runs, &["list"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out.stderr).contains("no dataflow is running"),
        "{}",
        text(&out.stderr)
    );

    // The live recording ended with the run, on its own, and holds the state it was given.
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    let status = loop {
        if let Some(st) = recorder.try_wait().expect("wait") {
            break st;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "beamflow record outlived the run"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    let mut said = String::new();
    if let Some(mut out) = recorder.stdout.take() {
        use std::io::Read;
        out.read_to_string(&mut said).expect("stdout");
    }
    assert!(status.success(), "{status:?}: {said}");
    assert!(
        said.contains("mcap-recorder: ") && said.contains("messages on 1 keys"),
        "{said}"
    );
    let read: serde_json::Value =
        serde_json::from_slice(&python_tool("mcap_read.py", &[live.as_os_str()])).expect("json");
    let topics = read["topics"].as_object().expect("topics");
    assert_eq!(topics.keys().collect::<Vec<_>>(), ["plant/state"], "{read}");
    let n = topics["plant/state"]["count"].as_u64().expect("count");
    // Joined about 3 s into the run, and recorded through the 5 s of the checks above.
    assert!(n > 3000, "{n} states recorded");
    assert_eq!(topics["plant/state"]["undecodable"], 0);
    assert_eq!(read["metadata"]["beamflow"]["time"], "realtime");
}
