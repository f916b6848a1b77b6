//! The SLAM table of the README: a CARMEN log (its poses the reference) mapped by the front
//! end alone and by the SLAM with loop closure, on the log's odometry and on drifting odometry
//! (`beamflow_slam::noise`), scored by ATE and RPE over 1 m (`beamflow_slam::traj`); the SLAM
//! twice: with its front end's and closures' edges alone, and with odometry edges beside them
//! whose σ is the drift model's (`--noise`; for the exact odometry too). The TUM files go to
//! `--out` (default `out/slam-table`), for `evo_ape tum reference.tum slam-*.tum -a`.
//!
//! `cargo run --release -p beamflow-slam --example slam_table -- [LOG] [--seeds 1,2,3]
//! [--noise 0.03,0.03,0.01] [--lag N] [--pace-ms P] [--no-heading-closures] [--bias-sigma S]
//! [--out DIR] [--diagnose]`
//!
//! `--lag N` runs the back end (closure search, optimisations) on its thread, N nodes behind
//! the front end (`SlamConfig::closure_lag_nodes`; 0: in the step). `--pace-ms P` feeds the
//! scans P ms apart, as a sensor would, instead of as fast as the SLAM takes them. Each run
//! prints its scans' step times (stderr): how long the front end's pose waited.
//!
//! One change at a time, as in the README's before and after: `--no-heading-closures` refuses
//! the placements whose walls pin the heading alone (`SlamConfig::heading_closures` false), and
//! `--bias-sigma S` sets the prior σ of the odometry's estimated heading bias, rad/m
//! (`SlamConfig::odometry_bias_sigma`; 0 leaves the bias out of the graph).

use std::path::PathBuf;
use std::time::Instant;

use beamflow_robots::base::{Pose2, tum_line};
use beamflow_slam::carmen::{read_log, scan_of};
use beamflow_slam::noise::{DriftModel, drift};
use beamflow_slam::traj::trajectory_error;
use beamflow_slam::{Mapper, Slam, SlamConfig, scan_in};

fn write_tum(path: &std::path::Path, stamps: &[f64], poses: &[Pose2]) {
    let text: String = stamps
        .iter()
        .zip(poses)
        .map(|(t, p)| tum_line(*t, p) + "\n")
        .collect();
    std::fs::write(path, text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut log = root.join("data/carmen/aces-corrected.log.gz");
    let mut seeds = vec![1u64, 2, 3];
    let mut noise = [0.03, 0.03, 0.01];
    let mut out = root.join("out/slam-table");
    let mut diagnose = false;
    let mut lag = SlamConfig::default().closure_lag_nodes;
    let mut pace_ms = 0.0f64;
    let mut heading_closures = SlamConfig::default().heading_closures;
    let mut bias_sigma = SlamConfig::default().odometry_bias_sigma;
    while let Some(a) = args.next() {
        match a.as_str() {
            "--seeds" => {
                seeds = args
                    .next()
                    .unwrap_or_default()
                    .split(',')
                    .map(|s| s.parse())
                    .collect::<Result<_, _>>()?
            }
            "--noise" => {
                let v: Vec<f64> = args
                    .next()
                    .unwrap_or_default()
                    .split(',')
                    .map(|s| s.parse())
                    .collect::<Result<_, _>>()?;
                anyhow::ensure!(v.len() == 3, "--noise σt,σr,bias");
                noise = [v[0], v[1], v[2]];
            }
            "--out" => out = PathBuf::from(args.next().unwrap_or_default()),
            "--lag" => lag = args.next().unwrap_or_default().parse()?,
            "--pace-ms" => pace_ms = args.next().unwrap_or_default().parse()?,
            "--no-heading-closures" => heading_closures = false,
            "--bias-sigma" => bias_sigma = args.next().unwrap_or_default().parse()?,
            // Each closure's error against the reference, the error along the run.
            "--diagnose" => diagnose = true,
            _ => log = PathBuf::from(a),
        }
    }
    std::fs::create_dir_all(&out)?;
    let log_data = read_log(&log)?;
    let scans: Vec<_> = log_data
        .scans
        .iter()
        .map(|r| scan_in(&scan_of(r, 0, 50.0)))
        .collect();
    let reference: Vec<Pose2> = log_data
        .scans
        .iter()
        .map(|r| Pose2::from_array(r.odom))
        .collect();
    let stamps: Vec<f64> = log_data.scans.iter().map(|r| r.t).collect();
    write_tum(&out.join("reference.tum"), &stamps, &reference);
    println!(
        "{} scans of {}; reference: the log's poses; noise σt {} σr {} bias {} rad/m",
        scans.len(),
        log.display(),
        noise[0],
        noise[1],
        noise[2]
    );
    println!(
        "| odometry | its ATE | front end alone: ATE / RPE 1 m | loop closure: ATE / RPE 1 m, closures (switched off) | and odometry edges (σ the drift model's) | whole log (loop closure) |"
    );
    println!("|---|---|---|---|---|---|");
    let mut cases: Vec<(String, Vec<Pose2>)> = vec![("exact".into(), reference.clone())];
    for &s in &seeds {
        let m = DriftModel {
            translation: noise[0],
            rotation: noise[1],
            heading_bias_per_m: noise[2],
            seed: s,
        };
        cases.push((format!("drift seed {s}"), drift(&reference, m)));
    }
    for (name, odom) in &cases {
        let tag = name.replace(' ', "-");
        // The front end alone.
        let mut m = Mapper::new(beamflow_slam::carmen::front_end(), reference[0]);
        let front: Vec<Pose2> = scans
            .iter()
            .zip(odom)
            .map(|(s, o)| m.on_scan(s, *o).pose)
            .collect();
        // The SLAM, and the SLAM with odometry edges whose σ is the drift model's.
        let run = |odometry_edges: bool| {
            let cfg = SlamConfig {
                front_end: beamflow_slam::carmen::front_end(),
                node_min_m: 0.0,
                node_min_rad: 0.0,
                odometry_sigma_per_m: if odometry_edges { noise[0] } else { 0.0 },
                odometry_sigma_per_rad: noise[1],
                odometry_sigma_rad_per_m: noise[2],
                closure_lag_nodes: lag,
                heading_closures,
                odometry_bias_sigma: bias_sigma,
                ..Default::default()
            };
            let mut slam = Slam::new(cfg, reference[0]);
            let t0 = Instant::now();
            // Each scan's step: how long the front end's pose waits on the back end.
            let mut steps: Vec<f64> = Vec::with_capacity(scans.len());
            for (k, (s, o)) in scans.iter().zip(odom).enumerate() {
                let at = t0 + std::time::Duration::from_secs_f64(k as f64 * pace_ms * 1e-3);
                std::thread::sleep(at.saturating_duration_since(Instant::now()));
                let t = Instant::now();
                slam.on_scan(s, *o, (stamps[k] * 1e9) as u64);
                steps.push(t.elapsed().as_secs_f64() * 1e3);
            }
            slam.finish();
            (slam, t0.elapsed().as_secs_f64(), steps)
        };
        let (slam, dt, mut steps) = run(false);
        let (slam_odom, _, _) = run(true);
        steps.sort_by(f64::total_cmp);
        let q = |f: f64| steps[((steps.len() as f64 * f) as usize).min(steps.len() - 1)];
        eprintln!(
            "    a scan's step (loop closure, lag {lag}): p50 {:.2} ms, p99 {:.1} ms, max {:.1} ms",
            q(0.5),
            q(0.99),
            steps.last().copied().unwrap_or(0.0)
        );
        let est: Vec<Pose2> = slam.trajectory().iter().map(|(_, p)| *p).collect();
        let est_odom: Vec<Pose2> = slam_odom.trajectory().iter().map(|(_, p)| *p).collect();
        write_tum(&out.join(format!("odom-{tag}.tum")), &stamps, odom);
        write_tum(&out.join(format!("front-{tag}.tum")), &stamps, &front);
        write_tum(&out.join(format!("slam-{tag}.tum")), &stamps, &est);
        write_tum(
            &out.join(format!("slam-odom-{tag}.tum")),
            &stamps,
            &est_odom,
        );
        let f = trajectory_error(&front, &reference, 1.0);
        let e = trajectory_error(&est, &reference, 1.0);
        let eo = trajectory_error(&est_odom, &reference, 1.0);
        let c = slam.counts;
        let co = slam_odom.counts;
        eprintln!(
            "    rpe rad front {:.4} slam {:.4} with odometry edges {:.4}",
            f.rpe_rms_rad, e.rpe_rms_rad, eo.rpe_rms_rad
        );
        let o = trajectory_error(odom, &reference, 1.0);
        println!(
            "| {name} | {:.1} m | {:.3} / {:.3} m | {:.3} / {:.3} m, {} ({}) | {:.3} / {:.3} m, {} ({}) | {:.1} s |",
            o.ate_rms_m,
            f.ate_rms_m,
            f.rpe_rms_m,
            e.ate_rms_m,
            e.rpe_rms_m,
            c.closures,
            c.closures_rejected,
            eo.ate_rms_m,
            eo.rpe_rms_m,
            co.closures,
            co.closures_rejected,
            dt
        );
        eprintln!("  {name}: {c:?}");
        if let Some(b) = slam_odom.graph().odometry_bias {
            eprintln!(
                "    the odometry's heading bias, estimated: {:.4} rad/m",
                b.rad_per_m
            );
        }
        if diagnose {
            let mut errs: Vec<(f64, bool, usize, usize, f64)> = Vec::new();
            let closures = slam.closures();
            for (k, e) in slam
                .graph()
                .edges
                .iter()
                .filter(|e| e.kind == beamflow_slam::graph::EdgeKind::Closure)
                .enumerate()
            {
                let r = reference[e.from].between(&reference[e.to]);
                let d = r.between(&e.z);
                errs.push((d.x.hypot(d.y), e.outlier, e.from, e.to, closures[k].score));
            }
            let mut hist = [[0usize; 2]; 10];
            for e in &errs {
                let b = ((e.4 * 10.0) as usize).min(9);
                hist[b][(e.0 > 0.3) as usize] += 1;
            }
            eprintln!("    score decile: [good, bad] {hist:?}");
            errs.sort_by(|a, b| a.0.total_cmp(&b.0));
            let n = errs.len();
            for q in [0.5, 0.9, 0.99] {
                let k = ((n as f64 * q) as usize).min(n.saturating_sub(1));
                eprintln!(
                    "    closure error vs reference p{}: {:.3} m",
                    q * 100.0,
                    errs[k].0
                );
            }
            let t = beamflow_slam::traj::align(&est, &reference);
            let per: Vec<String> = est
                .chunks(40)
                .zip(reference.chunks(40))
                .map(|(a, b)| {
                    let m = a
                        .iter()
                        .zip(b)
                        .map(|(p, q)| {
                            let p = t.compose(p);
                            (p.x - q.x).hypot(p.y - q.y)
                        })
                        .fold(0.0f64, f64::max);
                    format!("{m:.2}")
                })
                .collect();
            eprintln!("    max error per 40 nodes: {}", per.join(" "));
            let mut cl: Vec<String> = closures
                .iter()
                .map(|c| format!("{}-{}", c.from, c.to))
                .collect();
            cl.dedup();
            eprintln!("    closures: {}", cl.join(" "));
            let bad_in = errs.iter().filter(|e| e.0 > 0.3 && !e.1).count();
            let good_out = errs.iter().filter(|e| e.0 < 0.1 && e.1).count();
            eprintln!("    >0.3 m kept: {bad_in}; <0.1 m rejected: {good_out}");
            for e in errs.iter().rev().take(5) {
                eprintln!("    {e:?}");
            }
        }
        let map = beamflow_slam::wire::map_grid_of(&slam.map());
        beamflow_robots::mapfile::save_map(&map, &out.join(format!("slam-{tag}")))?;
    }
    Ok(())
}
