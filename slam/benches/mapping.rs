//! Mapper speed: one 360-beam LDS-01 scan integrated into the 5 cm grid, one scan match, and the
//! whole ACES log (440 scans) mapped; with loop closure: the whole ACES log on drifting
//! odometry, one optimisation of its graph, one closure search. The map on the Zenoh wire is the grid-mapper node's bench
//! (`cargo bench -p beamflow-node-grid-mapper --bench map_wire`).
//!
//!     cargo bench -p beamflow-slam --bench mapping

use std::hint::black_box;

use beamflow_robots::base::Pose2;
use beamflow_robots::lidar::Lds01;
use beamflow_robots::world::World;
use beamflow_slam::carmen::read_log;
use beamflow_slam::closure::{ClosureConfig, ClosureGrid, SearchCost, thin};
use beamflow_slam::graph::OptimizeConfig;
use beamflow_slam::noise::{DriftModel, drift};
use beamflow_slam::{LogOddsGrid, Mapper, MapperConfig, ScanIn, Slam, SlamConfig, scan_in};
use criterion::{Criterion, criterion_group, criterion_main};
use rand::SeedableRng;

fn house() -> World {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    World::load(&root.join("worlds/house.yaml")).expect("house")
}

fn lds_scan(world: &World, pose: &Pose2) -> ScanIn {
    let lidar = Lds01::default();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    ScanIn {
        angle_min: 0.0,
        angle_increment: lidar.increment(),
        range_min: lidar.range_min,
        range_max: lidar.range_max,
        ranges: lidar.scan(world, pose, &mut rng),
    }
}

fn aces() -> Vec<(ScanIn, Pose2)> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let log = read_log(&root.join("data/carmen/aces-corrected.log.gz")).expect("aces");
    log.scans
        .iter()
        .map(|r| {
            let s = beamflow_slam::carmen::scan_of(r, 0, 50.0);
            (scan_in(&s), Pose2::from_array(r.odom))
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let world = house();
    let pose = Pose2::new(2.0, 3.1, 0.3);
    let scan = lds_scan(&world, &pose);
    let beams = scan.ranges.iter().filter(|r| r.is_finite()).count();
    println!("LDS-01 scan in the house corridor: {beams} of 360 beams return");

    // One scan into a single 5 cm grid (what the map costs), and through the mapper.
    let mut g = LogOddsGrid::new(0.05, 4.0, 3.0, 20.0);
    let laser = pose.compose(&Pose2::new(-0.032, 0.0, 0.0));
    let ends: Vec<[f64; 2]> = scan
        .ranges
        .iter()
        .enumerate()
        .filter(|(_, r)| r.is_finite())
        .map(|(i, &r)| {
            let a = laser.theta + i as f64 * scan.angle_increment;
            [laser.x + r as f64 * a.cos(), laser.y + r as f64 * a.sin()]
        })
        .collect();
    c.bench_function("integrate one 360-beam scan (5 cm grid)", |b| {
        b.iter(|| {
            for e in &ends {
                g.integrate_beam([laser.x, laser.y], *e, true);
            }
            black_box(&g);
        })
    });
    let mut m = Mapper::new(MapperConfig::default(), pose);
    m.integrate(&scan, &pose);
    c.bench_function(
        "integrate one 360-beam scan via the mapper (hits kept, footprint cleared)",
        |b| b.iter(|| m.integrate(black_box(&scan), &pose)),
    );

    // One match: a mapper that has the map, a scan from 3 cm / 1° away.
    let mut m = Mapper::new(MapperConfig::default(), pose);
    for _ in 0..5 {
        m.integrate(&scan, &pose);
    }
    let moved = Pose2::new(pose.x + 0.03, pose.y - 0.02, pose.theta + 0.017);
    let scan2 = lds_scan(&world, &moved);
    c.bench_function("one scan match (point-to-line Gauss-Newton)", |b| {
        // The match reads the map and leaves it as it was: the same mapper every time, its
        // map warm as the front end's is after the scan before.
        b.iter(|| black_box(m.on_scan_no_integrate(black_box(&scan2), pose)))
    });

    // The whole ACES log.
    let log = aces();
    let mut group = c.benchmark_group("aces");
    group.sample_size(10);
    group.bench_function("map the whole ACES log (440 scans)", |b| {
        b.iter(|| {
            let mut m = Mapper::new(beamflow_slam::carmen::front_end(), log[0].1);
            for (s, o) in &log {
                m.on_scan(s, *o);
            }
            black_box(m.counts)
        })
    });
    // With loop closure, on the drifting odometry of the SLAM issue (3 % / 3 % / 0.01 rad/m,
    // seed 3).
    let reference: Vec<Pose2> = log.iter().map(|(_, o)| *o).collect();
    let model = DriftModel::three_percent(3);
    let drifted = drift(&reference, model);
    let slam_cfg = SlamConfig {
        front_end: beamflow_slam::carmen::front_end(),
        node_min_m: 0.0,
        node_min_rad: 0.0,
        ..Default::default()
    };
    let run = || {
        let mut s = Slam::new(slam_cfg, reference[0]);
        for (k, ((scan, _), o)) in log.iter().zip(&drifted).enumerate() {
            s.on_scan(scan, *o, k as u64);
        }
        s.finish();
        s
    };
    group.bench_function(
        "SLAM the whole ACES log with loop closure (440 scans, drifting odometry)",
        |b| b.iter(|| black_box(run().counts)),
    );
    // One optimisation of the whole ACES graph, from the front end's poses (every closure
    // at once).
    let done = run();
    let mut from_front = done.graph().clone();
    for k in 1..from_front.poses.len() {
        let z = from_front
            .edges
            .iter()
            .find(|e| e.from == k - 1 && e.to == k)
            .map(|e| e.z)
            .unwrap_or_default();
        from_front.poses[k] = from_front.poses[k - 1].compose(&z);
    }
    println!(
        "ACES graph: {} nodes, {} edges ({} closures)",
        from_front.poses.len(),
        from_front.edges.len(),
        done.counts.closures
    );
    let opt = OptimizeConfig::default();
    group.bench_function("optimise the ACES graph from the front end's poses", |b| {
        b.iter_batched(
            || from_front.clone(),
            |mut g| black_box(g.optimize(&opt)),
            criterion::BatchSize::LargeInput,
        )
    });
    group.finish();

    // One closure search: the scan of the return to the start (node 254) in the first
    // submap (nodes 0–9, 10 m), from a guess 1 m and 0.1 rad off.
    let mut sub = Mapper::new(beamflow_slam::carmen::front_end(), reference[0]);
    for (s, o) in &log[..10] {
        sub.integrate(s, o);
    }
    let ccfg = ClosureConfig::default();
    let cg = ClosureGrid::new(sub.map(), &ccfg);
    let _ = sub.on_scan_no_integrate(&log[254].0, reference[254]);
    let points = thin(sub.points(), ccfg.voxel_m);
    let guess = reference[254].compose(&Pose2::new(1.0, 0.0, 0.1));
    let mut cost = SearchCost::default();
    let found = cg.search(&points, guess, &ccfg, &mut cost);
    println!(
        "closure search: {} points, {} candidates scored, found {found:?} (truth {:?})",
        points.len(),
        cost.scored,
        reference[254]
    );
    c.bench_function(
        "closure search, one scan in one submap (6 m, 0.5 rad window)",
        |b| {
            b.iter(|| {
                let mut cost = SearchCost::default();
                black_box(cg.search(&points, guess, &ccfg, &mut cost))
            })
        },
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
