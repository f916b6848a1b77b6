use super::*;
use beamflow_kit::ParamError;

fn params(v: serde_json::Value) -> Result<Params, ParamError> {
    Params::parse(&v)
}

fn generator(p: &Params) -> TargetMotion {
    TargetMotion::new(
        p,
        Motion::new(&p.motion, |_| Err("no files".into())).expect("motion"),
    )
}

#[test]
fn defaults_are_the_report_circle_at_100_hz() {
    let p = params(serde_json::json!({})).expect("defaults");
    assert_eq!(p.rate_hz, 100.0);
    let t0 = generator(&p).at(0);
    assert!(
        (t0.position[2] - 0.6).abs() < 1e-12,
        "starts at the top: {:?}",
        t0.position
    );
}

#[test]
fn unknown_and_out_of_range_parameters_are_named() {
    let err =
        params(serde_json::json!({"motion": {"mode": "circle", "center_m": [0,0,0], "radius": 1}}))
            .expect_err("unknown");
    assert_eq!(err.field_path(), "motion.radius");
    let err = params(serde_json::json!({"rate_hz": 0.0})).expect_err("zero");
    assert_eq!(err.path, "rate_hz");
    let err = params(serde_json::json!({"motion": {"mode": "spiral"}})).expect_err("mode");
    assert!(err.message.contains("spiral"), "{err}");
    let err = params(serde_json::json!({"observed": {"latency_s": -1.0}})).expect_err("latency");
    assert_eq!(err.path, "observed.latency_s");
}

#[test]
fn clock_driven_samples_are_due_on_the_grid_and_stamped_there() {
    let p = params(serde_json::json!({"rate_hz": 100.0, "motion": {"mode": "static", "position_m": [1, 2, 3]}})).expect("p");
    let mut m = generator(&p);
    let stamps: Vec<u64> = (0..100u64)
        .filter_map(|tick| m.step(tick * 1_000_000).truth.map(|t| t.header.stamp_ns))
        .collect();
    assert_eq!(stamps.len(), 10);
    assert!(
        stamps
            .iter()
            .enumerate()
            .all(|(k, &s)| s == k as u64 * 10_000_000)
    );
    let t = m.step(1_000_000_000).truth.expect("due");
    assert_eq!(t.header.stamp_ns, 1_000_000_000);
    assert!(m.step(1_000_000_001).truth.is_none());
}

#[test]
fn observations_are_delayed_sampled_noisy_and_stamped_at_acquisition() {
    let p = params(serde_json::json!({
        "motion": {"mode": "breathing", "center_m": [0.0, 0.0, 0.5], "amplitude_m": 0.02, "period_s": 4.0, "n": 2},
        "observed": {"latency_s": 0.115, "rate_hz": 26.0, "noise_m": 1e-4, "seed": 3}
    }))
    .expect("p");
    let mut m = generator(&p);
    let mut obs = Vec::new();
    for tick in 0..60_000u64 {
        let now = tick * 1_000_000;
        for o in m.step(now).observed {
            // Sent at acquisition (at 1 ms resolution), usable once the latency has passed,
            // with the time the next one goes out.
            assert!(o.header.stamp_ns <= now && o.header.stamp_ns + 1_000_000 > now);
            assert_eq!(o.available_ns, Some(o.header.stamp_ns + 115_000_000));
            assert_eq!(o.next_ns, Some(o.header.stamp_ns + 38_461_538));
            obs.push(o);
        }
    }
    // The imaging period is 1/26 s rounded to whole nanoseconds.
    let period: u64 = 38_461_538;
    let acquired = (0..).take_while(|k| k * period <= 59_999_000_000).count();
    assert_eq!(obs.len(), acquired);
    let noise: Vec<f64> = obs
        .iter()
        .enumerate()
        .map(|(k, o)| {
            assert_eq!(o.header.stamp_ns, k as u64 * period);
            o.position[2] - m.at(o.header.stamp_ns).position[2]
        })
        .collect();
    let mean = noise.iter().sum::<f64>() / noise.len() as f64;
    let sd = (noise.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / noise.len() as f64).sqrt();
    assert!(mean.abs() < 1.5e-5, "noise mean {mean}");
    assert!((sd - 1e-4).abs() < 1e-5, "noise sd {sd}");
}

#[test]
fn a_patient_shift_moves_the_target_and_the_next_image_reports_it() {
    let p = params(serde_json::json!({
        "motion": {"mode": "static", "position_m": [1.0, 0.0, 0.0]},
        "imaging": {"period_s": 1.0, "latency_s": 0.2, "noise_m": 0.0},
        "shift": {"at_s": 2.5, "offset_m": [0.005, 0.0, 0.0]}
    }))
    .expect("p");
    let mut m = generator(&p);
    let mut images = Vec::new();
    for tick in 0..5_000u64 {
        images.extend(m.step(tick * 1_000_000).imaging);
    }
    // One pair a second, stamped at acquisition; the one at 3 s is the first to see it (µm).
    let seen: Vec<(u64, f64)> = images
        .iter()
        .map(|i| {
            (
                i.header.stamp_ns / 1_000_000,
                (i.translation_m[0] * 1e6).round(),
            )
        })
        .collect();
    assert_eq!(
        seen,
        [
            (0, 0.0),
            (1000, 0.0),
            (2000, 0.0),
            (3000, 5000.0),
            (4000, 5000.0)
        ]
    );
    assert!((m.at(2_600_000_000).position[0] - 1.005).abs() < 1e-12);
    // The couch moves the patient back by 5 mm of lift-free planar motion: realigned.
    let model = CouchModel::default();
    let offset = TopPose::about(
        &Vector3::new(1.0, 0.0, 0.0),
        images[3].translation_m,
        images[3].rotation_rad,
    );
    let q = model.realign(&HOME, &offset).expect("reachable");
    m.on_couch(&JointState {
        header: Header::new(4_500_000_000, "couch"),
        position: q.to_vec(),
        ..Default::default()
    });
    let back = m.at(4_600_000_000).position;
    assert!((Vector3::from(back) - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-9);
    // Before that couch state, the target was still shifted (the history places it).
    assert!((m.at(4_400_000_000).position[0] - 1.005).abs() < 1e-12);
    m.on_couch(&JointState::default());
    assert_eq!(m.couch_rejected, 1);
}

#[test]
fn on_its_own_timer_samples_keep_the_schedule_and_a_late_timer_catches_up() {
    let p = params(serde_json::json!({"rate_hz": 100.0, "motion": {"mode": "static", "position_m": [1, 2, 3]}})).expect("p");
    let mut h = beamflow_kit::Harness::new(MotionCore::new(generator(&p), true));
    h.start();
    let ms = Duration::from_millis(1);
    let truths = |out: Vec<MotionOut>| -> Vec<u64> {
        out.into_iter()
            .filter_map(|o| match o {
                MotionOut::Truth(t) => Some(t.header.stamp_ns / 1_000_000),
                MotionOut::Observed(_) | MotionOut::Imaging(_) => None,
            })
            .collect()
    };
    assert_eq!(truths(h.advance(25 * ms)), [0, 10, 20]);
    // A clock sample is ignored on its own timer.
    assert!(h.input(MotionIn::Clock(JointState::default())).is_empty());
    assert_eq!(truths(h.advance(10 * ms)), [30]);
}

#[test]
fn following_a_clock_each_state_drives_one_step() {
    let p = params(serde_json::json!({"rate_hz": 100.0, "motion": {"mode": "static", "position_m": [1, 2, 3]}})).expect("p");
    let mut h = beamflow_kit::Harness::new(MotionCore::new(generator(&p), false));
    h.start();
    assert!(
        h.advance(Duration::from_secs(1)).is_empty(),
        "no timer of its own"
    );
    let state = |t: u64| {
        MotionIn::Clock(JointState {
            header: Header::new(t, "world"),
            ..Default::default()
        })
    };
    // Truth 0 and the observation acquired at 0 (usable 115 ms later).
    assert_eq!(h.input(state(0)).len(), 2);
    assert!(h.input(state(5_000_000)).is_empty());
    assert_eq!(h.input(state(10_000_000)).len(), 1);
}
