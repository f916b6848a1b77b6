//! End to end: `beamflow replay` — a lockstep tracking run recorded, then rerun with its
//! target replaced by a player of the recorded target, as real processes over real Zenoh
//! scopes; both recordings read with the Python `mcap` package and compared byte for byte.

mod common;

use std::time::Duration;

use common::*;

fn read(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_slice(&python_tool("mcap_read.py", &[path.as_os_str()])).expect("json")
}

#[test]
fn a_recorded_target_replayed_into_the_tracking_loop_gives_the_same_setpoints_bit_for_bit() {
    let s = Scratch::new();
    let flow = s.write("flow.yaml", &shipped_dataflow_in(&s, "tracking.yaml"));
    let (a, b) = (s.path("a.mcap"), s.path("b.mcap"));
    let mut run = Running::start(
        &flow,
        &[
            "--for",
            "2s",
            "--timeout",
            "300s",
            "--record",
            a.to_str().expect("utf-8"),
        ],
    );
    assert_eq!(
        run.wait(Duration::from_secs(300)),
        Some(0),
        "{}",
        run.stderr()
    );

    let out = std::process::Command::new(beamflow())
        .arg("replay")
        .arg(&a)
        .args(["--replace", "target", "--timeout", "300s", "--record"])
        .arg(&b)
        .output()
        .expect("beamflow replay");
    let said = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{said}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(said.contains("target played from the recording"), "{said}");
    assert!(said.contains("mcap-player: playing"), "{said}");

    let (ra, rb) = (read(&a), read(&b));
    let (ta, tb) = (&ra["topics"], &rb["topics"]);
    // The player sent the recorded target byte for byte ...
    for key in ["target/truth", "target/observed"] {
        assert_eq!(ta[key]["count"], tb[key]["count"], "{key}");
        assert_eq!(ta[key]["sha256"], tb[key]["sha256"], "{key}");
    }
    // ... and the loop answered it as it did: the tracker's setpoints, the PID's efforts and
    // the plant's states are the same bytes, all 2001 of each.
    for key in [
        "tracker/setpoint",
        "tracker/status",
        "pid/effort",
        "plant/state",
    ] {
        assert_eq!(ta[key]["count"], 2001, "{key}: {}", ta[key]);
        assert_eq!(tb[key]["count"], 2001, "{key}: {}", tb[key]);
        assert_eq!(
            ta[key]["sha256"], tb[key]["sha256"],
            "{key} differs in the replay"
        );
    }
    // The replay ran as long as the recorded run, and says what produced it.
    assert_eq!(rb["metadata"]["beamflow"]["time"], "lockstep");
    assert_eq!(rb["metadata"]["beamflow"]["run_until_ns"], "2000000000");

    // A node that is not in the recording: a clear error, nothing run.
    let out = std::process::Command::new(beamflow())
        .arg("replay")
        .arg(&a)
        .args(["--replace", "nobody"])
        .output()
        .expect("beamflow replay");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no node `nobody`") && err.contains("target"),
        "{err}"
    );
}
