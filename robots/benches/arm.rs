//! Arm model speed, 7-DOF LBR iiwa 7 R800 (URDF).
//!
//! `cargo bench -p beamflow-robots --bench arm`

use std::hint::black_box;
use std::path::PathBuf;

use beamflow_robots::arm::*;
use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Vector6;

fn arm(c: &mut Criterion) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/lbr-iiwa7-r800.urdf");
    let m = load_model(&path).expect("model");
    let q = m.jvec(&[0.1, 0.5, -0.2, -1.1, 0.3, 0.9, -0.4]).expect("q");
    let qd = m.jvec(&[0.2, -0.1, 0.3, 0.1, -0.2, 0.4, 0.1]).expect("qd");
    let qdd = m.jvec(&[1.0, -0.5, 0.2, 0.3, -0.1, 0.5, 0.2]).expect("qdd");
    let tau = gravity_torques(&m, &q);
    let state = ArmState { q, qd };
    let ik = RateIk::new(IkParams::new(q));
    let twist = Vector6::new(0.01, -0.02, 0.005, 0.0, 0.01, 0.0);

    c.bench_function("iiwa7 forward kinematics (all frames + tool)", |b| {
        b.iter(|| forward(black_box(&m), black_box(&q)))
    });
    c.bench_function("iiwa7 geometric Jacobian (incl. FK)", |b| {
        b.iter(|| jacobian(black_box(&m), black_box(&q)))
    });
    let (jac, _) = jacobian(&m, &q);
    c.bench_function(
        "iiwa7 IK rate step (DLS + σmin + null space + limits)",
        |b| {
            b.iter(|| {
                ik.step(
                    black_box(&m),
                    black_box(&q),
                    black_box(&jac),
                    black_box(&twist),
                    1e-3,
                )
            })
        },
    );
    c.bench_function("iiwa7 IK rate step incl. Jacobian", |b| {
        b.iter(|| {
            let (jac, _) = jacobian(black_box(&m), black_box(&q));
            ik.step(&m, &q, &jac, black_box(&twist), 1e-3)
        })
    });
    c.bench_function("iiwa7 RNEA inverse dynamics", |b| {
        b.iter(|| {
            rnea(
                black_box(&m),
                black_box(&q),
                black_box(&qd),
                black_box(&qdd),
                true,
            )
        })
    });
    c.bench_function("iiwa7 mass matrix (composite bodies)", |b| {
        b.iter(|| mass_matrix(black_box(&m), black_box(&q)))
    });
    c.bench_function("iiwa7 forward dynamics (articulated bodies)", |b| {
        b.iter(|| forward_dynamics(black_box(&m), black_box(&state), black_box(&tau)))
    });
    c.bench_function("iiwa7 forward dynamics (M, bias, Cholesky solve)", |b| {
        b.iter(|| forward_dynamics_crba(black_box(&m), black_box(&state), black_box(&tau)))
    });
    c.bench_function("iiwa7 RK4 step (4 forward dynamics)", |b| {
        b.iter(|| rk4_step(black_box(&m), black_box(&state), black_box(&tau), 1e-3))
    });
    let target = tool_pose(&m, &q);
    let seed = m
        .jvec(&[0.2, 0.4, -0.1, -1.2, 0.2, 1.0, -0.3])
        .expect("seed");
    c.bench_function("iiwa7 full position IK from a seed 0.1 rad away", |b| {
        b.iter(|| {
            solve_ik(
                black_box(&m),
                black_box(&target),
                black_box(&seed),
                &SolveOptions::default(),
            )
        })
    });
}

/// The extreme eigenvalues the 1 kHz loop needs, along 1 000 poses 1 ms apart (joints up to
/// 1.2 rad/s): a full decomposition at each against [`eigen`]'s certified tracking.
fn eigenvalues(c: &mut Criterion) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/lbr-iiwa-report.yaml");
    let m = load_model(&path).expect("model");
    let poses: Vec<JVec> = (0..1000)
        .map(|k| {
            let t = k as f64 * 1e-3;
            let q: Vec<f64> = (0..6)
                .map(|i| {
                    let w = 0.3 + 0.1 * i as f64;
                    1.2 * (w * t + i as f64).sin() + 0.3 * (2.0 * w * t).cos()
                })
                .collect();
            m.jvec(&q).expect("q")
        })
        .collect();
    let jacs: Vec<Jac> = poses.iter().map(|q| jacobian(&m, q).0).collect();
    c.bench_function(
        "condition number of J, full decomposition (per pose)",
        |b| {
            b.iter_custom(|iters| {
                let t = std::time::Instant::now();
                for _ in 0..iters {
                    for j in &jacs {
                        black_box(eigen::exact_condition(&(j * j.transpose())));
                    }
                }
                t.elapsed() / jacs.len() as u32
            })
        },
    );
    c.bench_function(
        "condition number of J, tracked and certified (per pose)",
        |b| {
            b.iter_custom(|iters| {
                let t = std::time::Instant::now();
                for _ in 0..iters {
                    let mut cond = eigen::Conditioning::default();
                    for j in &jacs {
                        black_box(cond.of(j));
                    }
                }
                t.elapsed() / jacs.len() as u32
            })
        },
    );
}

criterion_group!(benches, arm, eigenvalues);
criterion_main!(benches);
