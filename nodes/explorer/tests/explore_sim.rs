//! In-process exploration of the shipped worlds (the dataflow's pieces, stepped
//! deterministically): prints the figures; the end-to-end tests over Zenoh assert the bars.

use beamflow_node_explorer::sim::{explore, explore_then_goal};
use beamflow_robots::base::SlipNoise;
use beamflow_robots::lidar::Lds01;
use beamflow_robots::world::World;
use beamflow_slam::eval::{score, truth_occupied, visibility};
use beamflow_slam::map_grid;

fn world(name: &str) -> World {
    World::load(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../worlds")
            .join(name),
    )
    .expect("world")
}

fn rms(run: &beamflow_node_explorer::sim::SimRun) -> (f64, f64, f64) {
    let n = run.truth.len() as f64;
    let (mut e2, mut a2) = (0.0, 0.0);
    for (t, e) in run.truth.iter().zip(&run.estimate) {
        e2 += (t.x - e.x).powi(2) + (t.y - e.y).powi(2);
        a2 += beamflow_robots::base::wrap(t.theta - e.theta).powi(2);
    }
    let last = (
        run.truth.last().expect("truth"),
        run.odom.last().expect("odom"),
    );
    (
        (e2 / n).sqrt(),
        (a2 / n).sqrt().to_degrees(),
        (last.0.x - last.1.x).hypot(last.0.y - last.1.y),
    )
}

fn check(name: &str, noise: SlipNoise) {
    let w = world(name);
    let lidar = Lds01::default();
    let run = explore(&w, noise, lidar, 900.0, 7);
    let map = map_grid(&run.mapper);
    if let Some(dir) = std::env::var_os("BEAMFLOW_SIM_DUMP") {
        let stem = std::path::Path::new(&dir).join(name.trim_end_matches(".yaml"));
        beamflow_robots::mapfile::save_map(&map, &stem).expect("dump");
    }
    let truth = truth_occupied(&w, &map);
    let seen = visibility(&w, &Lds01::default(), &run.truth, &map);
    let s = score(&map, &truth, &seen);
    let (pe, ae, oe) = rms(&run);
    println!(
        "{name}: done {} at {:.1} s, contacts {}, pose RMS {:.3} m {:.2}°, odom end error {:.3} m, {:?}, {:?}, score {:?}",
        run.done,
        run.sim_time_s,
        run.contacts,
        pe,
        ae,
        oe,
        run.mapper.counts,
        run.explorer.counts,
        s
    );
    assert!(run.done, "explored: {}", run.sim_time_s);
    assert!(run.sim_time_s <= 300.0);
    assert_eq!(run.contacts, 0);
    assert!(s.f1 >= 0.9 && s.free_iou >= 0.95, "{s:?}");
    assert!(pe <= 0.05 && ae <= 1.0, "pose RMS {pe} m {ae}°");
    if noise.sigma > 0.0 {
        assert!(oe >= 0.2, "odometry drifts: {oe}");
    }
}

#[test]
fn house() {
    check("house.yaml", SlipNoise::default());
}

#[test]
fn house_drift() {
    check(
        "house.yaml",
        SlipNoise {
            sigma: 0.02,
            left_bias: 0.01,
            right_bias: -0.01,
        },
    );
}

#[test]
fn arena() {
    check("arena.yaml", SlipNoise::default());
}

#[test]
fn a_goal_is_reached_and_held() {
    let w = world("house.yaml");
    // The far corner of the north-east room, facing west (map frame = world frame here).
    let goal = beamflow_robots::base::Pose2::new(7.4, 5.5, std::f64::consts::PI);
    let run = explore_then_goal(&w, SlipNoise::default(), Lds01::default(), 900.0, 7, goal);
    if let Some(dir) = std::env::var_os("BEAMFLOW_SIM_DUMP") {
        let map = map_grid(&run.mapper);
        beamflow_robots::mapfile::save_map(&map, &std::path::Path::new(&dir).join("goal"))
            .expect("dump");
    }
    let end = *run.truth.last().expect("poses");
    let (d, yaw) = (
        (end.x - goal.x).hypot(end.y - goal.y),
        beamflow_robots::base::wrap(end.theta - goal.theta),
    );
    println!(
        "goal: reached at {:.1} s, {:.3} m and {:.2}° off, contacts {}",
        run.sim_time_s,
        d,
        yaw.to_degrees(),
        run.contacts
    );
    assert!(
        matches!(run.explorer.mode, beamflow_node_explorer::Mode::AtGoal(_)),
        "{:?}",
        run.explorer.mode
    );
    assert!(d < 0.15, "{d} m from the goal");
    assert!(yaw.abs() < 0.05, "{yaw} rad off the goal's heading");
    assert_eq!(run.contacts, 0);
}
