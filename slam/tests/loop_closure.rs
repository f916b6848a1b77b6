//! The SLAM on the real ACES log (Radish; `data/carmen/`), its poses the reference, with the
//! drifting odometry of the SLAM issue (3 % / 3 % / 0.01 rad per m, seed 3): the loops close,
//! no wrong closure survives, and a wrong closure injected by hand is switched off without
//! bending the map. The back end on its thread gives the same graph at any load. With odometry
//! edges, the odometry's heading bias is estimated, and the exact odometry (the log's own poses)
//! meets the 0.05 m.

use beamflow_robots::base::Pose2;
use beamflow_slam::carmen::{read_log, scan_of};
use beamflow_slam::graph::EdgeKind;
use beamflow_slam::noise::{DriftModel, drift};
use beamflow_slam::traj::trajectory_error;
use beamflow_slam::{Mapper, ScanIn, Slam, SlamConfig, scan_in};

fn aces() -> (Vec<ScanIn>, Vec<Pose2>) {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let log = read_log(&root.join("data/carmen/aces-corrected.log.gz")).expect("aces");
    (
        log.scans
            .iter()
            .map(|r| scan_in(&scan_of(r, 0, 50.0)))
            .collect(),
        log.scans
            .iter()
            .map(|r| Pose2::from_array(r.odom))
            .collect(),
    )
}

fn slam(scans: &[ScanIn], odom: &[Pose2], start: Pose2) -> Slam {
    slam_with(scans, odom, start, SlamConfig::default().closure_lag_nodes)
}

fn slam_with(scans: &[ScanIn], odom: &[Pose2], start: Pose2, lag: usize) -> Slam {
    let cfg = SlamConfig {
        front_end: beamflow_slam::carmen::front_end(),
        node_min_m: 0.0,
        node_min_rad: 0.0,
        closure_lag_nodes: lag,
        ..Default::default()
    };
    let mut s = Slam::new(cfg, start);
    for (k, (scan, o)) in scans.iter().zip(odom).enumerate() {
        s.on_scan(scan, *o, k as u64 * 1_000_000);
    }
    s.finish();
    s
}

#[test]
fn on_aces_with_drifting_odometry_the_loops_close_and_a_wrong_closure_bends_nothing() {
    let (scans, reference) = aces();
    let model = DriftModel::three_percent(3);
    let odom = drift(&reference, model);
    let drifted = trajectory_error(&odom, &reference, 1.0);
    // The front end alone, for comparison.
    let mut m = Mapper::new(beamflow_slam::carmen::front_end(), reference[0]);
    let front: Vec<Pose2> = scans
        .iter()
        .zip(&odom)
        .map(|(s, o)| m.on_scan(s, *o).pose)
        .collect();
    let f = trajectory_error(&front, &reference, 1.0);
    let mut s = slam(&scans, &odom, reference[0]);
    let est: Vec<Pose2> = s.trajectory().iter().map(|(_, p)| *p).collect();
    let e = trajectory_error(&est, &reference, 1.0);
    println!(
        "ATE RMS: odometry {:.3} m, front end {:.3} m, SLAM {:.3} m; RPE 1 m {:.3} m; {:?}",
        drifted.ate_rms_m, f.ate_rms_m, e.ate_rms_m, e.rpe_rms_m, s.counts
    );
    assert!(drifted.ate_rms_m > 5.0, "the drift is real: {drifted:?}");
    assert!(f.ate_rms_m > 1.5, "the front end alone drifts: {f:?}");
    assert!(e.ate_rms_m <= 0.10, "the issue's bar: {e:?}");
    assert!(e.ate_rms_m < f.ate_rms_m / 8.0, "{e:?} against {f:?}");
    assert!(e.rpe_rms_m < 0.05, "{e:?}");
    // Loops closed, and every closure kept agrees with the reference within 0.3 m, or (a
    // corridor's, of the heading alone) within 0.05 rad.
    assert!(s.counts.closures >= 10, "{:?}", s.counts);
    assert!(s.counts.closures_heading_only >= 5, "{:?}", s.counts);
    let kept: Vec<_> = s
        .graph()
        .edges
        .iter()
        .filter(|e| e.kind == EdgeKind::Closure && !e.outlier)
        .collect();
    for c in &kept {
        let r = reference[c.from].between(&reference[c.to]);
        let d = r.between(&c.z);
        if c.info[(0, 0)] == 0.0 {
            assert!(
                d.theta.abs() < 0.05,
                "heading closure {}-{} is {:.3} rad off",
                c.from,
                c.to,
                d.theta
            );
        } else {
            assert!(
                d.x.hypot(d.y) < 0.3,
                "closure {}-{} is {:.2} m off",
                c.from,
                c.to,
                d.x.hypot(d.y)
            );
        }
    }
    // The map: the submaps re-placed, walls one or two cells thick (as the front end's own).
    let thick = |g: &beamflow_slam::LogOddsGrid| {
        let mut t = beamflow_slam::eval::wall_thickness(&beamflow_slam::map_grid_of(g));
        t.sort_unstable();
        let thin = t.iter().filter(|&&v| v <= 2).count() as f64 / t.len().max(1) as f64;
        (t.get(t.len() / 2).copied().unwrap_or(0), thin, t.len())
    };
    let (median, thin, walls) = thick(&s.map());
    let (fm, fthin, fwalls) = thick(m.map());
    println!(
        "walls: SLAM median {median}, {thin:.3} within 2 cells, {walls} cells; front end {fm}, {fthin:.3}, {fwalls}"
    );
    assert_eq!(median, 1);
    assert!(thin >= 0.9 && walls > 5000, "{thin} {walls}");
    // A wrong closure: node 300 "seen" from node 100, 3 m and 0.3 rad from where it is.
    let z = est[100]
        .between(&est[300])
        .compose(&Pose2::new(3.0, 0.0, 0.3));
    let before = s.counts.closures_rejected;
    s.inject_closure(100, 300, z);
    s.finish();
    assert_eq!(s.counts.closures_rejected, before + 1, "{:?}", s.counts);
    assert!(s.closures().last().is_some_and(|c| c.outlier));
    let after: Vec<Pose2> = s.trajectory().iter().map(|(_, p)| *p).collect();
    let moved = est
        .iter()
        .zip(&after)
        .map(|(a, b)| (a.x - b.x).hypot(a.y - b.y))
        .fold(0.0f64, f64::max);
    assert!(moved < 0.01, "the wrong closure moved a node {moved:.3} m");
}

/// The back end on its thread (the default, 2 nodes behind) gives the same graph whether the
/// machine is idle or every core is taken, and the bars hold as they do with the back end in
/// the step.
#[test]
fn the_back_end_on_its_thread_gives_the_same_graph_at_any_load() {
    let (scans, reference) = aces();
    let odom = drift(&reference, DriftModel::three_percent(3));
    let lag = SlamConfig::default().closure_lag_nodes;
    assert!(lag >= 1, "the default is the thread");
    let idle = slam_with(&scans, &odom, reference[0], lag);
    // Every core busy: the thread and the front end now run at other paces.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let hogs: Vec<_> = (0..std::thread::available_parallelism().map_or(2, |n| n.get()))
        .map(|_| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut x = 0u64;
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                }
            })
        })
        .collect();
    let loaded = slam_with(&scans, &odom, reference[0], lag);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    for h in hogs {
        h.join().expect("hog");
    }
    let bits = |s: &Slam| -> Vec<[u64; 3]> {
        s.trajectory()
            .iter()
            .map(|(_, p)| [p.x.to_bits(), p.y.to_bits(), p.theta.to_bits()])
            .collect()
    };
    assert_eq!(
        bits(&idle),
        bits(&loaded),
        "the trajectory depends on the load"
    );
    assert_eq!(idle.closures(), loaded.closures());
    assert_eq!(idle.counts, loaded.counts);
    let inline = slam_with(&scans, &odom, reference[0], 0);
    for (name, s) in [("thread", &idle), ("step", &inline)] {
        let est: Vec<Pose2> = s.trajectory().iter().map(|(_, p)| *p).collect();
        let e = trajectory_error(&est, &reference, 1.0);
        println!(
            "{name}: ATE {:.3} m, RPE 1 m {:.3} m, {:?}",
            e.ate_rms_m, e.rpe_rms_m, s.counts
        );
        assert!(e.ate_rms_m <= 0.10 && e.rpe_rms_m <= 0.05, "{name}: {e:?}");
        assert!(s.counts.closures >= 30, "{name}: {:?}", s.counts);
        assert_eq!(s.counts.closures_rejected, 0, "{name}: {:?}", s.counts);
    }
}

/// With odometry edges (σ the drift model's, as `dataflows/slam-carmen.yaml` has them), the
/// SLAM estimates the odometry's heading bias with the poses: about 0 on the log's own poses
/// (the exact odometry, where the bar is ATE ≤ 0.05 m) and the injected 0.01 rad/m on
/// the drifting one (bars 0.10 m ATE, 0.035 m RPE over 1 m).
#[test]
fn with_odometry_edges_the_heading_bias_is_estimated_and_the_bars_hold() {
    let (scans, reference) = aces();
    let cfg = SlamConfig {
        front_end: beamflow_slam::carmen::front_end(),
        node_min_m: 0.0,
        node_min_rad: 0.0,
        odometry_sigma_per_m: 0.03,
        odometry_sigma_per_rad: 0.03,
        odometry_sigma_rad_per_m: 0.01,
        ..Default::default()
    };
    let drifting = drift(&reference, DriftModel::three_percent(3));
    for (name, odom, bias, ate) in [
        ("exact", &reference, 0.0, 0.05),
        ("seed 3", &drifting, 0.01, 0.10),
    ] {
        let mut s = Slam::new(cfg, reference[0]);
        for (k, (scan, o)) in scans.iter().zip(odom).enumerate() {
            s.on_scan(scan, *o, k as u64 * 1_000_000);
        }
        s.finish();
        let est: Vec<Pose2> = s.trajectory().iter().map(|(_, p)| *p).collect();
        let e = trajectory_error(&est, &reference, 1.0);
        let b = s.graph().odometry_bias.expect("estimated").rad_per_m;
        println!(
            "{name}: ATE {:.3} m, RPE 1 m {:.3} m, bias {b:.4} rad/m, {:?}",
            e.ate_rms_m, e.rpe_rms_m, s.counts
        );
        assert!(
            (b - bias).abs() < 0.002,
            "{name}: bias {b} rad/m, not {bias}"
        );
        assert!(e.ate_rms_m <= ate, "{name}: {e:?}");
        assert!(e.rpe_rms_m <= 0.035, "{name}: {e:?}");
        assert_eq!(s.counts.closures_rejected, 0, "{name}: {:?}", s.counts);
    }
}
