use super::*;
use beamflow_kit::Harness;

const MS: Duration = Duration::from_millis(1);

fn fixture() -> (Vec<u8>, Vec<u16>) {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let bytes = std::fs::read(dir.join("house-start.bin")).expect("fixture");
    let mm: Vec<u16> = serde_json::from_slice(
        &std::fs::read(dir.join("house-start-mm.json")).expect("fixture ranges"),
    )
    .expect("json");
    (bytes, mm)
}

fn driver() -> Harness<Lds01> {
    Harness::new(Lds01::new("laser"))
}

fn check_ranges(s: &LaserScan, mm: &[u16], missing: &[usize]) {
    assert_eq!(s.ranges.len(), 360);
    assert_eq!(s.intensities.len(), 360);
    for (i, (r, want)) in s.ranges.iter().zip(mm).enumerate() {
        if missing.contains(&i) {
            assert!(r.is_nan(), "reading {i} missing: {r}");
        } else if *want == 0 {
            assert_eq!(*r, f32::INFINITY, "reading {i}: no return");
        } else {
            assert_eq!((r * 1000.0).round() as u16, *want, "reading {i}");
        }
    }
}

#[test]
fn the_recorded_revolution_decodes_to_the_millimetre_with_its_geometry() {
    let (bytes, mm) = fixture();
    let mut h = driver();
    // The stream pauses after the revolution: packet 59 is taken after the pause.
    assert!(h.input(DriverIn::Bytes(bytes)).is_empty());
    let scans = h.advance(PAUSE);
    assert_eq!(scans.len(), 1);
    let s = &scans[0];
    check_ranges(s, &mm, &[]);
    assert!(mm.iter().filter(|&&m| m > 0).count() > 200);
    assert_eq!(s.header.frame, "laser");
    assert_eq!((s.angle_min, s.range_min, s.range_max), (0.0, 0.12, 3.5));
    assert!((s.angle_increment - std::f64::consts::TAU / 360.0).abs() < 1e-15);
    // 300 rpm: 0.2 s a revolution.
    assert!((s.scan_time - 0.2).abs() < 1e-12 && (s.time_increment * 360.0 - 0.2).abs() < 1e-12);
    assert!(s.intensities.iter().all(|i| *i == 0.0 || *i == 1000.0));
    assert_eq!(h.core.summary.incomplete_revolutions, 0);
    assert_eq!(h.core.summary.decode.bad_packets, 0);
    assert_eq!(h.core.summary.decode.skipped_bytes, 0);
}

#[test]
fn hand_broken_streams_are_counted_resynchronised_and_never_panic() {
    let (good, mm) = fixture();
    // Garbage before, a packet (index 20) cut short by 15 bytes, a stray byte between
    // packets 40 and 41, and the same revolution again after it, whole (tests/fixtures/README.md).
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let bytes = std::fs::read(dir.join("house-start-broken.bin")).expect("broken fixture");
    assert_eq!(bytes.len(), 7 + 2520 - 15 + 1 + 2520);
    let mut h = driver();
    let mut scans = Vec::new();
    for c in bytes.chunks(33) {
        scans.extend(h.input(DriverIn::Bytes(c.to_vec())));
    }
    scans.extend(h.advance(PAUSE));
    assert_eq!(scans.len(), 2, "{:?}", h.core.summary);
    // Packet 20 (readings 120..126, stored at 359 − index) is missing from the first, and so
    // is packet 40: the stray byte after it stands where its successor's header should (with
    // no checksum to go by, a packet is only as good as what follows it).
    let missing: Vec<usize> = (120..126).chain(240..246).map(|d| 359 - d).collect();
    check_ranges(&scans[0], &mm, &missing);
    check_ranges(&scans[1], &mm, &[]);
    let c = h.core.summary;
    assert_eq!(c.incomplete_revolutions, 1);
    assert_eq!(c.decode.packets, 118);
    assert!(c.decode.bad_packets >= 2, "{c:?}");
    assert!(c.decode.skipped_bytes >= 7, "{c:?}");
    // Any truncation or any byte flipped: never a panic, never more than two scans.
    for cut in (0..good.len()).step_by(97) {
        let mut h = driver();
        h.input(DriverIn::Bytes(good[..cut].to_vec()));
        h.advance(PAUSE);
        let mut flipped = good.clone();
        flipped[cut] ^= 0xFF;
        let n = h.input(DriverIn::Bytes(flipped)).len() + h.advance(PAUSE).len();
        assert!(n <= 2);
    }
}

#[test]
fn a_scan_is_stamped_with_the_clock_when_its_first_packet_came() {
    let (good, _) = fixture();
    let mut h = driver();
    let clock = |ms: u64| {
        DriverIn::Clock(Pose2D {
            header: Header::new(ms * 1_000_000, "map"),
            ..Default::default()
        })
    };
    h.input(clock(980));
    h.input(DriverIn::Bytes(good[..42].to_vec()));
    h.input(clock(1000));
    h.input(DriverIn::Bytes(good[42..].to_vec()));
    let s = h.advance(PAUSE);
    assert_eq!(s[0].header.stamp_ns, 980_000_000);
    // Half a revolution is not a scan.
    let mut h = driver();
    h.input(DriverIn::Bytes(good[..29 * 42].to_vec()));
    assert!(h.advance(PAUSE).is_empty());
    assert_eq!(h.core.summary.dropped_revolutions, 0, "not finished yet");
    h.input(DriverIn::Bytes(good.clone()));
    h.advance(PAUSE);
    assert_eq!(h.core.summary.dropped_revolutions, 1);
    assert_eq!(h.core.summary.scans, 1);
}

#[test]
fn a_device_that_vanishes_fails_the_node_with_its_reason() {
    let mut h = driver();
    h.input(DriverIn::Gone(
        "the LDS-01 on /dev/ttyUSB0 is gone: end of file".into(),
    ));
    assert!(h.failure().is_some_and(|f| f.contains("/dev/ttyUSB0")));
    // Nothing more is taken once failed.
    assert!(h.advance(10 * MS).is_empty());
}
