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
//!
//! **Lanes.** A shared process whose nodes the dataflow pins to different CPUs (`cpu_affinity`)
//! gives each CPU a *lane*: one delivery thread, pinned there, that runs the deliveries of the
//! nodes pinned to it ([`deliver_on`]). `dataflows/tracking.yaml` puts the plant and the PID
//! (the loop's critical path) on CPU 0 and the tracker, target-motion and the evaluator on
//! CPU 1, so in one process the second group runs beside the first instead of after it, as it
//! does in separate processes. A node's deliveries still run one at a time (its lock), and
//! what a node publishes reaches its readers in order on each lane; the lockstep joins make
//! the results independent of how the two lanes interleave, as they do between processes.
//! A lane's thread spins for [`LANE_SPIN`] after its last delivery before it sleeps, so a
//! loop that hands over more often than that (the lockstep loop, every ~20 µs) costs no
//! wake-up; a paced 1 kHz loop wakes the thread each tick.

use std::cell::{Cell, RefCell};
use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, OnceLock};
use std::time::{Duration, Instant};

type Delivery = Box<dyn FnOnce() + Send>;

/// How long a lane's thread polls for work after its last delivery before it sleeps.
pub const LANE_SPIN: Duration = Duration::from_micros(50);

/// One lane: its queue and the thread that runs it.
struct Lane {
    queue: Mutex<LaneQueue>,
    pending: AtomicUsize,
    wake: Condvar,
}

#[derive(Default)]
struct LaneQueue {
    /// Deliveries to nodes that feed others, in arrival order: run first.
    feeding: VecDeque<Delivery>,
    /// Deliveries to sinks (no node reads their outputs: an evaluator), in arrival order.
    sinks: VecDeque<Delivery>,
    sleeping: bool,
}

/// Deliveries to sinks a lane lets wait behind those to feeding nodes, at most: past it, the
/// oldest sink delivery goes first. A sink (the evaluator) then stays within a few ticks of
/// the streams it joins, as between processes; unbounded, a busy lane starved it for seconds
/// and its joins of one stream with another found their partners gone.
pub const SINK_BACKLOG: usize = 8;

impl LaneQueue {
    fn pop(&mut self) -> Option<Delivery> {
        if self.sinks.len() >= SINK_BACKLOG {
            return self.sinks.pop_front();
        }
        self.feeding.pop_front().or_else(|| self.sinks.pop_front())
    }
}

/// The lanes of this process, by CPU, each started on first use; `None` when its thread could
/// not be started (the caller then delivers on its own thread, as without lanes).
fn lane(cpu: usize) -> Option<Arc<Lane>> {
    static LANES: OnceLock<Mutex<HashMap<usize, Arc<Lane>>>> = OnceLock::new();
    let lanes = LANES.get_or_init(Default::default);
    let mut lanes = lanes.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(l) = lanes.get(&cpu) {
        return Some(l.clone());
    }
    let lane = Arc::new(Lane {
        queue: Mutex::new(LaneQueue::default()),
        pending: AtomicUsize::new(0),
        wake: Condvar::new(),
    });
    let l = lane.clone();
    let spawned = std::thread::Builder::new()
        .name(format!("lane-cpu{cpu}"))
        .spawn(move || run_lane(cpu, &l));
    match spawned {
        Ok(_) => {
            lanes.insert(cpu, lane.clone());
            Some(lane)
        }
        Err(e) => {
            tracing::error!(
                "starting the delivery thread of CPU {cpu}: {e}; its nodes' callbacks run where their samples arrive"
            );
            None
        }
    }
}

/// Pins the calling thread to `cpu`; a CPU the machine does not offer leaves it unpinned.
fn pin_to(cpu: usize) {
    if cpu >= libc::CPU_SETSIZE as usize {
        return;
    }
    // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET writes bit `cpu` (< CPU_SETSIZE)
    // within it, and sched_setaffinity(0, ..) only reads it, for the calling thread.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc != 0 {
        tracing::warn!(
            "delivery thread of CPU {cpu}: could not pin it ({}); it runs unpinned",
            std::io::Error::last_os_error()
        );
    }
}

/// A lane's thread: runs its deliveries one at a time, each as [`deliver`] would, those to
/// nodes that feed others before those to sinks (the tracker's answer, which the PID waits
/// for, before the evaluator's scoring of the same state), up to [`SINK_BACKLOG`].
fn run_lane(cpu: usize, lane: &Lane) {
    pin_to(cpu);
    ON_LANE.set(Some(cpu));
    loop {
        let next = {
            let mut q = lane.queue.lock().unwrap_or_else(|e| e.into_inner());
            let mut idle_since: Option<Instant> = None;
            loop {
                if let Some(d) = q.pop() {
                    lane.pending.fetch_sub(1, Ordering::Relaxed);
                    break d;
                }
                let since = *idle_since.get_or_insert_with(Instant::now);
                if since.elapsed() < LANE_SPIN {
                    drop(q);
                    while lane.pending.load(Ordering::Relaxed) == 0 && since.elapsed() < LANE_SPIN {
                        std::hint::spin_loop();
                    }
                    q = lane.queue.lock().unwrap_or_else(|e| e.into_inner());
                } else {
                    q.sleeping = true;
                    q = lane.wake.wait(q).unwrap_or_else(|e| e.into_inner());
                    q.sleeping = false;
                    idle_since = None;
                }
            }
        };
        deliver(next);
    }
}

/// Runs `f` (a subscriber's callback) on the lane of `cpu`: at once (as [`deliver`]) when this
/// thread is that lane's, or with no lane; otherwise queued for the lane's thread, behind the
/// deliveries to nodes that feed others when `sink` (the node's outputs have no readers).
pub(crate) fn deliver_on(cpu: Option<usize>, sink: bool, f: impl FnOnce() + Send + 'static) {
    let Some(cpu) = cpu else {
        return deliver(f);
    };
    if ON_LANE.get() == Some(cpu) {
        return deliver(f);
    }
    let lane = LANE_CACHE.with(|c| {
        let mut c = c.borrow_mut();
        if let Some((_, l)) = c.iter().find(|(k, _)| *k == cpu) {
            return Some(l.clone());
        }
        let l = lane(cpu)?;
        c.push((cpu, l.clone()));
        Some(l)
    });
    let Some(lane) = lane else {
        return deliver(f);
    };
    let wake = {
        let mut q = lane.queue.lock().unwrap_or_else(|e| e.into_inner());
        if sink {
            q.sinks.push_back(Box::new(f));
        } else {
            q.feeding.push_back(Box::new(f));
        }
        lane.pending.fetch_add(1, Ordering::Relaxed);
        q.sleeping
    };
    if wake {
        lane.wake.notify_one();
    }
}

thread_local! {
    /// Whether a delivery or a kit publish is running on this thread.
    static BUSY: Cell<bool> = const { Cell::new(false) };
    /// Deliveries that arrived meanwhile, in arrival order.
    static QUEUED: RefCell<VecDeque<Delivery>> = const { RefCell::new(VecDeque::new()) };
    /// The CPU whose lane this thread runs, if it is a lane's thread.
    static ON_LANE: Cell<Option<usize>> = const { Cell::new(None) };
    /// The lanes this thread has handed deliveries to (no lock to find them again).
    static LANE_CACHE: RefCell<Vec<(usize, Arc<Lane>)>> = const { RefCell::new(Vec::new()) };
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

    /// A lane runs its deliveries on its own thread, one at a time: those to nodes that feed
    /// others first, each kind in arrival order; one handed over from the lane itself runs at
    /// once, as on any delivery thread.
    #[test]
    fn a_lane_runs_feeding_deliveries_before_sinks_on_its_own_thread() {
        let log = Arc::new(Mutex::new(Vec::new()));
        let (hold_tx, hold_rx) = std::sync::mpsc::channel::<()>();
        let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
        // CPU 0 exists on every machine; the lane is this test's (no other test uses lanes).
        let l = log.clone();
        deliver_on(Some(0), false, move || {
            let name = std::thread::current().name().map(str::to_owned);
            l.lock().expect("lock").push(name.unwrap_or_default());
            let _ = hold_rx.recv();
        });
        for (sink, what) in [
            (true, "sink a"),
            (false, "feed b"),
            (true, "sink c"),
            (false, "feed d"),
        ] {
            let l = log.clone();
            deliver_on(Some(0), sink, move || {
                l.lock().expect("lock").push(what.to_owned())
            });
        }
        let l = log.clone();
        deliver_on(Some(0), true, move || {
            // Handed over from the lane's own thread: runs inside this delivery's turn.
            let inner = l.clone();
            deliver_on(Some(0), false, move || {
                inner.lock().expect("lock").push("inner".into());
                let _ = done_tx.send(());
            });
            l.lock().expect("lock").push("last".into());
        });
        hold_tx.send(()).expect("release");
        done_rx
            .recv_timeout(std::time::Duration::from_secs(10))
            .expect("the lane ran everything");
        assert_eq!(
            *log.lock().expect("lock"),
            [
                "lane-cpu0",
                "feed b",
                "feed d",
                "sink a",
                "sink c",
                "last",
                "inner"
            ]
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
