use super::*;

fn laser(line: &str) -> LaserRecord {
    match parse_line(line) {
        Some(Ok(Record::Laser(r))) => r,
        other => panic!("not a laser record: {other:?}"),
    }
}

#[test]
fn a_flaser_line_gives_its_ranges_poses_and_both_stamps() {
    let r = laser("FLASER 3 1.5 2.0 50.0 1 2 0.5 10 20 0.25 1234.5 host 1234.6");
    assert_eq!(r.ranges, vec![1.5, 2.0, 50.0]);
    assert_eq!(r.pose, [1.0, 2.0, 0.5]);
    assert_eq!(r.odom, [10.0, 20.0, 0.25]);
    assert_eq!((r.t_ipc, r.t_logger), (1234.5, Some(1234.6)));
    // Three beams over 180° from the right: -90°, -30°, +30° (the last ends at +90°).
    let scan = scan_of(&r, 7, 50.0);
    assert_eq!(scan.angle_min, -std::f64::consts::FRAC_PI_2);
    assert!((scan.angle_increment - std::f64::consts::PI / 3.0).abs() < 1e-15);
    assert_eq!(scan.header.stamp_ns, 7);
    assert_eq!(scan.range_max, 50.0);
}

#[test]
fn a_robotlaser1_line_gives_its_angles_range_and_the_robots_odometry() {
    // 4 readings from -1.5 rad by 1 rad, 2 remissions, max 30 m.
    let r = laser(
        "ROBOTLASER1 0 -1.5 3.0 1.0 30.0 0.01 0 4 1.0 2.0 3.0 4.0 2 7 8 \
         1.1 2.2 0.3 1.0 2.0 0.3 0.5 0.1 0.2 0.3 0.4 99.25 host 99.5",
    );
    assert_eq!(r.ranges, vec![1.0, 2.0, 3.0, 4.0]);
    assert_eq!((r.angle_min, r.angle_increment), (-1.5, 1.0));
    assert_eq!(r.range_max, Some(30.0));
    assert_eq!(r.pose, [1.1, 2.2, 0.3]);
    assert_eq!(r.odom, [1.0, 2.0, 0.3]);
    assert_eq!((r.t_ipc, r.t_logger), (99.25, Some(99.5)));
    assert_eq!(scan_of(&r, 0, 50.0).range_max, 30.0);
}

#[test]
fn an_odom_line_gives_its_pose_and_velocities() {
    let Some(Ok(Record::Odom(o))) = parse_line("ODOM 0.5 -0.25 0.1 0.3 0.02 0 19.35 pippo 19.4")
    else {
        panic!("an ODOM record");
    };
    assert_eq!(o.pose, [0.5, -0.25, 0.1]);
    assert_eq!(o.velocity, [0.3, 0.02]);
    assert_eq!((o.t_ipc, o.t_logger), (19.35, Some(19.4)));
    // Interpolated between two, θ the short way round through ±π.
    let a = OdomRecord {
        pose: [0.0, 0.0, 3.1],
        t: 1.0,
        ..o
    };
    let b = OdomRecord {
        pose: [1.0, 2.0, -3.1],
        t: 2.0,
        ..o
    };
    let m = odom_at(&[a, b], 1.5).expect("between");
    assert!((m[0] - 0.5).abs() < 1e-12 && (m[1] - 1.0).abs() < 1e-12);
    assert!((m[2] - (3.1 + 0.5 * (std::f64::consts::TAU - 6.2))).abs() < 1e-12);
    assert_eq!(odom_at(&[a, b], 9.0), Some(b.pose));
    assert_eq!(odom_at(&[], 1.0), None);
}

#[test]
fn other_lines_are_skipped_and_broken_ones_are_errors() {
    assert!(parse_line("PARAM robot_use_laser on nohost 0").is_none());
    assert!(parse_line("NEFF 30").is_none());
    assert!(parse_line("").is_none());
    let err = |l: &str| match parse_line(l) {
        Some(Err(e)) => e,
        other => panic!("{l}: not an error: {other:?}"),
    };
    assert!(err("FLASER 3 1.5 2.0").contains("need 11"));
    assert!(err("FLASER 1 x 1 2 0.5 10 20 0.25 1.0 host 1.0").contains("\"x\""));
    assert!(err("FLASER").contains("beam count"));
    assert!(err("ROBOTLASER1 0 -1.5 3.0 1.0 30 0.01 0 4 1 2").contains("4 readings"));
    assert!(err("ROBOTLASER1 0 -1.5 3.0 1.0 30 0.01 0 1 1 0 1 2").contains("remissions"));
    assert!(err("ODOM 1 2 3 0 0").contains("need 7"));
    assert!(err("ODOM 1 2 3 0 0 0 soon host 1").contains("\"soon\""));
    // Rust reads `inf` and `nan` as numbers: not in a pose or a stamp.
    assert!(err("ODOM 1 2 3 0 0 0 inf host 1").contains("not a finite number"));
    assert!(err("FLASER 1 1.5 nan 0 0 0 0 0 10.0 host 10.0").contains("\"nan\""));
    assert!(err("FLASER 1 1.5 0 0 0 0 0 0 10.0 host inf").contains("\"inf\""));
    // A reading may be either (REP-117: +inf is no return).
    assert!(matches!(
        parse_line("FLASER 1 inf 0 0 0 0 0 0 10.0 host 10.0"),
        Some(Ok(Record::Laser(_)))
    ));
}

#[test]
fn equal_and_backward_stamps_are_spread_so_no_two_scans_share_one() {
    let r = increasing(&[1.0, 1.0, 1.0, 1.0, 2.0, 1.5, 3.0]);
    assert_eq!((r.backwards, r.spread), ((1, Some(5)), (4, Some(1))));
    assert_eq!(r.t, vec![1.0, 1.25, 1.5, 1.75, 2.0, 2.5, 3.0]);
    // Every stamp equal: spread by 0.1 s (there is no step to take).
    let Increasing {
        t,
        backwards,
        spread,
    } = increasing(&[5.0; 4]);
    assert_eq!((backwards, spread), ((0, None), (3, Some(1))));
    assert!(t.windows(2).all(|w| w[1] > w[0]), "{t:?}");
    assert!((t[3] - 5.3).abs() < 1e-12, "{t:?}");
}

#[test]
fn a_log_with_coarse_ipc_stamps_is_read_on_the_loggers_clock_and_odd_lines_are_warned_once() {
    let dir = std::env::temp_dir().join(format!("beamflow-carmen-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let path = dir.join("coarse.log");
    std::fs::write(
        &path,
        "# a comment\nPARAM x 1 host 0\n\
         FLASER 1 1.0 0 0 0 0 0 0 10.0 h 10.01\n\
         FLASER 1 1.0 0 0 0 0 0 0 10.0 h 10.02\n\
         FLASER 2 1.0\n\
         ODOM 0 0 0 0 0 0 10.0 h 10.015\n\
         FLASER 1 1.0 0 0 0 0 0 0 10.0 h 10.03\n\
         FLASER 1 1.0 0 0 0 0 0 0 banana h 10.04\n",
    )
    .expect("write");
    let log = read_log(&path).expect("read");
    let r = &log.report;
    assert_eq!((r.flaser, r.odom, r.broken, r.other), (3, 1, 2, 2), "{r:?}");
    assert_eq!(r.clock, "logger");
    let t: Vec<f64> = log.scans.iter().map(|s| s.t).collect();
    assert_eq!(t, vec![10.01, 10.02, 10.03]);
    assert_eq!(log.odoms[0].t, 10.015);
    assert_eq!(r.warnings.len(), 1, "{:?}", r.warnings);
    assert!(r.warnings[0].contains("2 broken line(s)") && r.warnings[0].contains("line 5"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_aces_log_has_440_scans_of_180_beams() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/carmen/aces-corrected.log.gz");
    let log = read_log(&path).expect("the ACES log");
    let r = &log.report;
    assert_eq!((log.scans.len(), r.broken), (440, 0));
    assert_eq!((r.flaser, r.odom), (440, 7814));
    assert!(log.scans.iter().all(|s| s.ranges.len() == 180));
    assert!(
        log.scans.windows(2).all(|w| w[1].t > w[0].t),
        "time runs forward, no stamp twice"
    );
    assert!(r.warnings.is_empty(), "{:?}", r.warnings);
}
