//! Helpers of the end-to-end tests: real `beamflow` processes, real Zenoh sessions.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The `beamflow` binary under test.
pub fn beamflow() -> &'static str {
    env!("CARGO_BIN_EXE_beamflow")
}

/// The probe example (a third-party `command:` node), built next to the binary by `cargo test`.
pub fn probe() -> PathBuf {
    let p = Path::new(beamflow())
        .parent()
        .expect("bin dir")
        .join("examples/probe");
    assert!(
        p.exists(),
        "{} is missing: `cargo test` builds examples; run the full test command",
        p.display()
    );
    p
}

/// Whether this suite runs every dataflow with `--one-process` (`BEAMFLOW_TEST_ONE_PROCESS=1`;
/// the README gives the command for the tracking and mapping suites).
pub fn one_process_suite() -> bool {
    std::env::var("BEAMFLOW_TEST_ONE_PROCESS").is_ok_and(|v| v == "1")
}

/// A scratch folder for one test's dataflow files and outputs.
pub struct Scratch(tempfile::TempDir);

impl Scratch {
    pub fn new() -> Self {
        Scratch(tempfile::tempdir().expect("tempdir"))
    }

    pub fn path(&self, name: &str) -> PathBuf {
        self.0.path().join(name)
    }

    /// The JSON file `name` the run wrote here (a summary), parsed.
    pub fn json(&self, name: &str) -> serde_json::Value {
        let text =
            std::fs::read_to_string(self.path(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("{name}: {e}"))
    }

    /// Writes `text` with `{probe}` replaced by the probe's path.
    pub fn write(&self, name: &str, text: &str) -> PathBuf {
        let p = self.path(name);
        let text = text.replace("{probe}", &probe().to_string_lossy());
        std::fs::write(&p, text).expect("write");
        p
    }
}

/// Runs `beamflow ARGS` to completion.
pub fn beamflow_cmd(args: &[&str]) -> Output {
    Command::new(beamflow())
        .args(args)
        .output()
        .expect("run beamflow")
}

/// A running `beamflow run` whose stdout is collected line by line.
pub struct Running {
    pub child: Child,
    lines: Arc<Mutex<Vec<String>>>,
    rx: mpsc::Receiver<String>,
    stderr: Arc<Mutex<Vec<String>>>,
}

impl Running {
    pub fn start(file: &Path, args: &[&str]) -> Self {
        Self::start_env(file, args, &[])
    }

    /// As [`Running::start`], with extra environment variables.
    pub fn start_env(file: &Path, args: &[&str], env: &[(&str, &str)]) -> Self {
        let mut cmd = Command::new(beamflow());
        cmd.envs(env.iter().copied());
        Self::start_with(cmd, file, args)
    }

    /// As [`Running::start`] in network namespace `netns` (`ip netns exec`, which execs).
    pub fn start_in(netns: &str, file: &Path, args: &[&str]) -> Self {
        Self::start_in_env(netns, &[], file, args)
    }

    /// [`Running::start_in`] with `env` added to the launcher's environment.
    pub fn start_in_env(netns: &str, env: &[(&str, &Path)], file: &Path, args: &[&str]) -> Self {
        let mut cmd = Command::new("ip");
        cmd.args(["netns", "exec", netns, beamflow()])
            .envs(env.iter().copied());
        Self::start_with(cmd, file, args)
    }

    /// `cmd` (the `beamflow` to run) with `run FILE ARGS`, its output collected.
    fn start_with(mut cmd: Command, file: &Path, args: &[&str]) -> Self {
        let mut child = cmd
            .arg("run")
            .arg(file)
            .args(args)
            .args(
                (one_process_suite() && !args.contains(&"--one-process"))
                    .then_some("--one-process"),
            )
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn beamflow run");
        let lines = Arc::new(Mutex::new(Vec::new()));
        let (tx, rx) = mpsc::channel();
        let out = child.stdout.take().expect("stdout");
        let sink = lines.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                sink.lock().expect("lines").push(line.clone());
                let _ = tx.send(line);
            }
        });
        let stderr = Arc::new(Mutex::new(Vec::new()));
        let err = child.stderr.take().expect("stderr");
        let sink = stderr.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                sink.lock().expect("lines").push(line);
            }
        });
        Running {
            child,
            lines,
            rx,
            stderr,
        }
    }

    /// Waits for a stdout line matching `pred` (new lines only).
    pub fn wait_line(&self, timeout: Duration, pred: impl Fn(&str) -> bool) -> String {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.rx.recv_timeout(left) {
                Ok(line) if pred(&line) => return line,
                Ok(_) => {}
                Err(_) => panic!(
                    "no matching line within {timeout:?}; stdout so far:\n{}\nstderr:\n{}",
                    self.stdout(),
                    self.stderr()
                ),
            }
        }
    }

    /// The Zenoh endpoint of the run's isolated scope, from its first line.
    pub fn endpoint(&self) -> String {
        let line = self.wait_line(Duration::from_secs(20), |l| {
            l.contains("isolated zenoh scope")
        });
        line.rsplit(' ').next().expect("endpoint").to_owned()
    }

    /// A line of stdout matching `pred`, already printed or the next one that is (it does not
    /// consume the lines [`Running::wait_line`] waits for).
    pub fn find_line(&self, timeout: Duration, pred: impl Fn(&str) -> bool) -> String {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(l) = self.lines.lock().expect("lines").iter().find(|l| pred(l)) {
                return l.clone();
            }
            if Instant::now() >= deadline {
                panic!(
                    "no matching line within {timeout:?}; stdout so far:\n{}\nstderr:\n{}",
                    self.stdout(),
                    self.stderr()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The Zenoh config file (with credentials) that the tools use to join the run's closed
    /// scope: read everything, put nothing.
    pub fn tools_config(&self) -> PathBuf {
        let line = self.find_line(Duration::from_secs(20), |l| {
            l.starts_with("beamflow: tools join with ")
        });
        PathBuf::from(line.rsplit(' ').next().expect("path"))
    }

    /// The Zenoh config file with the credentials of `user` (a node id, `group.<name>`,
    /// `beamflow-tools` or `ros2`) in the run's closed scope.
    pub fn config_of(&self, user: &str) -> PathBuf {
        let line = self.find_line(Duration::from_secs(20), |l| {
            l.starts_with("beamflow: scope closed:")
        });
        let dir = line.rsplit(' ').next().expect("credentials folder");
        Path::new(dir).join(format!("{user}.json5"))
    }

    /// The Zenoh config file (with its credentials) of external node `id`.
    pub fn external_config(&self, id: &str) -> PathBuf {
        let head = format!("beamflow: node `{id}` is external");
        let line = self.find_line(Duration::from_secs(30), |l| {
            l.starts_with(&head) && l.contains("joins with ")
        });
        PathBuf::from(line.rsplit(' ').next().expect("path"))
    }

    /// Waits until `n` nodes reported their start; their pids by node id.
    pub fn wait_started(&self, n: usize) -> std::collections::HashMap<String, i32> {
        let mut pids = std::collections::HashMap::new();
        while pids.len() < n {
            let line = self.wait_line(Duration::from_secs(60), |l| {
                l.starts_with("beamflow: started node")
            });
            let id = line.split('`').nth(1).expect("id").to_owned();
            let pid = line.rsplit(' ').next().and_then(|p| p.parse().ok());
            pids.insert(id, pid.expect("pid"));
        }
        pids
    }

    /// Waits until `n` nodes reported their pid; returns the pids.
    pub fn wait_pids(&self, n: usize) -> Vec<u32> {
        let mut pids = Vec::new();
        while pids.len() < n {
            let line = self.wait_line(Duration::from_secs(20), |l| {
                l.starts_with("beamflow: started node")
            });
            pids.push(
                line.rsplit(' ')
                    .next()
                    .and_then(|p| p.parse().ok())
                    .expect("pid"),
            );
        }
        pids
    }

    pub fn signal(&self, sig: i32) {
        // SAFETY: kill has no memory-safety preconditions.
        unsafe {
            libc::kill(self.child.id() as i32, sig);
        }
    }

    /// Runs `file` with `args` to its end (at most `timeout`), asserting that it exits 0 (its
    /// standard error in the message if not); the finished run, for its output.
    pub fn to_end(file: &Path, args: &[&str], timeout: Duration) -> Self {
        let mut run = Self::start(file, args);
        assert_eq!(run.wait(timeout), Some(0), "{}", run.stderr());
        run
    }

    /// Waits for the launcher to exit (at most `timeout`), returning its exit code.
    pub fn wait(&mut self, timeout: Duration) -> Option<i32> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait().expect("try_wait") {
                // Let the reader threads drain the pipes.
                std::thread::sleep(Duration::from_millis(50));
                return status.code();
            }
            if Instant::now() > deadline {
                panic!(
                    "beamflow run did not exit within {timeout:?}; stdout:\n{}",
                    self.stdout()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    pub fn stdout(&self) -> String {
        self.lines.lock().expect("lines").join("\n")
    }

    pub fn stderr(&self) -> String {
        self.stderr.lock().expect("lines").join("\n")
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        // Never leave a run behind: its nodes follow the launcher (PR_SET_PDEATHSIG).
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Whether process `pid` is alive (a zombie counts as dead).
pub fn alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => {
            // The state follows the parenthesised command name.
            let state = stat
                .rsplit(')')
                .next()
                .and_then(|s| s.split_whitespace().next());
            !matches!(state, Some("Z") | Some("X"))
        }
        Err(_) => false,
    }
}

/// Reads a JSON-lines file written by the probe.
pub fn read_jsonl(path: &Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines()
        .map(|l| serde_json::from_str(l).expect("json line"))
        .collect()
}

/// A Zenoh session of the test itself, joined to a run's closed scope with the credentials of
/// the config file `config` ([`Running::tools_config`], [`Running::external_config`]).
pub async fn join_with(config: &Path) -> zenoh::Session {
    let config = zenoh::Config::from_file(config).expect("zenoh config file");
    zenoh::open(config).await.expect("open zenoh")
}

/// A Zenoh session of the test itself, joined to a run's open scope (`--open-scope`).
pub async fn join_scope(endpoint: &str) -> zenoh::Session {
    let mut config = zenoh::Config::default();
    config.insert_json5("mode", "\"peer\"").expect("mode");
    config
        .insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]"))
        .expect("connect");
    config
        .insert_json5("scouting/multicast/enabled", "false")
        .expect("scouting");
    zenoh::open(config).await.expect("open zenoh")
}

/// `[x, y, z]` of a JSON array of numbers.
pub fn vec3(v: &serde_json::Value) -> [f64; 3] {
    let a = v.as_array().expect("array");
    [0, 1, 2].map(|i| a[i].as_f64().expect("number"))
}

/// The shipped `dataflow.yaml` (both systems and the mirror) with every path made absolute and
/// its outputs (`out/`) in `s`.
pub fn default_dataflow_in(s: &Scratch) -> String {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    std::fs::read_to_string(root.join("dataflow.yaml"))
        .expect("dataflow.yaml")
        .replace("models/", &format!("{}/models/", root.display()))
        .replace("worlds/", &format!("{}/worlds/", root.display()))
        .replace(
            "out/",
            &format!("{}/", s.path("x").parent().expect("dir").display()),
        )
}

/// A shipped file under `dataflows/` as a test runs it: the data folders it names
/// (`../models/`, `../worlds/`, `../data/`, `../rooms/`, `../plans/`) made absolute, and its outputs (`../out/<dir>/`)
/// put straight into `s`, so parallel tests never share an output and none writes into the
/// source tree.
pub fn shipped_dataflow_in(s: &Scratch, name: &str) -> String {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut text = std::fs::read_to_string(root.join("dataflows").join(name)).expect(name);
    for data in ["models", "worlds", "data", "rooms", "plans"] {
        text = text.replace(
            &format!("../{data}/"),
            &format!("{}/{data}/", root.display()),
        );
    }
    let scratch = format!("{}/", s.path("x").parent().expect("dir").display());
    let mut out = String::with_capacity(text.len());
    let mut rest = text.as_str();
    while let Some(at) = rest.find("../out/") {
        out.push_str(&rest[..at]);
        let after = &rest[at + "../out/".len()..];
        // `../out/<dir>/file` → `<scratch>/file`; `../out/file` → `<scratch>/file`.
        let skip = match after.find(['/', '\n', ' ']) {
            Some(i) if after.as_bytes()[i] == b'/' => i + 1,
            _ => 0,
        };
        out.push_str(&scratch);
        rest = &after[skip..];
    }
    out.push_str(rest);
    out
}

/// `text`, the shipped tracking dataflow, in real time: the plant paced by the wall clock, the
/// PID and the tracker answering what they have (`lockstep: false`).
pub fn realtime_tracking(text: &str) -> String {
    let text = text
        .replace("time: lockstep", "time: realtime")
        .replace(
            "      omega_rad_s: 100\n",
            "      omega_rad_s: 100\n      lockstep: false\n",
        )
        .replace(
            "      position_gain: 30 ",
            "      lockstep: false\n      position_gain: 30 ",
        );
    assert_eq!(text.matches("lockstep: false").count(), 2, "{text}");
    assert!(text.contains("time: realtime"));
    text
}

/// `text` (a dataflow file) without node `id`'s entry (from its `  - id:` line to the next).
pub fn without_node(text: &str, id: &str) -> String {
    let start = text
        .find(&format!("  - id: {id}\n"))
        .unwrap_or_else(|| panic!("no node `{id}`"));
    let end = text[start + 1..]
        .find("\n  - id: ")
        .map_or(text.len(), |i| start + 1 + i + 1);
    // A comment block just above the entry belongs to it.
    let mut cut = start;
    while let Some(prev) = text[..cut].trim_end_matches('\n').rfind('\n') {
        if text[prev + 1..cut].trim_start().starts_with('#') {
            cut = prev + 1;
        } else {
            break;
        }
    }
    format!("{}{}", &text[..cut], &text[end..])
}

/// Runs a helper script of `tests/py/` with the tests' Python; its stdout, or a panic with its
/// output.
pub fn python_tool(script: &str, args: &[&std::ffi::OsStr]) -> Vec<u8> {
    let python = std::env::var("BEAMFLOW_PYTHON").unwrap_or_else(|_| "python3".to_owned());
    let out = Command::new(python)
        .arg(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("tests/py")
                .join(script),
        )
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("{script}: {e}"));
    assert!(
        out.status.success(),
        "{script}: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}

/// Summary fields that measure the wall clock (or name a scratch path), not the run.
pub const WALL: &[&str] = &[
    "wall_s",
    "loop_wall_s",
    "real_time_factor",
    "realtime_factor",
    "tick_latency_us",
    "elapsed_s",
    "wall_time_s",
    "saved",
    "path",
];

pub fn sim_only(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(m) => {
            m.retain(|k, _| !WALL.contains(&k.as_str()));
            m.values_mut().for_each(sim_only);
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(sim_only),
        _ => {}
    }
}

/// The leaves where `a` and `b` differ, as `path: a ≠ b`.
pub fn differences(
    path: &str,
    a: &serde_json::Value,
    b: &serde_json::Value,
    out: &mut Vec<String>,
) {
    match (a, b) {
        (serde_json::Value::Object(x), serde_json::Value::Object(y)) => {
            for k in x.keys().chain(y.keys().filter(|k| !x.contains_key(*k))) {
                let null = serde_json::Value::Null;
                let (va, vb) = (x.get(k).unwrap_or(&null), y.get(k).unwrap_or(&null));
                differences(&format!("{path}/{k}"), va, vb, out);
            }
        }
        _ if a != b => out.push(format!("{path}: {a} ≠ {b}")),
        _ => {}
    }
}

/// Compares the output files of two runs: `.tum`, `.pgm` and map `.yaml` byte for byte,
/// `.json` summaries without their wall-clock fields. Returns how many were compared.
pub fn the_same(what: &str, a: &Scratch, b: &Scratch, expect: &[&str]) -> usize {
    let mut compared = 0;
    for file in expect {
        let (x, y) = (a.path(file), b.path(file));
        let (bx, by) = (
            std::fs::read(&x).unwrap_or_else(|e| panic!("{}: {e}", x.display())),
            std::fs::read(&y).unwrap_or_else(|e| panic!("{}: {e}", y.display())),
        );
        assert!(!bx.is_empty(), "{file} is empty");
        if file.ends_with(".json") {
            let mut jx: serde_json::Value = serde_json::from_slice(&bx).expect("json");
            let mut jy: serde_json::Value = serde_json::from_slice(&by).expect("json");
            sim_only(&mut jx);
            sim_only(&mut jy);
            let mut diff = Vec::new();
            differences("", &jx, &jy, &mut diff);
            assert!(
                diff.is_empty(),
                "{what}: {file} differs: {}",
                diff.join("; ")
            );
        } else {
            assert!(bx == by, "{what}: {file} differs");
        }
        compared += 1;
    }
    compared
}

/// The entry of port `port` (as the report writes it: `effort ←`, `state →`) in node `node`'s
/// line of a run's final report: `"2997 received, silent 1× (…)"`.
pub fn report_entry(report: &str, node: &str, port: &str) -> String {
    let line = report
        .lines()
        .find(|l| l.trim_start().starts_with(&format!("{node} ")) && l.contains(port))
        .unwrap_or_else(|| panic!("no `{node}` line with `{port}` in the report:\n{report}"));
    line.split(&format!("{port} "))
        .nth(1)
        .and_then(|e| e.split(';').next())
        .unwrap_or_default()
        .trim()
        .to_owned()
}
