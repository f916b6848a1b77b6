//! Supervising one node: its command line and environment, its standard input (the keyboard
//! for the one node that asks), its process group and CPU set, its output forwarded with a
//! prefix, its restart policy, and SIGTERM then SIGKILL when the run stops it.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use beamflow_kit::{NodeEnv, Shutdown};
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::process::{Child, Command};

use crate::dataflow::{NodePlan, Restart, Start, resolve_program};
use crate::terminal::{Keyboard, take_foreground_in_child};

/// What a node's standard input is.
#[derive(Clone)]
pub(super) enum Stdin {
    /// `/dev/null`: every node but the one that drives by hand.
    Null,
    /// The launcher's own standard input, a pipe or a file (no terminal to hand over).
    Inherit,
    /// The launcher's terminal, with its foreground process group while the node runs.
    Keyboard(Arc<Keyboard>),
}

/// How long a node has to stop after SIGTERM before it is killed.
pub(crate) const STOP_GRACE: Duration = Duration::from_secs(5);
/// First restart delay; doubles on each restart, up to [`MAX_RESTART_DELAY`].
const FIRST_RESTART_DELAY: Duration = Duration::from_millis(200);
const MAX_RESTART_DELAY: Duration = Duration::from_secs(5);
/// How long a node's start waits for its machine's daemon to be in the scope.
pub(super) const DAEMON_WAIT: Duration = Duration::from_secs(30);

/// How a node's supervision ended.
#[derive(Debug, Clone)]
pub(super) enum Outcome {
    /// It exited by itself with success.
    Finished { restarts: u32 },
    /// The launcher stopped it.
    Stopped { restarts: u32, how: String },
    /// It failed and was not (or no more) restarted.
    Failed { restarts: u32, status: String },
}

impl Outcome {
    pub(super) fn restarts(&self) -> u32 {
        match self {
            Outcome::Finished { restarts }
            | Outcome::Stopped { restarts, .. }
            | Outcome::Failed { restarts, .. } => *restarts,
        }
    }

    pub(super) fn describe(&self) -> String {
        match self {
            Outcome::Finished { .. } => "exited 0".to_owned(),
            Outcome::Stopped { how, .. } => how.clone(),
            Outcome::Failed { status, .. } => format!("FAILED ({status})"),
        }
    }
}

/// A node's process as started: the program (`None`: this `beamflow`), its arguments and its
/// environment (the `BEAMFLOW_*` contract and the file's `env:`).
pub(super) struct Launch {
    pub program: Option<PathBuf>,
    pub args: Vec<String>,
    pub env: Vec<(String, String)>,
}

pub(super) fn launch_of(plan: &NodePlan, base: &Path) -> anyhow::Result<Launch> {
    let (program, args) = match &plan.start {
        Start::Builtin(_) if !plan.members.is_empty() => (None, vec!["group".to_owned()]),
        Start::Builtin(spec) => (None, vec!["node".to_owned(), spec.kind.to_owned()]),
        Start::Command(argv) => {
            let program = argv.first().context("empty command")?;
            let path = resolve_program(program, base)
                .with_context(|| format!("executable `{program}` not found"))?;
            let dir = base.to_string_lossy();
            let args = argv[1..]
                .iter()
                .map(|a| a.replace("{dataflow_dir}", &dir))
                .collect();
            (Some(path), args)
        }
        Start::External => anyhow::bail!("external nodes are not started"),
    };
    let mut env = plan.env.clone();
    env.launcher_pid = Some(std::process::id());
    env.state_dir = Some(
        crate::runs::state_dir(&plan.id)
            .to_string_lossy()
            .into_owned(),
    );
    env.dataflow_dir = Some(
        std::fs::canonicalize(base)
            .unwrap_or_else(|_| base.to_path_buf())
            .to_string_lossy()
            .into_owned(),
    );
    let mut vars = Vec::new();
    if !plan.members.is_empty() {
        let members: Vec<NodeEnv> = plan
            .members
            .iter()
            .map(|m| NodeEnv {
                launcher_pid: env.launcher_pid,
                dataflow_dir: env.dataflow_dir.clone(),
                run_until_ns: env.run_until_ns,
                state_dir: Some(crate::runs::state_dir(&m.id).to_string_lossy().into_owned()),
                ..m.clone()
            })
            .collect();
        vars.push((
            beamflow_kit::env_vars::GROUP.to_owned(),
            serde_json::to_string(&members)?,
        ));
    }
    vars.extend(env.to_vars());
    vars.extend(plan.extra_env.iter().map(|(k, v)| (k.clone(), v.clone())));
    Ok(Launch {
        program,
        args,
        env: vars,
    })
}

pub(super) fn command_for(
    plan: &NodePlan,
    exe: &Path,
    base: &Path,
    stdin: &Stdin,
) -> anyhow::Result<Command> {
    let launch = launch_of(plan, base)?;
    let mut cmd = Command::new(launch.program.as_deref().unwrap_or(exe));
    cmd.args(&launch.args).envs(launch.env).stdin(match stdin {
        Stdin::Null => Stdio::null(),
        Stdin::Inherit | Stdin::Keyboard(_) => Stdio::inherit(),
    });
    let cpus = plan.cpu_affinity.as_deref().map(cpu_set);
    guard(&mut cmd, cpus, matches!(stdin, Stdin::Keyboard(_)));
    Ok(cmd)
}

/// Pipes the output of `cmd`, puts it in a process group of its own, and makes it die with
/// this process (SIGTERM), on CPUs `cpus`, with the terminal's foreground if `foreground`.
pub(crate) fn guard(cmd: &mut Command, cpus: Option<libc::cpu_set_t>, foreground: bool) {
    cmd.stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .kill_on_drop(true)
        .process_group(0);
    let parent = std::process::id();
    // SAFETY: only async-signal-safe calls (prctl, getppid, sched_setaffinity, tcsetpgrp and
    // the signal mask, _exit) between fork and exec; the CPU set was built before the fork. The
    // child is already in its own process group (std sets it before the pre_exec hooks).
    unsafe {
        cmd.pre_exec(move || {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            // The parent may have died between fork and prctl.
            if libc::getppid() as u32 != parent {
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
}

/// A CPU set of `cpus` (indices past the set's size are left out; see [`missing_cpus`]).
pub(crate) fn cpu_set(cpus: &[usize]) -> libc::cpu_set_t {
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
pub(super) fn missing_cpus(cpus: &[usize]) -> Vec<usize> {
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

/// Prints one line of a node's output after `prefix`.
pub(crate) fn print_line(prefix: &str, line: &str, to_stderr: bool) {
    if to_stderr {
        let _ = writeln!(std::io::stderr().lock(), "{prefix} {line}");
    } else {
        let _ = writeln!(std::io::stdout().lock(), "{prefix} {line}");
    }
}

/// Calls `each` with every line `reader` gives, on a task of its own.
pub(crate) fn for_each_line<R>(reader: R, mut each: impl FnMut(String) + Send + 'static)
where
    R: tokio::io::AsyncRead + Unpin + Send + 'static,
{
    tokio::spawn(async move {
        let mut lines = BufReader::new(reader).lines();
        while let Ok(Some(line)) = lines.next_line().await {
            each(line);
        }
    });
}

pub(super) fn forward_lines<R>(reader: R, prefix: String, to_stderr: bool)
where
    R: tokio::io::AsyncRead + Unpin + Send + 'static,
{
    for_each_line(reader, move |line| print_line(&prefix, &line, to_stderr));
}

pub(crate) fn signal_group(child: &Child, signal: libc::c_int) {
    if let Some(pid) = child.id() {
        // SAFETY: kill has no memory-safety preconditions; the group id is the child's pid.
        unsafe {
            libc::kill(-(pid as libc::pid_t), signal);
        }
    }
}

pub(crate) async fn terminate(child: &mut Child) -> String {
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

/// Where a node runs when it is not here: the daemon of its machine, reached through the
/// run's session.
#[derive(Clone)]
pub(super) struct Remote {
    pub session: zenoh::Session,
    /// The launcher's liveliness token (the daemon stops the node when it goes).
    pub launcher: String,
    /// Where daemons join the scope (for the hint while one is awaited).
    pub endpoints: Vec<String>,
    /// In a closed scope, the run's nonce (each remote node's password is derived from it).
    pub nonce: Option<String>,
    /// In a closed scope, each machine's key (start requests are signed with it).
    pub keys: std::sync::Arc<std::collections::BTreeMap<String, super::keys::MachineKey>>,
}

/// A node's running process, here or on another machine.
enum Proc {
    Local(Child),
    Remote(super::remote::RemoteProc),
}

impl Proc {
    async fn start(
        plan: &NodePlan,
        exe: &Path,
        base: &Path,
        stdin: &Stdin,
        remote: Option<&Remote>,
        prefix: &str,
    ) -> anyhow::Result<Self> {
        let (Some(machine), Some(r)) = (&plan.machine, remote) else {
            let mut child = command_for(plan, exe, base, stdin)?
                .spawn()
                .with_context(|| format!("starting node `{}`", plan.id))?;
            if let Some(out) = child.stdout.take() {
                forward_lines(out, prefix.to_owned(), false);
            }
            if let Some(err) = child.stderr.take() {
                forward_lines(err, prefix.to_owned(), true);
            }
            return Ok(Proc::Local(child));
        };
        // A restart after the machine was lost waits for its daemon to come back.
        let key = r
            .nonce
            .as_ref()
            .map(|_| super::keys::path(&super::keys::dir(), machine));
        super::remote::wait_for_daemon(
            &r.session,
            machine,
            &r.endpoints,
            key.as_deref(),
            DAEMON_WAIT,
        )
        .await?;
        let launch = launch_of(plan, base)?;
        let credentials = r.nonce.as_ref().map(|nonce| super::remote::Credentials {
            user: if plan.members.is_empty() {
                plan.id.clone()
            } else {
                format!("group.{}", plan.id)
            },
            nonce: nonce.clone(),
            endpoints: r.endpoints.clone(),
        });
        let mut req = super::remote::StartRequest {
            launcher: r.launcher.clone(),
            id: plan.id.clone(),
            program: launch.program.map(|p| p.to_string_lossy().into_owned()),
            args: launch.args,
            env: launch.env,
            cpu_affinity: plan.cpu_affinity.clone(),
            credentials,
            tag: None,
        };
        if let Some(key) = r.keys.get(machine) {
            req.tag = Some(key.sign(&req.signed_bytes()?));
        }
        let p =
            super::remote::RemoteProc::start(&r.session, machine, &req, prefix.to_owned()).await?;
        Ok(Proc::Remote(p))
    }

    fn pid(&self) -> u32 {
        match self {
            Proc::Local(c) => c.id().unwrap_or(0),
            Proc::Remote(r) => r.pid,
        }
    }

    async fn wait(&mut self) -> super::remote::ExitReport {
        match self {
            Proc::Local(c) => super::remote::ExitReport::of(c.wait().await),
            Proc::Remote(r) => r.wait().await,
        }
    }

    async fn terminate(&mut self) -> String {
        match self {
            Proc::Local(c) => terminate(c).await,
            Proc::Remote(r) => r.terminate().await,
        }
    }
}

pub(super) async fn supervise(
    plan: NodePlan,
    exe: PathBuf,
    base: PathBuf,
    stop: Shutdown,
    width: usize,
    stdin: Stdin,
    remote: Option<Remote>,
) -> Outcome {
    let prefix = format!("[{:<width$}]", plan.id);
    let mut restarts = 0;
    let mut delay = FIRST_RESTART_DELAY;
    loop {
        // A start on another machine may wait for its daemon: the run's stop ends the wait.
        let spawned = tokio::select! {
            s = Proc::start(&plan, &exe, &base, &stdin, remote.as_ref(), &prefix) => s,
            _ = stop.wait() => return Outcome::Stopped { restarts, how: "stopped before it started".into() },
        };
        let mut child = match spawned {
            Ok(c) => c,
            Err(e) => {
                return Outcome::Failed {
                    restarts,
                    status: format!("{e:#}"),
                };
            }
        };
        let place = match &plan.machine {
            Some(m) if remote.is_some() => format!(" on machine `{m}`"),
            _ => String::new(),
        };
        println!(
            "beamflow: started node `{}` ({}){place}, pid {}",
            plan.id,
            plan.env.kind,
            child.pid()
        );
        if let (Stdin::Keyboard(k), Proc::Local(c)) = (&stdin, &child)
            && let Some(pid) = c.id()
        {
            k.lent(pid as libc::pid_t);
        }
        let exit = tokio::select! {
            s = child.wait() => s,
            _ = stop.wait() => {
                let how = child.terminate().await;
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
        if plan.terminal && (exit.success || exit.sigint) {
            stop.trigger(format!("node `{}` has left the keyboard", plan.id));
            return Outcome::Finished { restarts };
        }
        let (success, status) = (exit.success, exit.status);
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
