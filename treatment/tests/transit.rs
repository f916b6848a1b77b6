//! Moves between the shipped plan's nodes: within every joint's speed and acceleration limit
//! (checked by finite differences of the sampled move, not from the profile's own numbers),
//! ending on the next node at rest, tight (one joint at its bound, so no faster move on the
//! same path exists), and clear of the room along the way; the transit time of the plan against
//! a naive constant-speed move.

use std::path::Path;

use beamflow_robots::arm::JVec;
use beamflow_treatment::Scene;
use beamflow_treatment::plan::{PlanSettings, generate};
use beamflow_treatment::room::{default_target, shipped_scene};
use beamflow_treatment::transit::{Move, MoveLimits, move_clearance};

fn scene() -> (Scene, JVec) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    shipped_scene(&root).expect("the shipped model and room")
}

#[test]
fn node_to_node_moves_are_time_optimal_within_limits_and_clear() {
    let (scene, home) = scene();
    let target = default_target(&scene, &home, 0.8);
    let set = generate(&scene, &target, &home, &PlanSettings::default());
    let dof = scene.model.joints.len();
    // Half of every joint's speed limit, 1 rad/s² (an assumption: KUKA gives no accelerations).
    let limits = MoveLimits::of(&scene, 0.5, 1.0);
    let (mut optimal, mut naive) = (0.0, 0.0);
    let mut min_clear = f64::INFINITY;
    let mut moves = 0;
    for path in &set.paths {
        for pair in path.windows(2) {
            let from = scene.model.jvec(&set.nodes[pair[0]].q_rad).expect("q");
            let to = scene.model.jvec(&set.nodes[pair[1]].q_rad).expect("q");
            let mv = Move::new(from, to, dof, &limits);
            let dt = 1e-4;
            let mut tight: f64 = 0.0;
            let mut tight_a: f64 = 0.0;
            let mut prev_v: Option<JVec> = None;
            let steps = (mv.duration_s / dt).ceil() as usize;
            for k in 0..=steps {
                let t = k as f64 * dt;
                let (q0, _) = mv.sample(t);
                let (q1, _) = mv.sample(t + dt);
                let v = (q1 - q0) / dt;
                for i in 0..dof {
                    let ratio = v[i].abs() / limits.speed_rad_s[i];
                    assert!(ratio <= 1.0 + 1e-6, "joint {i} at {ratio} of its speed");
                    tight = tight.max(ratio);
                    if let Some(p) = &prev_v {
                        let a = (v[i] - p[i]).abs() / dt;
                        tight_a = tight_a.max(a / limits.accel_rad_s2[i]);
                        // Finite differences straddle the profile's switching instants: allow
                        // one step's worth of error there.
                        assert!(
                            a <= limits.accel_rad_s2[i] * (1.0 + 1e-3) + 1e-6 / dt,
                            "joint {i}: {a} rad/s²"
                        );
                    }
                }
                prev_v = Some(v);
            }
            let (end, end_v) = mv.sample(mv.duration_s);
            assert!((end - to).norm() < 1e-12, "the move ends on its node");
            assert!(end_v.norm() < 1e-12, "at rest");
            // Time-optimal: one joint reaches its speed bound, or (a triangle) one accelerates
            // at its bound; no move on the same path within the same limits is faster.
            assert!(
                tight > 1.0 - 1e-3 || tight_a > 0.99,
                "neither bound is active: {tight} of speed, {tight_a} of acceleration"
            );
            let (c, a, b) = move_clearance(&scene, &mv, 0.5f64.to_radians());
            assert!(c > 0.0, "a move between nodes collides: {a} – {b} at {c} m");
            min_clear = min_clear.min(c);
            optimal += mv.duration_s;
            naive += mv.naive_duration_s(dof, 10f64.to_radians());
            moves += 1;
        }
    }
    assert!(moves >= 5, "{moves} moves");
    println!(
        "{moves} node-to-node moves: {optimal:.2} s time-optimal (half speed, 1 rad/s²) vs {naive:.2} s at a constant 10°/s; closest approach {:.3} m",
        min_clear
    );
    assert!(
        optimal < naive,
        "the time-optimal plan is slower than naive"
    );
}

#[test]
fn a_short_move_is_a_triangle_and_a_long_one_a_trapezoid() {
    let (scene, home) = scene();
    let dof = scene.model.joints.len();
    let limits = MoveLimits::of(&scene, 1.0, 1.0);
    // Joint 1 alone: speed 98°/s = 1.710 rad/s, 1 rad/s².
    let v = limits.speed_rad_s[0];
    let mut short = home;
    short[0] += 0.5; // v²/a = 2.92 rad > 0.5: triangle, 2 √(0.5 / 1) s.
    let mv = Move::new(home, short, dof, &limits);
    assert!(
        (mv.duration_s - 2.0 * 0.5f64.sqrt()).abs() < 1e-12,
        "{}",
        mv.duration_s
    );
    let mut long = home;
    long[0] += 4.0; // trapezoid: v/a + d/v.
    let mv = Move::new(home, long, dof, &limits);
    assert!(
        (mv.duration_s - (v / 1.0 + 4.0 / v)).abs() < 1e-12,
        "{}",
        mv.duration_s
    );
    let still = Move::new(home, home, dof, &limits);
    assert_eq!(still.duration_s, 0.0);
}
