//! `beamflow`: the command line and launcher of beamflow dataflows.
//!
//! `beamflow run FILE` starts every node of a dataflow as its own process over an isolated Zenoh
//! scope; `check` finds every mistake in a file before anything starts; `graph` draws it;
//! `node KIND` runs one node (the launcher starts each node that way).

mod arm_cli;
mod check;
mod compare_cli;
mod daemon;
mod dataflow;
mod graph;
mod kinds;
mod launcher;
mod plan_cli;
mod plot;
mod record;
mod replay;
mod rerun_file;
mod rerun_mode;
mod runs;
mod terminal;
mod topic;
mod yaml_pos;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "beamflow",
    version,
    about = "Robot dataflows of small processes over Zenoh"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run a dataflow: start every node, supervise, stop on --for, Ctrl-C or SIGTERM.
    Run {
        /// The dataflow file.
        file: PathBuf,
        /// Stop after this long (e.g. 30s, 2m); overrides the file's `duration`.
        #[arg(long = "for", value_parser = parse_duration_arg)]
        duration: Option<std::time::Duration>,
        /// Wall-clock bound: stop and exit 1 after this long, whatever happens.
        #[arg(long, value_parser = parse_duration_arg)]
        timeout: Option<std::time::Duration>,
        /// Join the Zenoh network of this config file instead of an isolated scope.
        #[arg(long)]
        zenoh_config: Option<PathBuf>,
        /// Open the isolated scope: no credentials, no access control, the nodes linked peer
        /// to peer (faster: README, "A closed scope"). By default the scope is closed: a
        /// password per process, every node a client of the router, and an access-control
        /// list from the wiring.
        #[arg(long, conflicts_with = "closed_scope")]
        open_scope: bool,
        /// The default, said aloud: close the isolated scope.
        #[arg(long, conflicts_with = "zenoh_config")]
        closed_scope: bool,
        /// Also listen on these Zenoh endpoints (e.g. tcp/192.168.1.10:7447, an address the
        /// other machines reach): their `beamflow daemon`s join here and run the nodes that
        /// say `machine:` (README, "Several machines").
        #[arg(long, value_delimiter = ',', conflicts_with = "zenoh_config")]
        listen: Vec<String>,
        /// Where the Rerun mirror sends the recording: save:FILE.rrd (relative to the current
        /// directory), connect[:ADDR], spawn,
        /// web[:PORT] (serve the web viewer, print its URL) or off (adds a mirror node if the
        /// dataflow has none).
        #[arg(long, value_parser = rerun_mode::parse)]
        rerun: Option<rerun_mode::RerunMode>,
        /// Run every built-in node that can share a process (not recorders, not the keyboard
        /// node, not hardware-facing ones) in one process with one Zenoh session: same keys,
        /// schemas and stats.
        #[arg(long)]
        one_process: bool,
        /// Record every key of the namespace to this MCAP file (relative to the current
        /// directory): adds an `mcap-recorder` node (nodes/mcap-recorder/README.md).
        #[arg(long, value_name = "FILE.mcap")]
        record: Option<PathBuf>,
    },
    /// Serve one machine of a dataflow spread over several: join the run's scope at the
    /// launcher's `--listen` endpoint and start, supervise and stop the nodes it assigns to
    /// `--machine` (those with `machine: NAME`), streaming their output back. Waits for the
    /// next run when one ends; its nodes stop when their launcher goes.
    Daemon(daemon::DaemonArgs),
    /// A running dataflow's streams: `list`, `echo KEY`, `hz KEY`, `info KEY` (as `ros2 topic`).
    Topic {
        /// The run's namespace (needed when several dataflows are running).
        #[arg(long, global = true)]
        run: Option<String>,
        #[command(subcommand)]
        cmd: topic::TopicCmd,
    },
    /// Record a running dataflow's streams to MCAP until it ends or Ctrl-C (as `ros2 bag
    /// record`; `beamflow run FILE --record FILE.mcap` records a run from its first sample).
    Record {
        /// The MCAP file to write.
        file: PathBuf,
        /// The run's namespace (needed when several dataflows are running).
        #[arg(long)]
        run: Option<String>,
        /// Keys to record, relative to the namespace (comma-separated; default every key).
        #[arg(long, value_delimiter = ',')]
        topics: Vec<String>,
    },
    /// Rerun a recorded dataflow with nodes replaced by players of their recorded outputs
    /// (as `dora replay`): `beamflow replay out/a.mcap --replace target`.
    Replay {
        /// The recording (`beamflow run FILE --record FILE.mcap`).
        file: PathBuf,
        /// The nodes to replace by their recordings (comma-separated ids).
        #[arg(long, value_delimiter = ',', required = true)]
        replace: Vec<String>,
        /// For a replaced node without a clock: speed against the recorded pace (0: as fast
        /// as the links take it).
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// Stop after this long (default: as long as the recorded run).
        #[arg(long = "for", value_parser = parse_duration_arg)]
        duration: Option<std::time::Duration>,
        /// Wall-clock bound: stop and exit 1 after this long, whatever happens.
        #[arg(long, value_parser = parse_duration_arg)]
        timeout: Option<std::time::Duration>,
        /// Record the replay too.
        #[arg(long, value_name = "FILE.mcap")]
        record: Option<PathBuf>,
        /// Open the replay's scope (as for `run`; closed by default).
        #[arg(long)]
        open_scope: bool,
        /// Where the Rerun mirror of the recorded dataflow sends its recording (as for `run`).
        #[arg(long, value_parser = rerun_mode::parse)]
        rerun: Option<rerun_mode::RerunMode>,
    },
    /// Turn an MCAP recording into a Rerun recording through the mirror's own code:
    /// `beamflow rerun out/a.mcap` writes out/a.rrd.
    Rerun {
        /// The recording (`beamflow run FILE --record FILE.mcap`).
        file: PathBuf,
        /// The `.rrd` to write (default: the recording's path with `.rrd`).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Check a dataflow file: print every problem with its line and column.
    Check {
        /// The dataflow file.
        file: PathBuf,
    },
    /// Print a dataflow as a Mermaid flowchart.
    Graph {
        /// The dataflow file.
        file: PathBuf,
    },
    /// Run several nodes in this one process (started by the launcher for a `group:`, with
    /// their environments in BEAMFLOW_GROUP).
    #[command(hide = true)]
    Group,
    /// Run one node. Started by the launcher with its environment, or by hand with
    /// `--dataflow FILE --id ID` (e.g. on another machine).
    Node {
        /// The node kind.
        kind: String,
        /// Take the node's ports and parameters from this dataflow file.
        #[arg(long, requires = "id")]
        dataflow: Option<PathBuf>,
        /// The node's id in the dataflow file.
        #[arg(long, requires = "dataflow")]
        id: Option<String>,
        /// Zenoh config file (default: the dataflow's `zenoh:`, else Zenoh's defaults).
        #[arg(long)]
        zenoh_config: Option<PathBuf>,
    },
    /// List the built-in node kinds with their ports and schemas.
    Kinds,
    /// Treatment plan nodes: candidates on the SAD sphere around a target, kept if the arm
    /// reaches them within its limits and clear of the room; writes them with the rejections.
    Plan(plan_cli::PlanArgs),
    /// Does tracking pay? The same plan four ways (no motion; tracked and gated; tracked, not
    /// gated; not tracked), each a whole treatment, and one table of the dose to each.
    Compare(compare_cli::CompareArgs),
    /// The arm model by hand: fk, jacobian, gravity, ik, and the report's circle.
    Arm {
        #[command(subcommand)]
        cmd: arm_cli::ArmCmd,
    },
}

fn parse_duration_arg(s: &str) -> Result<std::time::Duration, String> {
    dataflow::parse_duration(s)
}

/// Loads and checks a dataflow, printing the problems; `Err(2)` when it is invalid.
fn load_checked(file: &Path) -> Result<dataflow::Dataflow, u8> {
    check::load(file).map_err(|problems| {
        let name = file.display().to_string();
        for p in &problems {
            eprintln!("{}", p.render(&name));
        }
        eprintln!("{name}: {} problem(s) found", problems.len());
        2
    })
}

fn run() -> anyhow::Result<u8> {
    let cli = Cli::parse();
    match cli.command {
        Cmd::Run {
            file,
            duration,
            timeout,
            zenoh_config,
            open_scope,
            closed_scope: _,
            listen,
            rerun,
            one_process,
            record,
        } => {
            let mut df = match load_checked(&file) {
                Ok(df) => df,
                Err(code) => return Ok(code),
            };
            if one_process {
                // The group's name, apart from every node id.
                let mut name = "one-process".to_owned();
                while df.node(&name).is_some() {
                    name.push('_');
                }
                // One process per machine.
                for n in df.nodes.iter_mut() {
                    let group = match &n.machine {
                        Some(m) => format!("{name}-{m}"),
                        None => name.clone(),
                    };
                    n.group = n.can_share_a_process().then_some(group);
                }
            }
            if let Some(mode) = &rerun {
                rerun_mode::apply(&mut df, mode).map_err(|e| anyhow::anyhow!("--rerun: {e}"))?;
            }
            if let Some(mcap) = &record {
                record::apply(&mut df, mcap, &file)
                    .map_err(|e| anyhow::anyhow!("--record: {e}"))?;
            }
            let opts = launcher::RunOptions {
                duration,
                timeout,
                zenoh_config,
                closed_scope: !open_scope,
                listen,
            };
            Ok(launcher::run(&file, df, opts)? as u8)
        }
        Cmd::Daemon(args) => daemon::run(args),
        Cmd::Topic { run, cmd } => topic::run(cmd, run.as_deref()),
        Cmd::Replay {
            file,
            replace,
            speed,
            duration,
            timeout,
            record,
            rerun,
            open_scope,
        } => {
            let bytes =
                std::fs::read(&file).with_context(|| format!("reading {}", file.display()))?;
            let rec = match replay::read(&bytes) {
                Ok(r) => r,
                Err(why) => {
                    eprintln!("beamflow replay: {}: {why}", file.display());
                    return Ok(2);
                }
            };
            drop(bytes);
            let mut df = match check::check_source(&rec.dataflow, &dataflow::base_dir(&rec.file)) {
                Ok(df) => df,
                Err(problems) => {
                    let name = format!("{} (recorded in {})", rec.file.display(), file.display());
                    for p in &problems {
                        eprintln!("{}", p.render(&name));
                    }
                    return Ok(2);
                }
            };
            let mcap = std::env::current_dir()?.join(&file);
            if let Err(why) = replay::replace(&mut df, &rec, &mcap, &replace, speed) {
                eprintln!("beamflow replay: {why}");
                return Ok(2);
            }
            if let Some(mode) = &rerun {
                rerun_mode::apply(&mut df, mode).map_err(|e| anyhow::anyhow!("--rerun: {e}"))?;
            }
            if let Some(out) = &record {
                record::apply(&mut df, out, &rec.file)
                    .map_err(|e| anyhow::anyhow!("--record: {e}"))?;
            }
            println!(
                "beamflow replay: `{}` from {}, {} played from the recording",
                df.namespace,
                rec.file.display(),
                replace.join(", ")
            );
            let opts = launcher::RunOptions {
                duration: duration.or(rec
                    .run_until_ns
                    .filter(|_| replay::has_clock(&df))
                    .map(std::time::Duration::from_nanos)),
                timeout,
                zenoh_config: None,
                closed_scope: !open_scope,
                listen: Vec::new(),
            };
            Ok(launcher::run(&rec.file, df, opts)? as u8)
        }
        Cmd::Record { file, run, topics } => {
            beamflow_kit::init_tracing();
            let entry = match runs::find(run.as_deref()) {
                Ok(e) => e,
                Err(why) => {
                    eprintln!("beamflow record: {why}");
                    return Ok(2);
                }
            };
            let env = record::env_for(&entry, &file, &topics)
                .map_err(|e| anyhow::anyhow!("beamflow record: {e}"))?;
            let spec = kinds::find("mcap-recorder").context("the mcap-recorder kind")?;
            println!(
                "beamflow record: recording `{}` (pid {}) to {} until it ends or Ctrl-C",
                entry.namespace,
                entry.pid,
                file.display()
            );
            record::stop_with(entry.pid);
            beamflow_kit::run_node(spec, env)?;
            Ok(0)
        }
        Cmd::Rerun { file, out } => {
            let out = out.unwrap_or_else(|| rerun_file::default_out(&file));
            match rerun_file::convert(&file, &out) {
                Ok(c) => {
                    println!(
                        "beamflow rerun: {} messages on {} keys from {} ({} drawn, {} undecodable)",
                        c.messages,
                        c.keys,
                        file.display(),
                        c.drawn,
                        c.undecodable
                    );
                    println!(
                        "beamflow rerun: saved to {} (open it with `rerun {}`)",
                        c.out.display(),
                        c.out.display()
                    );
                    Ok(0)
                }
                Err(e) => {
                    eprintln!("beamflow rerun: {e:#}");
                    Ok(2)
                }
            }
        }
        Cmd::Check { file } => match load_checked(&file) {
            Ok(df) => {
                println!("{}: ok ({} nodes)", file.display(), df.nodes.len());
                Ok(0)
            }
            Err(code) => Ok(code),
        },
        Cmd::Graph { file } => match load_checked(&file) {
            Ok(df) => {
                print!("{}", graph::mermaid(&df));
                Ok(0)
            }
            Err(code) => Ok(code),
        },
        Cmd::Group => {
            beamflow_kit::init_tracing();
            let var = beamflow_kit::env_vars::GROUP;
            let text = std::env::var(var).with_context(|| format!("{var} is not set"))?;
            let envs: Vec<beamflow_kit::NodeEnv> =
                serde_json::from_str(&text).with_context(|| format!("{var} is not valid"))?;
            let members = envs
                .into_iter()
                .map(|env| {
                    let spec = kinds::find(&env.kind).with_context(|| {
                        format!("node `{}`: unknown kind `{}`", env.id, env.kind)
                    })?;
                    Ok((spec, env))
                })
                .collect::<anyhow::Result<Vec<_>>>()?;
            beamflow_kit::run_group(members)?;
            Ok(0)
        }
        Cmd::Node {
            kind,
            dataflow,
            id,
            zenoh_config,
        } => {
            beamflow_kit::init_tracing();
            let spec = kinds::find(&kind).with_context(|| {
                format!(
                    "unknown node kind `{kind}` (known: {})",
                    kinds::names().collect::<Vec<_>>().join(", ")
                )
            })?;
            let mut env = match (dataflow, id) {
                (Some(file), Some(id)) => {
                    let df = match load_checked(&file) {
                        Ok(df) => df,
                        Err(code) => return Ok(code),
                    };
                    let decl = df
                        .node(&id)
                        .with_context(|| format!("{}: no node `{id}`", file.display()))?;
                    anyhow::ensure!(
                        decl.node.as_deref() == Some(kind.as_str()),
                        "node `{id}` of {} is `{}`, not `{kind}`",
                        file.display(),
                        decl.kind_label()
                    );
                    let scope = match &df.zenoh {
                        Some(z) => beamflow_kit::ZenohScope::ConfigFile(
                            dataflow::base_dir(&file)
                                .join(z)
                                .to_string_lossy()
                                .into_owned(),
                        ),
                        None => beamflow_kit::ZenohScope::Default,
                    };
                    let mut env = df
                        .plan_node(decl, &scope)
                        .with_context(|| format!("planning node `{id}`"))?
                        .env;
                    env.dataflow_dir =
                        Some(dataflow::base_dir(&file).to_string_lossy().into_owned());
                    env
                }
                _ => beamflow_kit::NodeEnv::from_process_env()?,
            };
            if let Some(z) = zenoh_config {
                env.zenoh = beamflow_kit::ZenohScope::ConfigFile(z.to_string_lossy().into_owned());
            }
            beamflow_kit::run_node(spec, env)?;
            Ok(0)
        }
        Cmd::Arm { cmd } => match arm_cli::run(cmd) {
            Ok(()) => Ok(0),
            Err(e) if e.is::<arm_cli::UsageError>() => {
                eprintln!("beamflow arm: {e}");
                Ok(2)
            }
            Err(e) => Err(e),
        },
        Cmd::Plan(args) => {
            plan_cli::run(args)?;
            Ok(0)
        }
        Cmd::Compare(args) => {
            compare_cli::run(args)?;
            Ok(0)
        }
        Cmd::Kinds => {
            for k in kinds::all() {
                println!("{}: {}", k.kind, k.summary);
                for p in k.inputs {
                    let req = if p.required { "required" } else { "optional" };
                    println!("  in  {:<10} {:<28} {req}: {}", p.name, p.schema, p.doc);
                }
                for p in k.outputs {
                    println!("  out {:<10} {:<28} {}", p.name, p.schema, p.doc);
                }
            }
            Ok(0)
        }
    }
}

fn main() -> ExitCode {
    match run() {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("beamflow: error: {e:#}");
            ExitCode::from(1)
        }
    }
}
