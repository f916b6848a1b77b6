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

/// A bench's work over every pose of a path.
type PerPose = Box<dyn FnMut(&[Jac])>;

/// The condition number of J the 1 kHz loop needs, along 1 000 poses 1 ms apart on a path
/// toward the elbow's singularity: a full decomposition at each against [`eigen`]'s certified
/// tracking (one [`eigen::Conditioning`] along the whole path), per pose.
fn eigenvalues(c: &mut Criterion) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/lbr-iiwa-report.yaml");
    let m = load_model(&path).expect("model");
    let jacs: Vec<Jac> = (0..1000)
        .map(|k| {
            let t = k as f64 * 1e-3;
            let q = [
                0.3 * t.sin(),
                0.5,
                1.0 - 0.4 * t,
                0.2,
                0.8 + 0.3 * t.cos(),
                0.1,
            ];
            jacobian(&m, &m.jvec(&q).expect("q")).0
        })
        .collect();
    let mut per_pose = |name: &str, mut f: PerPose| {
        c.bench_function(name, |b| {
            b.iter_custom(|iters| {
                let t = std::time::Instant::now();
                for _ in 0..iters {
                    f(&jacs);
                }
                t.elapsed() / jacs.len() as u32
            })
        });
    };
    per_pose(
        "condition number of J, full decomposition (per pose)",
        Box::new(|jacs| {
            for j in jacs {
                black_box(eigen::exact_condition(&(j * j.transpose())));
            }
        }),
    );
    per_pose(
        "condition number of J, tracked and certified (per pose)",
        Box::new(|jacs| {
            let mut cond = eigen::Conditioning::default();
            for j in jacs {
                black_box(cond.of(j));
            }
        }),
    );
}

criterion_group!(benches, arm, eigenvalues);
criterion_main!(benches);
