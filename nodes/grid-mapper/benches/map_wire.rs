//! A 20 × 20 m map (400 × 400 cells) on the Zenoh wire, as the grid-mapper node publishes it:
//! the ROS view of the grid, CBOR, and the put.
//!
//!     cargo bench -p beamflow-node-grid-mapper --bench map_wire

use beamflow_messages::encode;
use beamflow_robots::base::Pose2;
use beamflow_robots::lidar::Lds01;
use beamflow_robots::world::World;
use beamflow_slam::{Mapper, MapperConfig, ScanIn, grid_message};
use criterion::{Criterion, criterion_group, criterion_main};
use rand::SeedableRng;

fn bench(c: &mut Criterion) {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let world = World::load(&root.join("worlds/house.yaml")).expect("house");
    let pose = Pose2::new(2.0, 3.1, 0.3);
    let lidar = Lds01::default();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let scan = ScanIn {
        angle_min: 0.0,
        angle_increment: lidar.increment(),
        range_min: lidar.range_min,
        range_max: lidar.range_max,
        ranges: lidar.scan(&world, &pose, &mut rng),
    };
    // A 20 × 20 m map (400 × 400 cells) to the Zenoh wire: ROS view, CBOR, put.
    let mut big = Mapper::new(
        MapperConfig {
            initial_size_m: 20.0,
            ..Default::default()
        },
        pose,
    );
    big.integrate(&scan, &pose);
    assert_eq!(big.map().width, 400);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("rt");
    let (session, publisher) = rt.block_on(async {
        let mut cfg = beamflow_kit::zenoh::Config::default();
        cfg.insert_json5("scouting/multicast/enabled", "false")
            .expect("cfg");
        cfg.insert_json5("listen/endpoints", "[\"tcp/127.0.0.1:0\"]")
            .expect("cfg");
        let s = beamflow_kit::zenoh::open(cfg).await.expect("session");
        let p = s
            .declare_publisher("bench/mapper/map")
            .await
            .expect("publisher");
        (s, p)
    });
    c.bench_function("publish a 20 x 20 m map (to_ros + CBOR + put)", |b| {
        b.iter(|| {
            let msg = grid_message(&big, 0);
            let bytes = encode(&msg).expect("encode");
            rt.block_on(async { publisher.put(bytes).await })
                .expect("put");
        })
    });
    drop(publisher);
    drop(session);
}

criterion_group!(benches, bench);
criterion_main!(benches);
