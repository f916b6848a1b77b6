//! `beamflow run`: starts every node of a dataflow as its own process and supervises it.
//!
//! The launcher hosts the run's isolated Zenoh scope (a router on a free loopback port, no
//! multicast), so parallel runs never see each other; with `--closed-scope`, closed to any
//! process without the run's credentials ([`secure`]). Each child gets its id, ports,
//! parameters and the scope (its own credentials) in its environment, runs in its own process
//! group, and is sent SIGTERM if the launcher dies (`PR_SET_PDEATHSIG`); kit-based nodes also
//! watch their parent.
//!
//! This file is the run's lifecycle; [`scope`] opens the Zenoh scope, [`secure`] makes its
//! credentials and access-control list, [`supervise`] runs one node, [`run_end`] says when
//! the run is over and [`report`] tells what it did.

pub(crate) mod keys;
pub(crate) mod remote;
mod report;
mod run_end;
mod scope;
pub mod secure;
pub(crate) mod supervise;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use beamflow_kit::{Shutdown, ZenohScope};
use beamflow_messages::{JointState, NodeStats, decode};
use tokio::task::JoinSet;

use crate::dataflow::{Dataflow, Start, base_dir};
use crate::terminal::{Keyboard, NoKeyboard};

/// From `--for` reached in simulated time (the clocks have stopped stepping) to the stop:
/// time for every node to read and answer the clocks' last states.
const DRAIN: Duration = Duration::from_millis(250);
use report::Report;
use run_end::RunEnd;
use scope::open_scope;
use supervise::{Outcome, Stdin, missing_cpus, supervise};

/// Options of `beamflow run`.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Stop after this long (overrides the file's `duration`).
    pub duration: Option<Duration>,
    /// Wall-clock bound: stop and fail after this long, whatever happens.
    pub timeout: Option<Duration>,
    /// Join this Zenoh network instead of an isolated scope.
    pub zenoh_config: Option<PathBuf>,
    /// Close the isolated scope: credentials and access control (`--closed-scope`).
    pub closed_scope: bool,
    /// Where the isolated scope's router also listens, for other machines (`--listen`).
    pub listen: Vec<String>,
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
    let secrets = if zenoh_config.is_none() && opts.closed_scope {
        let keys = keys::of_machines(&df, &keys::dir())?;
        Some(secure::Secrets::create(&df, &crate::runs::dir(), keys)?)
    } else {
        None
    };
    let own_scope = zenoh_config.is_none();
    let (scope, session) = open_scope(zenoh_config, secrets.as_ref(), &opts.listen).await?;
    let scope_text = match &scope {
        ZenohScope::Connect(e) => format!("isolated zenoh scope {}", e.join(",")),
        ZenohScope::ConfigFile(p) => format!("zenoh config {p}"),
        ZenohScope::Client(e) => format!("zenoh router {}", e.join(",")),
        ZenohScope::Default => "zenoh defaults".to_owned(),
    };
    println!(
        "beamflow: dataflow `{}` ({} nodes), {scope_text}",
        df.namespace,
        df.nodes.len()
    );
    // The scope each process joins: its own credentials in a closed scope, else the run's.
    let scope_of = |user: &str| match &secrets {
        Some(s) => ZenohScope::ConfigFile(s.config(user).to_string_lossy().into_owned()),
        None => scope.clone(),
    };
    if let (Some(s), ZenohScope::Connect(endpoints)) = (&secrets, &scope) {
        s.write_configs(endpoints)?;
        println!(
            "beamflow: scope closed: a password per process, access from the wiring (default deny); credentials in {}",
            s.dir().display()
        );
        println!(
            "beamflow: tools join with {}",
            s.config(secure::TOOLS).display()
        );
        if s.config(secure::ROS2).exists() {
            println!(
                "beamflow: ROS 2 programs join with {}",
                s.config(secure::ROS2).display()
            );
        }
    }
    // Found by `beamflow topic` while it runs; removed when the run ends.
    let _registered = crate::runs::register(&crate::runs::RunEntry {
        namespace: df.namespace.clone(),
        connect: match &scope {
            ZenohScope::Connect(e) => e.clone(),
            _ => Vec::new(),
        },
        zenoh_config: match (&secrets, &scope) {
            (Some(s), _) => Some(s.config(secure::TOOLS).to_string_lossy().into_owned()),
            (None, ZenohScope::ConfigFile(p)) => Some(p.clone()),
            _ => None,
        },
        pid: std::process::id(),
        file: path.display().to_string(),
        lockstep: df.is_lockstep(),
    });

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
        .filter(|n| n.is_clock())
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
    // Players of recordings that no clock paces (`beamflow replay` with the clocks replaced):
    // the run ends once every one has played its last sample.
    let players: Vec<String> = df
        .nodes
        .iter()
        .filter(|n| n.is_finite_source())
        .map(|n| n.id.clone())
        .collect();
    let ending = Arc::new(Mutex::new(
        RunEnd::new(clock_ids.clone(), duration.map(|d| d.as_nanos() as u64)).with_players(players),
    ));
    let mut _clock_subs = Vec::new();
    if duration.is_some() {
        for id in &clock_ids {
            let key = format!("{}/@beamflow/{id}/clock", df.namespace);
            println!(
                "beamflow: --for {:?} of simulated time, clock {key}",
                duration.unwrap_or_default()
            );
            let (s, e, id) = (stop.clone(), ending.clone(), id.clone());
            let rt = tokio::runtime::Handle::current();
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
                            // The clock has stopped stepping: its last state is answered and
                            // read by every node before the stop, so how a run ends does not
                            // depend on which process the stop reached first.
                            let s = s.clone();
                            rt.spawn(async move {
                                tokio::time::sleep(DRAIN).await;
                                s.trigger(reason);
                            });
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
        let rt = tokio::runtime::Handle::current();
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
                    // As at `--for`: what the done node sent before it said so (the last beam
                    // states, the map) reaches its readers before the stop.
                    let s = s.clone();
                    rt.spawn(async move {
                        tokio::time::sleep(DRAIN).await;
                        s.trigger(reason);
                    });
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

    let machines = tokio::select! {
        m = remote::join(&session, &df, &opts.listen, secrets.as_ref(), own_scope) => m?,
        _ = stop.wait() => anyhow::bail!("stopped while waiting for the machines ({})", stop.reason().unwrap_or_default()),
    };

    let width = df
        .nodes
        .iter()
        .map(|n| n.id.len().max(n.group.as_ref().map_or(0, String::len)))
        .max()
        .unwrap_or(0);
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
    let mut started_groups = std::collections::BTreeSet::new();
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
        // A group is one process, started where its first member stands in the file.
        let members: Vec<&crate::dataflow::NodeDecl> = match &decl.group {
            Some(g) if started_groups.insert(g.clone()) => df
                .nodes
                .iter()
                .filter(|d| d.group.as_ref() == Some(g))
                .collect(),
            Some(_) => continue,
            None => vec![decl],
        };
        for m in &members {
            kinds.insert(m.id.clone(), m.kind_label().to_owned());
        }
        let ids: Vec<String> = members.iter().map(|m| m.id.clone()).collect();
        // A node on another machine reaches the router where it listens for them.
        let node_scope = match &decl.machine {
            Some(_) => ZenohScope::Client(opts.listen.clone()),
            None => scope_of(&secure::user_of(decl)),
        };
        let mut plan = match &decl.group {
            Some(g) => {
                println!(
                    "beamflow: group `{g}` runs {} in one process",
                    ids.join(", ")
                );
                df.plan_group(g, &members, &node_scope)
            }
            None => df.plan_node(decl, &node_scope),
        }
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
            match &secrets {
                Some(s) => println!(
                    "beamflow: node `{}` is external: not started here; it joins with {}",
                    decl.id,
                    s.config(&decl.id).display()
                ),
                None => println!("beamflow: node `{}` is external: not started here", decl.id),
            }
            continue;
        }
        // Recorders stop last, once every other node has exited (and published its last).
        let node_stop = if is_recorder(&decl) {
            recorder_stop.clone()
        } else {
            stop.clone()
        };
        let (exe, base) = (exe.clone(), base.clone());
        let stdin = match (&keyboard, plan.terminal) {
            (Some(k), true) => k.clone(),
            _ => Stdin::Null,
        };
        let remote = Some(machines.remote.clone());
        set.spawn(async move {
            (
                ids,
                supervise(plan, exe, base, node_stop, width, stdin, remote).await,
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
                for (id, outcome) in done.iter().flat_map(|(ids, o)| ids.iter().map(move |i| (i, o))) {
                    if let Some(why) = run_end::clock_lost(&clock_ids, id, outcome) {
                        stop.trigger(why);
                    }
                    outcomes.insert(id.clone(), outcome.clone());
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
        if let Ok((ids, outcome)) = done {
            for id in ids {
                if !recorders.contains(&id) {
                    others = others.saturating_sub(1);
                    if others == 0 {
                        // Let the last samples reach the recorders, then stop them.
                        tokio::time::sleep(Duration::from_millis(200)).await;
                        recorder_stop.trigger(reason.clone());
                    }
                }
                outcomes.insert(id, outcome.clone());
            }
        }
    }
    // Final stats are published just before each node exits; give the last ones a moment.
    tokio::time::sleep(Duration::from_millis(100)).await;
    let _ = session.close().await;

    let elapsed = started.elapsed().as_secs_f64();
    let stats = stats.lock().map(|m| m.clone()).unwrap_or_default();
    report::print(&Report {
        elapsed_s: elapsed,
        reason: &reason,
        width,
        kinds: &kinds,
        outcomes: &outcomes,
        stats: &stats,
    });
    report::print_recordings(&df, &base);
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
