//! The pose graph's tests: Jacobians and the bias's gradient against central differences,
//! the bias recovered, the fill-reducing order against the order of the nodes, a loop closed
//! and a wrong closure switched off.

use super::*;

/// Jacobians against central differences.
#[test]
fn the_jacobians_are_the_derivatives_of_the_error() {
    let xi = Pose2::new(1.0, -2.0, 0.7);
    let xj = Pose2::new(3.0, 0.5, -2.0);
    let z = Pose2::new(0.4, 1.1, 0.3);
    let (_, a, b) = error_and_jacobians(&xi, &xj, &z);
    let h = 1e-6;
    for k in 0..3 {
        let bump = |p: &Pose2, s: f64| {
            let mut v = p.to_array();
            v[k] += s;
            Pose2::from_array(v)
        };
        let da = (error_and_jacobians(&bump(&xi, h), &xj, &z).0
            - error_and_jacobians(&bump(&xi, -h), &xj, &z).0)
            / (2.0 * h);
        let db = (error_and_jacobians(&xi, &bump(&xj, h), &z).0
            - error_and_jacobians(&xi, &bump(&xj, -h), &z).0)
            / (2.0 * h);
        for r in 0..3 {
            assert!((da[r] - a[(r, k)]).abs() < 1e-6, "A[{r},{k}]");
            assert!((db[r] - b[(r, k)]).abs() < 1e-6, "B[{r},{k}]");
        }
    }
}

/// Nodes 0.5 m apart round a square, `per_side` to a side, turning left at its corners.
fn square(per_side: usize) -> Vec<Pose2> {
    let l = per_side as f64 * 0.5;
    (0..4 * per_side)
        .map(|k| {
            let side = k / per_side;
            let s = (k % per_side) as f64 * 0.5;
            let th = side as f64 * std::f64::consts::FRAC_PI_2;
            let corner = [[0.0, 0.0], [l, 0.0], [l, l], [0.0, l]][side];
            Pose2::new(corner[0] + s * th.cos(), corner[1] + s * th.sin(), th)
        })
        .collect()
}

/// The largest distance between a pose and its truth, m.
fn worst_error(poses: &[Pose2], truth: &[Pose2]) -> f64 {
    poses
        .iter()
        .zip(truth)
        .map(|(a, b)| (a.x - b.x).hypot(a.y - b.y))
        .fold(0.0f64, f64::max)
}

/// An edge that is on.
fn edge(from: usize, to: usize, z: Pose2, info: Matrix3<f64>, kind: EdgeKind) -> Edge {
    Edge {
        from,
        to,
        z,
        info,
        kind,
        robust: kind == EdgeKind::Closure,
        outlier: false,
    }
}

/// Odometry edges that turn 0.02 rad too far per metre, beside sequential edges that do
/// not, and two closures: the bias comes out of the optimisation, and the loop closes
/// tighter with it than without.
#[test]
fn the_odometry_heading_bias_is_estimated_with_the_poses() {
    // Truth: 60 nodes 0.5 m apart round a 7.5 m square.
    let truth = square(15);
    let build = |estimate: bool| {
        let mut g = PoseGraph {
            odometry_bias: estimate.then_some(OdometryBias {
                rad_per_m: 0.0,
                prior_sigma: 0.05,
            }),
            ..PoseGraph::default()
        };
        let mut p = truth[0];
        g.add_node(p);
        for k in 1..truth.len() {
            let d = truth[k - 1].between(&truth[k]);
            let len = d.x.hypot(d.y);
            // The front end: unbiased, with alternating errors; the wheels: biased.
            let wobble = if k % 2 == 0 { 0.004 } else { -0.004 };
            let seq = Pose2::new(d.x, d.y, d.theta + wobble);
            let odo = Pose2::new(d.x, d.y, d.theta + 0.02 * len);
            p = p.compose(&odo);
            g.add_node(p);
            for (z, kind, sigma) in [
                (seq, EdgeKind::Sequential, 0.01),
                (odo, EdgeKind::Odometry, 0.01),
            ] {
                g.add_edge(edge(k - 1, k, z, info_of(0.02, sigma), kind));
            }
        }
        for (from, to) in [(0, 59), (14, 44)] {
            let z = truth[from].between(&truth[to]);
            g.add_edge(edge(from, to, z, info_of(0.03, 0.01), EdgeKind::Closure));
        }
        g.optimize(&OptimizeConfig::default());
        (worst_error(&g.poses, &truth), g.odometry_bias)
    };
    let (without, none) = build(false);
    let (with, bias) = build(true);
    assert!(none.is_none());
    let b = bias.expect("estimated").rad_per_m;
    assert!((b - 0.02).abs() < 0.002, "bias {b} rad/m, not 0.02");
    assert!(
        with < 0.5 * without,
        "worst pose error {with} m with the bias, {without} m without"
    );
}

/// A loop of 120 nodes round a 15 m square, closed to the start and across it every 10
/// nodes, on odometry that turns 0.01 rad too far per metre: the fill-reducing order gives
/// the same optimum as the order of the nodes, with a factor of fewer non-zeros.
#[test]
fn the_fill_reducing_order_solves_the_same_graph_with_a_sparser_factor() {
    let truth = square(30);
    let mut g = PoseGraph::default();
    let mut p = truth[0];
    g.add_node(p);
    for k in 1..truth.len() {
        let d = truth[k - 1].between(&truth[k]);
        let odo = Pose2::new(d.x, d.y, d.theta + 0.01 * d.x.hypot(d.y));
        p = p.compose(&odo);
        g.add_node(p);
        g.add_edge(edge(
            k - 1,
            k,
            odo,
            info_of(0.02, 0.01),
            EdgeKind::Sequential,
        ));
    }
    let closures = (0..12)
        .map(|k| (10 * k, (10 * k + 60) % 120))
        .chain([(0, 119)]);
    for (from, to) in closures {
        let z = truth[from].between(&truth[to]);
        g.add_edge(edge(from, to, z, info_of(0.03, 0.01), EdgeKind::Closure));
    }
    let order = g.ordering();
    let mut seen = order.clone();
    seen.sort_unstable();
    assert_eq!(
        seen,
        (0..g.variables()).collect::<Vec<_>>(),
        "a permutation"
    );
    let natural: Vec<usize> = (0..g.variables()).collect();
    let fill = |inv: &[usize]| {
        let (coo, _) = g.normal_equations(3.0, inv);
        let chol = CscCholesky::factor(&CscMatrix::from(&coo)).expect("positive definite");
        chol.l().nnz()
    };
    let (ordered_nnz, natural_nnz) = (fill(&order), fill(&natural));
    assert!(
        10 * ordered_nnz < 7 * natural_nnz,
        "factor non-zeros: {ordered_nnz} ordered, {natural_nnz} in the order of the nodes"
    );
    let cfg = OptimizeConfig::default();
    let mut by_nodes = g.clone();
    by_nodes.levenberg_marquardt(&cfg, &natural);
    g.levenberg_marquardt(&cfg, &order);
    for (a, b) in g.poses.iter().zip(&by_nodes.poses) {
        assert!(
            (a.x - b.x).abs() < 1e-9 && (a.y - b.y).abs() < 1e-9,
            "{a:?} {b:?}"
        );
        assert!((a.theta - b.theta).abs() < 1e-9, "{a:?} {b:?}");
    }
    let worst = worst_error(&g.poses, &truth);
    assert!(worst < 0.1, "worst pose error {worst} m");
}

/// The bias's column of the normal equations against central differences of the cost.
#[test]
fn the_bias_gradient_is_the_derivative_of_the_cost() {
    let mut g = PoseGraph {
        odometry_bias: Some(OdometryBias {
            rad_per_m: 0.013,
            prior_sigma: 0.05,
        }),
        ..PoseGraph::default()
    };
    g.add_node(Pose2::new(0.0, 0.0, 0.0));
    g.add_node(Pose2::new(1.1, 0.2, 0.3));
    let z = Pose2::new(1.0, 0.1, 0.2);
    g.add_edge(edge(0, 1, z, info_of(0.05, 0.02), EdgeKind::Odometry));
    let (_, b) = g.normal_equations(3.0, &g.ordering());
    let h = 1e-7;
    let at = |db: f64| {
        let bias = g.odometry_bias.map(|c| OdometryBias {
            rad_per_m: c.rad_per_m + db,
            ..c
        });
        g.cost_with(&g.poses, bias, 3.0)
    };
    let numeric = (at(h) - at(-h)) / (2.0 * h);
    let analytic = b[b.len() - 1];
    assert!(
        (numeric - analytic).abs() < 1e-4 * analytic.abs().max(1.0),
        "{numeric} against {analytic}"
    );
}

/// A square loop driven with a drifting heading: the closure pulls the last node home,
/// and a wrong closure added beside the right one is switched off and bends nothing.
#[test]
fn a_loop_closes_and_a_wrong_closure_is_rejected() {
    // Truth: 40 nodes round a 10 m square.
    let truth: Vec<Pose2> = (0..40)
        .map(|k| {
            let side = k / 10;
            let s = (k % 10) as f64;
            let th = side as f64 * std::f64::consts::FRAC_PI_2;
            let corner = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]][side];
            Pose2::new(corner[0] + s * th.cos(), corner[1] + s * th.sin(), th)
        })
        .collect();
    let build = |wrong: bool| {
        let mut g = PoseGraph::default();
        // Odometry with a heading bias: each step turns 0.01 rad too far.
        let mut p = truth[0];
        g.add_node(p);
        let odo = info_of(0.05, 0.02);
        for k in 1..truth.len() {
            let d = truth[k - 1].between(&truth[k]);
            let z = Pose2::new(d.x, d.y, d.theta + 0.01);
            p = p.compose(&z);
            g.add_node(p);
            g.add_edge(Edge {
                from: k - 1,
                to: k,
                z,
                info: odo,
                kind: EdgeKind::Sequential,
                robust: false,
                outlier: false,
            });
        }
        let closure = |from: usize, to: usize, z: Pose2| Edge {
            from,
            to,
            z,
            info: info_of(0.02, 0.01),
            kind: EdgeKind::Closure,
            robust: true,
            outlier: false,
        };
        // The last node seen from the first: the truth.
        g.add_edge(closure(0, 39, truth[0].between(&truth[39])));
        g.add_edge(closure(5, 35, truth[5].between(&truth[35])));
        if wrong {
            // Node 20 "seen" from node 2, 3 m off where it is.
            let z = truth[2]
                .between(&truth[20])
                .compose(&Pose2::new(3.0, 0.0, 0.5));
            g.add_edge(closure(2, 20, z));
        }
        g
    };
    let err = |g: &PoseGraph| {
        g.poses
            .iter()
            .zip(&truth)
            .map(|(a, b)| (a.x - b.x).hypot(a.y - b.y))
            .fold(0.0f64, f64::max)
    };
    let mut g = build(false);
    let before = err(&g);
    let cfg = OptimizeConfig::default();
    let r = g.optimize(&cfg);
    let after = err(&g);
    assert!(before > 1.0, "the drift bends the loop: {before}");
    assert!(after < 0.15, "closed: {after} (was {before}); {r:?}");
    assert!(r.final_cost < r.initial_cost);
    assert_eq!(r.new_outliers, 0);

    let mut w = build(true);
    let r = w.optimize(&cfg);
    assert_eq!(r.new_outliers, 1, "{r:?}");
    assert!(w.edges.last().is_some_and(|e| e.outlier));
    let bent = err(&w);
    assert!(
        (bent - after).abs() < 0.01,
        "the wrong closure bent the map: {bent} against {after}"
    );
}
