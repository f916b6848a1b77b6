//! `beamflow run`: starts every node of a dataflow as its own process and supervises it.
//!
//! The launcher hosts the run's isolated Zenoh scope (a router on a free loopback port, no
//! multicast), so parallel runs never see each other. Each child gets its id, ports, parameters
//! and the scope in its environment, runs in its own process group, and is sent SIGTERM if the
//! launcher dies (`PR_SET_PDEATHSIG`); kit-based nodes also watch their parent.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use beamflow_kit::{Shutdown, ZenohScope, open_session};
use beamflow_messages::{JointState, NodeStats, decode};
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::process::{Child, Command};
use tokio::task::JoinSet;

use crate::dataflow::{Dataflow, NodePlan, Restart, Start, base_dir, resolve_program};
use crate::terminal::{Keyboard, NoKeyboard, take_foreground_in_child};

/// What a node's standard input is.
#[derive(Clone)]
enum Stdin {
    /// `/dev/null`: every node but the one that drives by hand.
    Null,
    /// The launcher's own standard input, a pipe or a file (no terminal to hand over).
    Inherit,
    /// The launcher's terminal, with its foreground process group while the node runs.
    Keyboard(Arc<Keyboard>),
}

/// How long a node has to stop after SIGTERM before it is killed.
const STOP_GRACE: Duration = Duration::from_secs(5);
/// First restart delay; doubles on each restart, up to [`MAX_RESTART_DELAY`].
const FIRST_RESTART_DELAY: Duration = Duration::from_millis(200);
const MAX_RESTART_DELAY: Duration = Duration::from_secs(5);

/// Options of `beamflow run`.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Stop after this long (overrides the file's `duration`).
    pub duration: Option<Duration>,
    /// Wall-clock bound: stop and fail after this long, whatever happens.
    pub timeout: Option<Duration>,
    /// Join this Zenoh network instead of an isolated scope.
    pub zenoh_config: Option<PathBuf>,
}

/// How a node's supervision ended.
#[derive(Debug, Clone)]
enum Outcome {
    /// It exited by itself with success.
    Finished { restarts: u32 },
    /// The launcher stopped it.
    Stopped { restarts: u32, how: String },
    /// It failed and was not (or no more) restarted.
    Failed { restarts: u32, status: String },
}

impl Outcome {
    fn restarts(&self) -> u32 {
        match self {
            Outcome::Finished { restarts }
            | Outcome::Stopped { restarts, .. }
            | Outcome::Failed { restarts, .. } => *restarts,
        }
    }

    fn describe(&self) -> String {
        match self {
            Outcome::Finished { .. } => "exited 0".to_owned(),
            Outcome::Stopped { how, .. } => how.clone(),
            Outcome::Failed { status, .. } => format!("FAILED ({status})"),
        }
    }
}

/// Picks a free TCP port on loopback.
fn free_port() -> anyhow::Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("binding a loopback port")?;
    Ok(l.local_addr()?.port())
}

/// Opens the run's Zenoh session: an isolated router on loopback, or the user's network.
async fn open_scope(zenoh_config: Option<PathBuf>) -> anyhow::Result<(ZenohScope, zenoh::Session)> {
    if let Some(path) = zenoh_config {
        let scope = ZenohScope::ConfigFile(path.to_string_lossy().into_owned());
        let session = open_session(&scope).await?;
        return Ok((scope, session));
    }
    let mut last_error = None;
    for _ in 0..5 {
        let port = free_port()?;
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let mut config = zenoh::Config::default();
        let set = |c: &mut zenoh::Config, k: &str, v: &str| {
            c.insert_json5(k, v)
                .map_err(|e| anyhow::anyhow!("zenoh config {k}: {e}"))
        };
        set(&mut config, "mode", "\"router\"")?;
        set(
            &mut config,
            "listen/endpoints",
            &format!("[\"{endpoint}\"]"),
        )?;
        set(&mut config, "scouting/multicast/enabled", "false")?;
        beamflow_kit::tx_queue(&mut config)
            .map_err(|e| anyhow::anyhow!("zenoh config transport/link/tx/queue: {e}"))?;
        match zenoh::open(config).await {
            Ok(session) => return Ok((ZenohScope::Connect(vec![endpoint]), session)),
            Err(e) => last_error = Some(e.to_string()),
        }
    }
    anyhow::bail!(
        "could not open an isolated Zenoh scope on loopback: {}",
        last_error.unwrap_or_default()
    )
}

fn command_for(plan: &NodePlan, exe: &Path, base: &Path, stdin: &Stdin) -> anyhow::Result<Command> {
    let mut cmd = match &plan.start {
        Start::Builtin(spec) => {
            let mut c = Command::new(exe);
            c.arg("node").arg(spec.kind);
            c
        }
        Start::Command(argv) => {
            let program = argv.first().context("empty command")?;
            let path = resolve_program(program, base)
                .with_context(|| format!("executable `{program}` not found"))?;
            let mut c = Command::new(path);
            let dir = base.to_string_lossy();
            c.args(argv[1..].iter().map(|a| a.replace("{dataflow_dir}", &dir)));
            c
        }
        Start::External => anyhow::bail!("external nodes are not started"),
    };
    let mut env = plan.env.clone();
    env.launcher_pid = Some(std::process::id());
    env.dataflow_dir = Some(
        std::fs::canonicalize(base)
            .unwrap_or_else(|_| base.to_path_buf())
            .to_string_lossy()
            .into_owned(),
    );
    cmd.envs(env.to_vars())
        .envs(&plan.extra_env)
        .stdin(match stdin {
            Stdin::Null => Stdio::null(),
            Stdin::Inherit | Stdin::Keyboard(_) => Stdio::inherit(),
        })
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .kill_on_drop(true)
        .process_group(0);
    let launcher = std::process::id();
    let cpus = plan.cpu_affinity.as_deref().map(cpu_set);
    let foreground = matches!(stdin, Stdin::Keyboard(_));
    // SAFETY: only async-signal-safe calls (prctl, getppid, sched_setaffinity, tcsetpgrp and
    // the signal mask, _exit) between fork and exec; the CPU set was built before the fork. The
    // child is already in its own process group (std sets it before the pre_exec hooks).
    unsafe {
        cmd.pre_exec(move || {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            // The launcher may have died between fork and prctl.
            if libc::getppid() as u32 != launcher {
                libc::_exit(1);
            }
            if let Some(set) = &cpus
                && libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), set) != 0
            {
                return Err(std::io::Error::last_os_error());
            }
            if foreground {
                take_foreground_in_child()?;
            }
            Ok(())
        });
    }
    Ok(cmd)
}

/// A CPU set of `cpus` (indices past the set's size are left out; see [`missing_cpus`]).
fn cpu_set(cpus: &[usize]) -> libc::cpu_set_t {
    // SAFETY: cpu_set_t is a plain bit array; all zeros is the empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    for &c in cpus {
        if c < 8 * std::mem::size_of::<libc::cpu_set_t>() {
            // SAFETY: `c` is within the set's bits.
            unsafe { libc::CPU_SET(c, &mut set) };
        }
    }
    set
}

/// The CPUs of `cpus` this process may not run on (so neither may its children).
fn missing_cpus(cpus: &[usize]) -> Vec<usize> {
    // SAFETY: sched_getaffinity fills the zeroed set it is given.
    let mut own: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    let ok = unsafe {
        libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut own) == 0
    };
    let bits = 8 * std::mem::size_of::<libc::cpu_set_t>();
    cpus.iter()
        .copied()
        // SAFETY: CPU_ISSET reads a bit within the set.
        .filter(|&c| !ok || c >= bits || !unsafe { libc::CPU_ISSET(c, &own) })
        .collect()
}

fn forward_lines<R>(reader: R, prefix: String, to_stderr: bool)
where
    R: tokio::io::AsyncRead + Unpin + Send + 'static,
{
    tokio::spawn(async move {
        let mut lines = BufReader::new(reader).lines();
        while let Ok(Some(line)) = lines.next_line().await {
            if to_stderr {
                let _ = writeln!(std::io::stderr().lock(), "{prefix} {line}");
            } else {
                let _ = writeln!(std::io::stdout().lock(), "{prefix} {line}");
            }
        }
    });
}

fn signal_group(child: &Child, signal: libc::c_int) {
    if let Some(pid) = child.id() {
        // SAFETY: kill has no memory-safety preconditions; the group id is the child's pid.
        unsafe {
            libc::kill(-(pid as libc::pid_t), signal);
        }
    }
}

async fn terminate(child: &mut Child) -> String {
    signal_group(child, libc::SIGTERM);
    match tokio::time::timeout(STOP_GRACE, child.wait()).await {
        Ok(Ok(status)) if status.success() => "stopped".to_owned(),
        Ok(Ok(status)) => format!("stopped ({status})"),
        _ => {
            signal_group(child, libc::SIGKILL);
            let _ = child.wait().await;
            format!("killed after {STOP_GRACE:?}")
        }
    }
}

async fn supervise(
    plan: NodePlan,
    exe: PathBuf,
    base: PathBuf,
    stop: Shutdown,
    width: usize,
    stdin: Stdin,
) -> Outcome {
    let prefix = format!("[{:<width$}]", plan.id);
    let mut restarts = 0;
    let mut delay = FIRST_RESTART_DELAY;
    loop {
        let spawned = command_for(&plan, &exe, &base, &stdin).and_then(|mut c| {
            c.spawn()
                .with_context(|| format!("starting node `{}`", plan.id))
        });
        let mut child = match spawned {
            Ok(c) => c,
            Err(e) => {
                return Outcome::Failed {
                    restarts,
                    status: format!("{e:#}"),
                };
            }
        };
        println!(
            "beamflow: started node `{}` ({}), pid {}",
            plan.id,
            plan.env.kind,
            child.id().unwrap_or(0)
        );
        if let (Stdin::Keyboard(k), Some(pid)) = (&stdin, child.id()) {
            k.lent(pid as libc::pid_t);
        }
        if let Some(out) = child.stdout.take() {
            forward_lines(out, prefix.clone(), false);
        }
        if let Some(err) = child.stderr.take() {
            forward_lines(err, prefix.clone(), true);
        }
        let status = tokio::select! {
            s = child.wait() => s,
            _ = stop.wait() => {
                let how = terminate(&mut child).await;
                if let Stdin::Keyboard(k) = &stdin {
                    k.take_back();
                }
                return Outcome::Stopped { restarts, how };
            }
        };
        if let Stdin::Keyboard(k) = &stdin {
            k.take_back();
        }
        // Ctrl-C reaches the node that holds the keyboard, not the launcher: its end, by
        // itself or by SIGINT, is the user's end of the run.
        let user_left = plan.terminal
            && status.as_ref().is_ok_and(|s| {
                use std::os::unix::process::ExitStatusExt;
                s.success() || s.signal() == Some(libc::SIGINT)
            });
        if user_left {
            stop.trigger(format!("node `{}` has left the keyboard", plan.id));
            return Outcome::Finished { restarts };
        }
        let (success, status) = match status {
            Ok(s) => (s.success(), s.to_string()),
            Err(e) => (false, e.to_string()),
        };
        let restart = match plan.restart {
            Restart::Never => false,
            Restart::OnFailure => !success,
            Restart::Always => true,
        };
        if !restart {
            return if success {
                Outcome::Finished { restarts }
            } else {
                eprintln!(
                    "beamflow: node `{}` failed ({status}); restart policy `never`",
                    plan.id
                );
                Outcome::Failed { restarts, status }
            };
        }
        if restarts >= plan.max_restarts && success {
            println!(
                "beamflow: node `{}` exited ({status}); no restarts left ({restarts} used)",
                plan.id
            );
            return Outcome::Finished { restarts };
        }
        if restarts >= plan.max_restarts {
            eprintln!(
                "beamflow: node `{}` failed for good ({status}) after {restarts} restarts",
                plan.id
            );
            return Outcome::Failed { restarts, status };
        }
        restarts += 1;
        eprintln!(
            "beamflow: node `{}` exited ({status}); restart {restarts}/{} in {delay:?}",
            plan.id, plan.max_restarts
        );
        tokio::select! {
            _ = tokio::time::sleep(delay) => {}
            _ = stop.wait() => return Outcome::Stopped { restarts, how: "stopped".into() },
        }
        delay = (delay * 2).min(MAX_RESTART_DELAY);
    }
}

fn port_summary(stats: Option<&NodeStats>) -> String {
    let Some(stats) = stats else {
        return "(no stats)".to_owned();
    };
    stats
        .ports
        .iter()
        .map(|p| {
            let mut s = if p.direction == "output" {
                format!("{} → {} published", p.port, p.published)
            } else {
                format!("{} ← {} received", p.port, p.received)
            };
            if p.rejected > 0 {
                s.push_str(&format!(", {} rejected", p.rejected));
            }
            s
        })
        .collect::<Vec<_>>()
        .join("; ")
}

/// Runs the dataflow at `path`; returns the process exit code.
pub fn run(path: &Path, df: Dataflow, opts: RunOptions) -> anyhow::Result<i32> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    runtime.block_on(run_async(path, df, opts))
}

async fn run_async(path: &Path, df: Dataflow, opts: RunOptions) -> anyhow::Result<i32> {
    let base = base_dir(path);
    let exe = std::env::current_exe().context("locating the beamflow executable")?;
    let zenoh_config = opts
        .zenoh_config
        .clone()
        .or_else(|| df.zenoh.as_ref().map(|z| base.join(z)));
    let (scope, session) = open_scope(zenoh_config).await?;
    let scope_text = match &scope {
        ZenohScope::Connect(e) => format!("isolated zenoh scope {}", e.join(",")),
        ZenohScope::ConfigFile(p) => format!("zenoh config {p}"),
        ZenohScope::Default => "zenoh defaults".to_owned(),
    };
    println!(
        "beamflow: dataflow `{}` ({} nodes), {scope_text}",
        df.namespace,
        df.nodes.len()
    );

    // Every node's latest stats, for the summary.
    let stats: Arc<Mutex<BTreeMap<String, NodeStats>>> = Arc::default();
    let sink = stats.clone();
    let _stats_sub = session
        .declare_subscriber(format!("{}/@beamflow/*/stats", df.namespace))
        .callback(move |sample| {
            let encoding = sample.encoding().to_string();
            if let Ok(s) = decode::<NodeStats>(&encoding, &sample.payload().to_bytes())
                && let Ok(mut map) = sink.lock()
            {
                map.insert(s.node.clone(), s);
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to stats: {e}"))?;

    let stop = Shutdown::new();
    stop.install(None)?;
    let started = Instant::now();
    let duration = opts.duration.or_else(|| df.duration());
    // A plant in the dataflow is its clock: `--for` is then simulated time, read from its stamps.
    // Each plant also publishes its time at 10 Hz on `<ns>/@beamflow/<id>/clock`, so the
    // launcher is not woken by every 1 kHz state. With several clocks (the arm and the base),
    // the run ends when every one has reached `--for` or has been released: a node announces
    // on `<ns>/@beamflow/<id>/done` that its work is over (the explorer, the map complete) and
    // that releases the clocks it reads from. Without a clock, `--for` is wall time and a done
    // announcement ends the run.
    let clock_ids: Vec<String> = df
        .nodes
        .iter()
        .filter(|n| {
            n.node
                .as_deref()
                .and_then(crate::kinds::find)
                .is_some_and(|spec| spec.clock.is_some())
        })
        .map(|n| n.id.clone())
        .collect();
    let upstream: BTreeMap<String, Vec<String>> = df
        .nodes
        .iter()
        .map(|n| {
            let from = n
                .inputs
                .values()
                .filter_map(|i| i.from().split_once('/').map(|(id, _)| id.to_owned()))
                .collect();
            (n.id.clone(), from)
        })
        .collect();
    let ending = Arc::new(Mutex::new(RunEnd::new(
        clock_ids.clone(),
        duration.map(|d| d.as_nanos() as u64),
    )));
    let mut _clock_subs = Vec::new();
    if duration.is_some() {
        for id in &clock_ids {
            let key = format!("{}/@beamflow/{id}/clock", df.namespace);
            println!(
                "beamflow: --for {:?} of simulated time, clock {key}",
                duration.unwrap_or_default()
            );
            let (s, e, id) = (stop.clone(), ending.clone(), id.clone());
            _clock_subs.push(
                session
                    .declare_subscriber(key.clone())
                    .callback(move |sample| {
                        let encoding = sample.encoding().to_string();
                        if let Ok(st) =
                            decode::<JointState>(&encoding, &sample.payload().to_bytes())
                            && let Ok(mut e) = e.lock()
                            && let Some(reason) = e.tick(&id, st.header.stamp_ns)
                        {
                            s.trigger(reason);
                        }
                    })
                    .await
                    .map_err(|e| anyhow::anyhow!("subscribing to the clock {key}: {e}"))?,
            );
        }
    }
    if let (Some(d), true) = (duration, clock_ids.is_empty()) {
        let s = stop.clone();
        tokio::spawn(async move {
            tokio::time::sleep(d).await;
            s.trigger(format!("--for {d:?} reached"));
        });
    }
    let _done_sub = {
        let (s, e) = (stop.clone(), ending.clone());
        let prefix = format!("{}/@beamflow/", df.namespace);
        session
            .declare_subscriber(format!("{}/@beamflow/*/done", df.namespace))
            .callback(move |sample| {
                let key = sample.key_expr().as_str();
                let Some(id) = key
                    .strip_prefix(&prefix)
                    .and_then(|k| k.strip_suffix("/done"))
                else {
                    return;
                };
                let text = String::from_utf8_lossy(&sample.payload().to_bytes()).into_owned();
                println!("beamflow: node `{id}` is done: {text}");
                let from = upstream.get(id).cloned().unwrap_or_default();
                if let Ok(mut e) = e.lock()
                    && let Some(reason) = e.done(id, &from, &text)
                {
                    s.trigger(reason);
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to done announcements: {e}"))?
    };
    let timed_out = Arc::new(std::sync::atomic::AtomicBool::new(false));
    if let Some(t) = opts.timeout {
        let (s, flag) = (stop.clone(), timed_out.clone());
        tokio::spawn(async move {
            tokio::time::sleep(t).await;
            flag.store(true, std::sync::atomic::Ordering::SeqCst);
            s.trigger(format!("--timeout {t:?} reached"));
        });
    }

    let width = df.nodes.iter().map(|n| n.id.len()).max().unwrap_or(0);
    let mut set = JoinSet::new();
    let mut kinds = BTreeMap::new();
    // Recorders (rerun-mirror) start first, and the others only once each has said it is
    // subscribed (`<ns>/@beamflow/<id>/ready`, at most 15 s): a recording then holds every
    // sample from the first, and its counts match the publishers'.
    let is_recorder = |d: &&crate::dataflow::NodeDecl| d.is_recorder();
    let recorders: Vec<String> = df
        .nodes
        .iter()
        .filter(is_recorder)
        .map(|d| d.id.clone())
        .collect();
    let ready = session
        .declare_subscriber(format!("{}/@beamflow/*/ready", df.namespace))
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to ready announcements: {e}"))?;
    let ordered: Vec<&crate::dataflow::NodeDecl> = df
        .nodes
        .iter()
        .filter(is_recorder)
        .chain(df.nodes.iter().filter(|d| !is_recorder(d)))
        .collect();
    let mut waiting_for: std::collections::BTreeSet<String> = recorders.iter().cloned().collect();
    let recorder_stop = Shutdown::new();
    // The keyboard, for the one node that drives by hand (`beamflow check` allows one).
    let mut keyboard = None;
    if let Some(d) = df.nodes.iter().find(|d| d.wants_terminal() && !d.external) {
        match Keyboard::claim() {
            Ok(k) => {
                println!("beamflow: node `{}` has the keyboard", d.id);
                keyboard = Some(Stdin::Keyboard(Arc::new(k)));
            }
            Err(why) => {
                println!("beamflow: {}", why.explain(&d.id));
                if why == NoKeyboard::NotATerminal {
                    keyboard = Some(Stdin::Inherit);
                }
            }
        }
    }
    for decl in ordered {
        if !is_recorder(&decl) && !waiting_for.is_empty() {
            let deadline = tokio::time::Instant::now() + Duration::from_secs(15);
            while !waiting_for.is_empty() {
                tokio::select! {
                    s = ready.recv_async() => match s {
                        Ok(s) => {
                            let key = s.key_expr().as_str().to_owned();
                            waiting_for.retain(|id| !key.ends_with(&format!("/{id}/ready")));
                        }
                        Err(_) => break,
                    },
                    _ = tokio::time::sleep_until(deadline) => {
                        println!("beamflow: {} not ready after 15 s; starting the others anyway", waiting_for.iter().cloned().collect::<Vec<_>>().join(", "));
                        waiting_for.clear();
                    }
                    _ = stop.wait() => break,
                }
            }
        }
        kinds.insert(decl.id.clone(), decl.kind_label().to_owned());
        let mut plan = df
            .plan_node(decl, &scope)
            .with_context(|| format!("planning node `{}`", decl.id))?;
        plan.env.run_until_ns = duration.map(|d| d.as_nanos() as u64);
        if let Some(cpus) = &plan.cpu_affinity {
            let missing = missing_cpus(cpus);
            if !missing.is_empty() || cpus.is_empty() {
                println!(
                    "beamflow: warning: node `{}`: cpu_affinity {cpus:?} names CPUs this machine does not offer ({missing:?}); it runs unpinned",
                    decl.id
                );
                plan.cpu_affinity = None;
            }
        }
        if matches!(plan.start, Start::External) {
            println!("beamflow: node `{}` is external: not started here", decl.id);
            continue;
        }
        // Recorders stop last, once every other node has exited (and published its last).
        let node_stop = if is_recorder(&decl) {
            recorder_stop.clone()
        } else {
            stop.clone()
        };
        let (exe, base) = (exe.clone(), base.clone());
        let id = decl.id.clone();
        let stdin = match (&keyboard, plan.terminal) {
            (Some(k), true) => k.clone(),
            _ => Stdin::Null,
        };
        set.spawn(async move {
            (
                id,
                supervise(plan, exe, base, node_stop, width, stdin).await,
            )
        });
    }

    let mut outcomes: BTreeMap<String, Outcome> = BTreeMap::new();
    let started_others = df
        .nodes
        .iter()
        .filter(|d| !recorders.contains(&d.id) && !d.external)
        .count();
    while !set.is_empty() {
        tokio::select! {
            Some(done) = set.join_next() => {
                if let Ok((id, outcome)) = done {
                    outcomes.insert(id, outcome);
                }
                let finished = outcomes.keys().filter(|id| !recorders.contains(id)).count();
                if started_others > 0 && finished == started_others {
                    stop.trigger("every node finished");
                }
            }
            _ = stop.wait() => break,
        }
    }
    if set.is_empty() {
        stop.trigger("every node finished");
    }
    let reason = stop.reason().unwrap_or_default();
    if !set.is_empty() {
        println!("beamflow: stopping ({reason})");
    }
    let mut others = df
        .nodes
        .iter()
        .filter(|d| !recorders.contains(&d.id) && !outcomes.contains_key(&d.id) && !d.external)
        .count();
    if others == 0 {
        recorder_stop.trigger(reason.clone());
    }
    while let Some(done) = set.join_next().await {
        if let Ok((id, outcome)) = done {
            if !recorders.contains(&id) {
                others = others.saturating_sub(1);
                if others == 0 {
                    // Let the last samples reach the recorders, then stop them.
                    tokio::time::sleep(Duration::from_millis(200)).await;
                    recorder_stop.trigger(reason.clone());
                }
            }
            outcomes.insert(id, outcome);
        }
    }
    // Final stats are published just before each node exits; give the last ones a moment.
    tokio::time::sleep(Duration::from_millis(100)).await;
    let _ = session.close().await;

    let elapsed = started.elapsed().as_secs_f64();
    println!("beamflow: run finished after {elapsed:.1} s ({reason})");
    let stats = stats.lock().map(|m| m.clone()).unwrap_or_default();
    let kind_w = kinds.values().map(String::len).max().unwrap_or(4).max(4);
    println!(
        "  {:<width$}  {:<kind_w$}  {:<22} {:>8}  ports",
        "node", "kind", "status", "restarts"
    );
    for (id, kind) in &kinds {
        let (status, restarts) = match outcomes.get(id) {
            Some(o) => (o.describe(), o.restarts().to_string()),
            None => ("external".to_owned(), "-".to_owned()),
        };
        println!(
            "  {id:<width$}  {kind:<kind_w$}  {status:<22} {restarts:>8}  {}",
            port_summary(stats.get(id))
        );
    }
    // What the run produced, and how to look at it.
    for n in df
        .nodes
        .iter()
        .filter(|n| n.node.as_deref() == Some("rerun-mirror"))
    {
        if let Some(f) = n
            .params
            .get("sink")
            .and_then(|s| s.get("save"))
            .and_then(|f| f.as_str())
        {
            let f = base.join(f);
            // A long run is saved in parts (`FILE.part2.rrd`, …): opened together, one recording.
            let files: Vec<String> = (1..)
                .map(|n| beamflow_kit::recording_part(&f, n))
                .take_while(|part| part == &f || part.exists())
                .map(|part| part.display().to_string())
                .collect();
            let what = if files.len() == 1 {
                format!("the Rerun recording is {}", files[0])
            } else {
                format!(
                    "the Rerun recording is in {} parts: {}",
                    files.len(),
                    files.join(", ")
                )
            };
            println!(
                "beamflow: {what}; view it with `rerun {}` (pip install rerun-sdk==0.36.3)",
                files.join(" ")
            );
        }
    }
    let failed: Vec<&str> = outcomes
        .iter()
        .filter(|(_, o)| matches!(o, Outcome::Failed { .. }))
        .map(|(id, _)| id.as_str())
        .collect();
    if timed_out.load(std::sync::atomic::Ordering::SeqCst) {
        eprintln!("beamflow: the run hit its --timeout");
        return Ok(1);
    }
    if !failed.is_empty() {
        eprintln!("beamflow: node(s) failed: {}", failed.join(", "));
        return Ok(1);
    }
    Ok(0)
}

/// When the run ends by itself: every clock at the duration or released by a done node.
#[derive(Debug)]
struct RunEnd {
    clocks: BTreeMap<String, bool>,
    limit_ns: Option<u64>,
    last_done: Option<String>,
    ended: bool,
}

impl RunEnd {
    fn new(clocks: Vec<String>, limit_ns: Option<u64>) -> Self {
        Self {
            clocks: clocks.into_iter().map(|c| (c, false)).collect(),
            limit_ns,
            last_done: None,
            ended: false,
        }
    }

    fn finished(&mut self, why: String) -> Option<String> {
        if self.ended || !self.clocks.values().all(|&v| v) {
            return None;
        }
        self.ended = true;
        Some(why)
    }

    /// Clock `id` reads `stamp_ns`.
    fn tick(&mut self, id: &str, stamp_ns: u64) -> Option<String> {
        let limit = self.limit_ns?;
        if stamp_ns < limit || self.clocks.get(id).copied().unwrap_or(true) {
            return None;
        }
        self.clocks.insert(id.to_owned(), true);
        let d = Duration::from_nanos(limit);
        let why = match &self.last_done {
            Some(t) => format!("--for {d:?} of simulated time reached; {t}"),
            None => format!("--for {d:?} of simulated time reached"),
        };
        self.finished(why)
    }

    /// Node `id`, which reads from `from`, is done.
    fn done(&mut self, id: &str, from: &[String], text: &str) -> Option<String> {
        let mut released = false;
        for c in std::iter::once(id.to_owned()).chain(from.iter().cloned()) {
            if let Some(v) = self.clocks.get_mut(&c) {
                *v = true;
                released = true;
            }
        }
        let why = format!("{id}: {text}");
        self.last_done = Some(why.clone());
        if self.clocks.is_empty() || released {
            self.finished(why)
        } else {
            None
        }
    }
}

#[cfg(test)]
mod run_end_tests {
    use super::RunEnd;

    #[test]
    fn every_clock_must_reach_the_duration_or_be_released() {
        let mut e = RunEnd::new(vec!["arm".into(), "base".into()], Some(100));
        assert!(e.tick("arm", 150).is_none(), "the base still runs");
        assert!(
            e.done("explorer", &["mapper".into()], "x").is_none(),
            "not wired to a clock"
        );
        let why = e
            .done("explorer2", &["base".into()], "map complete")
            .expect("ends");
        assert!(why.contains("map complete"));
        assert!(e.tick("base", 500).is_none(), "ends once");

        let mut e = RunEnd::new(vec![], None);
        assert!(
            e.done("replay", &[], "log over").is_some(),
            "no clock: done ends the run"
        );

        let mut e = RunEnd::new(vec!["base".into()], None);
        assert!(
            e.tick("base", u64::MAX).is_none(),
            "no duration: only a release ends it"
        );
        assert!(e.done("explorer", &["base".into()], "complete").is_some());
    }
}
