use super::*;
use beamflow_kit::Harness;
use beamflow_messages::Header;
use beamflow_robots::lds01_wire::{Assembler, Decoder};

const MS: u64 = 1_000_000;

fn house() -> World {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../worlds/house.yaml");
    World::load(&path).expect("house")
}

fn emulator() -> Harness<Emulator> {
    Harness::new(Emulator::new(Lds01::default(), house(), 8))
}

/// The house's start pose, at `t_ms`.
fn pose(t_ms: u64) -> Pose2D {
    Pose2D {
        next_ns: None,
        header: Header::new(t_ms * MS, "map"),
        x: 0.7,
        y: 3.1,
        theta: 0.0,
    }
}

/// The fixture: the first revolution from the house's start (seed 8), as the emulator writes
/// it, and its ranges in `LaserScan` order, mm (0: no return).
fn fixtures() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../lds01-driver/tests/fixtures")
}

fn first_revolution() -> Vec<u8> {
    let mut h = emulator();
    h.input(EmuIn::Command(b'b'));
    // Packet 59 of a revolution starting at 0 is due at 196.7 ms.
    (0..10)
        .map(|k| k * 20)
        .chain([199])
        .flat_map(|ms| h.input(EmuIn::Pose(pose(ms))))
        .flatten()
        .collect()
}

#[test]
fn nothing_before_the_motor_starts_then_packets_at_the_pace_of_the_revolution() {
    let mut h = emulator();
    assert!(h.input(EmuIn::Pose(pose(0))).is_empty(), "motor off");
    h.input(EmuIn::Command(b'b'));
    // Poses every 20 ms (the Burger's tick): the first revolution starts at the first pose
    // after `b` (20 ms); packet k of it is due k × 3.33 ms later: 1 packet, then 6 a tick.
    let sizes: Vec<usize> = (1..=10)
        .map(|k| {
            h.input(EmuIn::Pose(pose(k * 20)))
                .iter()
                .map(|c| c.len() / PACKET_LEN)
                .sum()
        })
        .collect();
    assert_eq!(sizes, [1, 6, 6, 6, 6, 6, 6, 6, 6, 6]);
    assert_eq!(h.core.summary.revolutions, 1);
    // At 220 ms: packets 55..59 of the first and packet 0 of the second, in that order.
    let chunk = h.input(EmuIn::Pose(pose(220))).concat();
    let indices: Vec<u8> = chunk.chunks(PACKET_LEN).map(|p| p[1] - 0xA0).collect();
    assert_eq!(indices, [55, 56, 57, 58, 59, 0]);
    assert_eq!(h.core.summary.revolutions, 2);
    h.input(EmuIn::Command(b'e'));
    assert!(
        h.input(EmuIn::Pose(pose(240))).is_empty(),
        "motor off again"
    );
    h.input(EmuIn::Command(b'x'));
    assert_eq!(
        (
            h.core.summary.starts,
            h.core.summary.stops,
            h.core.summary.other_bytes
        ),
        (1, 1, 1)
    );
}

/// lidar-sim's ranges from the house's start with seed 8 (its `scan_message` takes them from
/// `Lds01::scan` with its seeded generator, as the emulator does).
fn lidar_sim_ranges() -> Vec<f32> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
    Lds01::default().scan(&house(), &Pose2::new(0.7, 3.1, 0.0), &mut rng)
}

#[test]
fn the_wire_carries_lidar_sims_scan_to_the_millimetre() {
    let sim = lidar_sim_ranges();
    let mut bytes = first_revolution();
    // The next revolution's first header confirms packet 59.
    bytes.extend_from_slice(&[0xFA, 0xA0]);
    let mut d = Decoder::new();
    let mut a = Assembler::new();
    let revs: Vec<_> = d.push(&bytes).iter().filter_map(|p| a.push(p)).collect();
    assert_eq!(revs.len(), 1);
    assert_eq!((revs[0].packets, revs[0].rpm), (60, 300.0));
    let mut returns = 0;
    for (i, (got, want)) in revs[0].readings.iter().zip(&sim).enumerate() {
        let (intensity, mm) = got.expect("every reading came");
        let want = f64::from(*want);
        if want.is_finite() && (0.12..=3.5).contains(&want) {
            returns += 1;
            assert!(
                (f64::from(mm) / 1000.0 - want).abs() <= 0.0005 + 1e-9,
                "reading {i}: {mm} mm against {want} m"
            );
            assert_eq!(intensity, INTENSITY);
        } else {
            assert_eq!((intensity, mm), (0, 0), "reading {i}: no return");
        }
    }
    assert!(returns > 200, "{returns} returns");
    assert_eq!(d.counts.bad_packets + d.counts.skipped_bytes, 0);
}

#[test]
fn the_committed_fixture_is_what_the_emulator_writes() {
    let bytes = first_revolution();
    let bin = fixtures().join("house-start.bin");
    let mm = fixtures().join("house-start-mm.json");
    if std::env::var_os("BEAMFLOW_BLESS").is_some() {
        std::fs::create_dir_all(fixtures()).expect("fixtures");
        std::fs::write(&bin, &bytes).expect("write");
        let readings = device_readings(&lidar_sim_ranges(), &Lds01::default());
        let ccw: Vec<u16> = (0..READINGS)
            .map(|i| readings[READINGS - 1 - i].1)
            .collect();
        std::fs::write(&mm, serde_json::to_string(&ccw).expect("json")).expect("write");
    }
    let committed = std::fs::read(&bin).expect("fixture (BEAMFLOW_BLESS=1 to write it)");
    assert!(
        committed == bytes,
        "the emulator's bytes changed: BEAMFLOW_BLESS=1 to accept"
    );
    assert!(mm.exists());
}
