use super::*;
use beamflow_kit::Harness;
use beamflow_slam::carmen::{LaserRecord, LogReport};

const MS: Duration = Duration::from_millis(1);

/// A log of scans at recorded times `ts` (s), each robot pose at x = its index.
fn log(ts: &[f64]) -> Log {
    Log {
        scans: ts
            .iter()
            .enumerate()
            .map(|(i, &t)| LaserRecord {
                ranges: vec![1.0, 2.0, 3.0],
                angle_min: -0.1,
                angle_increment: 0.1,
                range_max: None,
                pose: [i as f64, 0.0, 0.0],
                odom: [i as f64, 0.0, 0.0],
                t,
                t_ipc: t,
                t_logger: None,
                line: i + 1,
            })
            .collect(),
        odoms: Vec::new(),
        report: LogReport::default(),
    }
}

fn core(ts: &[f64], pacing: Pacing) -> Harness<ReplayCore> {
    Harness::new(ReplayCore::new(
        log(ts),
        OdometrySource::Laser,
        50.0,
        None,
        pacing,
    ))
}

fn lockstep() -> Pacing {
    Pacing::Lockstep {
        startup: 1000 * MS,
        answer: 500 * MS,
    }
}

/// The stamps of the scans in `out`.
fn scans(out: &[ReplayOut]) -> Vec<u64> {
    out.iter()
        .filter_map(|o| match o {
            ReplayOut::Scan(s) => Some(s.header.stamp_ns),
            _ => None,
        })
        .collect()
}

fn done(out: &[ReplayOut]) -> Option<&str> {
    out.iter().find_map(|o| match o {
        ReplayOut::Done(why) => Some(why.as_str()),
        _ => None,
    })
}

fn pose(stamp_ns: u64) -> ReplayIn {
    ReplayIn::Pose(Pose2D {
        header: Header::new(stamp_ns, "map"),
        ..Default::default()
    })
}

#[test]
fn paced_records_go_out_at_speed_times_their_recorded_time_after_the_settle() {
    let mut h = core(&[10.0, 11.0, 12.5], Pacing::Paced { speed: 2.0 });
    assert!(h.start().is_empty());
    assert!(
        scans(&h.advance(299 * MS)).is_empty(),
        "not before the settle"
    );
    let first = h.advance(MS);
    assert_eq!(scans(&first), [0], "at 300 ms");
    // Its odometry before it, and its reference line.
    assert!(matches!(first[0], ReplayOut::Reference(_)));
    assert!(matches!(first[1], ReplayOut::Odom(ref o) if o.header.stamp_ns == 0));
    assert_eq!(scans(&h.advance(499 * MS)), Vec::<u64>::new());
    assert_eq!(
        scans(&h.advance(MS)),
        [1_000_000_000],
        "1 s recorded at ×2: 500 ms on"
    );
    let end = h.advance(750 * MS);
    assert_eq!(scans(&end), [2_500_000_000]);
    assert_eq!(done(&end), Some("replayed 3 of 3 scans (0 unanswered)"));
    assert_eq!(h.core.next_timer(), None, "quiet after the end");
    assert!(!h.finished(), "the node waits for the run to end");
}

#[test]
fn paced_the_answers_are_counted_so_a_scan_lost_on_the_way_shows() {
    let mut h = core(&[10.0, 11.0, 12.0], Pacing::Paced { speed: 1.0 });
    h.start();
    assert_eq!(scans(&h.advance(300 * MS)), [0]);
    h.input(pose(0));
    // A pose again for the same scan, and one for a scan not sent yet: neither counts.
    h.input(pose(0));
    h.input(pose(1_000_000_000));
    assert_eq!(scans(&h.advance(1000 * MS)), [1_000_000_000]);
    assert_eq!(scans(&h.advance(1000 * MS)), [2_000_000_000]);
    // The second scan never reached the mapper; the third did.
    h.input(pose(2_000_000_000));
    assert_eq!((h.core.sent, h.core.answered), (3, 2));
}

#[test]
fn records_of_one_stamp_go_out_with_strictly_increasing_stamps() {
    let mut h = core(&[5.0, 5.0, 5.0, 5.000_000_000_1], Pacing::Burst);
    h.start();
    let out = h.advance(300 * MS);
    assert_eq!(scans(&out), [0, 1, 2, 3]);
    assert_eq!(done(&out), Some("replayed 4 of 4 scans (0 unanswered)"));
}

#[test]
fn in_lockstep_the_first_scan_is_offered_until_answered_and_each_answer_sends_the_next() {
    let mut h = core(&[0.0, 0.2, 0.4], lockstep());
    h.start();
    assert_eq!(scans(&h.advance(300 * MS)), [0]);
    // Offered again every 100 ms while the mapper starts.
    assert_eq!(scans(&h.advance(250 * MS)), [0, 0]);
    // An answer for an earlier stamp is not its answer.
    assert!(
        scans(&h.input(pose(0))).len() == 1,
        "stamp 0 answers scan 0"
    );
    // Scan 1 went out on that answer; no re-offers for it.
    assert!(scans(&h.advance(400 * MS)).is_empty());
    let before = pose(199_999_999);
    assert!(h.input(before).is_empty(), "an older pose is no answer");
    let out = h.input(pose(200_000_000));
    assert_eq!(scans(&out), [400_000_000]);
    let end = h.input(pose(400_000_000));
    assert_eq!(done(&end), Some("replayed 3 of 3 scans (0 unanswered)"));
    assert_eq!(h.core.unanswered, 0);
}

#[test]
fn in_lockstep_an_unanswered_scan_is_counted_after_its_timeout_and_the_replay_goes_on() {
    let mut h = core(&[0.0, 0.2, 0.4], lockstep());
    h.start();
    h.advance(300 * MS);
    h.input(pose(0));
    // Scan 1 gets no answer: 500 ms later scan 2 goes out, and one is counted.
    assert!(scans(&h.advance(499 * MS)).is_empty());
    assert_eq!(scans(&h.advance(MS)), [400_000_000]);
    assert_eq!(h.core.unanswered, 1);
    // The last one unanswered too: the end comes after its timeout.
    let end = h.advance(500 * MS);
    assert_eq!(done(&end), Some("replayed 3 of 3 scans (2 unanswered)"));
}

#[test]
fn a_first_scan_nobody_answers_is_given_up_after_the_startup_timeout() {
    let mut h = core(&[0.0, 0.2], lockstep());
    h.start();
    let out = h.advance(300 * MS + 999 * MS);
    assert_eq!(scans(&out).len(), 10, "offered every 100 ms for 1 s");
    let out = h.advance(MS);
    assert_eq!(scans(&out), [200_000_000], "then the replay goes on");
    assert_eq!(h.core.unanswered, 1);
}

#[test]
fn an_empty_log_ends_at_once() {
    let mut h = core(&[], lockstep());
    h.start();
    let out = h.advance(300 * MS);
    assert_eq!(done(&out), Some("replayed 0 of 0 scans (0 unanswered)"));
}

#[test]
fn drift_and_the_odom_lines_give_each_scan_its_odometry() {
    use beamflow_slam::carmen::OdomRecord;
    use beamflow_slam::noise::DriftModel;
    let mut l = log(&[1.0, 2.0]);
    // ODOM lines at x = t along the x axis.
    let at = |t: f64| OdomRecord {
        pose: [t, 0.0, 0.0],
        velocity: [0.0, 0.0],
        t,
        t_ipc: t,
        t_logger: None,
    };
    l.odoms = vec![at(0.0), at(4.0)];
    let odoms = |core: ReplayCore| {
        let mut h = Harness::new(core);
        h.start();
        h.advance(300 * MS)
            .into_iter()
            .filter_map(|o| match o {
                ReplayOut::Odom(o) => Some(o.x),
                _ => None,
            })
            .collect::<Vec<_>>()
    };
    let from_odom = ReplayCore::new(l.clone(), OdometrySource::Odom, 50.0, None, Pacing::Burst);
    assert_eq!(
        odoms(from_odom),
        [1.0, 2.0],
        "ODOM interpolated at 1 s and 2 s"
    );
    let model = DriftModel::three_percent(7);
    let drifted = ReplayCore::new(
        l.clone(),
        OdometrySource::Laser,
        50.0,
        Some(Drift::new(model)),
        Pacing::Burst,
    );
    let d = odoms(drifted);
    let mut reference = Drift::new(model);
    let expected: Vec<f64> = [0.0, 1.0]
        .iter()
        .map(|&x| reference.next(Pose2::from_array([x, 0.0, 0.0])).x)
        .collect();
    assert_eq!(d, expected, "the seeded drift, step by step");
}
