use super::*;
use beamflow_kit::Harness;

fn bridge() -> Harness<Bridge> {
    Harness::new(Bridge::new(vec!["a".into()], "base_footprint"))
}

fn odom(ms: u64, x: f64, y: f64, theta: f64) -> BridgeIn {
    BridgeIn::Odom(Odometry {
        header: Header::new(ms * 1_000_000, "odom"),
        x,
        y,
        theta,
        v: 0.1,
        omega: 0.0,
    })
}

#[test]
fn a_cmd_vel_in_cdr_drives_the_base_and_garbage_is_counted() {
    let mut h = bridge();
    h.input(odom(40, 0.0, 0.0, 0.0));
    let twist = ros::Twist {
        linear: ros::Vector3 {
            x: 0.2,
            y: 0.0,
            z: 0.0,
        },
        angular: ros::Vector3 {
            x: 0.0,
            y: 0.0,
            z: -0.5,
        },
    };
    let out = h.input(BridgeIn::CmdVel(ros::to_cdr(&twist)));
    let BridgeOut::CmdVel(t) = &out[0] else {
        panic!("{out:?}");
    };
    assert_eq!((t.linear[0], t.angular[2]), (0.2, -0.5));
    assert_eq!(t.header.stamp_ns, 40_000_000, "the newest odometry's stamp");
    for bad in [vec![], vec![0, 1, 0, 0, 1, 2], vec![0xFF; 100]] {
        assert!(h.input(BridgeIn::CmdVel(bad)).is_empty());
    }
    let nan = ros::Twist {
        linear: ros::Vector3 {
            x: f64::NAN,
            y: 0.0,
            z: 0.0,
        },
        ..twist
    };
    assert!(h.input(BridgeIn::CmdVel(ros::to_cdr(&nan))).is_empty());
    assert_eq!((h.core.summary.cmd_vel, h.core.summary.bad_cmd_vel), (1, 4));
}

#[test]
fn map_to_odom_composes_the_mapper_pose_with_the_odometry_at_its_stamp() {
    let mut h = bridge();
    // Odometry says (1, 0) facing +y; the mapper says the base is at (2, 3) facing −x.
    h.input(odom(100, 1.0, 0.0, std::f64::consts::FRAC_PI_2));
    h.input(odom(120, 9.0, 9.0, 0.0)); // later than the pose: not used
    let out = h.input(BridgeIn::Pose(Pose2D {
        next_ns: None,
        header: Header::new(110_000_000, "map"),
        x: 2.0,
        y: 3.0,
        theta: std::f64::consts::PI,
    }));
    let BridgeOut::Ros(Topic::Tf, _) = &out[0] else {
        panic!("{out:?}");
    };
    let tf = h.core.map_to_odom(&Pose2D {
        next_ns: None,
        header: Header::new(110_000_000, "map"),
        x: 2.0,
        y: 3.0,
        theta: std::f64::consts::PI,
    });
    let t = tf.expect("tf").transform;
    // map→odom ∘ odom→base = map→base: rotate (1, 0) by the yaw (π/2) and add.
    let yaw = 2.0 * t.rotation.z.atan2(t.rotation.w);
    let (s, c) = yaw.sin_cos();
    let (x, y) = (t.translation.x + c * 1.0, t.translation.y + s * 1.0);
    assert!(
        (x - 2.0).abs() < 1e-12 && (y - 3.0).abs() < 1e-12,
        "{x} {y}"
    );
    assert!((yaw - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
}

#[test]
fn a_scan_keeps_its_values_and_gets_angle_max() {
    let s = LaserScan {
        next_ns: None,
        header: Header::new(1_500_000_000, "laser"),
        angle_min: 0.0,
        angle_increment: std::f64::consts::TAU / 360.0,
        time_increment: 0.2 / 360.0,
        scan_time: 0.2,
        range_min: 0.12,
        range_max: 3.5,
        ranges: vec![1.0; 360],
        intensities: vec![],
    };
    let r = Bridge::scan(&s);
    assert_eq!(
        r.header.stamp,
        ros::Time {
            sec: 1,
            nanosec: 500_000_000
        }
    );
    assert!((f64::from(r.angle_max) - 359.0 * std::f64::consts::TAU / 360.0).abs() < 1e-6);
    assert_eq!(r.ranges.len(), 360);
}
