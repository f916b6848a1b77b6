//! The node shape: a node's logic is a [`Step`] — inputs in, outputs out, the time passed in
//! — with no network and no wall clock; the kit drives it.
//!
//! - In a run, [`Node::driver`] wires the node's ports to its core: each input port's samples
//!   become calls of [`Step::on_input`] (on Zenoh's receive thread, as
//!   [`Node::input_callback`]: one wake-up per hop), what the core emits goes to the node's
//!   outputs through one routing function, the timers the core asks for
//!   ([`Step::next_timer`]) fire from the kit's [`Clock`], and a core's failure stops the node
//!   with its message.
//! - In a test, [`Harness`] drives the same core by hand on a [`MockClock`]: feed an input,
//!   move time, read what came out.
//!
//! Joins (a state with the setpoint it needs), timeouts, "offer the first sample until it is
//! answered" ([`Offer`]) and schedules are then plain code of the core, tested without Zenoh.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use beamflow_messages::Message;

use crate::clock::{Clock, MockClock};
use crate::node::Node;
pub use crate::offer::{Offer, OfferDue};
use crate::ports::CallbackInput;

/// A node's core.
pub trait Step: Send + 'static {
    /// One input: an enum over the node's input ports, or a port's message type.
    type In: Send + 'static;
    /// One output: an enum over the node's output ports, or a port's message type.
    type Out: Send + 'static;

    /// Called once, after the inputs are wired, before any input or timer.
    fn start(&mut self, now: Duration, out: &mut Outbox<Self::Out>) {
        let _ = (now, out);
    }

    /// An input arrived at `now` (kit-clock time).
    fn on_input(&mut self, now: Duration, input: Self::In, out: &mut Outbox<Self::Out>);

    /// When the core next wants [`Step::on_timer`] (kit-clock time), if ever. The driver asks
    /// after every call, so a core simply answers from its state.
    fn next_timer(&self) -> Option<Duration> {
        None
    }

    /// The clock has reached [`Step::next_timer`].
    fn on_timer(&mut self, now: Duration, out: &mut Outbox<Self::Out>) {
        let _ = (now, out);
    }

    /// The node is stopping (its stop flag was set): its last outputs, routed before the
    /// driver returns (a mapper's final map).
    fn stop(&mut self, now: Duration, out: &mut Outbox<Self::Out>) {
        let _ = (now, out);
    }
}

/// What a core's call produced: outputs in order, and whether the node is to stop.
#[derive(Debug)]
pub struct Outbox<O> {
    items: Vec<O>,
    failure: Option<String>,
    finished: bool,
}

impl<O> Default for Outbox<O> {
    fn default() -> Self {
        Self {
            items: Vec::new(),
            failure: None,
            finished: false,
        }
    }
}

impl<O> Outbox<O> {
    /// Sends `o` (the driver routes it to its output port when the call returns).
    pub fn emit(&mut self, o: O) {
        self.items.push(o);
    }

    /// The node cannot go on: it stops, and its run fails with `why` (the first one given).
    pub fn fail(&mut self, why: impl Into<String>) {
        self.failure.get_or_insert_with(|| why.into());
    }

    /// The node's work is done: it stops, and its run succeeds.
    pub fn finish(&mut self) {
        self.finished = true;
    }

    fn take(&mut self) -> Vec<O> {
        std::mem::take(&mut self.items)
    }
}

type Route<O> = Box<dyn FnMut(O) -> anyhow::Result<()> + Send>;

/// A core and its routing, behind the driver's lock.
struct Driven<S: Step> {
    /// The core; taken out when the driver returns (a callback still in flight then finds
    /// nothing to call).
    core: Option<S>,
    route: Route<S::Out>,
    clock: Arc<dyn Clock>,
    outbox: Outbox<S::Out>,
    /// The core's last answer to `next_timer`.
    timer: Option<Duration>,
    /// The time the driver's task sleeps until (it is woken only for an earlier timer).
    armed: Option<Duration>,
    failed: Option<String>,
    finished: bool,
    wake: Arc<tokio::sync::Notify>,
}

impl<S: Step> Driven<S> {
    fn call(&mut self, f: impl FnOnce(&mut S, Duration, &mut Outbox<S::Out>)) {
        if self.failed.is_some() || self.finished {
            return;
        }
        let Some(core) = self.core.as_mut() else {
            return;
        };
        let now = self.clock.now();
        f(core, now, &mut self.outbox);
        // All of a call's outputs as one publish (`inline::publishing`): what they reach in
        // this process runs after them, in their order, as one queue. Published one by one
        // from outside a delivery (the start, a timer), each put's readers went to a task of
        // their own, and two tasks could run in either order: the base's tick-0 odometry
        // started the whole co-located loop before its truth reached the lidar, whose first
        // scan was then tick 1's (a flake of tests/determinism.rs, in one process).
        let items = self.outbox.take();
        let route = &mut self.route;
        let error = crate::inline::publishing(|| {
            let mut error = None;
            for o in items {
                if let Err(e) = route(o) {
                    error.get_or_insert(format!("{e:#}"));
                }
            }
            error
        });
        if let Some(e) = error {
            self.failed.get_or_insert(e);
        }
        if let Some(why) = self.outbox.failure.take() {
            self.failed.get_or_insert(why);
        }
        self.finished |= self.outbox.finished;
        self.timer = self.core.as_ref().and_then(|c| c.next_timer());
        // A later timer needs no wake-up (the task wakes at the earlier one and sleeps on):
        // the hot path of a lockstep loop, whose timeout moves every tick, stays free of it.
        let earlier = self
            .timer
            .is_some_and(|t| self.armed.is_none_or(|armed| t < armed));
        if earlier || self.failed.is_some() || self.finished {
            self.wake.notify_one();
        }
    }
}

/// The kit-owned driver of a [`Step`] on a [`Node`] (see the module doc). Wire its inputs,
/// then [`Driver::run`] it.
pub struct Driver<S: Step> {
    node: Node,
    driven: Arc<Mutex<Driven<S>>>,
    wake: Arc<tokio::sync::Notify>,
    clock: Arc<dyn Clock>,
    inputs: Vec<CallbackInput>,
    dones: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl Node {
    /// A driver of `core` on this node; `route` publishes each output on its port (an error
    /// stops the node).
    pub fn driver<S: Step>(
        &self,
        core: S,
        route: impl FnMut(S::Out) -> anyhow::Result<()> + Send + 'static,
    ) -> Driver<S> {
        let clock: Arc<dyn Clock> = Arc::new(self.clock());
        let wake = Arc::new(tokio::sync::Notify::new());
        Driver {
            node: self.clone(),
            driven: Arc::new(Mutex::new(Driven {
                core: Some(core),
                route: Box::new(route),
                clock: clock.clone(),
                outbox: Outbox::default(),
                timer: None,
                armed: None,
                failed: None,
                finished: false,
                wake: wake.clone(),
            })),
            wake,
            clock,
            inputs: Vec::new(),
            dones: Vec::new(),
        }
    }
}

impl<S: Step> Driver<S> {
    /// Wires input `port` (which must be wired in the dataflow): each valid sample `m` becomes
    /// `on_input(wrap(m))`.
    pub async fn input<M: Message + 'static>(
        &mut self,
        port: &str,
        wrap: fn(M) -> S::In,
    ) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.input_opt(port, wrap).await?,
            "node `{}`: input `{port}` is not wired",
            self.node.id()
        );
        Ok(())
    }

    /// [`Driver::input`] for a port that may be unwired: false when it is.
    pub async fn input_opt<M: Message + 'static>(
        &mut self,
        port: &str,
        wrap: fn(M) -> S::In,
    ) -> anyhow::Result<bool> {
        let driven = self.driven.clone();
        let input = self
            .node
            .input_callback::<M, _>(port, move |m| {
                if let Ok(mut d) = driven.lock() {
                    d.call(|core, now, out| core.on_input(now, wrap(m), out));
                }
            })
            .await?;
        let wired = input.is_some();
        self.inputs.extend(input);
        Ok(wired)
    }

    /// When the node that writes input `port` announces it is done ([`Node::announce_done`]),
    /// `on_input(make())`, delivered in order with the ports' samples: a clock whose
    /// controller is done stops stepping (base-plant). False when `port` is not wired.
    pub async fn input_done(&mut self, port: &str, make: fn() -> S::In) -> anyhow::Result<bool> {
        let env = self.node.env();
        let writer = env
            .inputs
            .get(port)
            .and_then(|k| k.strip_prefix(&format!("{}/", env.namespace)))
            .and_then(|k| k.split('/').next())
            .map(str::to_owned);
        let Some(writer) = writer else {
            return Ok(false);
        };
        let key = format!("{}/@beamflow/{writer}/done", env.namespace);
        let driven = self.driven.clone();
        let (lane, sink) = (env.lane_cpu, env.readers.is_empty());
        let sub = self
            .node
            .session()
            .declare_subscriber(key.clone())
            .callback(move |_| {
                let driven = driven.clone();
                crate::inline::deliver_on(lane, sink, move || {
                    if let Ok(mut d) = driven.lock() {
                        d.call(|core, now, out| core.on_input(now, make(), out));
                    }
                });
            })
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?;
        self.dones.push(sub);
        Ok(true)
    }

    /// Calls [`Step::start`], then fires the core's timers until the node is stopped, the core
    /// finishes, or it fails (the run's error). Returns the core, for its summary.
    pub async fn run(self) -> anyhow::Result<S> {
        let stop = self.node.shutdown().clone();
        self.lock()?.call(|core, now, out| core.start(now, out));
        let mut stopped = false;
        loop {
            let timer = {
                let mut d = self.lock()?;
                if let Some(why) = &d.failed {
                    anyhow::bail!("node `{}`: {why}", self.node.id());
                }
                if d.finished {
                    break;
                }
                d.armed = d.timer;
                d.timer
            };
            let sleep = match timer {
                Some(t) => t.saturating_sub(self.clock.now()),
                None => Duration::from_secs(3600),
            };
            tokio::select! {
                _ = stop.wait() => {
                    stopped = true;
                    break;
                }
                _ = self.wake.notified() => {}
                _ = tokio::time::sleep(sleep), if !sleep.is_zero() => {}
                _ = std::future::ready(()), if sleep.is_zero() => {}
            }
            let mut d = self.lock()?;
            if d.timer.is_some_and(|t| self.clock.now() >= t) {
                d.call(|core, now, out| core.on_timer(now, out));
            }
        }
        if stopped {
            let mut d = self.lock()?;
            d.call(|core, now, out| core.stop(now, out));
            if let Some(why) = &d.failed {
                anyhow::bail!("node `{}`: {why}", self.node.id());
            }
        }
        let core = self.lock()?.core.take();
        drop(self.inputs);
        drop(self.dones);
        core.ok_or_else(|| anyhow::anyhow!("node `{}`: the core was taken twice", self.node.id()))
    }

    /// A handle on the core for the node's other tasks (a queryable that saves a map): it
    /// does not keep the core alive once [`Driver::run`] has returned.
    pub fn handle(&self) -> CoreHandle<S> {
        CoreHandle {
            driven: Arc::downgrade(&self.driven),
        }
    }

    /// A feed of inputs from outside the node's ports (a device read on its own thread): each
    /// [`Feeder::push`] is an `on_input`, serialised with the ports' and the timers' calls.
    pub fn feeder(&self) -> Feeder<S> {
        Feeder {
            driven: Arc::downgrade(&self.driven),
        }
    }

    fn lock(&self) -> anyhow::Result<std::sync::MutexGuard<'_, Driven<S>>> {
        self.driven
            .lock()
            .map_err(|_| anyhow::anyhow!("node `{}`: poisoned by a panic", self.node.id()))
    }
}

/// Inputs from outside the node's ports (see [`Driver::feeder`]).
pub struct Feeder<S: Step> {
    driven: std::sync::Weak<Mutex<Driven<S>>>,
}

impl<S: Step> Clone for Feeder<S> {
    fn clone(&self) -> Self {
        Self {
            driven: self.driven.clone(),
        }
    }
}

impl<S: Step> Feeder<S> {
    /// Calls `on_input(input)` on the core; false once the driver has returned (or a panic
    /// poisoned the core): the feeding thread can end.
    pub fn push(&self, input: S::In) -> bool {
        let Some(driven) = self.driven.upgrade() else {
            return false;
        };
        let Ok(mut d) = driven.lock() else {
            return false;
        };
        if d.core.is_none() {
            return false;
        }
        d.call(|core, now, out| core.on_input(now, input, out));
        true
    }
}

/// Access to a driven core from outside its ports (see [`Driver::handle`]).
pub struct CoreHandle<S: Step> {
    driven: std::sync::Weak<Mutex<Driven<S>>>,
}

impl<S: Step> Clone for CoreHandle<S> {
    fn clone(&self) -> Self {
        Self {
            driven: self.driven.clone(),
        }
    }
}

impl<S: Step> CoreHandle<S> {
    /// Runs `f` on the core, between its calls; `None` once the driver has returned (or a
    /// panic poisoned the core).
    pub fn with<R>(&self, f: impl FnOnce(&S) -> R) -> Option<R> {
        let driven = self.driven.upgrade()?;
        let d = driven.lock().ok()?;
        d.core.as_ref().map(f)
    }
}

/// Drives a [`Step`] by hand on a [`MockClock`], for tests of a node's core.
pub struct Harness<S: Step> {
    /// The core under test.
    pub core: S,
    clock: MockClock,
    failure: Option<String>,
    finished: bool,
}

impl<S: Step> Harness<S> {
    /// A harness around `core`, at time zero, not yet started.
    pub fn new(core: S) -> Self {
        Self {
            core,
            clock: MockClock::new(),
            failure: None,
            finished: false,
        }
    }

    /// The mock time.
    pub fn now(&self) -> Duration {
        self.clock.now()
    }

    /// Why the core failed, if it did.
    pub fn failure(&self) -> Option<&str> {
        self.failure.as_deref()
    }

    /// Whether the core said it had finished.
    pub fn finished(&self) -> bool {
        self.finished
    }

    fn call(&mut self, f: impl FnOnce(&mut S, Duration, &mut Outbox<S::Out>)) -> Vec<S::Out> {
        let mut out = Outbox::default();
        f(&mut self.core, self.clock.now(), &mut out);
        if let Some(why) = out.failure.take() {
            self.failure.get_or_insert(why);
        }
        self.finished |= out.finished;
        out.items
    }

    /// [`Step::start`]; what it emitted.
    pub fn start(&mut self) -> Vec<S::Out> {
        self.call(|core, now, out| core.start(now, out))
    }

    /// [`Step::stop`]; what it emitted.
    pub fn stop(&mut self) -> Vec<S::Out> {
        self.call(|core, now, out| core.stop(now, out))
    }

    /// One input now; what it emitted.
    pub fn input(&mut self, input: S::In) -> Vec<S::Out> {
        self.call(|core, now, out| core.on_input(now, input, out))
    }

    /// Moves time forward by `d`, firing each timer that falls due on the way at its own time
    /// (as the driver would); everything emitted, in order.
    pub fn advance(&mut self, d: Duration) -> Vec<S::Out> {
        let end = self.clock.now() + d;
        let mut all = Vec::new();
        while let Some(t) = self.core.next_timer().filter(|&t| t <= end) {
            if self.failure.is_some() || self.finished {
                break;
            }
            self.clock.set(t);
            all.extend(self.call(|core, now, out| core.on_timer(now, out)));
        }
        self.clock.set(end);
        all
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    /// A core that echoes inputs and re-offers a greeting until it gets one.
    struct Echo {
        offer: Offer,
    }

    impl Step for Echo {
        type In = u32;
        type Out = String;
        fn start(&mut self, now: Duration, out: &mut Outbox<String>) {
            self.offer = Offer::new(now, 100 * MS, 350 * MS);
            self.on_timer(now, out);
        }
        fn on_input(&mut self, _now: Duration, input: u32, out: &mut Outbox<String>) {
            self.offer.answered();
            if input == 0 {
                out.finish();
            }
            out.emit(format!("echo {input}"));
        }
        fn next_timer(&self) -> Option<Duration> {
            self.offer.next_timer()
        }
        fn on_timer(&mut self, now: Duration, out: &mut Outbox<String>) {
            match self.offer.due(now) {
                OfferDue::Send => out.emit(format!("hello at {} ms", now.as_millis())),
                OfferDue::Wait => {}
                OfferDue::GiveUp => out.fail("nobody answered"),
            }
        }
    }

    fn echo() -> Echo {
        Echo {
            offer: Offer::new(Duration::ZERO, MS, MS),
        }
    }

    #[test]
    fn an_offer_repeats_on_the_mock_clock_until_answered() {
        let mut h = Harness::new(echo());
        assert_eq!(h.start(), vec!["hello at 0 ms"]);
        assert_eq!(
            h.advance(250 * MS),
            vec!["hello at 100 ms", "hello at 200 ms"]
        );
        assert_eq!(h.now(), 250 * MS);
        assert_eq!(h.input(7), vec!["echo 7"]);
        assert!(
            h.advance(Duration::from_secs(5)).is_empty(),
            "answered: no more offers"
        );
        assert_eq!(h.failure(), None);
        assert_eq!(h.input(0), vec!["echo 0"]);
        assert!(h.finished());
    }

    #[test]
    fn an_unanswered_offer_gives_up_at_its_limit_and_not_before() {
        let mut h = Harness::new(echo());
        h.start();
        assert_eq!(
            h.advance(349 * MS).len(),
            3,
            "0 ms is out; 100, 200, 300 ms"
        );
        assert_eq!(h.failure(), None);
        h.advance(MS);
        assert_eq!(h.failure(), Some("nobody answered"));
        assert!(
            h.advance(Duration::from_secs(1)).is_empty(),
            "a failed core is not called"
        );
    }
}
