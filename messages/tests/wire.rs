//! Wire-format tests: round trips, golden bytes, forward compatibility, other writers, bad input.

use std::path::PathBuf;

use beamflow_messages::*;

fn header(frame: &str) -> Header {
    Header {
        seq: 11,
        stamp_ns: 2_500_000_000,
        frame: frame.into(),
    }
}

/// One fixed sample of every type, named after it (the golden file name).
fn samples() -> Vec<(&'static str, &'static str, Vec<u8>)> {
    fn enc<M: Message>(m: &M) -> (&'static str, &'static str, Vec<u8>) {
        (M::TYPE, M::SCHEMA, encode(m).expect("encode"))
    }
    vec![
        enc(&JointState {
            header: header("world"),
            position: vec![0.0, 0.5, -0.75, 1.0, 0.25, -1.5, 3.0],
            velocity: vec![0.1; 7],
            effort: vec![-12.5, 80.0, 0.0, 20.0, 1.0, 0.5, 0.125],
            safety: None,
        }),
        enc(&JointSetpoint {
            header: header("world"),
            position: vec![0.0, 0.5, -0.75, 1.0, 0.25, -1.5],
            velocity: vec![0.0; 6],
        }),
        enc(&JointEffort {
            header: header("world"),
            effort: vec![1.0, -2.0, 3.5, 0.0, 0.0, 0.0],
        }),
        enc(&Target {
            header: header("world"),
            position: [0.5, 0.0, 0.6],
            velocity: [0.0, 0.0, 0.12566370614359174],
            ..Default::default()
        }),
        enc(&TrackingStatus {
            header: header("world"),
            error_m: 0.0003,
            error_to_truth_m: Some(0.0004),
            status: TrackingCode::Decelerating,
            condition_number: 42.0,
            beam_on: true,
            aim_seq: None,
        }),
        enc(&Twist {
            header: header("base"),
            linear: [0.22, 0.0, 0.0],
            angular: [0.0, 0.0, -2.84],
        }),
        enc(&Odometry {
            header: header("odom"),
            x: 1.0,
            y: -0.5,
            theta: 0.785,
            v: 0.2,
            omega: 0.1,
        }),
        enc(&Pose2D {
            next_ns: None,
            header: header("map"),
            x: 1.0,
            y: 2.0,
            theta: -3.0,
        }),
        enc(&LaserScan {
            next_ns: None,
            header: header("laser"),
            angle_min: 0.0,
            angle_increment: std::f64::consts::PI / 180.0,
            time_increment: 0.2 / 360.0,
            scan_time: 0.2,
            range_min: 0.12,
            range_max: 3.5,
            ranges: vec![1.0, 1.5, f32::INFINITY, 0.25],
            intensities: vec![],
        }),
        enc(&OccupancyGrid {
            next_ns: None,
            header: header("map"),
            resolution: 0.05,
            width: 3,
            height: 2,
            origin: Origin2D {
                x: -1.0,
                y: -2.0,
                theta: 0.0,
            },
            data: vec![0xFF, 0, 100, 0xFF, 50, 0],
        }),
        enc(&NodeStats {
            header: header(""),
            node: "target".into(),
            kind: "target-motion".into(),
            ports: vec![PortStats {
                port: "truth".into(),
                key: "demo/target/truth".into(),
                direction: "output".into(),
                schema: Target::SCHEMA.into(),
                received: 0,
                published: 100,
                rejected: 0,
                last_error: None,
                ..Default::default()
            }],
        }),
        enc(&Proximity {
            header: header("world"),
            distance_m: 0.112,
            body_a: "linac".into(),
            body_b: "patient-trunk".into(),
            self_m: 0.3,
            couch_m: 0.2,
            patient_m: 0.112,
            imaging_m: 0.5,
            room_m: 0.4,
            interlock: false,
            reason: String::new(),
            points_m: Some([[0.83, 0.05, 0.21], [0.86, 0.07, 0.11]]),
        }),
        enc(&Aim {
            header: header("world"),
            aim_seq: 3,
            mode: AimMode::Node,
            node: 17,
            q_to: vec![0.04, 0.32, -1.18, -0.06, 1.04, 2.72],
            direction: [0.6, 0.0, -0.8],
            speed_fraction: 0.5,
            accel_rad_s2: 1.0,
            next_ns: None,
        }),
        enc(&BeamState {
            header: header("world"),
            beam_on: true,
            beam: 4,
            node: 17,
            source_m: [0.647, 0.019, 0.616],
            direction: [0.6, 0.0, -0.8],
            collimator_mm: 12.5,
            mu_delivered: 21.5,
            mu_planned: 60.0,
            reason: String::new(),
        }),
        enc(&Imaging {
            header: header("world"),
            image: 12,
            translation_m: [0.005, 0.0, -0.001],
            rotation_rad: [0.0, 0.01, -0.02],
            planned_m: [1.0986, 0.0, -0.0437],
            target_m: [1.1036, 0.008, -0.0447],
        }),
        enc(&DoseGrid {
            header: header("world"),
            origin_m: [1.0966, -0.002, -0.0457],
            spacing_m: 0.002,
            dims: [2, 1, 1],
            dose_gy: vec![9.5, 10.25],
            rx_gy: 10.0,
            mu: 1521.0,
            dvh: vec![DvhCurve {
                structure: "GTV".into(),
                dose_gy: vec![0.0, 10.0],
                volume: vec![1.0, 0.5],
            }],
        }),
        enc(&SafetyState {
            header: header("world"),
            state: SafetyCode::Braked,
            cause: "no valid effort for 10 ms".into(),
            since_ns: 2_490_000_000,
            last_effort_ns: 2_480_000_000,
            stops: 1,
        }),
    ]
}

fn encoding_of(schema: &str) -> String {
    format!("{MEDIA_TYPE};{schema}")
}

#[test]
fn every_type_round_trips() {
    fn rt<M: Message + PartialEq + std::fmt::Debug>(bytes: &[u8]) {
        let m: M = decode(&encoding_of(M::SCHEMA), bytes).expect("decode");
        let again = encode(&m).expect("encode");
        assert_eq!(again, bytes, "{} re-encodes to the same bytes", M::TYPE);
    }
    let all = samples();
    assert_eq!(all.len(), ALL_SCHEMAS.len(), "a sample for every schema");
    for (ty, _, bytes) in &all {
        match *ty {
            "JointState" => rt::<JointState>(bytes),
            "JointSetpoint" => rt::<JointSetpoint>(bytes),
            "JointEffort" => rt::<JointEffort>(bytes),
            "Target" => rt::<Target>(bytes),
            "TrackingStatus" => rt::<TrackingStatus>(bytes),
            "Twist" => rt::<Twist>(bytes),
            "Odometry" => rt::<Odometry>(bytes),
            "Pose2D" => rt::<Pose2D>(bytes),
            "LaserScan" => rt::<LaserScan>(bytes),
            "OccupancyGrid" => rt::<OccupancyGrid>(bytes),
            "NodeStats" => rt::<NodeStats>(bytes),
            "Proximity" => rt::<Proximity>(bytes),
            "Aim" => rt::<Aim>(bytes),
            "BeamState" => rt::<BeamState>(bytes),
            "Imaging" => rt::<Imaging>(bytes),
            "DoseGrid" => rt::<DoseGrid>(bytes),
            "SafetyState" => rt::<SafetyState>(bytes),
            other => panic!("no round trip for {other}"),
        }
    }
}

/// The encoded bytes of each type are checked in under `tests/golden/`, so any change of the wire
/// format shows in review. `BEAMFLOW_BLESS=1 cargo test -p beamflow-messages` rewrites them.
#[test]
fn golden_bytes_per_type() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden");
    let bless = std::env::var_os("BEAMFLOW_BLESS").is_some();
    for (ty, schema, bytes) in samples() {
        assert!(schema.ends_with("/v1") && schema.contains(ty));
        let path = dir.join(format!("{ty}.cbor"));
        if bless {
            std::fs::write(&path, &bytes).expect("write golden");
            continue;
        }
        let golden = std::fs::read(&path)
            .unwrap_or_else(|e| panic!("{}: {e} (bless with BEAMFLOW_BLESS=1)", path.display()));
        assert_eq!(
            bytes, golden,
            "{ty}: wire bytes changed; if on purpose, bump the schema version or bless"
        );
    }
}

#[test]
fn a_newer_writer_with_an_extra_field_still_decodes() {
    // Build a Target, add a field a future version might carry, decode with today's reader.
    let target = Target {
        header: header("world"),
        position: [0.1, 0.2, 0.3],
        velocity: [0.0; 3],
        ..Default::default()
    };
    let mut value = ciborium::Value::serialized(&target).expect("to value");
    if let ciborium::Value::Map(entries) = &mut value {
        entries.push((
            ciborium::Value::Text("covariance".into()),
            ciborium::Value::Array(vec![ciborium::Value::Float(1e-6); 9]),
        ));
    }
    let mut bytes = Vec::new();
    ciborium::into_writer(&value, &mut bytes).expect("write");
    let back: Target = decode(&encoding_of(Target::SCHEMA), &bytes).expect("decode");
    assert_eq!(back, target);
}

#[test]
fn an_old_writer_without_an_optional_field_still_decodes() {
    // TrackingStatus.error_to_truth_m is optional: a writer that never heard of it omits it.
    let mut value = ciborium::Value::serialized(&TrackingStatus::default()).expect("to value");
    if let ciborium::Value::Map(entries) = &mut value {
        entries.retain(|(k, _)| k.as_text() != Some("error_to_truth_m"));
    }
    let mut bytes = Vec::new();
    ciborium::into_writer(&value, &mut bytes).expect("write");
    let back: TrackingStatus = decode(&encoding_of(TrackingStatus::SCHEMA), &bytes).expect("dec");
    assert_eq!(back.error_to_truth_m, None);
}

#[test]
fn python_cbor2_payloads_decode() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let read = |name: &str| std::fs::read(dir.join(name)).expect("fixture");

    let t: Target = decode(&encoding_of(Target::SCHEMA), &read("target_cbor2.cbor")).expect("t");
    assert_eq!(t.header.seq, 7);
    assert_eq!(t.header.stamp_ns, 1_250_000_000);
    assert_eq!(t.position, [0.1, -0.25, 0.6]);
    assert!((t.velocity[2] - 2.0 * std::f64::consts::PI * 0.1 / 5.0).abs() < 1e-15);

    let js: JointState = decode(
        &encoding_of(JointState::SCHEMA),
        &read("joint_state_cbor2.cbor"),
    )
    .expect("js");
    assert_eq!(js.position.len(), 7);
    assert_eq!(js.effort[2], -2.0);
    assert_eq!(js.header.frame, "world");

    let g: OccupancyGrid = decode(
        &encoding_of(OccupancyGrid::SCHEMA),
        &read("occupancy_grid_cbor2.cbor"),
    )
    .expect("grid");
    assert_eq!((g.width, g.height), (3, 2));
    assert_eq!(g.cell(0, 0), Some(-1));
    assert_eq!(g.cell(2, 0), Some(100));
    assert_eq!(g.cell(1, 1), Some(50));
    assert_eq!(g.cell(3, 0), None);
}

#[test]
fn wrong_schema_is_rejected_by_name() {
    let bytes = encode(&Target::default()).expect("encode");
    let err = decode::<JointState>(&encoding_of(Target::SCHEMA), &bytes).expect_err("mismatch");
    assert_eq!(
        err,
        DecodeError::WrongSchema {
            expected: "beamflow/JointState/v1",
            got: "application/cbor;beamflow/Target/v1".into()
        }
    );
    let err = decode::<Target>("zenoh/bytes", &bytes).expect_err("no schema");
    assert!(err.to_string().contains("beamflow/Target/v1"), "{err}");
}

#[test]
fn garbage_and_truncated_payloads_are_malformed_not_panics() {
    let enc = encoding_of(JointState::SCHEMA);
    let good = encode(&JointState {
        position: vec![1.0; 7],
        velocity: vec![0.0; 7],
        effort: vec![0.0; 7],
        ..Default::default()
    })
    .expect("encode");
    for cut in 0..good.len() {
        let err = decode::<JointState>(&enc, &good[..cut]).expect_err("truncated");
        assert!(matches!(err, DecodeError::Malformed { .. }), "{cut}: {err}");
    }
    for junk in [&b"\xff\xff\xff"[..], b"hello", b"\x80", b"\xa1\x61x\x01"] {
        let err = decode::<JointState>(&enc, junk).expect_err("junk");
        assert!(matches!(err, DecodeError::Malformed { .. }), "{err}");
        assert!(err.to_string().contains("beamflow/JointState/v1"), "{err}");
    }
}

#[test]
fn nan_and_mismatched_lengths_are_invalid() {
    let enc = encoding_of(JointState::SCHEMA);
    let mut js = JointState {
        position: vec![0.0; 7],
        velocity: vec![0.0; 7],
        effort: vec![0.0; 7],
        ..Default::default()
    };
    js.position[3] = f64::NAN;
    let err = decode::<JointState>(&enc, &encode(&js).expect("e")).expect_err("nan");
    match err {
        DecodeError::Invalid { invalid, .. } => assert_eq!(invalid.field, "position[3]"),
        other => panic!("expected Invalid, got {other}"),
    }
    js.position[3] = 0.0;
    js.effort.pop();
    let err = decode::<JointState>(&enc, &encode(&js).expect("e")).expect_err("len");
    assert!(err.to_string().contains("effort"), "{err}");

    let grid = OccupancyGrid {
        resolution: 0.05,
        width: 2,
        height: 1,
        data: vec![0, 101],
        ..Default::default()
    };
    let err = decode::<OccupancyGrid>(
        &encoding_of(OccupancyGrid::SCHEMA),
        &encode(&grid).expect("e"),
    )
    .expect_err("101");
    assert!(err.to_string().contains("data[1]"), "{err}");
}
