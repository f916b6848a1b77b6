//! One decode per sample per process: the readers of one sample in one process (the state of
//! the tracking loop goes to four co-located nodes) share the first one's decoded message.
//!
//! The cache holds the last valid message of each type decoded in this process, with the bytes
//! it came from; a sample with the same bytes and encoding is that message again (decoding is
//! a pure function of them), so a reader gets a clone instead of a second decode, on whichever
//! thread it runs (the lanes of `inline`: the plant's state, decoded or offered on CPU 0's
//! lane, reaches the tracker on CPU 1's). A different payload is decoded as ever. Only a
//! process of several nodes (`run_group`) keeps the cache: alone, a node would pay a copy of
//! every payload for nothing.
//!
//! A co-located publisher goes one step further ([`offer`]): the message it is about to put is
//! put in the cache with its bytes, so its readers in this process take it without decoding at
//! all. Decoding the bytes would give the same message (CBOR carries every field exactly; a
//! test below encodes and decodes each message type of the tracking loop, optional fields set
//! and not), and the message is checked as a decode would check it.

use std::any::{Any, TypeId};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};

use beamflow_messages::{DecodeError, Message, decode};

struct Entry {
    ty: TypeId,
    encoding: String,
    payload: Vec<u8>,
    message: Box<dyn Any + Send>,
    /// When it was last written (the cache's own count): the oldest goes first.
    written: u64,
}

/// Messages remembered per type: the last few, since a reader that lags (the evaluator, a sink
/// its lane serves last, up to `inline::SINK_BACKLOG` deliveries behind) reads a state after
/// the plant has offered the next one.
const DEPTH: usize = 4;

/// Messages remembered in all (the loop's state, effort, setpoint and status, and a few more).
const ENTRIES: usize = 8 * DEPTH;

/// Whether this process shares decodes ([`share`]).
static SHARED: AtomicBool = AtomicBool::new(false);

/// Makes this process share (or not) the decodes of its readers.
pub(crate) fn share(on: bool) {
    SHARED.store(on, Ordering::Relaxed);
}

struct Cache {
    writes: u64,
    entries: Vec<Entry>,
}

/// The last messages of each type, with their bytes: held for a lookup or an update only (a
/// compare of the bytes and a clone, well under a microsecond).
static LAST: Mutex<Cache> = Mutex::new(Cache {
    writes: 0,
    entries: Vec::new(),
});

fn last() -> std::sync::MutexGuard<'static, Cache> {
    LAST.lock().unwrap_or_else(|e| e.into_inner())
}

/// [`decode`], sharing the result with the next reader of the same sample in this process.
pub(crate) fn decode_shared<M: Message>(encoding: &str, payload: &[u8]) -> Result<M, DecodeError> {
    if !SHARED.load(Ordering::Relaxed) {
        return decode::<M>(encoding, payload);
    }
    if let Some(m) = cached::<M>(encoding, payload) {
        return Ok(m);
    }
    let message = decode::<M>(encoding, payload)?;
    remember(encoding, payload, &message);
    Ok(message)
}

/// The message remembered for `payload` with `encoding`, if it still is.
fn cached<M: Message>(encoding: &str, payload: &[u8]) -> Option<M> {
    let ty = TypeId::of::<M>();
    last()
        .entries
        .iter()
        .find(|e| e.ty == ty && e.payload == payload && e.encoding == encoding)
        .and_then(|e| e.message.downcast_ref::<M>().cloned())
}

/// The message `message`, about to be put as `payload` with `encoding`, offered to this
/// process's readers of that sample ([`decode_shared`] finds it), if it passes the checks a
/// decode makes.
pub(crate) fn offer<M: Message>(encoding: &str, payload: &[u8], message: &M) {
    if SHARED.load(Ordering::Relaxed)
        && beamflow_messages::schema_of_encoding(encoding) == Some(M::SCHEMA)
        && message.check().is_ok()
    {
        remember(encoding, payload, message);
    }
}

/// Keeps `message`, decoded from `payload`, among this process's last [`DEPTH`] of its type.
fn remember<M: Message>(encoding: &str, payload: &[u8], message: &M) {
    let ty = TypeId::of::<M>();
    let mut cache = last();
    cache.writes += 1;
    let written = cache.writes;
    let c = &mut cache.entries;
    // The type's oldest entry again, its buffers reused (one per sample at 1 kHz).
    if c.iter().filter(|e| e.ty == ty).count() >= DEPTH
        && let Some(e) = c
            .iter_mut()
            .filter(|e| e.ty == ty)
            .min_by_key(|e| e.written)
        && let Some(m) = e.message.downcast_mut::<M>()
    {
        m.clone_from(message);
        e.payload.clear();
        e.payload.extend_from_slice(payload);
        if e.encoding != encoding {
            e.encoding = encoding.to_owned();
        }
        e.written = written;
        return;
    }
    if c.len() >= ENTRIES
        && let Some(oldest) = (0..c.len()).min_by_key(|&i| c[i].written)
    {
        c.swap_remove(oldest);
    }
    c.push(Entry {
        ty,
        encoding: encoding.to_owned(),
        payload: payload.to_vec(),
        message: Box::new(message.clone()),
        written,
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use beamflow_messages::{Header, JointState, MEDIA_TYPE, encode};

    fn state(t: u64, q: f64) -> JointState {
        JointState {
            header: Header::new(t, "world"),
            position: vec![q; 6],
            velocity: vec![0.0; 6],
            effort: vec![0.0; 6],
            ..Default::default()
        }
    }

    #[test]
    fn the_same_bytes_give_the_same_message_and_other_bytes_their_own() {
        share(true);
        let enc = format!("{MEDIA_TYPE};{}", JointState::SCHEMA);
        let (a, b) = (
            encode(&state(1, 0.1)).expect("valid"),
            encode(&state(2, 0.2)).expect("valid"),
        );
        let first: JointState = decode_shared(&enc, &a).expect("valid");
        let again: JointState = decode_shared(&enc, &a).expect("valid");
        assert_eq!(first, again);
        let other: JointState = decode_shared(&enc, &b).expect("valid");
        assert_eq!(other.header.stamp_ns, 2);
        assert_eq!(other.position[0], 0.2);
        // A wrong schema on the same bytes is still refused.
        let wrong = format!("{MEDIA_TYPE};beamflow/Twist/v1");
        assert!(decode_shared::<JointState>(&wrong, &b).is_err());
    }

    #[test]
    fn an_offered_message_is_what_its_readers_get_and_an_invalid_one_is_decoded_and_refused() {
        share(true);
        let enc = format!("{MEDIA_TYPE};{}", JointState::SCHEMA);
        let mine = state(7, 0.3);
        let bytes = encode(&mine).expect("valid");
        offer(&enc, &bytes, &mine);
        let got: JointState = decode_shared(&enc, &bytes).expect("valid");
        assert_eq!(got, mine);
        // What a decode of the same bytes gives, as the readers of another process get it.
        assert_eq!(decode::<JointState>(&enc, &bytes).expect("valid"), mine);
        // A NaN is not offered: the reader decodes the bytes and refuses them as ever.
        let mut bad = state(8, 0.3);
        bad.position[2] = f64::NAN;
        let bad_bytes = encode(&bad).expect("encodes");
        offer(&enc, &bad_bytes, &bad);
        assert!(decode_shared::<JointState>(&enc, &bad_bytes).is_err());
    }

    /// A message offered on one thread is taken on another without a decode, and so are the
    /// last few of its type: a reader that lags by a few samples still finds its own.
    #[test]
    fn an_offer_reaches_readers_on_other_threads_and_a_lagging_one() {
        use beamflow_messages::Pose2D;
        // `remember` and `cached` directly (other tests of this binary switch sharing off),
        // on a type no other test here puts in the cache.
        let enc = format!("{MEDIA_TYPE};{}", Pose2D::SCHEMA);
        let sent: Vec<(Pose2D, Vec<u8>)> = (0..DEPTH as u64)
            .map(|k| {
                let m = Pose2D {
                    header: Header::new(k, "map"),
                    x: 0.5 + k as f64,
                    ..Default::default()
                };
                let bytes = encode(&m).expect("valid");
                let (e, b, mm) = (enc.clone(), bytes.clone(), m.clone());
                // Each on a thread of its own, as the lanes offer what they publish.
                std::thread::spawn(move || remember(&e, &b, &mm))
                    .join()
                    .expect("offered");
                (m, bytes)
            })
            .collect();
        // Read back oldest first, as the evaluator reads a state the plant has followed with
        // newer ones.
        for (m, bytes) in &sent {
            let got: Option<Pose2D> = cached(&enc, bytes);
            assert_eq!(got.as_ref(), Some(m), "taken from the cache");
        }
        // One more pushes the oldest out; the rest stay.
        let m = Pose2D {
            header: Header::new(99, "map"),
            ..Default::default()
        };
        remember(&enc, &encode(&m).expect("valid"), &m);
        assert_eq!(cached::<Pose2D>(&enc, &sent[0].1), None);
        assert_eq!(
            cached::<Pose2D>(&enc, &sent[1].1).as_ref(),
            Some(&sent[1].0)
        );
    }

    /// What `offer` rests on: decoding a message's bytes gives the message back, for each type
    /// the tracking loop publishes, with its optional fields absent and present.
    #[test]
    fn each_message_of_the_loop_decodes_to_itself() {
        use beamflow_messages::{
            JointEffort, JointSetpoint, SafetyCode, Target, TrackingCode, TrackingStatus,
        };
        fn round<M: Message + PartialEq + std::fmt::Debug>(m: M) {
            let enc = format!("{MEDIA_TYPE};{}", M::SCHEMA);
            let bytes = encode(&m).expect("valid");
            assert_eq!(decode::<M>(&enc, &bytes).expect("valid"), m);
        }
        let h = Header {
            seq: 41,
            stamp_ns: 1_234_567_890,
            frame: "world".into(),
        };
        let mut s = state(9, -0.25);
        round(s.clone());
        s.safety = Some(SafetyCode::Braked);
        round(s);
        round(JointEffort {
            header: h.clone(),
            effort: vec![1.5, -60.25, 1e-9, 0.0, -0.0, 3.0],
        });
        round(JointSetpoint {
            header: h.clone(),
            position: vec![0.1, 0.2, 0.3],
            velocity: vec![-1e-3, 0.0, 2.5],
        });
        round(Target {
            header: h.clone(),
            position: [1.0986374, 0.0, -0.0436597],
            velocity: [0.0, 0.0157, 0.0],
            ..Default::default()
        });
        round(Target {
            header: h.clone(),
            available_ns: Some(1_349_567_890),
            next_ns: Some(1_272_000_000),
            ..Default::default()
        });
        round(TrackingStatus {
            header: h.clone(),
            error_m: 2.5e-4,
            status: TrackingCode::Tracking,
            condition_number: 12.75,
            beam_on: true,
            ..Default::default()
        });
        round(TrackingStatus {
            header: h,
            error_to_truth_m: Some(4.3e-4),
            aim_seq: Some(3),
            ..Default::default()
        });
    }
}
