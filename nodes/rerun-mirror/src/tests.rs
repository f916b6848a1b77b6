//! The mirror's core ([`Mirror::sample`]) on an in-memory recording: what it counts, what it
//! decimates, and which entities it logs (read back from the recording's chunks).

use std::collections::BTreeSet;

use beamflow_messages::{Header, JointState, MEDIA_TYPE, Message, TrackingStatus, encode};

use super::*;

fn mirror(draw_hz: f64) -> (Mirror, rerun::sink::MemorySinkStorage) {
    let (rec, storage) = rerun::RecordingStreamBuilder::new("beamflow-test")
        .memory()
        .expect("memory recording");
    let mut p = Params::parse(&serde_json::json!({})).expect("defaults");
    p.draw_hz = draw_hz;
    (Mirror::new(rec, "demo", None, &p), storage)
}

fn enc<M: Message>() -> String {
    format!("{MEDIA_TYPE};{}", M::SCHEMA)
}

fn state(t_ns: u64, q: f64) -> JointState {
    JointState {
        header: Header::new(t_ns, "world"),
        position: vec![q; 6],
        velocity: vec![0.0; 6],
        effort: vec![1.0; 6],
        ..Default::default()
    }
}

/// The entity paths of everything logged so far.
fn entities(storage: &rerun::sink::MemorySinkStorage) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for mut msg in storage.take() {
        if let Some(batch) = msg.arrow_record_batch_mut() {
            for (k, v) in batch.schema().metadata() {
                if k.contains("entity_path") {
                    out.insert(v.trim_start_matches('/').to_owned());
                }
            }
        }
    }
    out
}

#[test]
fn keys_become_entities_without_the_namespace_and_admin_keys_go_under_their_kind() {
    let (m, _) = mirror(50.0);
    assert_eq!(m.entity("demo/plant/state"), "plant/state");
    assert_eq!(m.entity("demo/@beamflow/pid/stats"), "stats/pid");
    assert_eq!(m.entity("other/key"), "other/key");
}

#[test]
fn a_1_khz_stream_is_drawn_at_draw_hz_every_sample_counted_and_the_last_drawn_at_the_end() {
    let (mut m, storage) = mirror(50.0);
    for k in 0..1000u64 {
        let bytes = encode(&state(k * 1_000_000, k as f64 * 1e-3)).expect("valid");
        m.sample("demo/plant/state", &enc::<JointState>(), &bytes)
            .expect("logged");
    }
    let c = m.counts["demo/plant/state"];
    assert_eq!((c.received, c.drawn, c.undecodable), (1000, 50, 0));
    m.draw_last().expect("logged");
    assert_eq!(
        m.counts["demo/plant/state"].drawn, 51,
        "the 999 ms state too"
    );
    let logged = entities(&storage);
    for e in [
        "plant/state/position/j0",
        "plant/state/velocity/j5",
        "plant/state/torque/j3",
    ] {
        assert!(
            logged.iter().any(|l| l.starts_with(e)),
            "{e} not in {logged:?}"
        );
    }
}

#[test]
fn a_publisher_that_starts_again_is_drawn_from_its_new_first_sample() {
    let (mut m, _) = mirror(50.0);
    for t_ms in [0u64, 5, 10, 1000, 2, 3] {
        let bytes = encode(&state(t_ms * 1_000_000, 0.0)).expect("valid");
        m.sample("demo/plant/state", &enc::<JointState>(), &bytes)
            .expect("logged");
    }
    // 0 drawn, 5 and 10 decimated, 1000 drawn; then time runs back (a restart): 2 drawn, 3 not.
    assert_eq!(m.counts["demo/plant/state"].drawn, 3);
}

#[test]
fn garbage_nan_and_a_wrong_schema_are_counted_and_shown_as_text_and_the_rest_goes_on() {
    let (mut m, storage) = mirror(50.0);
    let key = "demo/tracker/status";
    m.sample(key, &enc::<TrackingStatus>(), b"\xff\x00garbage")
        .expect("logged");
    let mut nan = state(1, 0.0);
    nan.position[2] = f64::NAN;
    let nan_bytes = encode(&nan).expect("encodes");
    m.sample("demo/plant/state", &enc::<JointState>(), &nan_bytes)
        .expect("logged");
    // JointState bytes announced as a status: they do not decode as one.
    let good = encode(&state(2, 0.1)).expect("valid");
    m.sample(key, &enc::<TrackingStatus>(), &good)
        .expect("logged");
    m.sample("demo/plant/state", &enc::<JointState>(), &good)
        .expect("logged");
    assert_eq!(m.counts[key].undecodable, 2);
    assert_eq!(m.counts[key].drawn, 0);
    let s = m.counts["demo/plant/state"];
    assert_eq!((s.received, s.undecodable, s.drawn), (2, 1, 1));
    let logged = entities(&storage);
    assert!(
        logged.contains("tracker/status"),
        "the warnings' line: {logged:?}"
    );
    assert!(logged.iter().any(|l| l.starts_with("plant/state/position")));
}

#[test]
fn a_schema_the_mirror_does_not_know_is_a_line_of_text() {
    let (mut m, storage) = mirror(50.0);
    m.sample(
        "demo/robot/battery",
        "application/cbor;acme/Battery/v3",
        b"\xa0",
    )
    .expect("logged");
    let c = m.counts["demo/robot/battery"];
    assert_eq!((c.received, c.drawn, c.undecodable), (1, 1, 0));
    assert!(entities(&storage).contains("robot/battery"));
}
