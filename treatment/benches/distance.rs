//! The full distance query (every arm body against the room and itself) per arm state, and
//! plan generation for 100 candidate nodes. `cargo bench -p beamflow-treatment --bench distance`.

use std::hint::black_box;
use std::path::Path;

use beamflow_robots::arm::JVec;
use beamflow_treatment::Scene;
use beamflow_treatment::plan::{PlanSettings, generate};
use beamflow_treatment::room::shipped_scene;
use criterion::{Criterion, criterion_group, criterion_main};

fn scene() -> (Scene, JVec) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    shipped_scene(&root).expect("the shipped model and room")
}

fn distance_query(c: &mut Criterion) {
    let (scene, home) = scene();
    let mut q = home;
    let mut k = 0u32;
    c.bench_function("closest pair, arm + room + patient", |b| {
        b.iter(|| {
            k = k.wrapping_add(1);
            q[0] = home[0] + 0.3 * (f64::from(k % 100) * 0.01 - 0.5);
            black_box(scene.closest(black_box(&q), &[]).distance_m)
        })
    });
}

fn plan_generation(c: &mut Criterion) {
    let (scene, home) = scene();
    let target = beamflow_treatment::room::default_target(&scene, &home, 0.8);
    let settings = PlanSettings {
        candidates: 100,
        max_polar_deg: 180.0,
        ..PlanSettings::default()
    };
    let mut group = c.benchmark_group("plan");
    group.sample_size(10);
    group.bench_function("100 candidate nodes", |b| {
        b.iter(|| black_box(generate(&scene, &target, &home, &settings).nodes.len()))
    });
    group.finish();
}

criterion_group!(benches, distance_query, plan_generation);
criterion_main!(benches);
