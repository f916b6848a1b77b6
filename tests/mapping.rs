//! End to end: the mapping dataflow (base-plant, lidar-sim, grid-mapper, explorer as separate
//! processes over Zenoh, the base's clock in lockstep) explores the house unattended; the saved
//! map and the TUM trajectories are scored against the true world. And the ACES building's real
//! laser log through carmen-replay and the mapper.

mod common;

use std::path::Path;
use std::time::Duration;

use beamflow_robots::base::{Pose2, parse_tum, wrap};
use beamflow_robots::lidar::Lds01;
use beamflow_robots::mapfile::load_map;
use beamflow_robots::world::World;
use beamflow_slam::eval::{score, truth_occupied, visibility, wall_thickness};
use common::*;

/// The house runs, one at a time. The explorer drives on the mapper's latest map and pose,
/// which are not part of the base's lockstep, so a run's result depends on how the machine
/// keeps up: with six mapping runs at once on 2 cores, one drifting-odometry run in a full
/// suite scored occupied F1 0.85 (0.98 alone). See the determinism tests.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The shipped mapping dataflow with its outputs in `s`, `edit` applied; runs it to the end.
fn run_mapping(s: &Scratch, edit: impl Fn(String) -> String) -> serde_json::Value {
    run_mapping_with(s, &[], edit)
}

/// [`run_mapping`] with `extra` arguments to `beamflow run`.
fn run_mapping_with(
    s: &Scratch,
    extra: &[&str],
    edit: impl Fn(String) -> String,
) -> serde_json::Value {
    run_mapping_file(s, "mapping", extra, edit)
}

/// [`run_mapping_with`] on the shipped `dataflows/<name>.yaml`, whose outputs go to
/// `../out/<name>/`.
fn run_mapping_file(
    s: &Scratch,
    name: &str,
    extra: &[&str],
    edit: impl Fn(String) -> String,
) -> serde_json::Value {
    let text = std::fs::read_to_string(root().join(format!("dataflows/{name}.yaml")))
        .expect("mapping dataflow");
    let text = text
        .replace("../worlds/", &format!("{}/worlds/", root().display()))
        .replace(
            &format!("../out/{name}/"),
            &format!("{}/", s.path("").display()),
        );
    let file = s.write("mapping.yaml", &edit(text));
    let mut args = vec!["--timeout", "600s"];
    args.extend_from_slice(extra);
    let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = Running::to_end(&file, &args, Duration::from_secs(600)).stdout();
    if extra.contains(&"--one-process") {
        assert_eq!(out.matches("beamflow: started node").count(), 1, "{out}");
    }
    assert!(
        out.contains("map complete after"),
        "the explorer finished: {out}"
    );
    let read = |n: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(s.path(n)).expect(n)).expect("json")
    };
    serde_json::json!({
        "base": read("base-summary.json"),
        "mapper": read("mapper-summary.json"),
        "explorer": read("explorer-summary.json"),
    })
}

fn tum(s: &Scratch, name: &str) -> Vec<(f64, Pose2)> {
    parse_tum(&std::fs::read_to_string(s.path(name)).expect(name)).expect("tum")
}

/// RMS position and heading error of `est` against `truth`, paired by timestamp.
fn pose_rms(truth: &[(f64, Pose2)], est: &[(f64, Pose2)]) -> (f64, f64, usize) {
    let key = |t: f64| (t * 1000.0).round() as i64;
    let by_t: std::collections::HashMap<i64, Pose2> =
        truth.iter().map(|(t, p)| (key(*t), *p)).collect();
    let (mut e2, mut a2, mut n) = (0.0, 0.0, 0usize);
    for (t, e) in est {
        if let Some(p) = by_t.get(&key(*t)) {
            e2 += (p.x - e.x).powi(2) + (p.y - e.y).powi(2);
            a2 += wrap(p.theta - e.theta).powi(2);
            n += 1;
        }
    }
    (
        (e2 / n as f64).sqrt(),
        (a2 / n as f64).sqrt().to_degrees(),
        n,
    )
}

fn check_house_run(s: &Scratch, sums: &serde_json::Value, label: &str) {
    check_house_run_of(s, sums, label, 300)
}

/// [`check_house_run`] with at least `min_poses` of the estimate paired with the truth (a
/// loop-closing mapper's trajectory holds its graph's nodes only).
fn check_house_run_of(s: &Scratch, sums: &serde_json::Value, label: &str, min_poses: usize) {
    let world = World::load(&root().join("worlds/house.yaml")).expect("house");
    let map = load_map(&s.path("map.yaml")).expect("saved map");
    let truth = tum(s, "truth.tum");
    let est = tum(s, "estimate.tum");
    let poses: Vec<Pose2> = truth.iter().step_by(2).map(|(_, p)| *p).collect();
    let seen = visibility(&world, &Lds01::default(), &poses, &map);
    let sc = score(&map, &truth_occupied(&world, &map), &seen);
    let (pos, yaw, n) = pose_rms(&truth, &est);
    let sim = sums["explorer"]["sim_time_s"].as_f64().expect("t");
    println!(
        "{label}: explored in {sim:.1} s simulated, explorer {}, contacts {}, odometry end error {:.3} m, pose RMS {:.4} m / {:.3}° over {n} poses, {sc:?}",
        sums["explorer"]["counts"],
        sums["base"]["contacts"],
        sums["base"]["odom_error_m"].as_f64().unwrap_or(f64::NAN),
        pos,
        yaw
    );
    assert_eq!(sums["explorer"]["done"], true);
    assert!(
        sim <= 300.0,
        "explored within 300 s of simulated time: {sim}"
    );
    assert_eq!(sums["base"]["contacts"], 0, "no collision");
    assert!(n > min_poses, "poses compared: {n}");
    assert!(sc.wall_cells > 1000, "most of the house was seen: {sc:?}");
    assert!(sc.f1 >= 0.9, "occupied F1 {sc:?}");
    assert!(sc.free_iou >= 0.95, "free IoU {sc:?}");
    assert!(pos <= 0.05 && yaw <= 1.0, "pose RMS {pos} m {yaw}°");
}

#[test]
fn the_explorer_maps_the_house_unattended_and_the_map_matches_the_world() {
    let s = Scratch::new();
    let sums = run_mapping(&s, |t| {
        t.replace(
            "      odom_noise: { sigma: 0.02, left_bias: 0.01, right_bias: -0.01 }\n",
            "",
        )
    });
    assert!(
        sums["base"]["odom_error_m"].as_f64().expect("e") < 1e-6,
        "no drift: {sums}"
    );
    check_house_run(&s, &sums, "house, exact odometry");
}

#[test]
fn in_one_process_the_explorer_maps_the_house_as_well() {
    let s = Scratch::new();
    let sums = run_mapping_with(&s, &["--one-process"], |t| t);
    check_house_run(&s, &sums, "house, drifting odometry, one process");
}

#[test]
fn with_drifting_odometry_the_mapper_keeps_the_pose_and_the_map() {
    let s = Scratch::new();
    let sums = run_mapping(&s, |t| t);
    let drift = sums["base"]["odom_error_m"].as_f64().expect("e");
    assert!(drift >= 0.2, "raw odometry ends ≥ 20 cm off: {drift}");
    // The odometry file really is that far off too.
    let (pos, _, _) = pose_rms(&tum(&s, "truth.tum"), &tum(&s, "odom.tum"));
    assert!(pos > 0.2, "odometry RMS {pos}");
    check_house_run(&s, &sums, "house, drifting odometry");
}

/// Issue 15: the house with wheel slip and `loop_closure: true`. The Burger comes back along
/// the corridor it started in, and the mapper closes its loop there: the closures are in the
/// summary and, drawn, in the Rerun recording; the pose and the map keep the house bar.
#[test]
fn with_loop_closure_the_house_closes_its_loop_and_keeps_the_bar() {
    let s = Scratch::new();
    let rrd = s.path("house.rrd");
    let rerun = format!("save:{}", rrd.display());
    let sums = run_mapping_with(&s, &["--rerun", &rerun], |t| {
        let with = t.replace(
            "    inputs:\n      scan: lidar/scan\n      odom: base/odom\n",
            "      loop_closure: true\n    inputs:\n      scan: lidar/scan\n      odom: base/odom\n",
        );
        assert_ne!(with, t, "the mapper's params were found");
        with
    });
    let mapper = &sums["mapper"];
    let closures = mapper["closures"].as_array().expect("closures");
    let kept = closures.iter().filter(|c| c["outlier"] == false).count();
    let off = closures.len() - kept;
    println!(
        "house, loop closure: {} closures, {kept} kept, {off} switched off; {}",
        closures.len(),
        mapper["slam"]
    );
    assert!(kept >= 1, "a loop closed: {mapper}");
    assert_eq!(mapper["slam"]["closures"], closures.len(), "{mapper}");
    // A closure joins a node to one seen at least `closure_min_travel_m` (10 m) before.
    assert!(
        closures
            .iter()
            .filter(|c| c["outlier"] == false)
            .any(|c| c["to"].as_u64() > c["from"].as_u64().map(|f| f + 50)),
        "{mapper}"
    );
    check_house_run_of(&s, &sums, "house, drifting odometry, loop closure", 150);
    // The last graph drawn holds the summary's closures.
    let drawn: serde_json::Value = serde_json::from_slice(&python_tool(
        "rrd_last.py",
        &[rrd.as_os_str(), "/mapper/graph/count/".as_ref()],
    ))
    .expect("rrd json");
    println!("drawn: {drawn}");
    assert_eq!(
        drawn["/mapper/graph/count/closures"]["value"].as_f64(),
        Some(kept as f64),
        "{drawn}"
    );
    assert_eq!(
        drawn["/mapper/graph/count/closures_off"]["value"].as_f64(),
        Some(off as f64),
        "{drawn}"
    );
}

/// Issue 17: the lidar swapped for the real device's driver (`dataflows/mapping-lds01.yaml`):
/// lds01-driver reads the LDS-01's byte stream from a pseudo-terminal, written by lds01-emulator
/// from lidar-sim's model. The same bar as the simulated lidar's, and nothing lost on the wire.
#[test]
fn the_lds01_driver_on_an_emulated_device_meets_the_mapping_bar() {
    let s = Scratch::new();
    let sums = run_mapping_file(&s, "mapping-lds01", &[], |t| t);
    check_house_run(
        &s,
        &sums,
        "house, drifting odometry, LDS-01 driver on a pseudo-terminal",
    );
    let read = |n: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(s.path(n)).expect(n)).expect("json")
    };
    let (lidar, device) = (read("lidar-summary.json"), read("device-summary.json"));
    println!("driver {lidar}\nemulator {device}");
    assert_eq!(
        device["starts"], 1,
        "the driver started the motor once: {device}"
    );
    let (sent, got, dropped) = (
        device["packets"].as_u64().expect("packets"),
        lidar["decode"]["packets"].as_u64().expect("packets"),
        device["dropped_packets"].as_u64().expect("dropped"),
    );
    // A realtime run on a loaded machine may drop a few packets at the terminal (counted);
    // the driver decodes all the rest, but those in flight at the stop.
    assert!(dropped * 100 <= sent, "dropped {dropped} of {sent}");
    assert!(
        got <= sent && sent - got <= 60,
        "sent {sent}, decoded {got}"
    );
    let (bad, incomplete) = (
        lidar["decode"]["bad_packets"].as_u64().expect("bad"),
        lidar["incomplete_revolutions"]
            .as_u64()
            .expect("incomplete"),
    );
    assert!(
        bad <= dropped && incomplete <= dropped,
        "bad packets and incomplete revolutions only where packets were dropped: {lidar}"
    );
    assert_eq!(lidar["rpm"], 300.0, "{lidar}");
    let revolutions = device["revolutions"].as_u64().expect("revolutions");
    let scans = lidar["scans"].as_u64().expect("scans");
    assert!(
        revolutions - scans <= 1 + dropped / 30,
        "{revolutions} revolutions, {scans} scans"
    );
}

/// The device vanishes (its emulator killed): the driver fails with the port's name and the
/// reason, the launcher restarts it, and it says clearly that the port is not there.
#[test]
fn a_vanished_lds01_is_a_clear_error_and_the_driver_is_restarted() {
    if one_process_suite() {
        return; // a node killed alone needs its own process
    }
    let s = Scratch::new();
    let text = std::fs::read_to_string(root().join("dataflows/mapping-lds01.yaml"))
        .expect("mapping-lds01.yaml")
        .replace("../worlds/", &format!("{}/worlds/", root().display()))
        .replace(
            "../out/mapping-lds01/",
            &format!("{}/", s.path("").display()),
        )
        .replace("      port: ", "      open_wait_s: 1\n      port: ")
        .replace("time: lockstep", "time: realtime");
    let file = s.write("mapping.yaml", &text);
    // Not beside a house run: its explorer drives on the mapper's latest map, outside lockstep,
    // and a loaded machine had it map a worse house (one CI run: occupied F1 0.80).
    let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let mut run = Running::start(&file, &["--timeout", "120s", "--for", "60s"]);
    let pids = run.wait_started(5);
    // Scans flow: the mapper has published a pose (its stats say so on stdout later; here
    // the driver's link to the device is enough, and a second of the device at 5 Hz).
    let link = s.path("lds01.tty");
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while !link.exists() && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_secs(2));
    // SAFETY: kill has no memory-safety preconditions.
    unsafe {
        libc::kill(pids["device"], libc::SIGKILL);
    }
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while !run.stderr().contains("restart 1/3") && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    // The restarted driver waits `open_wait_s` (1 s) for the port, then says it is not there.
    std::thread::sleep(Duration::from_secs(3));
    run.signal(libc::SIGINT);
    run.wait(Duration::from_secs(60));
    let err = run.stderr();
    assert!(
        err.contains("the LDS-01 on") && err.contains("is gone"),
        "the driver says the device is gone:\n{err}"
    );
    assert!(
        err.contains("node `lidar` exited (exit status: 1); restart 1/3"),
        "restarted:\n{err}"
    );
    assert!(
        err.contains("opening the LDS-01 on") && err.contains("lds01.tty"),
        "the restarted driver says the port is not there:\n{err}"
    );
}

#[test]
fn the_aces_log_gives_thin_walls() {
    let s = Scratch::new();
    let stdout = replay_aces(&s, &root().join("data/carmen/aces-corrected.log.gz"));
    assert!(
        stdout.contains("replayed 440 of 440 scans (0 unanswered)"),
        "{stdout}"
    );
    // Every scan of the log reached the mapper once: the first is offered until answered, and
    // the mapper drops an offer it has already processed.
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(s.path("aces-mapper-summary.json")).expect("mapper summary"),
    )
    .expect("json");
    assert_eq!(summary["counts"]["scans"], 440, "{summary}");
    let map = load_map(&s.path("aces-map.yaml")).expect("map");
    let t = wall_thickness(&map);
    let mut sorted = t.clone();
    sorted.sort_unstable();
    let median = sorted[sorted.len() / 2];
    let thin = t.iter().filter(|&&v| v <= 2).count() as f64 / t.len() as f64;
    let free = map.data.iter().filter(|&&v| v == 0).count() as f64 * map.resolution.powi(2);
    println!(
        "ACES: {}×{} cells, {} occupied, wall thickness median {median} cell(s), {:.1} % ≤ 2 cells, {free:.0} m² free",
        map.width,
        map.height,
        t.len(),
        100.0 * thin
    );
    // The measure (eval::wall_thickness): for each occupied cell, the shorter run of occupied
    // cells through it along x or y. Walls drawn one cell thick: median 1, ≥ 90 % within 2.
    assert_eq!(median, 1);
    assert!(thin >= 0.9, "{thin}");
    // The building's corridors and hall: hundreds of m² of free space, thousands of wall cells.
    assert!(
        free > 500.0 && t.len() > 5000,
        "{free} m², {} walls",
        t.len()
    );
}

/// The ACES replay (`dataflows/replay-carmen.yaml`) of `log`, its outputs in `s`; returns the
/// run's standard output.
fn replay_aces(s: &Scratch, log: &Path) -> String {
    let text = std::fs::read_to_string(root().join("dataflows/replay-carmen.yaml")).expect("yaml");
    let text = text
        .replace(
            "      log: ../data/carmen/aces-corrected.log.gz\n",
            &format!(
                "      log: {}\n      summary_path: {}\n",
                log.display(),
                s.path("replay-summary.json").display()
            ),
        )
        .replace("../out/replay/", &format!("{}/", s.path("").display()));
    let file = s.write("replay.yaml", &text);
    Running::to_end(&file, &["--timeout", "300s"], Duration::from_secs(300)).stdout()
}

/// A log whose every scan has one stamp (as a logger writing six significant digits gives many
/// scans): before, the mapper dropped all but the first as out of order while the replay
/// waited 5 s for each. Now the replay spreads them and says so once; the whole log is mapped,
/// into the same map as from the log's own stamps.
#[test]
fn a_log_with_every_stamp_equal_replays_whole_with_one_warning_and_the_same_map() {
    let s = Scratch::new();
    let gz = root().join("data/carmen/aces-corrected.log.gz");
    let out = std::process::Command::new("gzip")
        .arg("-dc")
        .arg(&gz)
        .output()
        .expect("gzip");
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).expect("utf-8");
    let mut flat = String::new();
    for line in text.lines() {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.first() == Some(&"FLASER") && f.len() > 3 {
            flat.push_str(&f[..f.len() - 3].join(" "));
            flat.push_str(" 100.0 pippo 100.0\n");
        } else {
            flat.push_str(line);
            flat.push('\n');
        }
    }
    let flat_log = s.write("flat.log", &flat);
    let (a, b) = (Scratch::new(), Scratch::new());
    let stdout = replay_aces(&a, &flat_log);
    replay_aces(&b, &gz);
    assert!(
        stdout.contains("replayed 440 of 440 scans (0 unanswered)"),
        "{stdout}"
    );
    let read = |s: &Scratch, f: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(s.path(f)).expect(f)).expect("json")
    };
    let replay = read(&a, "replay-summary.json");
    assert_eq!(replay["log"]["stamps_spread"], 439, "{replay}");
    assert_eq!(replay["log"]["flaser"], 440, "{replay}");
    let warnings = replay["log"]["warnings"].as_array().expect("warnings");
    assert_eq!(warnings.len(), 1, "{replay}");
    assert!(
        warnings[0]
            .as_str()
            .is_some_and(|w| w.contains("439 scan(s) stamped like")),
        "{replay}"
    );
    assert_eq!(
        stdout.matches("carmen-replay: warning:").count(),
        1,
        "{stdout}"
    );
    let mapper = read(&a, "aces-mapper-summary.json");
    assert_eq!(mapper["counts"]["scans"], 440, "{mapper}");
    assert_eq!(mapper["scans_out_of_order"], 0, "{mapper}");
    // The map does not depend on the stamps, only on the scans and their odometry.
    let (ma, mb) = (
        load_map(&a.path("aces-map.yaml")).expect("map"),
        load_map(&b.path("aces-map.yaml")).expect("map"),
    );
    assert_eq!((ma.width, ma.height), (mb.width, mb.height));
    let same = ma.data.iter().zip(&mb.data).filter(|(x, y)| x == y).count();
    assert_eq!(
        same,
        ma.data.len(),
        "cells that differ: {}",
        ma.data.len() - same
    );
}

#[test]
fn a_zenoh_query_saves_the_map_and_shutdown_saves_it_again() {
    let s = Scratch::new();
    let text = format!(
        "namespace: savetest\nnodes:\n  - id: base\n    node: base-plant\n    params: {{ world: {w}, time: realtime, speed: 4 }}\n  - id: lidar\n    node: lidar-sim\n    params: {{ world: {w} }}\n    inputs: {{ pose: base/truth }}\n  - id: mapper\n    node: grid-mapper\n    params: {{ initial_pose: [0.7, 3.1, 0.0], update_min_m: 0.0, update_min_rad: 0.0, save_path: {out}/final }}\n    inputs: {{ scan: lidar/scan, odom: base/odom }}\n",
        w = root().join("worlds/house.yaml").display(),
        out = s.path("").display()
    );
    let file = s.write("save.yaml", &text);
    let mut run = Running::start(&file, &["--timeout", "120s"]);
    let rt = tokio::runtime::Runtime::new().expect("rt");
    let (reply, bad) = rt.block_on(async {
        let session = join_with(&run.tools_config()).await;
        let poses = session
            .declare_subscriber("savetest/mapper/pose")
            .await
            .expect("sub");
        for _ in 0..15 {
            tokio::time::timeout(Duration::from_secs(30), poses.recv_async())
                .await
                .expect("mapper poses")
                .expect("pose");
        }
        let ask = |payload: String| {
            let session = session.clone();
            async move {
                let replies = session
                    .get("savetest/mapper/save")
                    .payload(payload)
                    .timeout(Duration::from_secs(10))
                    .await
                    .expect("get");
                let r = replies.recv_async().await.expect("a reply");
                match r.result() {
                    Ok(sample) => {
                        Ok(String::from_utf8_lossy(&sample.payload().to_bytes()).into_owned())
                    }
                    Err(e) => Err(String::from_utf8_lossy(&e.payload().to_bytes()).into_owned()),
                }
            }
        };
        let reply = ask(s.path("asked").display().to_string()).await;
        let bad = ask("/proc/beamflow-cannot-write-here/map".to_owned()).await;
        (reply, bad)
    });
    let yaml = reply.expect("saved on request");
    assert!(yaml.ends_with("asked.yaml"), "{yaml}");
    let asked = load_map(Path::new(&yaml)).expect("loads");
    assert!(
        asked.data.iter().filter(|&&v| v == 100).count() > 100,
        "walls in the saved map"
    );
    assert!(
        asked.data.iter().filter(|&&v| v == 0).count() > 1000,
        "free space in it"
    );
    let err = bad.expect_err("an unwritable path is an error reply");
    assert!(err.contains("/proc/beamflow-cannot-write-here"), "{err}");
    run.signal(libc::SIGINT);
    assert_eq!(
        run.wait(Duration::from_secs(30)),
        Some(0),
        "{}",
        run.stderr()
    );
    let last = load_map(&s.path("final.yaml")).expect("saved at shutdown");
    // The base stood still: the shutdown map is the requested one, but for noise at the edges.
    assert_eq!(
        (last.width, last.height, last.origin),
        (asked.width, asked.height, asked.origin)
    );
    let differ = last
        .data
        .iter()
        .zip(&asked.data)
        .filter(|(a, b)| a != b)
        .count();
    assert!(
        differ <= last.data.len() / 100,
        "{differ} cells changed while standing still"
    );
}

#[test]
fn a_mapper_that_subscribes_late_still_gets_the_first_scan() {
    use beamflow_messages::{Header, LaserScan, Message, Pose2D, decode, encode};
    // The replay in lockstep, answered by this test in place of the mapper. The test subscribes
    // only after the replay has published its first scan, as a slow mapper would.
    let s = Scratch::new();
    let file = s.write(
        "late.yaml",
        &format!(
            "namespace: latemap\nnodes:\n  - id: replay\n    node: carmen-replay\n    params: {{ log: {}, speed: 0 }}\n    inputs: {{ pose: mapper/pose }}\n  - id: mapper\n    external: true\n    inputs: {{ scan: replay/scan }}\n    outputs: {{ pose: {} }}\n",
            root().join("data/carmen/aces-corrected.log.gz").display(),
            Pose2D::SCHEMA
        ),
    );
    let mut run = Running::start(&file, &["--timeout", "120s"]);
    let config = run.external_config("mapper");
    run.wait_line(Duration::from_secs(60), |l| l.contains("scans from"));
    let rt = tokio::runtime::Runtime::new().expect("rt");
    let (stamps, distinct) = rt.block_on(async {
        let session = join_with(&config).await;
        // The replay waits 300 ms for subscribers, then publishes its first scan: be later.
        tokio::time::sleep(Duration::from_millis(1500)).await;
        let scans = session
            .declare_subscriber("latemap/replay/scan")
            .await
            .expect("sub");
        let encoding = format!("application/cbor;{}", Pose2D::SCHEMA);
        let mut stamps = Vec::new();
        let mut distinct = std::collections::BTreeSet::new();
        while let Ok(Ok(sample)) =
            tokio::time::timeout(Duration::from_secs(10), scans.recv_async()).await
        {
            let scan: LaserScan =
                decode(&sample.encoding().to_string(), &sample.payload().to_bytes())
                    .expect("a LaserScan");
            let t = scan.header.stamp_ns;
            stamps.push(t);
            let pose = Pose2D {
                next_ns: None,
                header: Header::new(t, "map"),
                x: 0.0,
                y: 0.0,
                theta: 0.0,
            };
            session
                .put("latemap/mapper/pose", encode(&pose).expect("encode"))
                .encoding(encoding.clone())
                .await
                .expect("put");
            distinct.insert(t);
            if distinct.len() == 440 {
                break;
            }
        }
        (stamps, distinct)
    });
    assert_eq!(
        run.wait(Duration::from_secs(60)),
        Some(0),
        "{}",
        run.stderr()
    );
    println!(
        "{} scans received, {} distinct stamps, first {:?}",
        stamps.len(),
        distinct.len(),
        stamps.first()
    );
    assert_eq!(
        stamps.first(),
        Some(&0),
        "the first scan reached a late subscriber"
    );
    assert_eq!(distinct.len(), 440, "every scan of the log once or more");
    assert!(
        run.stdout()
            .contains("replayed 440 of 440 scans (0 unanswered)"),
        "{}",
        run.stdout()
    );
}
