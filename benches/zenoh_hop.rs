//! One Zenoh hop between two processes on loopback, with a 7-joint `JointState` payload.
//!
//! `cargo bench --bench zenoh_hop`
//!
//! The bench process hosts a router on a free loopback port (as `beamflow run` does) and
//! publishes; it re-executes itself as the subscriber process. Two measures, for a subscriber
//! that blocks in `recv()` (what a node does) and one that polls `try_recv()` in a spin loop:
//! - one-way latency at 1 kHz, 5000 samples, from `CLOCK_MONOTONIC` stamps (one clock for both
//!   processes): p50 / p99 / max, printed as a table;
//! - round trip (publish, the subscriber echoes, receive), measured by criterion;
//! - the floor of a lockstep loop over Zenoh: two processes that answer each other inside
//!   their subscribers' callbacks (as the lockstep nodes do, `Node::input_callback`), back to
//!   back for 20 000 round trips, both on CPU 0, then one on each CPU, then unpinned. No node
//!   code runs: a lockstep tick (state out, effort back) contains at least one such round trip,
//!   so 1 ms over its p50 bounds the real-time factor any process-per-node loop can reach here.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use beamflow_messages::{Header, JointState, MEDIA_TYPE, Message, decode, encode};
use criterion::Criterion;
use zenoh::Wait;

const ROLE: &str = "BEAMFLOW_HOP_ROLE";
const ENDPOINT: &str = "BEAMFLOW_HOP_ENDPOINT";
const DONE: u64 = u64::MAX;
/// The CPU a floor process pins itself to (`sched_setaffinity`), if any.
const CPU: &str = "BEAMFLOW_HOP_CPU";
/// Round trips of the lockstep floor.
const FLOOR_ROUND_TRIPS: usize = 20_000;

fn mono_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec we own.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn state(seq: u64) -> JointState {
    JointState {
        header: Header {
            seq,
            stamp_ns: mono_ns(),
            frame: "world".into(),
        },
        position: vec![0.1, -0.5, 0.9, -1.3, 0.7, -0.2, 2.1],
        velocity: vec![0.0; 7],
        effort: vec![1.5, 60.2, -3.3, 22.1, 0.4, 1.1, 0.05],
        safety: None,
    }
}

fn encoding() -> String {
    format!("{MEDIA_TYPE};{}", JointState::SCHEMA)
}

fn peer_config(endpoint: &str) -> zenoh::Config {
    let mut c = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"peer\"".to_owned()),
        ("connect/endpoints", format!("[\"{endpoint}\"]")),
        ("scouting/multicast/enabled", "false".to_owned()),
    ] {
        c.insert_json5(k, &v).expect("config");
    }
    c
}

/// The subscriber process: echoes every sample and, at the end, prints one-way latencies.
fn subscriber(spin: bool) {
    let endpoint = std::env::var(ENDPOINT).expect("endpoint");
    let session = zenoh::open(peer_config(&endpoint)).wait().expect("open");
    let sub = session.declare_subscriber("hop/ping").wait().expect("sub");
    let pong = express_publisher(&session, "hop/pong");
    println!("ready");
    let mut one_way = Vec::with_capacity(10_000);
    loop {
        let sample = if spin {
            loop {
                if let Ok(Some(s)) = sub.try_recv() {
                    break s;
                }
                std::hint::spin_loop();
            }
        } else {
            sub.recv().expect("recv")
        };
        let now = mono_ns();
        let bytes = sample.payload().to_bytes();
        let msg: JointState = decode(&encoding(), &bytes).expect("decode");
        if msg.header.seq == DONE {
            break;
        }
        if msg.header.seq & (1 << 62) == 0 {
            one_way.push(now.saturating_sub(msg.header.stamp_ns));
        }
        pong.put(bytes.to_vec()).wait().expect("put");
    }
    one_way.sort_unstable();
    let q = |p: f64| {
        let i = (one_way.len().saturating_sub(1) as f64 * p) as usize;
        one_way.get(i).copied().unwrap_or(0)
    };
    println!(
        "one_way {} {} {} {}",
        one_way.len(),
        q(0.5),
        q(0.99),
        one_way.last().copied().unwrap_or(0)
    );
}

struct Hop {
    child: std::process::Child,
    lines: std::io::Lines<BufReader<std::process::ChildStdout>>,
    ping: zenoh::pubsub::Publisher<'static>,
    pong: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    _session: zenoh::Session,
}

/// An express publisher of JointState samples on `key`.
fn express_publisher(
    session: &zenoh::Session,
    key: &'static str,
) -> zenoh::pubsub::Publisher<'static> {
    session
        .declare_publisher(key)
        .encoding(encoding())
        .express(true)
        .wait()
        .expect("pub")
}

/// A router session on a free loopback port (as `beamflow run` opens its scope), and its endpoint.
fn router() -> (zenoh::Session, String) {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("port")
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"router\"").expect("mode");
    c.insert_json5("listen/endpoints", &format!("[\"{endpoint}\"]"))
        .expect("listen");
    c.insert_json5("scouting/multicast/enabled", "false")
        .expect("scouting");
    let session = zenoh::open(c).wait().expect("open router");
    (session, endpoint)
}

fn start(spin: bool) -> Hop {
    let (session, endpoint) = router();
    let ping = express_publisher(&session, "hop/ping");
    let pong = session.declare_subscriber("hop/pong").wait().expect("sub");
    let mut child = Command::new(std::env::current_exe().expect("exe"))
        .env(ROLE, if spin { "spin" } else { "block" })
        .env(ENDPOINT, &endpoint)
        .stdout(Stdio::piped())
        .spawn()
        .expect("spawn subscriber");
    let mut lines = BufReader::new(child.stdout.take().expect("stdout")).lines();
    assert_eq!(lines.next().and_then(Result::ok).as_deref(), Some("ready"));
    // Wait until the route is up: echoes come back.
    let warm = Instant::now();
    loop {
        ping.put(encode(&state(1 << 62)).expect("e"))
            .wait()
            .expect("put");
        if pong
            .recv_timeout(Duration::from_millis(20))
            .ok()
            .flatten()
            .is_some()
        {
            break;
        }
        assert!(
            warm.elapsed() < Duration::from_secs(20),
            "no echo from the subscriber"
        );
    }
    while pong.try_recv().ok().flatten().is_some() {}
    Hop {
        child,
        lines,
        ping,
        pong,
        _session: session,
    }
}

fn one_way_at_1khz(spin: bool) -> String {
    let mut hop = start(spin);
    let n = 5000;
    let t0 = Instant::now();
    for k in 0..n {
        let due = t0 + Duration::from_micros(1000 * k);
        while Instant::now() < due {
            std::thread::sleep(Duration::from_micros(50));
        }
        hop.ping
            .put(encode(&state(k)).expect("e"))
            .wait()
            .expect("put");
        while hop.pong.try_recv().ok().flatten().is_some() {}
    }
    hop.ping
        .put(encode(&state(DONE)).expect("e"))
        .wait()
        .expect("put");
    let line = hop
        .lines
        .find_map(|l| l.ok().filter(|l| l.starts_with("one_way")))
        .expect("result line");
    let _ = hop.child.wait();
    let f: Vec<u64> = line
        .split(' ')
        .skip(1)
        .map(|v| v.parse().expect("n"))
        .collect();
    format!(
        "| {:<28} | {:>5} | {:>8.1} | {:>8.1} | {:>8.1} |",
        if spin {
            "spinning try_recv()"
        } else {
            "blocking recv()"
        },
        f[0],
        f[1] as f64 / 1e3,
        f[2] as f64 / 1e3,
        f[3] as f64 / 1e3
    )
}

/// Pins this process (the calling thread, and every thread it starts later) to `BEAMFLOW_HOP_CPU`.
fn pin_from_env() {
    let Some(cpu) = std::env::var(CPU)
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
    else {
        return;
    };
    // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET writes within it, and
    // sched_setaffinity reads it for the calling thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
    }
}

/// The echo of the lockstep floor: answers each ping inside the subscriber's callback.
fn echo() {
    pin_from_env();
    let endpoint = std::env::var(ENDPOINT).expect("endpoint");
    let session = zenoh::open(peer_config(&endpoint)).wait().expect("open");
    let pong = express_publisher(&session, "hop/pong");
    let (done_tx, done_rx) = std::sync::mpsc::channel();
    let _sub = session
        .declare_subscriber("hop/ping")
        .callback(move |s| {
            let bytes = s.payload().to_bytes();
            let msg: JointState = decode(&encoding(), &bytes).expect("decode");
            if msg.header.seq == DONE {
                let _ = done_tx.send(());
                return;
            }
            pong.put(bytes.to_vec()).wait().expect("put");
        })
        .wait()
        .expect("sub");
    println!("ready");
    let _ = done_rx.recv();
}

/// The lockstep floor's driver: a router, the echo process, and 20 000 round trips each started
/// inside the callback that received the last answer. Prints `floor n p50_ns p99_ns`.
fn floor_driver() {
    pin_from_env();
    let (session, endpoint) = router();
    let ping = std::sync::Arc::new(express_publisher(&session, "hop/ping"));
    let echo_cpu = std::env::var("BEAMFLOW_HOP_ECHO_CPU").ok();
    let mut cmd = Command::new(std::env::current_exe().expect("exe"));
    cmd.env(ROLE, "echo")
        .env(ENDPOINT, &endpoint)
        .env_remove(CPU)
        .stdout(Stdio::piped());
    if let Some(cpu) = &echo_cpu {
        cmd.env(CPU, cpu);
    }
    let mut child = cmd.spawn().expect("spawn echo");
    let mut lines = BufReader::new(child.stdout.take().expect("stdout")).lines();
    assert_eq!(lines.next().and_then(Result::ok).as_deref(), Some("ready"));
    let (tx, rx) = std::sync::mpsc::channel::<Vec<u64>>();
    let state_of = std::sync::Mutex::new((Vec::with_capacity(FLOOR_ROUND_TRIPS), 0u64, false));
    let p = ping.clone();
    let started = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let started_in = started.clone();
    let _sub = session
        .declare_subscriber("hop/pong")
        .callback(move |s| {
            let now = mono_ns();
            let bytes = s.payload().to_bytes();
            let msg: JointState = decode(&encoding(), &bytes).expect("decode");
            let mut g = state_of.lock().expect("lock");
            let (rtts, sent_at, finished) = &mut *g;
            if *finished {
                return;
            }
            // Warm-up echoes (bit 62) start the measured run once the route is up.
            if msg.header.seq & (1 << 62) == 0 {
                rtts.push(now - *sent_at);
                if rtts.len() == FLOOR_ROUND_TRIPS {
                    *finished = true;
                    let _ = tx.send(std::mem::take(rtts));
                    return;
                }
            } else if *sent_at != 0 {
                return; // a late warm-up echo: the run has started
            }
            started_in.store(true, std::sync::atomic::Ordering::Relaxed);
            *sent_at = mono_ns();
            p.put(encode(&state(rtts.len() as u64)).expect("e"))
                .wait()
                .expect("put");
        })
        .wait()
        .expect("sub");
    let warm = Instant::now();
    let mut rtts = loop {
        if !started.load(std::sync::atomic::Ordering::Relaxed) {
            ping.put(encode(&state(1 << 62)).expect("e"))
                .wait()
                .expect("put");
        }
        if let Ok(r) = rx.recv_timeout(Duration::from_millis(20)) {
            break r;
        }
        assert!(warm.elapsed() < Duration::from_secs(60), "no echo");
    };
    ping.put(encode(&state(DONE)).expect("e"))
        .wait()
        .expect("put");
    let _ = child.wait();
    rtts.sort_unstable();
    println!(
        "floor {} {} {}",
        rtts.len(),
        percentile_ns(&rtts, 0.5),
        percentile_ns(&rtts, 0.99)
    );
}

fn percentile_ns(sorted: &[u64], p: f64) -> u64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// One configuration of the lockstep floor, run as its own pair of processes.
fn lockstep_floor(label: &str, cpus: Option<(usize, usize)>) -> String {
    let mut cmd = Command::new(std::env::current_exe().expect("exe"));
    cmd.env(ROLE, "floor");
    if let Some((a, b)) = cpus {
        cmd.env(CPU, a.to_string())
            .env("BEAMFLOW_HOP_ECHO_CPU", b.to_string());
    }
    let out = cmd.output().expect("floor driver");
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .find(|l| l.starts_with("floor "))
        .unwrap_or_else(|| panic!("no floor line: {text}"));
    let f: Vec<u64> = line
        .split(' ')
        .skip(1)
        .map(|v| v.parse().expect("n"))
        .collect();
    let p50_us = f[1] as f64 / 1e3;
    format!(
        "| {label:<28} | {:>6} | {p50_us:>8.1} | {:>8.1} | {:>8.1}× |",
        f[0],
        f[2] as f64 / 1e3,
        1000.0 / p50_us
    )
}

fn main() {
    match std::env::var(ROLE).as_deref() {
        Ok("block") => return subscriber(false),
        Ok("spin") => return subscriber(true),
        Ok("echo") => return echo(),
        Ok("floor") => return floor_driver(),
        _ => {}
    }
    println!(
        "The floor of a lockstep loop over Zenoh: two processes answering in their callbacks, back to back:"
    );
    println!("| processes                    |      n | p50 (µs) | p99 (µs) | 1 ms / p50 |");
    println!("|------------------------------|--------|----------|----------|------------|");
    for (label, cpus) in [
        ("both on CPU 0", Some((0, 0))),
        ("one on each CPU", Some((0, 1))),
        ("unpinned", None),
    ] {
        println!("{}", lockstep_floor(label, cpus));
    }
    println!();
    println!("One Zenoh hop, 7-joint JointState, 1 kHz, two processes on loopback:");
    println!("| subscriber                   |     n | p50 (µs) | p99 (µs) | max (µs) |");
    println!("|------------------------------|-------|----------|----------|----------|");
    for spin in [false, true] {
        println!("{}", one_way_at_1khz(spin));
    }

    let mut c = Criterion::default().configure_from_args();
    for spin in [false, true] {
        let mut hop = start(spin);
        let name = if spin {
            "zenoh round trip, JointState, spinning subscriber"
        } else {
            "zenoh round trip, JointState, blocking subscriber"
        };
        let mut seq = 1u64 << 62;
        c.bench_function(name, |b| {
            b.iter_custom(|iters| {
                let t = Instant::now();
                for _ in 0..iters {
                    seq += 1;
                    hop.ping
                        .put(encode(&state(seq)).expect("e"))
                        .wait()
                        .expect("put");
                    hop.pong.recv().expect("pong");
                }
                t.elapsed()
            })
        });
        hop.ping
            .put(encode(&state(DONE)).expect("e"))
            .wait()
            .expect("put");
        let _ = hop.child.wait();
    }
    c.final_summary();
}
