//! The full distance query (every arm body against the room and itself) per arm state, the
//! monitor's whole work per state with the couch moving, and plan generation for 100 candidate
//! nodes. `cargo bench -p beamflow-treatment --bench distance`.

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

/// What the proximity monitor does per arm state at the worst: the couch moved (a couch state
/// comes at 100 Hz, so this is more than the average), the per-group distances and the closest
/// pair, and the pair's points (sent while it is near).
fn monitor_state(c: &mut Criterion) {
    use beamflow_treatment::couch::{CouchModel, HOME};
    let (mut scene, home) = scene();
    let couch = CouchModel::default();
    let mut q = home;
    let mut k = 0u32;
    c.bench_function(
        "monitor state: couch moved, distances per group, the pair's points",
        |b| {
            b.iter(|| {
                k = k.wrapping_add(1);
                let s = f64::from(k % 100) * 0.01 - 0.5;
                q[0] = home[0] + 0.3 * s;
                let mut qc = HOME;
                qc[0] += 0.02 * s;
                scene.move_couch(&couch.motion(&HOME, &qc));
                let d = scene.distances(black_box(&q));
                let w = scene.witness(&q, d.closest.a, d.closest.b);
                black_box((d.closest.distance_m, w))
            })
        },
    );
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

criterion_group!(benches, distance_query, monitor_state, plan_generation);
criterion_main!(benches);
