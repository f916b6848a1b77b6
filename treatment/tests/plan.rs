//! The plan generator against the shipped room and the report's arm: every kept node is checked
//! here from outside the generator (forward kinematics of its joint positions, the limits, the
//! distance query), and a node placed inside the couch is rejected with the pair named.

use std::path::Path;

use beamflow_robots::arm::{JVec, tool_pose};
use beamflow_treatment::geometry::{P3, Shape};
use beamflow_treatment::plan::{PlanSettings, check_node, generate};
use beamflow_treatment::room::{Group, Obstacle, default_target, shipped_scene};
use beamflow_treatment::{Rejection, Room, Scene};

fn scene() -> (Scene, JVec) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    shipped_scene(&root).expect("the shipped model and room")
}

#[test]
fn the_home_pose_is_clear_and_the_target_is_the_machine_centre() {
    let (scene, home) = scene();
    let c = scene.closest(&home, &[]);
    assert!(c.distance_m > 0.05, "home: {c:?}");
    let target = default_target(&scene, &home, 0.8);
    assert!(
        (target - scene.room.machine_centre).norm() < 1e-3,
        "beam point {target:?} vs machine centre {:?}",
        scene.room.machine_centre
    );
    // Shoulder down into the floor: the query names the floor (or the pedestal) as the pair.
    let mut down = home;
    down[1] = 110f64.to_radians();
    let c = scene.closest(&down, &[]);
    assert!(c.distance_m < 0.0, "{c:?}");
    assert!(
        ["floor", "couch-top", "patient-trunk", "couch-column"].contains(&c.b),
        "{c:?}"
    );
}

#[test]
fn every_kept_node_reaches_its_beam_within_limits_and_clear_of_everything() {
    let (scene, home) = scene();
    let target = default_target(&scene, &home, 0.8);
    let s = PlanSettings::default();
    let set = generate(&scene, &target, &home, &s);
    let (unreachable, limit, collision) = set.rejected_by();
    println!(
        "{} candidates tried: {} kept, rejected {unreachable} unreachable, {limit} at a joint limit, {collision} in collision; {} paths",
        set.tried,
        set.nodes.len(),
        set.paths.len()
    );
    assert_eq!(
        set.tried,
        set.nodes.len() + set.rejected.len(),
        "every candidate is kept or rejected"
    );
    assert!(set.nodes.len() >= 10, "only {} nodes kept", set.nodes.len());
    let model = &scene.model;
    for node in &set.nodes {
        let q = model.jvec(&node.q_rad).expect("q");
        let tool = tool_pose(model, &q);
        let source = P3::from(node.source_m);
        assert!(
            (tool.translation - source).norm() < 1e-6,
            "node {}: source off by {} m",
            node.id,
            (tool.translation - source).norm()
        );
        let beam = (target - source).normalize();
        let z = tool.rotation.column(2).into_owned();
        let angle = z.cross(&beam).norm().atan2(z.dot(&beam));
        assert!(angle < 1e-6, "node {}: beam off by {angle} rad", node.id);
        assert!(((target - source).norm() - 0.8).abs() < 1e-9);
        for (i, j) in model.joints.iter().enumerate() {
            assert!(
                q[i] >= j.limits.lower_rad + s.limit_margin_rad - 1e-12
                    && q[i] <= j.limits.upper_rad - s.limit_margin_rad + 1e-12,
                "node {}: {} at {} rad",
                node.id,
                j.name,
                q[i]
            );
        }
        let c = scene.closest(&q, &[]);
        assert!(
            c.distance_m >= s.clearance_m,
            "node {}: {c:?} closer than {} m",
            node.id,
            s.clearance_m
        );
    }
    // Paths cover every node once.
    let mut seen: Vec<usize> = set.paths.iter().flatten().copied().collect();
    seen.sort_unstable();
    assert_eq!(seen, (0..set.nodes.len()).collect::<Vec<_>>());
}

#[test]
fn a_node_inside_the_couch_is_rejected_naming_the_pair() {
    let (mut scene, home) = scene();
    let target = default_target(&scene, &home, 0.8);
    let s = PlanSettings::default();
    // A node that is fine in the shipped room...
    let set = generate(&scene, &target, &home, &s);
    let node = set.nodes.first().expect("a node");
    let source = P3::from(node.source_m);
    assert!(check_node(&scene, &target, &source, &home, &s).is_ok());
    // ...is rejected once a couch part sits where its linac is.
    let room = Room {
        obstacles: scene
            .room
            .obstacles
            .iter()
            .cloned()
            .chain([Obstacle {
                name: "couch-extension".into(),
                group: Group::Couch,
                shape: Shape::Sphere {
                    centre: source,
                    radius: 0.05,
                },
                touches: vec![],
            }])
            .collect(),
        ..scene.room.clone()
    };
    scene = Scene::new(room, scene.model.clone());
    match check_node(&scene, &target, &source, &home, &s) {
        Err(Rejection::Collision { a, b, distance_m }) => {
            assert_eq!(b, "couch-extension");
            assert!(a == "linac" || a.starts_with("link"), "{a}");
            assert!(distance_m < 0.0, "{distance_m}");
        }
        other => panic!("expected a collision with the couch, got {other:?}"),
    }
}

#[test]
fn a_room_file_with_a_bad_shape_names_the_obstacle() {
    let text = "name: r\nsource: s\nmachine_centre_m: [0, 0, 0]\narm: {link_radius_m: 0.06, linac_radius_m: 0.1, linac_behind_m: 0.1, linac_ahead_m: 0.1}\nobstacles:\n  - {name: slab, group: room, shape: {box: {centre_m: [0, 0, 0], size_m: [1, -1, 1]}}}\n";
    let e = Room::parse(text, "r.yaml").expect_err("a negative size");
    assert!(e.to_string().contains("slab"), "{e}");
    let nan = text.replace("[0, 0, 0]\narm", "[.nan, 0, 0]\narm");
    assert!(Room::parse(&nan, "r.yaml").is_err());
}

#[test]
fn the_pruned_query_finds_the_same_pair_as_every_pair_measured() {
    use beamflow_treatment::distance;
    let (scene, home) = scene();
    let n_bodies = scene.bodies.len();
    for k in 0..300 {
        let mut q = home;
        for (i, j) in scene.model.joints.iter().enumerate() {
            let f = ((k * 7 + i * 13) as f64 * 0.618_034).fract();
            q[i] = j.limits.lower_rad + f * (j.limits.upper_rad - j.limits.lower_rad);
        }
        let (arm, n) = scene.arm_shapes(&q);
        assert_eq!(n, n_bodies);
        let mut brute = f64::INFINITY;
        for i in 0..n {
            for o in &scene.room.obstacles {
                if !o.touches.contains(&scene.bodies[i]) {
                    brute = brute.min(distance(&arm[i], &o.shape));
                }
            }
            for j in (i + 1)..n {
                let apart = if j == n - 1 { 4 } else { 3 };
                if j >= i + apart {
                    brute = brute.min(distance(&arm[i], &arm[j]));
                }
            }
        }
        let c = scene.closest(&q, &[]);
        assert!(
            (c.distance_m - brute).abs() < 1e-12,
            "state {k}: pruned {c:?}, every pair {brute}"
        );
    }
}

#[test]
fn distances_per_group_agree_with_the_closest_pair() {
    let (scene, home) = scene();
    for k in 0..100 {
        let mut q = home;
        for (i, j) in scene.model.joints.iter().enumerate() {
            let f = ((k * 5 + i * 3) as f64 * 0.618_034).fract();
            q[i] = j.limits.lower_rad + f * (j.limits.upper_rad - j.limits.lower_rad);
        }
        let d = scene.distances(&q);
        let c = scene.closest(&q, &[]);
        assert!(
            (d.closest.distance_m - c.distance_m).abs() < 1e-12,
            "{k}: {d:?} vs {c:?}"
        );
        let min = [d.self_m, d.couch_m, d.patient_m, d.imaging_m, d.room_m]
            .into_iter()
            .fold(f64::INFINITY, f64::min);
        assert_eq!(min, d.closest.distance_m);
    }
}
