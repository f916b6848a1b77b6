//! One decode per sample per thread: the readers of one sample in one process (the state of
//! the tracking loop goes to four co-located nodes) share the first one's decoded message.
//!
//! The cache holds the last valid message of each type decoded on this thread, with the bytes
//! it came from; a sample with the same bytes and encoding is that message again (decoding is
//! a pure function of them), so a reader gets a clone instead of a second decode. Nothing is
//! shared across threads, and a different payload is decoded as ever. Only a process of
//! several nodes (`run_group`) keeps the cache: alone, a node would pay a copy of every
//! payload for nothing.

use std::any::{Any, TypeId};
use std::cell::RefCell;
use std::sync::atomic::{AtomicBool, Ordering};

use beamflow_messages::{DecodeError, Message, decode};

struct Entry {
    ty: TypeId,
    encoding: String,
    payload: Vec<u8>,
    message: Box<dyn Any>,
}

/// Types remembered per thread (the loop's state, effort, setpoint and status, and a few more).
const ENTRIES: usize = 8;

/// Whether this process shares decodes ([`share`]).
static SHARED: AtomicBool = AtomicBool::new(false);

/// Makes this process share (or not) the decodes of its readers.
pub(crate) fn share(on: bool) {
    SHARED.store(on, Ordering::Relaxed);
}

thread_local! {
    static LAST: RefCell<Vec<Entry>> = const { RefCell::new(Vec::new()) };
}

/// [`decode`], sharing the result with the next reader of the same sample on this thread.
pub(crate) fn decode_shared<M: Message + Clone + 'static>(
    encoding: &str,
    payload: &[u8],
) -> Result<M, DecodeError> {
    if !SHARED.load(Ordering::Relaxed) {
        return decode::<M>(encoding, payload);
    }
    let ty = TypeId::of::<M>();
    let hit = LAST.with(|c| {
        c.borrow()
            .iter()
            .find(|e| e.ty == ty && e.payload == payload && e.encoding == encoding)
            .and_then(|e| e.message.downcast_ref::<M>().cloned())
    });
    if let Some(m) = hit {
        return Ok(m);
    }
    let message = decode::<M>(encoding, payload)?;
    LAST.with(|c| {
        let mut c = c.borrow_mut();
        c.retain(|e| e.ty != ty);
        if c.len() >= ENTRIES {
            c.remove(0);
        }
        c.push(Entry {
            ty,
            encoding: encoding.to_owned(),
            payload: payload.to_vec(),
            message: Box::new(message.clone()),
        });
    });
    Ok(message)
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
}
