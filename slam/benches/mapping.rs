//! Mapper speed: one 360-beam LDS-01 scan integrated into the 5 cm grid, one scan match, and the
//! whole ACES log (440 scans) mapped. The map on the Zenoh wire is the grid-mapper node's bench
//! (`cargo bench -p beamflow-node-grid-mapper --bench map_wire`).
//!
//!     cargo bench -p beamflow-slam --bench mapping

use std::hint::black_box;

use beamflow_robots::base::Pose2;
use beamflow_robots::lidar::Lds01;
use beamflow_robots::world::World;
use beamflow_slam::carmen::read_log;
use beamflow_slam::{LogOddsGrid, Mapper, MapperConfig, ScanIn, scan_in};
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

fn aces_config() -> MapperConfig {
    MapperConfig {
        laser_pose: [0.0; 3],
        max_range_m: 20.0,
        initial_size_m: 40.0,
        update_min_m: 0.0,
        update_min_rad: 0.0,
        ..Default::default()
    }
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
        b.iter_batched(
            || m.clone(),
            |mut m| {
                m.pose = pose;
                black_box(m.on_scan_no_integrate(&scan2, pose))
            },
            criterion::BatchSize::LargeInput,
        )
    });

    // The whole ACES log.
    let log = aces();
    let mut group = c.benchmark_group("aces");
    group.sample_size(10);
    group.bench_function("map the whole ACES log (440 scans)", |b| {
        b.iter(|| {
            let mut m = Mapper::new(aces_config(), log[0].1);
            for (s, o) in &log {
                m.on_scan(s, *o);
            }
            black_box(m.counts)
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
