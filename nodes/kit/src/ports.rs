//! Typed input and output ports with per-port counters.

use std::marker::PhantomData;
use std::sync::Arc;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use beamflow_messages::{DecodeError, MEDIA_TYPE, Message, PortStats, encode_into};
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::sample::Sample;

use crate::watch::Watch;

/// Counters of one port, shared with the stats task.
#[derive(Debug)]
pub struct PortCounters {
    port: String,
    key: String,
    direction: &'static str,
    schema: &'static str,
    received: AtomicU64,
    published: AtomicU64,
    rejected: AtomicU64,
    /// Samples the input never saw: the gaps in its senders' `seq` (see [`Checker`]).
    lost: AtomicU64,
    last_error: Mutex<Option<String>>,
    /// The input's watchdog (`max_age`), if it has one.
    watch: Option<Arc<Watch>>,
}

impl PortCounters {
    pub(crate) fn new(
        port: &str,
        key: &str,
        direction: &'static str,
        schema: &'static str,
    ) -> Self {
        Self {
            port: port.to_owned(),
            key: key.to_owned(),
            direction,
            schema,
            received: AtomicU64::new(0),
            published: AtomicU64::new(0),
            rejected: AtomicU64::new(0),
            lost: AtomicU64::new(0),
            last_error: Mutex::new(None),
            watch: None,
        }
    }

    /// These counters with `watch` on the port's stream.
    pub(crate) fn watched(mut self, watch: Option<Arc<Watch>>) -> Self {
        self.watch = watch;
        self
    }

    /// Samples accepted so far.
    pub fn received(&self) -> u64 {
        self.received.load(Ordering::Relaxed)
    }

    /// Samples published so far.
    pub fn published(&self) -> u64 {
        self.published.load(Ordering::Relaxed)
    }

    /// Samples rejected so far.
    pub fn rejected(&self) -> u64 {
        self.rejected.load(Ordering::Relaxed)
    }

    /// Samples lost on the way so far (gaps in the stream's `seq`).
    pub fn lost(&self) -> u64 {
        self.lost.load(Ordering::Relaxed)
    }

    fn reject(&self, reason: String) {
        self.rejected.fetch_add(1, Ordering::Relaxed);
        if let Ok(mut last) = self.last_error.lock() {
            *last = Some(reason);
        }
    }

    /// A snapshot for the stats message.
    pub fn snapshot(&self) -> PortStats {
        PortStats {
            port: self.port.clone(),
            key: self.key.clone(),
            direction: self.direction.to_owned(),
            schema: self.schema.to_owned(),
            received: self.received(),
            published: self.published(),
            rejected: self.rejected(),
            lost: self.lost(),
            last_error: self.last_error.lock().ok().and_then(|e| e.clone()),
            max_age_ms: self.watch.as_ref().map(|w| w.max_age().as_secs_f64() * 1e3),
            silences: self.watch.as_ref().map_or(0, |w| w.counts().0),
            longest_gap_ms: self
                .watch
                .as_ref()
                .map_or(0.0, |w| w.counts().1.as_secs_f64() * 1e3),
        }
    }
}

/// Logs the first rejection of a burst and then at most one summary line per second.
#[derive(Debug, Default)]
struct BurstLog {
    last: Option<Instant>,
    suppressed: u64,
}

impl BurstLog {
    const QUIET: Duration = Duration::from_secs(1);

    fn report(&mut self, node: &str, port: &str, error: &DecodeError) {
        let now = Instant::now();
        match self.last {
            Some(t) if now.duration_since(t) < Self::QUIET => self.suppressed += 1,
            _ => {
                if self.suppressed > 0 {
                    tracing::warn!(
                        "{node}.{port}: rejected a sample: {error} ({} more rejected since the last report)",
                        self.suppressed
                    );
                } else {
                    tracing::warn!("{node}.{port}: rejected a sample: {error}");
                }
                self.last = Some(now);
                self.suppressed = 0;
            }
        }
    }
}

/// Decodes and checks the samples of one input port, counting and logging rejections.
pub(crate) struct Checker<M: Message> {
    node: String,
    counters: Arc<PortCounters>,
    log: BurstLog,
    /// The encoding a valid sample carries, and its text (compared, not formatted, per sample).
    expected: (Encoding, String),
    /// The newest `seq` accepted.
    last_seq: Option<u64>,
    _message: PhantomData<fn() -> M>,
}

impl<M: Message> Checker<M> {
    pub(crate) fn new(node: &str, counters: Arc<PortCounters>) -> Self {
        let text = format!("{MEDIA_TYPE};{}", M::SCHEMA);
        Self {
            node: node.to_owned(),
            counters,
            log: BurstLog::default(),
            expected: (Encoding::from(text.clone()), text),
            last_seq: None,
            _message: PhantomData,
        }
    }

    /// Counts the samples between the last `seq` and `seq` as lost. Every output port numbers
    /// its samples 0, 1, 2, … ([`Output::publish`]), and Zenoh delivers one publisher's samples
    /// in order, so a jump forward is samples dropped on the way (a full queue, a cut link). A
    /// `seq` at or below the last is a sender that started again (restarted: counted from its
    /// 0), or a sample the sender repeated; neither is a loss.
    fn sequence(&mut self, seq: u64) {
        if let Some(last) = self.last_seq
            && seq > last.saturating_add(1)
        {
            let gap = seq - last - 1;
            self.counters.lost.fetch_add(gap, Ordering::Relaxed);
        }
        self.last_seq = Some(seq);
    }

    /// `Some` if `sample` is a valid `M`, else counted, logged and `None`.
    pub(crate) fn accept(&mut self, sample: &Sample) -> Option<M> {
        let other;
        let encoding = if sample.encoding() == &self.expected.0 {
            self.expected.1.as_str()
        } else {
            other = sample.encoding().to_string();
            other.as_str()
        };
        let payload = sample.payload().to_bytes();
        match crate::decoded::decode_shared::<M>(encoding, &payload) {
            Ok(message) => {
                self.counters.received.fetch_add(1, Ordering::Relaxed);
                self.sequence(message.header().seq);
                if let Some(w) = &self.counters.watch
                    && let Some(event) = w.arrived(message.header().stamp_ns)
                {
                    crate::watch::say_back(&format!("{}.{}", self.node, self.counters.port), event);
                }
                Some(message)
            }
            Err(error) => {
                self.counters.reject(error.to_string());
                self.log.report(&self.node, &self.counters.port, &error);
                None
            }
        }
    }
}

/// An input port served by a callback on Zenoh's receive thread (see
/// [`crate::Node::input_callback`]); the subscription lasts as long as this handle.
pub struct CallbackInput {
    _subscriber: Subscriber<()>,
    counters: Arc<PortCounters>,
}

impl CallbackInput {
    pub(crate) fn new(subscriber: Subscriber<()>, counters: Arc<PortCounters>) -> Self {
        Self {
            _subscriber: subscriber,
            counters,
        }
    }

    /// The port's counters.
    pub fn counters(&self) -> &Arc<PortCounters> {
        &self.counters
    }
}

/// A typed input port: a Zenoh subscriber that decodes and checks every sample.
pub struct Input<M: Message> {
    subscriber: Subscriber<FifoChannelHandler<Sample>>,
    counters: Arc<PortCounters>,
    checker: Checker<M>,
}

impl<M: Message> Input<M> {
    pub(crate) fn new(
        node: &str,
        subscriber: Subscriber<FifoChannelHandler<Sample>>,
        counters: Arc<PortCounters>,
    ) -> Self {
        Self {
            subscriber,
            checker: Checker::new(node, counters.clone()),
            counters,
        }
    }

    /// The key this port listens on.
    pub fn key(&self) -> &str {
        &self.counters.key
    }

    /// The port's counters.
    pub fn counters(&self) -> &Arc<PortCounters> {
        &self.counters
    }

    /// Checks one raw sample: `Some` if it is a valid `M`, else counted, logged and `None`.
    fn accept(&mut self, sample: &Sample) -> Option<M> {
        self.checker.accept(sample)
    }

    /// The next valid sample; `None` when the session closed. Invalid samples are skipped.
    pub async fn recv(&mut self) -> Option<M> {
        loop {
            let sample = self.subscriber.recv_async().await.ok()?;
            if let Some(m) = self.accept(&sample) {
                return Some(m);
            }
        }
    }

    /// The next valid sample if one is already queued.
    pub fn try_recv(&mut self) -> Option<M> {
        while let Ok(Some(sample)) = self.subscriber.try_recv() {
            if let Some(m) = self.accept(&sample) {
                return Some(m);
            }
        }
        None
    }

    /// The newest valid queued sample, draining older ones (each still counted).
    pub fn latest(&mut self) -> Option<M> {
        let mut newest = None;
        while let Some(m) = self.try_recv() {
            newest = Some(m);
        }
        newest
    }

    /// Waits for the next valid sample, polling for up to `spin` before blocking (a blocked
    /// thread's wake-up costs ~200 µs on a small VM; see the README's latency figures).
    pub async fn recv_spin(&mut self, spin: Duration) -> Option<M> {
        let until = Instant::now() + spin;
        while Instant::now() < until {
            if let Some(m) = self.try_recv() {
                return Some(m);
            }
            std::hint::spin_loop();
        }
        self.recv().await
    }
}

/// A typed output port: a Zenoh publisher with the message's encoding and schema.
pub struct Output<M: Message> {
    publisher: Publisher<'static>,
    counters: Arc<PortCounters>,
    seq: u64,
    buffer: Vec<u8>,
    /// The text of [`Output::encoding`].
    encoding: String,
    _message: PhantomData<fn(M)>,
}

impl<M: Message> Output<M> {
    pub(crate) fn new(publisher: Publisher<'static>, counters: Arc<PortCounters>) -> Self {
        Self {
            publisher,
            counters,
            seq: 0,
            buffer: Vec::with_capacity(256),
            encoding: format!("{MEDIA_TYPE};{}", M::SCHEMA),
            _message: PhantomData,
        }
    }

    /// The encoding every sample of this port carries.
    pub fn encoding() -> Encoding {
        Encoding::from(format!("{MEDIA_TYPE};{}", M::SCHEMA))
    }

    /// The key this port publishes on.
    pub fn key(&self) -> &str {
        &self.counters.key
    }

    /// The port's counters.
    pub fn counters(&self) -> &Arc<PortCounters> {
        &self.counters
    }

    /// Stamps `message.header.seq` with this port's next sequence number and publishes it.
    pub async fn publish(&mut self, message: &mut M) -> anyhow::Result<()> {
        // Zenoh's put resolves at once (an express sample goes to the link, a co-located
        // subscriber gets it inline), so the async form is the same call.
        self.publish_now(message)
    }

    /// [`Output::publish`] without an executor: for a Zenoh callback, which must not await.
    /// The publisher is express, so the sample goes to the link at once.
    pub fn publish_now(&mut self, message: &mut M) -> anyhow::Result<()> {
        message.header_mut().seq = self.seq;
        encode_into(message, &mut self.buffer)?;
        // Co-located readers on this thread take the message itself instead of decoding it.
        crate::decoded::offer(&self.encoding, &self.buffer, message);
        let (publisher, buffer) = (&self.publisher, self.buffer.as_slice());
        crate::inline::publishing(|| publisher.put(buffer).wait())
            .map_err(|e| anyhow::anyhow!("publishing on {}: {e}", self.counters.key))?;
        self.seq += 1;
        self.counters.published.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }
}

/// An output port for payloads encoded elsewhere (`Node::output_raw`): the bytes go out as
/// they are, with the schema the dataflow declares, and are counted as published.
pub struct RawOutput {
    publisher: Publisher<'static>,
    counters: Arc<PortCounters>,
}

impl RawOutput {
    pub(crate) fn new(publisher: Publisher<'static>, counters: Arc<PortCounters>) -> Self {
        Self {
            publisher,
            counters,
        }
    }

    /// The key this port publishes on.
    pub fn key(&self) -> &str {
        &self.counters.key
    }

    /// Publishes `payload` as it is.
    pub fn publish(&self, payload: &[u8]) -> anyhow::Result<()> {
        let publisher = &self.publisher;
        crate::inline::publishing(|| publisher.put(payload.to_vec()).wait())
            .map_err(|e| anyhow::anyhow!("publishing on {}: {e}", self.counters.key))?;
        self.counters.published.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }
}
