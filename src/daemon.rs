//! `beamflow daemon`: one machine of a dataflow spread over several.
//!
//! It joins the run's scope as a Zenoh client of the launcher's router (`beamflow run
//! --listen`), holds `@beamflow/daemon/<machine>`, and starts what the launcher asks, each
//! process as the launcher starts its own (process group, parent-death signal, CPU set); it
//! streams their output back and says how each ended (the protocol: `launcher/remote.rs`).
//! When the launcher's token goes, it stops that run's nodes, leaves the scope and waits for
//! the next run at the same endpoint.
//!
//! With `--key` it serves closed runs only (`launcher/keys.rs`): it joins as
//! `daemon.<machine>` with the password derived from the key, starts only requests signed with
//! the key, and gives each node a Zenoh config file with its derived password, in a 0700
//! folder of its own that goes with the daemon.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context;
use beamflow_kit::Shutdown;
use tokio::process::Command;
use zenoh::Wait;
use zenoh::sample::SampleKind;

use crate::launcher::keys::{MachineKey, daemon_user};
use crate::launcher::remote::{Credentials, ExitReport, StartRequest, Started, daemon_key};
use crate::launcher::secure::{client_config, private_dir, write_private};
use crate::launcher::supervise::{STOP_GRACE, cpu_set, for_each_line, guard};

/// The daemon's running nodes: id → (pid, its launcher's token).
type Children = Arc<Mutex<HashMap<String, (u32, String)>>>;

/// `beamflow daemon`: run the nodes a launcher assigns this machine.
#[derive(Debug, clap::Args)]
pub struct DaemonArgs {
    /// The launcher's endpoint(s), as given to `beamflow run --listen`.
    #[arg(long, value_delimiter = ',', required = true)]
    connect: Vec<String>,
    /// This machine's name, as the dataflow file's `machine:` says it.
    #[arg(long)]
    machine: String,
    /// This machine's key, copied from the launcher's machine: needed to join a closed
    /// scope (`beamflow run --closed-scope`; README, "Several machines").
    #[arg(long)]
    key: Option<PathBuf>,
    /// Exit once the first run served has ended.
    #[arg(long)]
    once: bool,
}

/// This machine in a closed scope: its key, and the folder of its nodes' Zenoh config files
/// (removed when dropped).
struct Keyed {
    key: MachineKey,
    dir: PathBuf,
}

impl Drop for Keyed {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Serves the machine until SIGINT or SIGTERM (or, with `--once`, until a run ends).
pub fn run(args: DaemonArgs) -> anyhow::Result<u8> {
    let keyed = match &args.key {
        Some(path) => Some(Keyed {
            key: MachineKey::read(path)?,
            dir: private_dir(&crate::runs::dir())?,
        }),
        None => None,
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    runtime.block_on(serve(
        args.connect,
        &args.machine,
        args.once,
        keyed.as_ref(),
    ))
}

async fn serve(
    connect: Vec<String>,
    machine: &str,
    once: bool,
    keyed: Option<&Keyed>,
) -> anyhow::Result<u8> {
    let stop = Shutdown::new();
    stop.install(None)?;
    let exe = std::env::current_exe().context("locating the beamflow executable")?;
    let mut waiting = false;
    let login = keyed.map(|k| (daemon_user(machine), k.key.daemon_password(machine)));
    loop {
        let session = match open_client(&connect, login.as_ref()).await {
            Ok(s) => s,
            Err(e) => {
                if !waiting {
                    let which = match keyed {
                        Some(_) => "a closed run (the default) that knows this machine's key",
                        None => "an open run (`--open-scope`)",
                    };
                    println!(
                        "beamflow daemon: machine `{machine}` waiting for {which} at {}",
                        connect.join(",")
                    );
                    tracing::debug!("joining {}: {e}", connect.join(","));
                    waiting = true;
                }
                tokio::select! {
                    _ = tokio::time::sleep(Duration::from_millis(500)) => continue,
                    _ = stop.wait() => return Ok(0),
                }
            }
        };
        waiting = false;
        println!(
            "beamflow daemon: machine `{machine}` joined the scope at {}",
            connect.join(",")
        );
        let served = serve_run(&session, machine, &exe, &stop, keyed).await;
        let _ = session.close().await;
        match served {
            Err(e) => eprintln!("beamflow daemon: {e:#}"),
            Ok(false) => return Ok(0),
            Ok(true) if once => return Ok(0),
            Ok(true) => println!("beamflow daemon: the run has ended; waiting for the next"),
        }
    }
}

async fn open_client(
    connect: &[String],
    login: Option<&(String, String)>,
) -> anyhow::Result<zenoh::Session> {
    let mut config = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: &str| {
        c.insert_json5(k, v)
            .map_err(|e| anyhow::anyhow!("zenoh config {k}: {e}"))
    };
    set(&mut config, "mode", "\"client\"")?;
    set(
        &mut config,
        "connect/endpoints",
        &serde_json::to_string(connect)?,
    )?;
    set(&mut config, "scouting/multicast/enabled", "false")?;
    if let Some((user, password)) = login {
        set(
            &mut config,
            "transport/auth/usrpwd/user",
            &serde_json::to_string(user)?,
        )?;
        set(
            &mut config,
            "transport/auth/usrpwd/password",
            &serde_json::to_string(password)?,
        )?;
    }
    zenoh::open(config)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
}

/// Serves one run; `Ok(true)` when its launcher went, `Ok(false)` on this daemon's stop.
async fn serve_run(
    session: &zenoh::Session,
    machine: &str,
    exe: &Path,
    stop: &Shutdown,
    keyed: Option<&Keyed>,
) -> anyhow::Result<bool> {
    let base = daemon_key(machine);
    let err = |what: &str, e: zenoh::Error| anyhow::anyhow!("{what} {base}: {e}");
    let starts = session
        .declare_queryable(format!("{base}/start"))
        .await
        .map_err(|e| err("serving", e))?;
    let stops = session
        .declare_subscriber(format!("{base}/stop/*"))
        .await
        .map_err(|e| err("subscribing to", e))?;
    let launchers = session
        .liveliness()
        .declare_subscriber("@beamflow/launcher/**")
        .history(true)
        .await
        .map_err(|e| err("watching the launchers for", e))?;
    // Declared last: the launcher finds this machine only once it can be served.
    let _token = session
        .liveliness()
        .declare_token(&base)
        .await
        .map_err(|e| err("declaring", e))?;
    let children: Children = Arc::default();
    let mut served = false;
    loop {
        tokio::select! {
            q = starts.recv_async() => {
                let Ok(query) = q else { return Ok(served) };
                served = true;
                let answer = query
                    .payload()
                    .map(|p| p.to_bytes().into_owned())
                    .ok_or_else(|| anyhow::anyhow!("a start with no request"))
                    .and_then(|bytes| Ok(serde_json::from_slice::<StartRequest>(&bytes)?))
                    .and_then(|req| start(session, &base, exe, req, &children, keyed));
                let sent = match answer {
                    Ok(pid) => query
                        .reply(query.key_expr().clone(), serde_json::to_vec(&Started { pid })?)
                        .await,
                    Err(e) => {
                        eprintln!("beamflow daemon: refused a start: {e:#}");
                        query.reply_err(format!("{e:#}")).await
                    }
                };
                if let Err(e) = sent {
                    eprintln!("beamflow daemon: answering a start: {e}");
                }
            }
            s = stops.recv_async() => {
                let Ok(s) = s else { return Ok(served) };
                let id = s.key_expr().as_str().rsplit('/').next().unwrap_or_default();
                let pid = children.lock().ok().and_then(|c| c.get(id).map(|(pid, _)| *pid));
                if let Some(pid) = pid {
                    terminate(pid, id.to_owned(), children.clone());
                }
            }
            l = launchers.recv_async() => {
                let Ok(l) = l else { return Ok(served) };
                if l.kind() == SampleKind::Delete {
                    let gone = l.key_expr().as_str().to_owned();
                    println!("beamflow daemon: launcher {gone} has gone; stopping its nodes");
                    stop_all(&children, |launcher| launcher == gone).await;
                    return Ok(true);
                }
            }
            _ = stop.wait() => {
                stop_all(&children, |_| true).await;
                return Ok(false);
            }
        }
    }
}

/// Starts `req` as the launcher would here; returns its pid.
fn start(
    session: &zenoh::Session,
    base: &str,
    exe: &Path,
    mut req: StartRequest,
    children: &Children,
    keyed: Option<&Keyed>,
) -> anyhow::Result<u32> {
    if let Some(k) = keyed {
        let signed = req.tag.as_deref().is_some_and(|tag| {
            req.signed_bytes()
                .is_ok_and(|bytes| k.key.verify(&bytes, tag))
        });
        if !signed {
            anyhow::bail!(
                "the start of `{}` is not signed with this machine's key: refused",
                req.id
            );
        }
    }
    let config = match (&req.credentials, keyed) {
        (Some(c), Some(k)) => Some(node_config(c, k, &req.id)?),
        (Some(_), None) => anyhow::bail!(
            "`{}` is to join a closed scope: this daemon needs the machine's key (--key FILE)",
            req.id
        ),
        (None, _) => None,
    };
    if let Some(path) = &config {
        use beamflow_kit::env_vars::{ZENOH_CLIENT, ZENOH_CONFIG, ZENOH_CONNECT};
        req.env
            .retain(|(k, _)| ![ZENOH_CLIENT, ZENOH_CONFIG, ZENOH_CONNECT].contains(&k.as_str()));
        req.env
            .push((ZENOH_CONFIG.to_owned(), path.to_string_lossy().into_owned()));
    }
    // The launcher's folder for what a node keeps across restarts is on its own machine.
    req.env
        .retain(|(k, _)| k != beamflow_kit::env_vars::STATE_DIR);
    let dir = req
        .env
        .iter()
        .find(|(k, _)| k == beamflow_kit::env_vars::DATAFLOW_DIR)
        .map(|(_, v)| PathBuf::from(v));
    if let Some(dir) = &dir
        && !dir.is_dir()
    {
        anyhow::bail!(
            "the dataflow's folder {} is not on this machine (a node reads its files at the launcher's paths)",
            dir.display()
        );
    }
    let program = req.program.as_deref().map(Path::new).unwrap_or(exe);
    let mut cmd = Command::new(program);
    cmd.args(&req.args)
        .envs(req.env.iter().cloned())
        // The node watches this process as it would the launcher.
        .env(
            beamflow_kit::env_vars::LAUNCHER_PID,
            std::process::id().to_string(),
        )
        .stdin(std::process::Stdio::null());
    if let Some(d) = &dir {
        cmd.current_dir(d);
    }
    guard(&mut cmd, req.cpu_affinity.as_deref().map(cpu_set), false);
    let mut child = cmd
        .spawn()
        .with_context(|| format!("starting `{}` ({})", req.id, program.display()))?;
    let pid = child.id().unwrap_or(0);
    println!("beamflow daemon: started `{}`, pid {pid}", req.id);
    if let Ok(mut c) = children.lock() {
        c.insert(req.id.clone(), (pid, req.launcher.clone()));
    }
    let (done_tx, mut done_rx) = tokio::sync::mpsc::channel::<()>(2);
    for (stream, reader) in [
        (
            "out",
            child.stdout.take().map(|r| Box::new(r) as Box<dyn Reader>),
        ),
        (
            "err",
            child.stderr.take().map(|r| Box::new(r) as Box<dyn Reader>),
        ),
    ] {
        let Some(reader) = reader else { continue };
        let (session, key, done) = (
            session.clone(),
            format!("{base}/{stream}/{}", req.id),
            done_tx.clone(),
        );
        for_each_line(reader, move |line| {
            // `done` goes with this closure, at the stream's end.
            let _open = &done;
            let _ = session.put(&key, line).wait();
        });
    }
    drop(done_tx);
    let (session, key, id, children) = (
        session.clone(),
        format!("{base}/exit/{}", req.id),
        req.id.clone(),
        children.clone(),
    );
    tokio::spawn(async move {
        let report = ExitReport::of(child.wait().await);
        // Its last lines go out before the report of its end.
        let _ = tokio::time::timeout(Duration::from_secs(1), done_rx.recv()).await;
        println!("beamflow daemon: `{id}` ended ({})", report.status);
        if let Ok(mut c) = children.lock() {
            c.remove(&id);
        }
        if let Some(path) = &config {
            let _ = std::fs::remove_file(path);
        }
        if let Ok(bytes) = serde_json::to_vec(&report) {
            let _ = session
                .put(&key, bytes)
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .await;
        }
    });
    Ok(pid)
}

/// Writes the Zenoh config file of node `id` (a client of the run's router with the password
/// derived from this machine's key) in the daemon's private folder.
fn node_config(c: &Credentials, k: &Keyed, id: &str) -> anyhow::Result<PathBuf> {
    let password = k.key.node_password(&c.nonce, &c.user);
    let config = client_config(&c.endpoints, &c.user, &password);
    let path = k.dir.join(format!("{id}.json5"));
    let _ = std::fs::remove_file(&path);
    write_private(&path, &serde_json::to_string_pretty(&config)?)?;
    Ok(path)
}

trait Reader: tokio::io::AsyncRead + Unpin + Send {}
impl<T: tokio::io::AsyncRead + Unpin + Send> Reader for T {}

/// SIGTERM to `pid`'s process group, SIGKILL if it is still there after [`STOP_GRACE`].
fn terminate(pid: u32, id: String, children: Children) {
    signal(pid, libc::SIGTERM);
    tokio::spawn(async move {
        tokio::time::sleep(STOP_GRACE).await;
        if children
            .lock()
            .is_ok_and(|c| c.get(&id).is_some_and(|(p, _)| *p == pid))
        {
            signal(pid, libc::SIGKILL);
        }
    });
}

fn signal(pid: u32, sig: libc::c_int) {
    if pid > 0 {
        // SAFETY: kill has no memory-safety preconditions; the group id is the child's pid.
        unsafe {
            libc::kill(-(pid as libc::pid_t), sig);
        }
    }
}

/// Stops the nodes whose launcher `which` picks and waits until they have exited.
async fn stop_all(children: &Children, which: impl Fn(&str) -> bool) {
    let picked: Vec<(String, u32)> = children
        .lock()
        .map(|c| {
            c.iter()
                .filter(|(_, (_, l))| which(l))
                .map(|(id, (pid, _))| (id.clone(), *pid))
                .collect()
        })
        .unwrap_or_default();
    for (id, pid) in &picked {
        terminate(*pid, id.clone(), children.clone());
    }
    let deadline = tokio::time::Instant::now() + STOP_GRACE + Duration::from_secs(1);
    while tokio::time::Instant::now() < deadline
        && children
            .lock()
            .is_ok_and(|c| picked.iter().any(|(id, _)| c.contains_key(id)))
    {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}
