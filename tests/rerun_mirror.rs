//! End to end: the default dataflow (both systems) with its `rerun-mirror` saving a `.rrd` in
//! parts, and the mapping dataflow with a mirror added by `--rerun save:…`; read back with the
//! `rerun` CLI of `rerun-sdk==0.36.3` and its Python SDK (`./scripts/test` installs it in its
//! venv and sets `BEAMFLOW_RERUN` and `BEAMFLOW_PYTHON`). A schema the mirror does not know,
//! published by the test itself, must show up too.

mod common;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use beamflow_messages::{JointState, decode};
use common::*;

fn rerun_cli() -> String {
    let rerun = std::env::var("BEAMFLOW_RERUN").unwrap_or_else(|_| "rerun".to_owned());
    let ok = Command::new(&rerun)
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        ok,
        "`{rerun}` is not a rerun CLI: run the tests with ./scripts/test, which installs \
         rerun-sdk==0.36.3 (tests/python-requirements.txt) in a venv, or set BEAMFLOW_RERUN"
    );
    rerun
}

/// `rerun rrd verify` accepts `rrd`.
fn rrd_verify(rerun: &str, rrd: &Path) {
    let verify = Command::new(rerun)
        .args(["rrd", "verify"])
        .arg(rrd)
        .output()
        .expect("rerun rrd verify");
    assert!(
        verify.status.success(),
        "rerun rrd verify {}: {}",
        rrd.display(),
        String::from_utf8_lossy(&verify.stderr)
    );
}

/// Rows per entity path, from `rerun rrd print` (one line per chunk).
fn rows_per_entity(rerun: &str, rrd: &Path) -> BTreeMap<String, u64> {
    let out = Command::new(rerun)
        .args(["rrd", "print"])
        .arg(rrd)
        .output()
        .expect("rerun rrd print");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut rows = BTreeMap::new();
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        // Chunk(chunk_…) with 5 rows (968 B) - /a/b - data columns: [Scalars:scalars]
        let Some(rest) = line.strip_prefix("Chunk(") else {
            continue;
        };
        let n: u64 = rest
            .split(" with ")
            .nth(1)
            .and_then(|r| r.split(' ').next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("rows in `{line}`"));
        let entity = rest
            .split(" - ")
            .nth(1)
            .unwrap_or_else(|| panic!("entity in `{line}`"))
            .to_owned();
        *rows.entry(entity).or_insert(0) += n;
    }
    rows
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_mirror_records_every_stream_and_the_rrd_reads_back() {
    let rerun = rerun_cli();
    let s = Scratch::new();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    // The default dataflow (both systems and its mirror), its outputs in the scratch folder; the
    // mirror draws at 30 Hz and starts a new part of the recording every 1.2 s of wall time.
    let text =
        default_dataflow_in(&s).replace("draw_hz: 20", "draw_hz: 30\n      part_minutes: 0.02");
    assert!(text.contains("part_minutes: 0.02"), "the mirror's params");
    let rrd = s.path("beamflow.rrd");
    let summary_path = s.path("mirror-summary.json");
    let file = s.write("flow.yaml", &text);
    // Open: the test plays a stranger that publishes a schema the mirror does not know, which
    // a closed scope (the default) would refuse (tests/security.rs).
    let mut run = Running::start(&file, &["--for", "5s", "--timeout", "300s", "--open-scope"]);
    let session = join_scope(&run.endpoint()).await;
    // The plant's last state, as a subscriber of its own sees it.
    let last_state: std::sync::Arc<std::sync::Mutex<Option<JointState>>> = Default::default();
    let sink = last_state.clone();
    let _states = session
        .declare_subscriber("demo/plant/state")
        .callback(move |sample| {
            let encoding = sample.encoding().to_string();
            if let Ok(s) = decode::<JointState>(&encoding, &sample.payload().to_bytes()) {
                *sink.lock().expect("last state") = Some(s);
            }
        })
        .await
        .expect("sub");
    // Once the mirror publishes its stats it is subscribed: publish a schema it does not know.
    let mirror_stats = session
        .declare_subscriber("demo/@beamflow/rerun/stats")
        .await
        .expect("sub");
    tokio::time::timeout(Duration::from_secs(60), mirror_stats.recv_async())
        .await
        .expect("mirror stats")
        .expect("sample");
    for _ in 0..7 {
        session
            .put("demo/acme/thing", b"\xa1\x61x\x01".to_vec())
            .encoding("application/cbor;acme/Thing/v1")
            .await
            .expect("put");
    }
    let code = tokio::task::spawn_blocking(move || {
        let code = run.wait(Duration::from_secs(300));
        (code, run.stdout(), run.stderr())
    })
    .await
    .expect("join");
    assert_eq!(code.0, Some(0), "{}", code.2);
    let stdout = code.1;
    assert!(stdout.contains("rerun-mirror: saved in "), "{stdout}");

    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary_path).expect("summary"))
            .expect("json");
    let keys = &summary["keys"];
    let count = |key: &str, what: &str| keys[key][what].as_u64().unwrap_or(0);
    // A new part every 1.2 s of wall time: the recording is in several files, each closed with
    // its footer, which together hold every row once.
    let mut files = vec![rrd.clone()];
    while s
        .path(&format!("beamflow.part{}.rrd", files.len() + 1))
        .exists()
    {
        files.push(s.path(&format!("beamflow.part{}.rrd", files.len() + 1)));
    }
    assert!(files.len() >= 2, "parts: {files:?}\n{stdout}");
    let names: Vec<String> = files.iter().map(|f| f.display().to_string()).collect();
    assert!(
        stdout.contains(&format!("view it with `rerun {}`", names.join(" "))),
        "{stdout}"
    );
    let mut rows: BTreeMap<String, u64> = BTreeMap::new();
    for f in &files {
        for (entity, n) in rows_per_entity(&rerun, f) {
            *rows.entry(entity).or_default() += n;
        }
    }
    println!(
        "mirror: {} parts, {} entity paths; counts {keys}",
        files.len(),
        rows.len()
    );

    // The layout: the arm in 3-D, the beam, per-joint series, targets with trails, tracking
    // series and its log, the nodes' stats, and the unknown schema.
    for entity in [
        "/plant/state/arm/links",
        "/plant/state/arm/joints",
        "/plant/state/arm/tool",
        "/plant/state/arm/beam",
        "/plant/state/arm/beam_path",
        "/plant/state/arm/tool_path",
        "/plant/state/position/theta1",
        "/plant/state/torque/theta7",
        "/tracker/setpoint/velocity/theta2",
        "/pid/effort/effort/theta4",
        "/target/truth/point",
        "/target/observed/trail",
        "/tracker/status/error_mm",
        "/tracker/status/error_to_truth_mm",
        "/tracker/status/log",
        "/stats/plant/state/published",
        "/acme/thing",
        "/mapper/map/image",
        "/world/walls",
        "/base/truth/pose",
        "/base/truth/trail",
        "/base/odom/trail",
        "/mapper/pose/trail",
        "/lidar/scan/points",
        "/explorer/cmd_vel/linear",
    ] {
        assert!(
            rows.contains_key(entity),
            "{entity} missing from {:?}",
            rows.keys()
        );
    }
    // Rows per stream: each drawn sample is one row of each of its entities.
    assert_eq!(
        rows["/plant/state/arm/links"],
        count("demo/plant/state", "drawn")
    );
    assert_eq!(
        rows["/plant/state/position/theta1"],
        count("demo/plant/state", "drawn")
    );
    assert_eq!(
        rows["/target/observed/point"],
        count("demo/target/observed", "received")
    );
    assert_eq!(rows["/acme/thing"], 7);
    // The map image is the mapper's last grid: its size and its known cells.
    let mapper: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(s.path("mapping/mapper-summary.json")).expect("mapper"),
    )
    .expect("json");
    let last_map = &summary["last_map"];
    for k in ["width", "height", "known_cells"] {
        assert_eq!(last_map[k], mapper[k], "{k}: {last_map} vs {mapper}");
    }
    assert_eq!(
        rows["/mapper/map/image"],
        count("demo/mapper/map", "received")
    );
    assert_eq!(count("demo/acme/thing", "received"), 7);
    // Decimation: 1 kHz state drawn at 30 Hz of simulated time over 5 s (a state at least
    // 33.3 ms after the last drawn: every 34 ms, 148 of them), and the last state.
    let drawn = count("demo/plant/state", "drawn");
    let received = count("demo/plant/state", "received");
    assert!((147..=150).contains(&drawn), "drawn {drawn}");
    assert!(received >= 4_900, "received {received}");
    // The publishers' own counts (the launcher's table): the mirror saw each sample once.
    let published = |line_key: &str| -> u64 {
        stdout
            .lines()
            .find_map(|l| {
                l.split(';')
                    .find(|p| p.contains(line_key))
                    .and_then(|p| p.split_whitespace().nth(2))
                    .and_then(|n| n.parse().ok())
            })
            .unwrap_or_else(|| panic!("`{line_key}` in {stdout}"))
    };
    let observed = published("observed →");
    assert!(
        count("demo/target/observed", "received") <= observed
            && count("demo/target/observed", "received") + 3 >= observed,
        "observed: {} received of {observed} published",
        count("demo/target/observed", "received")
    );

    // Decimation keeps the end: the last joint positions in the recording are the plant's
    // last published state, at its stamp.
    let last = last_state
        .lock()
        .expect("last state")
        .clone()
        .expect("a state");
    let logged = last_logged(&names.join(","), "/plant/state/position/");
    // The joints in the model's order (the report's arm has no theta3: θ1 θ2 θ4 … θ7).
    let model =
        beamflow_robots::arm::load_model(&root.join("models/lbr-iiwa-report.yaml")).expect("model");
    assert_eq!(model.joints.len(), last.position.len());
    for (i, (q, joint)) in last.position.iter().zip(&model.joints).enumerate() {
        let e = &logged[&format!("/plant/state/position/{}", joint.name)];
        assert_eq!(
            e["sim_time_ns"].as_u64(),
            Some(last.header.stamp_ns),
            "{}: {e}",
            joint.name
        );
        let v = e["value"].as_f64().expect("value");
        assert!(
            (v - q).abs() <= 1e-12,
            "{} (joint {i}): logged {v}, published {q}",
            joint.name
        );
    }
    println!(
        "last state at {} s: logged = published for {} joints",
        last.header.stamp_s(),
        last.position.len()
    );

    for f in &files {
        rrd_verify(&rerun, f);
    }
}

/// The last value on `sim_time` of each scalar entity under `prefix`, read back with the Rerun
/// SDK (`tests/py/rrd_last.py`).
fn last_logged(files: &str, prefix: &str) -> serde_json::Value {
    serde_json::from_slice(&python_tool(
        "rrd_last.py",
        &[files.as_ref(), prefix.as_ref()],
    ))
    .expect("json")
}

#[test]
fn the_mapping_streams_are_drawn_and_the_map_image_is_the_grid() {
    let rerun = rerun_cli();
    let s = Scratch::new();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("dataflows/mapping.yaml")).expect("yaml");
    let text = text
        .replace("../worlds/", &format!("{}/worlds/", root.display()))
        .replace("../out/mapping/", &format!("{}/", s.path("").display()));
    let file = s.write("mapping.yaml", &text);
    let rrd = s.path("map.rrd");
    // No mirror in the file: --rerun adds one, configured from the dataflow (world, odometry
    // origin), and the run ends by saying how to open the recording.
    let mut run = Running::start(
        &file,
        &[
            "--for",
            "40s",
            "--timeout",
            "300s",
            "--rerun",
            &format!("save:{}", rrd.display()),
        ],
    );
    assert_eq!(
        run.wait(Duration::from_secs(300)),
        Some(0),
        "{}",
        run.stderr()
    );
    let out = run.stdout();
    assert!(
        out.contains(&format!("view it with `rerun {}`", rrd.display())),
        "{out}"
    );
    rrd_verify(&rerun, &rrd);
    let rows = rows_per_entity(&rerun, &rrd);
    for path in [
        "/mapper/map/image",
        "/world/walls",
        "/base/truth/trail",
        "/base/truth/pose",
        "/base/odom/trail",
        "/mapper/pose/trail",
        "/lidar/scan/points",
        "/lidar/scan/returns",
        "/explorer/cmd_vel/linear",
        "/stats/mapper/map/published",
    ] {
        assert!(
            rows.get(path).is_some_and(|&n| n > 0),
            "{path} missing: {rows:?}"
        );
    }
    assert!(
        rows.keys().any(|k| k.starts_with("/container/")),
        "the blueprint is in the file"
    );
    let summary_line = out
        .lines()
        .find_map(|l| l.split("rerun-mirror summary: ").nth(1))
        .expect("mirror summary");
    let mirror: serde_json::Value = serde_json::from_str(summary_line).expect("json");
    let mapper: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(s.path("mapper-summary.json")).expect("mapper"),
    )
    .expect("json");
    let keys = &mirror["keys"];
    let count = |k: &str, f: &str| {
        keys[k][f]
            .as_u64()
            .unwrap_or_else(|| panic!("{k} {f} in {keys}"))
    };
    // Maps and scans are below the draw rate: every one received is drawn, one row each.
    assert_eq!(
        rows["/mapper/map/image"],
        count("mapping/mapper/map", "received")
    );
    assert_eq!(
        rows["/lidar/scan/returns"],
        count("mapping/lidar/scan", "received")
    );
    let published = mapper["maps_published"].as_u64().expect("maps");
    assert!(
        count("mapping/mapper/map", "received") + 2 >= published,
        "{published} maps published, {} received",
        count("mapping/mapper/map", "received")
    );
    // The last image is the last grid: its size and its known cells.
    let last = &mirror["last_map"];
    assert_eq!(
        last["width"].as_u64(),
        mapper["width"].as_u64(),
        "{last} vs {mapper}"
    );
    assert_eq!(last["height"].as_u64(), mapper["height"].as_u64());
    assert_eq!(last["known_cells"].as_u64(), mapper["known_cells"].as_u64());
    // ... and its values: the last image read back from the recording, pixel by pixel, against
    // the map the mapper saved at the end (map_saver's trinary PGM).
    let pgm = s.path("last-image.pgm");
    python_tool(
        "rrd_image.py",
        &[
            rrd.as_os_str(),
            "/mapper/map/image".as_ref(),
            pgm.as_os_str(),
        ],
    );
    let (w, h, _, pixels) =
        beamflow_robots::mapfile::parse_pgm(&std::fs::read(&pgm).expect("pgm")).expect("pgm");
    let saved = beamflow_robots::mapfile::load_map(&s.path("map.yaml")).expect("saved map");
    // The image is the grid cropped to its known cells with a margin (the mirror's summary says
    // where): every known cell of the saved map lies inside it, the rest of the grid unknown.
    let crop = &last["image"];
    let at = |k: &str| crop[k].as_u64().unwrap_or_else(|| panic!("{k}: {last}")) as usize;
    let (c0, r0) = (at("col"), at("row"));
    assert_eq!((w, h), (at("width"), at("height")), "{last}");
    assert!(w < saved.width || h < saved.height, "cropped: {last}");
    for row in 0..saved.height {
        for col in 0..saved.width {
            let inside = (c0..c0 + w).contains(&col) && (r0..r0 + h).contains(&row);
            if !inside {
                assert_eq!(
                    beamflow_robots::mapfile::trinary(saved.at(col, row)),
                    -1,
                    "a known cell ({col}, {row}) outside the image {last}"
                );
            }
        }
    }
    // The image's greys are 254 − 2.54·v (unknown 205); map_saver's classes are occupied at
    // v ≥ 65 (grey ≤ 89), free at v ≤ 19 (grey ≥ 206), unknown otherwise.
    let class = |grey: u16| -> i8 {
        match grey {
            205 => -1,
            g if g >= 206 => 0,
            g if g <= 89 => 100,
            _ => -1,
        }
    };
    let mut differ = 0;
    for row in 0..h {
        for col in 0..w {
            // Image rows go north to south; grid rows south to north.
            let image = class(pixels[row * w + col]);
            let grid = saved.at(c0 + col, r0 + h - 1 - row);
            if image != beamflow_robots::mapfile::trinary(grid) {
                differ += 1;
            }
        }
    }
    println!("last map image {w}×{h}: {differ} cells differ from the saved map");
    assert_eq!(
        differ, 0,
        "cells of the last image that differ from the saved map"
    );
    // The 50 Hz truth and odometry are drawn at most draw_hz (50) per simulated second: all of
    // them, but for the base's re-offers of tick 0 while it waits for the first answer (same
    // stamp, drawn once; one per 100 ms).
    for k in ["mapping/base/truth", "mapping/base/odom"] {
        let (drawn, received) = (count(k, "drawn"), count(k, "received"));
        assert!(
            drawn <= received && received - drawn <= 20,
            "{k}: {drawn} of {received}"
        );
    }
}
