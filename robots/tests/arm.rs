//! The arm model checked two independent ways: against the report's printed expressions, finite
//! differences, energy, and round trips. Fixed seeds throughout.

use std::path::PathBuf;

use approx::assert_abs_diff_eq;
use beamflow_robots::arm::*;
use nalgebra::{Matrix3, Vector3, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn model(name: &str) -> ArmModel {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../models")
        .join(name);
    load_model(&p).unwrap_or_else(|e| panic!("{e}"))
}

fn report() -> ArmModel {
    model("lbr-iiwa-report.yaml")
}

fn iiwa7() -> ArmModel {
    model("lbr-iiwa7-r800.urdf")
}

/// A random configuration inside the limits shrunk by `margin` rad; every 10th sample puts one
/// joint exactly on a limit (the edges of the range).
fn random_q(m: &ArmModel, rng: &mut ChaCha8Rng, k: usize, margin: f64) -> JVec {
    let mut q = JVec::zeros();
    for (i, j) in m.joints.iter().enumerate() {
        q[i] = rng.gen_range(j.limits.lower_rad + margin..j.limits.upper_rad - margin);
    }
    if k.is_multiple_of(10) && margin == 0.0 {
        let i = (k / 10) % m.dof();
        let l = &m.joints[i].limits;
        q[i] = if k.is_multiple_of(20) {
            l.lower_rad
        } else {
            l.upper_rad
        };
    }
    q
}

fn q_deg(m: &ArmModel, deg: &[f64]) -> JVec {
    m.jvec(&deg.iter().map(|d| d.to_radians()).collect::<Vec<_>>())
        .expect("dof")
}

#[test]
fn loads_both_models_with_the_stated_numbers() {
    let r = report();
    assert_eq!(r.dof(), 6, "joint 3 locked");
    assert_eq!(r.moving_mass_kg(), 24.0);
    assert_eq!(r.gravity_m_s2, Vector3::new(0.0, 0.0, -9.81));
    let names: Vec<&str> = r.joints.iter().map(|j| j.name.as_str()).collect();
    assert_eq!(
        names,
        ["theta1", "theta2", "theta4", "theta5", "theta6", "theta7"]
    );
    assert_abs_diff_eq!(
        r.joints[2].limits.velocity_rad_s,
        130f64.to_radians(),
        epsilon = 1e-15
    );

    let m = iiwa7();
    assert_eq!(m.dof(), 7);
    let deg: Vec<f64> = m
        .joints
        .iter()
        .map(|j| j.limits.upper_rad.to_degrees())
        .collect();
    for (a, b) in deg
        .iter()
        .zip([170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0])
    {
        assert_abs_diff_eq!(*a, b, epsilon = 1e-9);
    }
    let eff: Vec<f64> = m.joints.iter().map(|j| j.limits.effort_nm).collect();
    assert_eq!(eff, [176.0, 176.0, 110.0, 110.0, 110.0, 40.0, 40.0]);
    // Stretched straight up, the flange is at d1 + d3 + d5 + d7 = 0.3405 + 0.4 + 0.4 + 0.1259 m
    // (the data sheet rounds to 340/400/400/126 mm), 0.2 mm off the axis in y (CAD offsets).
    let up = tool_pose(&m, &JVec::zeros());
    assert_abs_diff_eq!(
        up.translation,
        Vector3::new(0.0, -0.0002, 1.2664),
        epsilon = 1e-12
    );
    // Link 0 (the base) does not move; links 1..7 do.
    assert_abs_diff_eq!(m.moving_mass_kg(), 19.038720, epsilon = 1e-9);
}

#[test]
fn report_fk_equals_its_printed_expressions() {
    let m = report();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for k in 0..500 {
        let q = random_q(&m, &mut rng, k, 0.0);
        let f = forward(&m, &q);
        let (t1, t2, t4, t5, t6) = (q[0], q[1], q[2], q[3], q[4]);
        let (s1, c1, s2, c2) = (t1.sin(), t1.cos(), t2.sin(), t2.cos());
        let (s4, c4, s5, c5, s6, c6) = (t4.sin(), t4.cos(), t5.sin(), t5.cos(), t6.sin(), t6.cos());
        // O1 = O2 = [0, 0, 360] mm.
        assert_abs_diff_eq!(
            f.world_from_joint[1].translation,
            Vector3::new(0.0, 0.0, 0.36),
            epsilon = 1e-12
        );
        // O4 = [420 s2 c1, 420 s1 s2, 420 c2 + 360] mm: the origin of θ5's frame.
        let o4 = Vector3::new(0.42 * s2 * c1, 0.42 * s1 * s2, 0.42 * c2 + 0.36);
        assert_abs_diff_eq!(f.world_from_joint[3].translation, o4, epsilon = 1e-9);
        // O5, as printed: the origin of θ6's frame (and of θ7's: O6 = O5).
        let o5 = Vector3::new(
            0.3995 * s2 * c1 * c4 + 0.42 * s2 * c1 - 0.3995 * s4 * c1 * c2,
            0.3995 * s1 * s2 * c4 + 0.42 * s1 * s2 - 0.3995 * s1 * s4 * c2,
            0.3995 * s2 * s4 + 0.3995 * c2 * c4 + 0.42 * c2 + 0.36,
        );
        assert_abs_diff_eq!(f.world_from_joint[4].translation, o5, epsilon = 1e-9);
        assert_abs_diff_eq!(f.world_from_joint[5].translation, o5, epsilon = 1e-9);
        // Z4, Z5, Z6 and (simplified) Z7 as printed.
        let z = |i: usize| f.world_from_joint[i].rotation.column(2).into_owned();
        let z4 = Vector3::new(
            s2 * c1 * c4 - s4 * c1 * c2,
            s1 * s2 * c4 - s1 * s4 * c2,
            s2 * s4 + c2 * c4,
        );
        assert_abs_diff_eq!(z(3), z4, epsilon = 1e-12);
        let z5 = Vector3::new(
            -(s2 * s4 * c1 + c1 * c2 * c4) * s5 - s1 * c5,
            -(s1 * s2 * s4 + s1 * c2 * c4) * s5 + c1 * c5,
            -(s2 * c4 + s4 * c2) * s5,
        );
        // The report's Z5 z-entry has a sign slip (−(s2 c4 + s4 c2) should be −(s4 c2 − s2 c4));
        // x and y are checked as printed, z against the corrected term.
        assert_abs_diff_eq!(z(4).x, z5.x, epsilon = 1e-12);
        assert_abs_diff_eq!(z(4).y, z5.y, epsilon = 1e-12);
        assert_abs_diff_eq!(z(4).z, -(s4 * c2 - s2 * c4) * s5, epsilon = 1e-12);
        let z6 = Vector3::new(
            ((s2 * s4 * c1 + c1 * c2 * c4) * c5 - s1 * s5) * s6
                - (-s2 * c4 * c1 + s4 * c1 * c2) * c6,
            ((s1 * s2 * s4 + s1 * c2 * c4) * c5 + s5 * c1) * s6
                - (-s1 * s2 * c4 + s1 * s4 * c2) * c6,
            -(-s2 * s4 - c2 * c4) * c6 + (-s2 * c4 + s4 * c2) * s6 * c5,
        );
        assert_abs_diff_eq!(z(5), z6, epsilon = 1e-12);
        let (s24, c24) = (t2 - t4).sin_cos();
        let z7 = Vector3::new(
            (-s1 * s5 + c1 * c5 * c24) * s6 + s24 * c1 * c6,
            (s1 * c5 * c24 + s5 * c1) * s6 + s1 * s24 * c6,
            -s6 * s24 * c5 + c6 * c24,
        );
        assert_abs_diff_eq!(
            f.world_from_tool.rotation.column(2).into_owned(),
            z7,
            epsilon = 1e-12
        );
        // O7 = O6 + 205.5 Z6 (its printed O7 repeats O5's terms garbled, so it is derived here).
        assert_abs_diff_eq!(
            f.world_from_tool.translation,
            o5 + z6 * 0.2055,
            epsilon = 1e-9
        );
    }
}

fn fd_jacobian(m: &ArmModel, q: &JVec) -> Jac {
    let h = 1e-6;
    let mut j = Jac::zeros();
    for i in 0..m.dof() {
        let (mut qp, mut qm) = (*q, *q);
        qp[i] += h;
        qm[i] -= h;
        let (tp, tm) = (tool_pose(m, &qp), tool_pose(m, &qm));
        let v = (tp.translation - tm.translation) / (2.0 * h);
        // ω^ = Ṙ Rᵀ
        let w: Matrix3<f64> =
            (tp.rotation - tm.rotation) / (2.0 * h) * tool_pose(m, q).rotation.transpose();
        let w = Vector3::new(
            w[(2, 1)] - w[(1, 2)],
            w[(0, 2)] - w[(2, 0)],
            w[(1, 0)] - w[(0, 1)],
        ) * 0.5;
        j.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
        j.fixed_view_mut::<3, 1>(3, i).copy_from(&w);
    }
    j
}

#[test]
fn jacobian_equals_finite_differences_over_1000_configurations() {
    for m in [report(), iiwa7()] {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for k in 0..1000 {
            let q = random_q(&m, &mut rng, k, 0.0);
            let (j, _) = jacobian(&m, &q);
            let fd = fd_jacobian(&m, &q);
            let diff = (j - fd).abs().max();
            assert!(diff < 1e-6, "{}: sample {k}: |J − J_fd| = {diff:e}", m.name);
        }
    }
}

fn fd_gradient(f: impl Fn(&JVec) -> f64, q: &JVec, n: usize) -> JVec {
    let h = 1e-6;
    let mut g = JVec::zeros();
    for i in 0..n {
        let (mut qp, mut qm) = (*q, *q);
        qp[i] += h;
        qm[i] -= h;
        g[i] = (f(&qp) - f(&qm)) / (2.0 * h);
    }
    g
}

#[test]
fn gravity_is_the_gradient_of_the_potential_energy() {
    for m in [report(), iiwa7()] {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for k in 0..300 {
            let q = random_q(&m, &mut rng, k, 0.0);
            let g = gravity_torques(&m, &q);
            let fd = fd_gradient(|q| potential_energy(&m, q), &q, m.dof());
            let diff = (g - fd).abs().max();
            assert!(diff < 1e-6, "{}: |g − ∇V| = {diff:e} N·m", m.name);
        }
    }
}

#[test]
fn static_torque_for_a_tool_wrench_is_the_gradient_of_the_total_potential() {
    // A constant external force F on the tool has potential −F·p_tool(q), so the holding torque
    // is ∇(V − F·p) = g − J_vᵀ F: the sign convention τ = g − Jᵀ F_ext, checked independently.
    let m = report();
    let f = Vector3::new(0.0, -5.0, 0.0); // the report's wrench [0, −5, 0, 0, 0, 0] N
    let wrench = Vector6::new(f.x, f.y, f.z, 0.0, 0.0, 0.0);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for k in 0..200 {
        let q = random_q(&m, &mut rng, k, 0.0);
        let tau = static_torques(&m, &q, &wrench);
        let fd = fd_gradient(
            |q| potential_energy(&m, q) - f.dot(&tool_pose(&m, q).translation),
            &q,
            m.dof(),
        );
        assert!((tau - fd).abs().max() < 1e-6);
    }
}

#[test]
fn mass_matrix_is_symmetric_positive_definite_and_matches_rnea() {
    for m in [report(), iiwa7()] {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for k in 0..300 {
            let q = random_q(&m, &mut rng, k, 0.0);
            let mm = mass_matrix(&m, &q);
            assert!((mm - mm.transpose()).abs().max() < 1e-12);
            let eig = mm.symmetric_eigenvalues();
            assert!(
                eig.min() > 0.0,
                "{}: M not positive definite: {eig:?}",
                m.name
            );
            // Column i of M is the torque of a unit q̈_i without gravity or velocity (RNEA), a
            // second, independent way (recursive, local frames) against the composite bodies.
            for i in 0..m.dof() {
                let mut e = JVec::zeros();
                e[i] = 1.0;
                let col = rnea(&m, &q, &JVec::zeros(), &e, false);
                for r in 0..m.dof() {
                    assert_abs_diff_eq!(col[r], mm[(r, i)], epsilon = 1e-10);
                }
            }
        }
    }
}

#[test]
fn the_articulated_body_algorithm_equals_the_mass_matrix_solve_and_inverts_rnea() {
    for m in [report(), iiwa7()] {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut worst = 0.0_f64;
        for k in 0..300 {
            let q = random_q(&m, &mut rng, k, 0.0);
            let mut qd = JVec::zeros();
            let mut tau = JVec::zeros();
            for i in 0..m.dof() {
                qd[i] = rng.gen_range(-2.0..2.0);
                tau[i] = rng.gen_range(-50.0..50.0);
            }
            let state = ArmState { q, qd };
            let aba = forward_dynamics(&m, &state, &tau);
            let crba = forward_dynamics_crba(&m, &state, &tau);
            // Two algorithms (O(n) recursion in world coordinates; mass matrix and Cholesky).
            let scale = crba.abs().max().max(1.0);
            worst = worst.max((aba - crba).abs().max() / scale);
            // And the inverse: RNEA of the acceleration found gives back the torque.
            let mut back = rnea(&m, &q, &qd, &aba, true);
            for i in 0..m.dof() {
                back[i] += m.joints[i].damping_nms_rad * qd[i];
            }
            for i in 0..m.dof() {
                assert_abs_diff_eq!(back[i], tau[i], epsilon = 1e-8 * tau.abs().max().max(1.0));
            }
            for i in m.dof()..MAX_DOF {
                assert_eq!(aba[i], 0.0);
            }
        }
        println!(
            "{}: ABA against CRBA, worst relative difference {worst:e}",
            m.name
        );
        assert!(worst < 1e-10, "{}: ABA against CRBA: {worst:e}", m.name);
    }
}

#[test]
fn rnea_equals_m_qdd_plus_c_qd_plus_g_with_c_from_christoffel_symbols() {
    for m in [report(), iiwa7()] {
        let n = m.dof();
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        for k in 0..100 {
            let q = random_q(&m, &mut rng, k, 0.0);
            let mut qd = JVec::zeros();
            let mut qdd = JVec::zeros();
            for i in 0..n {
                qd[i] = rng.gen_range(-1.5..1.5);
                qdd[i] = rng.gen_range(-3.0..3.0);
            }
            // C(q, q̇) q̇ from the Christoffel symbols of ∂M/∂q by central differences
            // (Spong et al., eq. 7.54): c_i = Σ_jk (∂M_ij/∂q_k − ½ ∂M_jk/∂q_i) q̇_j q̇_k.
            let h = 1e-6;
            let dm: Vec<_> = (0..n)
                .map(|k| {
                    let (mut qp, mut qm) = (q, q);
                    qp[k] += h;
                    qm[k] -= h;
                    (mass_matrix(&m, &qp) - mass_matrix(&m, &qm)) / (2.0 * h)
                })
                .collect();
            let mut c = JVec::zeros();
            for i in 0..n {
                for j in 0..n {
                    for kk in 0..n {
                        c[i] += (dm[kk][(i, j)] - 0.5 * dm[i][(j, kk)]) * qd[j] * qd[kk];
                    }
                }
            }
            let lhs = rnea(&m, &q, &qd, &qdd, true);
            let rhs = mass_matrix(&m, &q) * qdd + c + gravity_torques(&m, &q);
            let diff = (lhs - rhs).abs().max();
            assert!(diff < 1e-6, "{}: |RNEA − (Mq̈ + Cq̇ + g)| = {diff:e}", m.name);
        }
    }
}

#[test]
fn a_passive_arm_keeps_its_energy_for_10_s_at_1_khz() {
    for m in [report(), iiwa7()] {
        let n = m.dof();
        // Released from rest, out of balance: it swings freely (no torque, no friction).
        let mut s = ArmState {
            q: q_deg(&m, &[20.0, 50.0, -30.0, 40.0, 60.0, 10.0, -20.0][..n]),
            qd: JVec::zeros(),
        };
        let energy = |s: &ArmState| kinetic_energy(&m, s) + potential_energy(&m, &s.q);
        let e0 = energy(&s);
        let (mut worst, mut ke_max) = (0.0f64, 0.0f64);
        for _ in 0..10_000 {
            s = rk4_step(&m, &s, &JVec::zeros(), 1e-3);
            worst = worst.max((energy(&s) - e0).abs());
            ke_max = ke_max.max(kinetic_energy(&m, &s));
        }
        // Relative to the energy that sloshed between potential and kinetic (a reference that
        // does not depend on where the potential is zero).
        assert!(
            ke_max > 1.0,
            "{}: the arm should swing (KE max {ke_max} J)",
            m.name
        );
        let rel = worst / ke_max;
        assert!(
            rel < 1e-3,
            "{}: energy drift {worst:e} J = {:.2e} of KE max {ke_max:.1} J",
            m.name,
            rel
        );
    }
}

#[test]
fn fk_ik_fk_round_trip_over_1000_random_reachable_poses() {
    for m in [report(), iiwa7()] {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut worst = (0.0f64, 0.0f64, 0usize);
        for k in 0..1000 {
            let q_true = random_q(&m, &mut rng, k, 0.1);
            let target = tool_pose(&m, &q_true);
            let mut seed = q_true;
            for i in 0..m.dof() {
                seed[i] += rng.gen_range(-0.2..0.2);
            }
            let sol = solve_ik(&m, &target, &seed, &SolveOptions::default())
                .unwrap_or_else(|e| panic!("{}: sample {k}: {e}", m.name));
            let back = tool_pose(&m, &sol.q);
            let e = pose_error(&target, &back);
            let (ep, er) = (e.fixed_rows::<3>(0).norm(), e.fixed_rows::<3>(3).norm());
            assert!(
                ep < 1e-9 && er < 1e-9,
                "{}: sample {k}: {ep:e} m, {er:e} rad",
                m.name
            );
            worst = (
                worst.0.max(ep),
                worst.1.max(er),
                worst.2.max(sol.iterations),
            );
        }
        println!(
            "{}: worst residual {:e} m, {:e} rad, {} iterations",
            m.name, worst.0, worst.1, worst.2
        );
    }
}

#[test]
fn unreachable_pose_is_a_typed_not_converged_error() {
    let m = report();
    let mut far = tool_pose(&m, &JVec::zeros());
    far.translation = Vector3::new(3.0, 0.0, 0.5); // reach is ~1.4 m
    match solve_ik(&m, &far, &JVec::zeros(), &SolveOptions::default()) {
        Err(IkError::NotConverged {
            residual_m,
            iterations,
            ..
        }) => {
            assert!(residual_m > 1.0, "{residual_m}");
            assert!(iterations <= 200);
        }
        Ok(s) => panic!("converged to an unreachable pose: {s:?}"),
    }
}

#[test]
fn ik_step_is_finite_and_bounded_at_and_near_singularities() {
    // (configuration in degrees, whether it is singular)
    type Case = (Vec<f64>, bool);
    let cases: [(ArmModel, Vec<Case>); 2] = [
        // Report arm: elbow straight (θ4 = 0), wrist aligned (θ6 = 0), both, everything at 0
        // (the wrist centre on the base axis too), and just off the elbow singularity.
        (
            report(),
            vec![
                (vec![0.0, 30.0, 0.0, 0.0, 75.0, 0.0], true),
                (vec![0.0, 30.0, -45.0, 0.0, 0.0, 0.0], true),
                (vec![10.0, 30.0, 0.0, 20.0, 0.0, 0.0], true),
                (vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0], true),
                (vec![0.0, 30.0, 1e-7, 0.0, 75.0, 0.0], true),
            ],
        ),
        // iiwa 7: elbow straight (A4 = 0) is singular; A6 = 0 alone is not for a 7-DOF arm
        // (A5 and A7 align but the other joints keep rank 6); all zero is, and so is just off it.
        (
            iiwa7(),
            vec![
                (vec![0.0, 30.0, 0.0, 0.0, 0.0, 60.0, 0.0], true),
                (vec![0.0, 30.0, 0.0, -60.0, 0.0, 0.0, 0.0], false),
                (vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], true),
                (vec![0.0, 1e-7, 0.0, 1e-7, 0.0, 1e-7, 0.0], true),
            ],
        ),
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    for (m, configs) in cases {
        let solver = RateIk::new(IkParams::new(JVec::zeros()));
        let vmax = m.velocity_limits();
        for (deg, singular) in configs {
            let q = q_deg(&m, &deg);
            let (jac, _) = jacobian(&m, &q);
            for _ in 0..200 {
                // Any twist, up to 2 m/s and 5 rad/s: the step must stay finite and in limits.
                let twist = Vector6::from_fn(|r, _| {
                    rng.gen_range(-1.0..1.0) * if r < 3 { 2.0 } else { 5.0 }
                });
                let s = solver.step(&m, &q, &jac, &twist, 1e-3);
                for i in 0..m.dof() {
                    assert!(s.qdot[i].is_finite(), "{}: {deg:?}: NaN", m.name);
                    assert!(
                        s.qdot[i].abs() <= vmax[i] * (1.0 + 1e-12),
                        "{}: {deg:?}: joint {i} {} > {}",
                        m.name,
                        s.qdot[i],
                        vmax[i]
                    );
                }
            }
            let s = solver.step(
                &m,
                &q,
                &jac,
                &Vector6::new(0.01, 0.0, 0.0, 0.0, 0.0, 0.0),
                1e-3,
            );
            if singular {
                assert!(
                    s.sigma_min < 1e-6,
                    "{}: {deg:?}: σ_min {:e} at a singularity",
                    m.name,
                    s.sigma_min
                );
                assert!(
                    s.damping > 0.03,
                    "{}: {deg:?}: damping {} at a singularity",
                    m.name,
                    s.damping
                );
            } else {
                assert!(
                    s.sigma_min > 0.01,
                    "{}: {deg:?}: σ_min {:e}",
                    m.name,
                    s.sigma_min
                );
            }
        }
    }
}

#[test]
fn ik_step_tracks_a_twist_where_the_arm_is_well_conditioned() {
    let m = iiwa7();
    let q = q_deg(&m, &[0.0, 30.0, 0.0, -60.0, 0.0, 60.0, 0.0]);
    let (jac, _) = jacobian(&m, &q);
    let mut params = IkParams::new(q);
    params.posture_gain = 0.0;
    let twist = Vector6::new(0.05, -0.02, 0.03, 0.0, 0.1, 0.0);
    let s = RateIk::new(params).step(&m, &q, &jac, &twist, 1e-3);
    assert_eq!(s.scale, 1.0);
    assert_eq!(s.damping, 0.0);
    assert!((jac * s.qdot - twist).norm() < 1e-12);
}

#[test]
fn bad_files_name_the_file_the_joint_and_the_problem() {
    let dh = |joints: &str| {
        format!(
            "name: x\nconvention: standard\nlength_unit: mm\nangle_unit: deg\nlink_radius_m: 0.05\njoints:\n{joints}"
        )
    };
    let e = parse_dh_yaml(&dh("  - { name: j1, alpha: 0, a: 0, d: 100, lower: 10, upper: -10, velocity: 90, effort_nm: 10 }\n"), "bad.yaml")
        .expect_err("limits");
    assert_eq!(e.joint.as_deref(), Some("j1"));
    assert!(
        e.to_string()
            .starts_with("bad.yaml: joint `j1`: position limits"),
        "{e}"
    );
    let e = parse_dh_yaml(
        &dh("  - { name: j2, alpha: 0, a: 0, d: 100, lower: -10, upper: 10, effort_nm: 10 }\n"),
        "bad.yaml",
    )
    .expect_err("velocity");
    assert_eq!(e.to_string(), "bad.yaml: joint `j2`: `velocity` is missing");
    let e = parse_dh_yaml(
        &dh("  - { name: j3, alpha: 0, a: 0, d: 100, lowr: -10 }\n"),
        "bad.yaml",
    )
    .expect_err("typo");
    assert!(e.to_string().contains("unknown field `lowr`"), "{e}");
    let urdf = r#"<robot name="r"><link name="a"/><link name="b"/>
        <joint name="slide" type="prismatic"><parent link="a"/><child link="b"/><axis xyz="1 0 0"/>
        <limit lower="0" upper="1" velocity="1" effort="1"/></joint></robot>"#;
    let e = parse_urdf(urdf, "bad.urdf", None).expect_err("prismatic");
    assert!(
        e.to_string()
            .starts_with("bad.urdf: joint `slide`: joint type Prismatic is not supported"),
        "{e}"
    );
    let e = parse_urdf("<robot", "bad.urdf", None).expect_err("xml");
    assert!(
        e.to_string().starts_with("bad.urdf: not a valid URDF"),
        "{e}"
    );
}
