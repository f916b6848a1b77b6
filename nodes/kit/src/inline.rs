//! In-process delivery without re-entry, for nodes that share a process (`group:`).
//!
//! Zenoh hands a put to a subscriber of the same session inline, on the publishing thread. A
//! node's callback that publishes (the plant's state from its effort callback) would then run
//! the next node's callback inside its own, holding its own lock, and the loop would recurse
//! once per tick. Instead, every kit callback is a *delivery*: one that arrives while another
//! delivery or a kit publish is running on this thread is queued, and the outermost delivery
//! runs the queue once it returns (a trampoline). A closed loop of co-located nodes then runs
//! as a plain loop on one thread, with no thread wake-up per hop. A publish from outside any
//! delivery (a node's own task, holding its own lock) leaves what it caused to a new task, or,
//! off any tokio runtime, runs it after the put has returned.
//!
//! Between processes nothing is ever queued: samples arrive on Zenoh's receive threads, where
//! no delivery is running, and each callback runs at once as before.

use std::cell::{Cell, RefCell};
use std::collections::VecDeque;

type Delivery = Box<dyn FnOnce() + Send>;

thread_local! {
    /// Whether a delivery or a kit publish is running on this thread.
    static BUSY: Cell<bool> = const { Cell::new(false) };
    /// Deliveries that arrived meanwhile, in arrival order.
    static QUEUED: RefCell<VecDeque<Delivery>> = const { RefCell::new(VecDeque::new()) };
}

/// Runs `f` (a subscriber's callback) now, or queues it when this thread is already busy
/// delivering or publishing; the outermost delivery then runs the queue.
pub(crate) fn deliver(f: impl FnOnce() + Send + 'static) {
    if BUSY.get() {
        QUEUED.with(|q| q.borrow_mut().push_back(Box::new(f)));
        return;
    }
    BUSY.set(true);
    f();
    run_queued();
    BUSY.set(false);
}

/// Runs the queue until it is empty (deliveries may queue more).
fn run_queued() {
    while let Some(next) = QUEUED.with(|q| q.borrow_mut().pop_front()) {
        next();
    }
}

/// Runs `put`; callbacks it reaches in this process are queued while it runs. Inside a
/// delivery, the outermost one runs them; outside, a new task does (the caller may hold a lock
/// those callbacks need), or this thread once `put` has returned when there is no runtime.
pub(crate) fn publishing<R>(put: impl FnOnce() -> R) -> R {
    if BUSY.get() {
        return put();
    }
    BUSY.set(true);
    let r = put();
    BUSY.set(false);
    let queued: VecDeque<Delivery> = QUEUED.with(|q| std::mem::take(&mut *q.borrow_mut()));
    if !queued.is_empty() {
        // All of them ahead of what they cause: the put's other readers get it before a
        // closed loop that the first reader answers runs on (the whole run, in lockstep).
        let run_all = move || {
            BUSY.set(true);
            QUEUED.with(|q| {
                let mut q = q.borrow_mut();
                for d in queued.into_iter().rev() {
                    q.push_front(d);
                }
            });
            run_queued();
            BUSY.set(false);
        };
        match tokio::runtime::Handle::try_current() {
            Ok(handle) => {
                handle.spawn(async move { run_all() });
            }
            Err(_) => run_all(),
        }
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::{Arc, Mutex};

    /// A ping-pong of two "nodes" that publish from their callbacks: run by the trampoline it
    /// is a loop (no recursion, so no stack overflow at 100 000 hops) in order.
    #[test]
    fn a_loop_of_callbacks_runs_as_a_loop_in_order() {
        let log = Arc::new(Mutex::new(Vec::new()));
        fn hop(n: u32, log: Arc<Mutex<Vec<u32>>>) {
            deliver(move || {
                log.lock().expect("lock").push(n);
                if n < 100_000 {
                    // A publish inside a delivery reaches the other node's callback.
                    publishing(|| hop(n + 1, log.clone()));
                }
            });
        }
        hop(0, log.clone());
        let log = log.lock().expect("lock");
        assert_eq!(log.len(), 100_001);
        assert!(log.iter().enumerate().all(|(i, &n)| i as u32 == n));
        assert!(!BUSY.get());
    }

    /// A put from outside any delivery reaches all its readers before anything the first of
    /// them publishes: a reader that answers it (the PID answering state 0, so the plant sends
    /// state 1) does not run the loop ahead of the put's other readers (the tracker).
    #[test]
    fn every_reader_of_an_outside_put_gets_it_before_what_the_first_one_caused() {
        let log = Arc::new(Mutex::new(Vec::new()));
        let (a, b) = (log.clone(), log.clone());
        publishing(move || {
            deliver(move || {
                a.lock().expect("lock").push("first reader");
                let a = a.clone();
                publishing(move || deliver(move || a.lock().expect("lock").push("its answer")));
            });
            deliver(move || b.lock().expect("lock").push("second reader"));
        });
        assert_eq!(
            *log.lock().expect("lock"),
            ["first reader", "second reader", "its answer"]
        );
    }

    /// A publish from a node's task, holding the lock its callback needs, does not deadlock:
    /// the callback runs on a new task, after the lock is let go.
    #[tokio::test]
    async fn a_publish_under_a_lock_leaves_its_callbacks_to_a_task() {
        let shared = Arc::new(Mutex::new(0));
        {
            let guard = shared.lock().expect("lock");
            let s = shared.clone();
            publishing(|| deliver(move || *s.lock().expect("lock") += 1));
            assert_eq!(*guard, 0, "not run inside the put");
        }
        for _ in 0..10 {
            tokio::task::yield_now().await;
        }
        assert_eq!(*shared.lock().expect("lock"), 1);
    }
}
