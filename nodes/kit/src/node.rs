//! A running node: its environment, session, ports, stats and shutdown.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use beamflow_messages::{Header, MEDIA_TYPE, Message, NodeStats, encode};
use serde::de::DeserializeOwned;

use crate::clock::{Clock, WallClock};
use crate::ports::{CallbackInput, Checker, Input, Output, PortCounters, RawOutput};
use crate::{KindSpec, NodeEnv, Shutdown, open_session, parse_params};
use zenoh::handlers::FifoChannelHandler;
use zenoh::sample::Sample;

/// Capacity of each input's queue: at 1 kHz, a quarter second of samples.
const INPUT_QUEUE: usize = 256;
/// How long a node may take to finish after its shutdown was triggered.
pub(crate) const STOP_GRACE: Duration = Duration::from_secs(3);
/// Stats period.
pub(crate) const STATS_PERIOD: Duration = Duration::from_secs(1);

/// A node process's handle on the dataflow (cheap to clone).
#[derive(Clone)]
pub struct Node {
    pub(crate) spec: &'static KindSpec,
    pub(crate) env: Arc<NodeEnv>,
    pub(crate) session: zenoh::Session,
    pub(crate) shutdown: Shutdown,
    pub(crate) ports: Arc<Mutex<Vec<Arc<PortCounters>>>>,
    /// One liveliness token per wired input, alive as long as the node: "subscribed to it".
    pub(crate) tokens: Arc<Mutex<Vec<zenoh::liveliness::LivelinessToken>>>,
    /// The kit's clock for this node's timeouts, started when the node was.
    pub(crate) clock: WallClock,
}

impl Node {
    /// Opens the node's Zenoh session as `env` says.
    pub async fn connect(spec: &'static KindSpec, env: NodeEnv) -> anyhow::Result<Self> {
        let session = open_session(&env.zenoh).await?;
        Ok(Self {
            spec,
            env: Arc::new(env),
            session,
            shutdown: Shutdown::new(),
            ports: Arc::default(),
            tokens: Arc::default(),
            clock: WallClock::new(),
        })
    }

    /// Node id.
    pub fn id(&self) -> &str {
        &self.env.id
    }

    /// What the launcher handed this node.
    pub fn env(&self) -> &NodeEnv {
        &self.env
    }

    /// The Zenoh session.
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// The stop flag.
    pub fn shutdown(&self) -> &Shutdown {
        &self.shutdown
    }

    /// The clock this node's timeouts read (monotonic, from the node's start). A core gets
    /// its readings from the [`crate::Driver`], never from the wall itself.
    pub fn clock(&self) -> WallClock {
        self.clock
    }

    /// The node's parameters as its typed struct; an error names the node and the field.
    pub fn params<P: DeserializeOwned>(&self) -> anyhow::Result<P> {
        parse_params(&self.env.params).map_err(|e| {
            anyhow::anyhow!(
                "node `{}` ({}): parameter `{}`: {}",
                self.env.id,
                self.spec.kind,
                e.field_path(),
                e.message
            )
        })
    }

    fn check_port(
        &self,
        declared: Option<&crate::PortSpec>,
        port: &str,
        schema: &str,
    ) -> anyhow::Result<()> {
        match declared {
            Some(p) if p.schema == schema => Ok(()),
            Some(p) => bail!(
                "port `{port}` of kind `{}` is declared with schema `{}`, opened as `{schema}`",
                self.spec.kind,
                p.schema
            ),
            None => bail!("kind `{}` declares no port `{port}`", self.spec.kind),
        }
    }

    /// The liveliness key that says node `reader` has subscribed to `key` (`<ns>/<node>/<port>`):
    /// `<ns>/@beamflow/<reader>/reads/<node>/<port>`.
    fn reads_key(namespace: &str, reader: &str, key: &str) -> String {
        let source = key
            .strip_prefix(namespace)
            .and_then(|k| k.strip_prefix('/'))
            .unwrap_or(key);
        format!("{namespace}/@beamflow/{reader}/reads/{source}")
    }

    /// Declares that this node has subscribed to `key` (see [`Node::wait_for_readers`]).
    async fn declare_reading(&self, key: &str) {
        let token_key = Self::reads_key(&self.env.namespace, &self.env.id, key);
        match self.session.liveliness().declare_token(token_key).await {
            Ok(token) => {
                if let Ok(mut tokens) = self.tokens.lock() {
                    tokens.push(token);
                }
            }
            Err(e) => tracing::warn!("declaring that {key} is read: {e}"),
        }
    }

    /// Waits (at most `timeout`) until every built-in node the dataflow wires to output
    /// `port` has subscribed to it, as their liveliness tokens say. A clock calls it before its
    /// first tick, so no reader misses the start of a lockstep run and the run does not depend
    /// on the order in which the nodes came up. Returns the readers still missing.
    pub async fn wait_for_readers(&self, port: &str, timeout: Duration) -> Vec<String> {
        let Some(readers) = self.env.readers.get(port).filter(|r| !r.is_empty()) else {
            return Vec::new();
        };
        let key = match self.env.outputs.get(port) {
            Some(k) => k.clone(),
            None => format!("{}/{}/{port}", self.env.namespace, self.env.id),
        };
        let deadline = Instant::now() + timeout;
        loop {
            let mut missing: Vec<String> = readers.clone();
            if let Ok(replies) = self
                .session
                .liveliness()
                .get(format!("{}/@beamflow/*/reads/**", self.env.namespace))
                .await
            {
                while let Ok(reply) = replies.recv_async().await {
                    if let Ok(sample) = reply.result() {
                        let k = sample.key_expr().as_str();
                        missing.retain(|r| Self::reads_key(&self.env.namespace, r, &key) != k);
                    }
                }
            }
            if missing.is_empty() || Instant::now() >= deadline || self.shutdown.is_set() {
                return missing;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }

    /// [`Node::wait_for_readers`] for every output port, at most `timeout` in all; returns the
    /// readers still missing, as `reader (port)`. A node whose outputs answer a clock calls it
    /// before it subscribes to the clock: the clock waits for its subscription (its liveliness
    /// token), so the clock's own wait then covers this node's readers too, and none misses
    /// the first samples (a cycle, as plant and PID, must not: each would wait for the other).
    pub async fn wait_for_all_readers(&self, timeout: Duration) -> Vec<String> {
        let deadline = Instant::now() + timeout;
        let mut missing = Vec::new();
        let ports: Vec<String> = self.env.readers.keys().cloned().collect();
        for port in ports {
            let left = deadline.saturating_duration_since(Instant::now());
            for r in self.wait_for_readers(&port, left).await {
                missing.push(format!("{r} ({port})"));
            }
        }
        missing
    }

    fn register(&self, counters: &Arc<PortCounters>) {
        if let Ok(mut ports) = self.ports.lock() {
            ports.push(counters.clone());
        }
    }

    /// Opens input `port`, or `None` when the dataflow leaves it unwired.
    pub async fn input_opt<M: Message>(&self, port: &str) -> anyhow::Result<Option<Input<M>>> {
        self.check_port(self.spec.input(port), port, M::SCHEMA)?;
        let Some(key) = self.env.inputs.get(port) else {
            return Ok(None);
        };
        let subscriber = self
            .session
            .declare_subscriber(key.clone())
            .with(zenoh::handlers::FifoChannel::new(INPUT_QUEUE))
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?;
        let counters = self.input_counters(port, key, M::SCHEMA);
        self.register(&counters);
        self.declare_reading(key).await;
        Ok(Some(Input::new(&self.env.id, subscriber, counters)))
    }

    /// Opens input `port` with `on_sample` called for each valid sample on Zenoh's receive
    /// thread, or `None` when the port is unwired. Invalid samples are counted and logged as
    /// for [`Node::input`].
    ///
    /// For the critical path of a closed loop: the work runs where the sample lands, so the hop
    /// costs one thread wake-up instead of two (the receive thread, then the node's task). Keep
    /// `on_sample` short and non-blocking, and publish from it with [`Output::publish_now`].
    pub async fn input_callback<M, F>(
        &self,
        port: &str,
        on_sample: F,
    ) -> anyhow::Result<Option<CallbackInput>>
    where
        M: Message + 'static,
        F: FnMut(M) + Send + 'static,
    {
        self.check_port(self.spec.input(port), port, M::SCHEMA)?;
        let Some(key) = self.env.inputs.get(port) else {
            return Ok(None);
        };
        let counters = self.input_counters(port, key, M::SCHEMA);
        self.register(&counters);
        let handler = Arc::new(Mutex::new((
            Checker::<M>::new(&self.env.id, counters.clone()),
            on_sample,
        )));
        let (lane, sink) = (self.env.lane_cpu, self.env.readers.is_empty());
        let subscriber = self
            .session
            .declare_subscriber(key.clone())
            // A delivery (crate::inline): in a shared process, one that arrives while another
            // runs on this thread waits its turn instead of running inside it.
            .callback(move |sample| {
                let handler = handler.clone();
                crate::inline::deliver_on(lane, sink, move || {
                    let Ok(mut guard) = handler.lock() else {
                        return;
                    };
                    let (checker, on_sample) = &mut *guard;
                    if let Some(message) = checker.accept(&sample) {
                        on_sample(message);
                    }
                });
            })
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?;
        self.declare_reading(key).await;
        Ok(Some(CallbackInput::new(subscriber, counters)))
    }

    /// [`Node::input_callback`] for a wired port whose samples update `shared`: `on_sample`
    /// runs with `shared` locked. A poisoned lock (a panic in an earlier call) drops the sample.
    pub async fn input_into<M, T, F>(
        &self,
        port: &str,
        shared: &Arc<Mutex<T>>,
        on_sample: F,
    ) -> anyhow::Result<CallbackInput>
    where
        M: Message + 'static,
        T: Send + 'static,
        F: Fn(&mut T, M) + Send + 'static,
    {
        self.input_into_opt(port, shared, on_sample)
            .await?
            .with_context(|| format!("node `{}`: input `{port}` is not wired", self.env.id))
    }

    /// [`Node::input_into`] for a port that may be unwired (`None`).
    pub async fn input_into_opt<M, T, F>(
        &self,
        port: &str,
        shared: &Arc<Mutex<T>>,
        on_sample: F,
    ) -> anyhow::Result<Option<CallbackInput>>
    where
        M: Message + 'static,
        T: Send + 'static,
        F: Fn(&mut T, M) + Send + 'static,
    {
        let shared = shared.clone();
        self.input_callback::<M, _>(port, move |m| {
            if let Ok(mut t) = shared.lock() {
                on_sample(&mut t, m);
            }
        })
        .await
    }

    /// Opens input `port`, which must be wired.
    pub async fn input<M: Message>(&self, port: &str) -> anyhow::Result<Input<M>> {
        self.input_opt(port)
            .await?
            .with_context(|| format!("node `{}`: input `{port}` is not wired", self.env.id))
    }

    /// Opens output `port`.
    pub async fn output<M: Message>(&self, port: &str) -> anyhow::Result<Output<M>> {
        self.check_port(self.spec.output(port), port, M::SCHEMA)?;
        let key = match self.env.outputs.get(port) {
            Some(key) => key.clone(),
            None => format!("{}/{}/{port}", self.env.namespace, self.env.id),
        };
        let publisher = self.publisher(&key, Output::<M>::encoding()).await?;
        let counters = Arc::new(PortCounters::new(port, &key, "output", M::SCHEMA));
        self.register(&counters);
        Ok(Output::new(publisher, counters))
    }

    /// Opens output `port` of a kind whose ports the dataflow declares
    /// ([`crate::KindSpec::open_ports`]: the MCAP player), for payloads encoded elsewhere;
    /// `schema` is the one the dataflow gives the port.
    pub async fn output_raw(&self, port: &str, schema: &str) -> anyhow::Result<RawOutput> {
        let Some(key) = self.env.outputs.get(port).cloned() else {
            bail!("node `{}`: output `{port}` is not declared", self.env.id);
        };
        let encoding = zenoh::bytes::Encoding::from(format!("{MEDIA_TYPE};{schema}"));
        let publisher = self.publisher(&key, encoding).await?;
        // A handful per process, for the life of the node.
        let schema: &'static str = Box::leak(schema.to_owned().into_boxed_str());
        let counters = Arc::new(PortCounters::new(port, &key, "output", schema));
        self.register(&counters);
        Ok(RawOutput::new(publisher, counters))
    }

    /// A publisher on `key` as every output has one: express, and in lockstep blocking on a
    /// full queue rather than dropping (`env.reliable`).
    async fn publisher(
        &self,
        key: &str,
        encoding: zenoh::bytes::Encoding,
    ) -> anyhow::Result<zenoh::pubsub::Publisher<'static>> {
        self.session
            .declare_publisher(key.to_owned())
            .encoding(encoding)
            .express(true)
            .congestion_control(if self.env.reliable {
                zenoh::qos::CongestionControl::Block
            } else {
                zenoh::qos::CongestionControl::Drop
            })
            .await
            .map_err(|e| anyhow::anyhow!("declaring a publisher on {key}: {e}"))
    }

    /// Subscribes to input `port` as raw samples (open ports, as [`Node::output_raw`]),
    /// saying that this node reads it; `None` when unwired.
    pub async fn input_raw(
        &self,
        port: &str,
    ) -> anyhow::Result<Option<zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>>> {
        let Some(key) = self.env.inputs.get(port).cloned() else {
            return Ok(None);
        };
        let subscriber = self
            .session
            .declare_subscriber(key.clone())
            .with(zenoh::handlers::FifoChannel::new(INPUT_QUEUE))
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?;
        self.declare_reading(&key).await;
        Ok(Some(subscriber))
    }

    /// Writes `value` as pretty JSON to `path` (relative to the dataflow folder), creating its
    /// folder; returns the path written.
    pub fn write_summary<T: serde::Serialize>(
        &self,
        path: &str,
        value: &T,
    ) -> anyhow::Result<std::path::PathBuf> {
        let path = self.env.resolve_path(path);
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        std::fs::write(&path, serde_json::to_string_pretty(value)?)
            .with_context(|| format!("writing {}", path.display()))?;
        Ok(path)
    }

    /// The publisher of this node's clock on `<ns>/@beamflow/<id>/clock` (for clock kinds):
    /// the launcher reads simulated time from it for `--for`.
    pub fn clock_out(&self) -> ClockOut {
        ClockOut {
            session: self.session.clone(),
            key: format!("{}/@beamflow/{}/clock", self.env.namespace, self.env.id),
            encoding: format!("{MEDIA_TYPE};{}", beamflow_messages::JointState::SCHEMA),
        }
    }

    /// Tells the launcher this node is subscribed and ready (`<ns>/@beamflow/<id>/ready`):
    /// recorders say so, and the launcher starts the other nodes after them.
    pub async fn announce_ready(&self) {
        let key = format!("{}/@beamflow/{}/ready", self.env.namespace, self.env.id);
        if let Err(e) = self.session.put(key, "ready").encoding("text/plain").await {
            tracing::warn!("announcing ready: {e}");
        }
    }

    /// [`Node::announce_done`] from where no `.await` is possible (a core's route): the first
    /// reason sent is printed as `<kind>: <reason>` and, if `announce`, announced.
    pub fn done_sender(&self, announce: bool) -> tokio::sync::mpsc::UnboundedSender<String> {
        let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<String>();
        let node = self.clone();
        tokio::spawn(async move {
            if let Some(why) = rx.recv().await {
                println!("{}: {why}", node.spec.kind);
                if announce {
                    node.announce_done(&why).await;
                }
            }
        });
        tx
    }

    /// Tells the launcher this node's work is done (`<ns>/@beamflow/<id>/done`, the reason as
    /// text): the launcher releases the clocks this node reads from, and ends the run once
    /// every clock is released or has reached the run's duration.
    pub async fn announce_done(&self, reason: &str) {
        let key = format!("{}/@beamflow/{}/done", self.env.namespace, self.env.id);
        if let Err(e) = self
            .session
            .put(key, reason.to_owned())
            .encoding("text/plain")
            .await
        {
            tracing::warn!("announcing done: {e}");
        }
    }

    /// The node's current counters.
    pub fn stats(&self) -> NodeStats {
        let ports = match self.ports.lock() {
            Ok(ports) => ports.iter().map(|p| p.snapshot()).collect(),
            Err(_) => Vec::new(),
        };
        NodeStats {
            header: Header::new(self.clock.now().as_nanos() as u64, ""),
            node: self.env.id.clone(),
            kind: self.spec.kind.to_owned(),
            ports,
        }
    }

    /// Publishes the node's counters. The `last`, as it exits, wait for room rather than drop:
    /// a recorder ends once it holds what they count, and the node's last outputs (a 160 kB
    /// map) fill the link just before them.
    pub(crate) async fn publish_stats(&self, seq: u64, last: bool) {
        let mut stats = self.stats();
        stats.header.seq = seq;
        let Ok(bytes) = encode(&stats) else { return };
        let encoding = format!("{MEDIA_TYPE};{}", NodeStats::SCHEMA);
        if let Err(e) = self
            .session
            .put(self.env.stats_key.clone(), bytes)
            .encoding(encoding)
            .congestion_control(match last {
                true => zenoh::qos::CongestionControl::Block,
                false => zenoh::qos::CongestionControl::Drop,
            })
            .await
        {
            tracing::debug!("publishing stats: {e}");
        }
    }
}

/// Publishes a plant's simulated time (a `JointState` with only its header) for the launcher.
#[derive(Clone)]
pub struct ClockOut {
    session: zenoh::Session,
    key: String,
    encoding: String,
}

impl ClockOut {
    /// Publishes `stamp_ns` (call it at ~10 Hz of simulated time, not every tick).
    pub fn publish(&self, stamp_ns: u64) {
        use zenoh::Wait;
        let mut state = beamflow_messages::JointState {
            header: Header::new(stamp_ns, "world"),
            ..Default::default()
        };
        state.header.seq = stamp_ns;
        if let Ok(bytes) = encode(&state) {
            let _ = self
                .session
                .put(&self.key, bytes)
                .encoding(self.encoding.as_str())
                .wait();
        }
    }
}
