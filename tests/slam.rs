//! SLAM that closes its loops, end to end (`dataflows/slam-carmen.yaml`): the real ACES log
//! replayed with drifting odometry through real processes, mapped by the grid-mapper with
//! `loop_closure: true`, and scored from its files by `evo` (the field's tool, in the test
//! venv) as well as by our own `beamflow_slam::traj`, which must agree with it.

mod common;

use std::time::Duration;

use beamflow_robots::base::parse_tum;
use beamflow_slam::traj::trajectory_error;
use common::*;

#[test]
fn aces_with_drifting_odometry_closes_its_loops_and_evo_scores_it() {
    let s = Scratch::new();
    let file = s.write("slam.yaml", &shipped_dataflow_in(&s, "slam-carmen.yaml"));
    // With the Rerun mirror saving its recording: the pose graph is drawn there.
    let rrd = s.path("slam.rrd");
    let rerun = format!("save:{}", rrd.display());
    let stdout = Running::to_end(
        &file,
        &["--timeout", "300s", "--rerun", &rerun],
        Duration::from_secs(300),
    )
    .stdout();
    assert!(
        stdout.contains("replayed 440 of 440 scans (0 unanswered)"),
        "{stdout}"
    );
    let json = |f: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(s.path(f)).expect(f)).expect("json")
    };
    let mapper = json("mapper-summary.json");
    let slam = &mapper["slam"];
    assert_eq!(slam["scans"], 440, "{mapper}");
    assert_eq!(slam["nodes"], 440, "{mapper}");
    let closures = slam["closures"].as_u64().expect("closures");
    assert!(closures >= 10, "{mapper}");
    assert_eq!(
        mapper["closures"].as_array().map(|a| a.len() as u64),
        Some(closures),
        "{mapper}"
    );
    assert_eq!(json("replay-summary.json")["odometry_noise"]["seed"], 3);
    // evo's scores, from the files.
    let (reference, estimate) = (s.path("reference.tum"), s.path("estimate.tum"));
    let evo: serde_json::Value = serde_json::from_slice(&python_tool(
        "evo_scores.py",
        &[reference.as_os_str(), estimate.as_os_str()],
    ))
    .expect("evo json");
    println!("evo: {evo}; closures {closures}");
    assert_eq!(evo["poses"], 440, "{evo}");
    let ate = evo["ate_rmse_m"].as_f64().expect("ate");
    let rpe = evo["rpe_rmse_m"].as_f64().expect("rpe");
    // The bars: 0.10 m ATE and 0.035 m RPE over 1 m. Measured 0.087 m and 0.030 m (the
    // front end alone: 2.1 m ATE; the drifting odometry: 17.7 m). The replay waits for the
    // mapper's answer to each scan, so the run is the same on every machine.
    assert!(ate <= 0.10, "{evo}");
    assert!(rpe <= 0.035, "{evo}");
    // Our own scores agree with evo's to a millimetre.
    let read = |p: &std::path::Path| -> Vec<_> {
        parse_tum(&std::fs::read_to_string(p).expect("tum"))
            .expect("tum")
            .into_iter()
            .map(|(_, pose)| pose)
            .collect()
    };
    let ours = trajectory_error(&read(&estimate), &read(&reference), 1.0);
    assert!(
        (ours.ate_rms_m - ate).abs() < 1e-3,
        "{ours:?} against {evo}"
    );
    assert!(
        (ours.rpe_rms_m - rpe).abs() < 1e-3,
        "{ours:?} against {evo}"
    );
    assert!(s.path("map.pgm").exists() && s.path("map.yaml").exists());

    // The recording holds the final graph: as many closures drawn, kept and switched off, as
    // the summary lists (read back with the Rerun SDK, `tests/py/rrd_last.py`).
    let off = mapper["closures"]
        .as_array()
        .expect("closures")
        .iter()
        .filter(|c| c["outlier"] == true)
        .count() as f64;
    let drawn: serde_json::Value = serde_json::from_slice(&python_tool(
        "rrd_last.py",
        &[rrd.as_os_str(), "/mapper/graph/count/".as_ref()],
    ))
    .expect("rrd json");
    println!("drawn: {drawn}");
    let last = |e: &str| {
        drawn[e]["value"]
            .as_f64()
            .unwrap_or_else(|| panic!("{e}: {drawn}"))
    };
    assert_eq!(last("/mapper/graph/count/closures"), closures as f64 - off);
    assert_eq!(last("/mapper/graph/count/closures_off"), off);
    assert!(
        drawn["/mapper/graph/count/closures"]["rows"].as_u64() >= Some(5),
        "a graph after each optimisation: {drawn}"
    );
}
