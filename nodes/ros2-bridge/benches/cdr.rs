//! The bridge's cost per sample: a CBOR sample as it comes off the wire, decoded and checked,
//! turned into its ROS 2 message and serialised as CDR.
//!
//!   cargo bench -p beamflow-node-ros2-bridge --bench cdr

use beamflow_messages::{Header, LaserScan, Message, OccupancyGrid, Origin2D, decode};
use beamflow_node_ros2_bridge::{Bridge, ros};
use criterion::{Criterion, criterion_group, criterion_main};

fn cbor<M: Message>(m: &M) -> Vec<u8> {
    let mut b = Vec::new();
    ciborium::into_writer(m, &mut b).expect("cbor");
    b
}

fn bench(c: &mut Criterion) {
    let scan = LaserScan {
        next_ns: None,
        header: Header::new(1_000_000_000, "laser"),
        angle_min: 0.0,
        angle_increment: std::f64::consts::TAU / 360.0,
        time_increment: 0.2 / 360.0,
        scan_time: 0.2,
        range_min: 0.12,
        range_max: 3.5,
        ranges: (0..360).map(|i| 0.5 + i as f32 * 0.008).collect(),
        intensities: vec![1000.0; 360],
    };
    let grid = OccupancyGrid {
        next_ns: None,
        header: Header::new(1_000_000_000, "map"),
        resolution: 0.05,
        width: 400,
        height: 400,
        origin: Origin2D {
            x: -10.0,
            y: -10.0,
            theta: 0.0,
        },
        data: (0..400 * 400).map(|i| [0u8, 100, 0xFF][i % 3]).collect(),
    };
    let (scan_cbor, grid_cbor) = (cbor(&scan), cbor(&grid));
    let enc = |m: &str| format!("application/cbor;{m}");
    let (se, ge) = (enc(LaserScan::SCHEMA), enc(OccupancyGrid::SCHEMA));
    c.bench_function("bridge LaserScan 360 (CBOR -> CDR)", |b| {
        b.iter(|| {
            let s: LaserScan = decode(&se, &scan_cbor).expect("scan");
            ros::to_cdr(&Bridge::scan(&s))
        })
    });
    c.bench_function("bridge OccupancyGrid 400x400 (CBOR -> CDR)", |b| {
        b.iter(|| {
            let g: OccupancyGrid = decode(&ge, &grid_cbor).expect("grid");
            ros::to_cdr(&Bridge::map(&g))
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
