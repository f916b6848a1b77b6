//! End to end: `beamflow replay` — a lockstep tracking run recorded, then rerun with its
//! target replaced by a player of the recorded target, as real processes over real Zenoh
//! scopes; both recordings read with the Python `mcap` package and compared byte for byte.
//! And a mapping run, replayed with its base, lidar and explorer replaced, into a new mapper.

mod common;

use std::time::Duration;

use common::*;

fn read(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_slice(&python_tool("mcap_read.py", &[path.as_os_str()])).expect("json")
}

/// Runs the shipped dataflow `name` in `s` for `for_`, recorded to `a.mcap`; returns the
/// paths of that recording and of the replay's (`b.mcap`).
fn record(s: &Scratch, name: &str, for_: &str) -> (std::path::PathBuf, std::path::PathBuf) {
    let flow = s.write("flow.yaml", &shipped_dataflow_in(s, name));
    let (a, b) = (s.path("a.mcap"), s.path("b.mcap"));
    let mut run = Running::start(
        &flow,
        &[
            "--for",
            for_,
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
    // The recording holds every sample its publishers say they sent: a replay compared with it
    // is compared with the whole run.
    let said = run.stdout();
    assert!(
        said.contains("every key with a known publisher: recorded = published"),
        "{said}"
    );
    (a, b)
}

#[test]
fn a_recorded_target_replayed_into_the_tracking_loop_gives_the_same_setpoints_bit_for_bit() {
    let s = Scratch::new();
    let (a, b) = record(&s, "tracking.yaml", "2s");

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

/// A mapping run recorded, then its base, lidar and explorer replaced by players of their
/// recorded outputs: a new mapper fed the recorded scans and odometry makes the same map, byte
/// for byte, and the same trajectory. No clock is left in the replay; it ends when the last
/// player has sent its last sample.
#[test]
fn recorded_scans_and_odometry_replayed_into_a_new_mapper_give_the_identical_map() {
    let s = Scratch::new();
    let (a, b) = record(&s, "mapping.yaml", "20s");
    // The replay writes where the recorded run did: the first run's files, put aside.
    let files = ["map.pgm", "map.yaml", "estimate.tum", "mapper-summary.json"];
    let recorded: Vec<Vec<u8>> = files
        .iter()
        .map(|f| {
            let bytes = std::fs::read(s.path(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
            std::fs::remove_file(s.path(f)).expect("rm");
            bytes
        })
        .collect();

    let out = std::process::Command::new(beamflow())
        .arg("replay")
        .arg(&a)
        .args([
            "--replace",
            "base,lidar,explorer",
            "--speed",
            "4",
            "--timeout",
            "300s",
            "--record",
        ])
        .arg(&b)
        .output()
        .expect("beamflow replay");
    let said = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{said}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(said.contains("at 4× the recorded pace"), "{said}");
    // Each player says it is done; the run ends after the last.
    for id in ["base", "lidar", "explorer"] {
        assert!(
            said.contains(&format!("node `{id}` is done: played")),
            "{id}: {said}"
        );
    }
    for (f, was) in files.iter().zip(&recorded) {
        let now = std::fs::read(s.path(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        if *f == "mapper-summary.json" {
            let (was, now): (serde_json::Value, serde_json::Value) = (
                serde_json::from_slice(was).expect("json"),
                serde_json::from_slice(&now).expect("json"),
            );
            let scans = was["counts"]["scans"].as_u64().expect("scans");
            assert!(scans >= 90, "20 s at 5 Hz: {was}");
            assert_eq!(was["counts"], now["counts"], "{was}\n{now}");
            assert_eq!(now["scans_without_odometry"], 0, "{now}");
            assert_eq!(was["scans_without_odometry"], 0, "{was}");
        } else {
            assert!(was == &now, "{f} differs in the replay");
        }
    }
    // On the wire too: the new mapper's poses and maps are the recorded ones, byte for byte.
    let (ra, rb) = (read(&a), read(&b));
    for key in ["lidar/scan", "base/odom", "mapper/pose", "mapper/map"] {
        let (ta, tb) = (&ra["topics"][key], &rb["topics"][key]);
        assert!(ta["count"].as_u64().is_some_and(|n| n > 0), "{key}: {ta}");
        assert_eq!(ta["count"], tb["count"], "{key}");
        assert_eq!(ta["sha256"], tb["sha256"], "{key} differs in the replay");
    }
}
