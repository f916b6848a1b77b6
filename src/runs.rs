//! The registry of running dataflows, so that `beamflow topic` finds a run by its namespace:
//! each launcher writes `<dir>/<pid>.json` (its namespace, the scope to connect to, the
//! dataflow file) once its scope is open, and removes it when the run ends. `<dir>` is
//! `$BEAMFLOW_RUNS_DIR`, else `$XDG_RUNTIME_DIR/beamflow/runs`, else
//! `/tmp/beamflow-<uid>/runs`. An entry whose launcher is gone (killed with SIGKILL) is
//! skipped and removed by the next reader.

use std::path::{Path, PathBuf};

use beamflow_kit::ZenohScope;
use serde::{Deserialize, Serialize};

/// One running dataflow.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RunEntry {
    /// The dataflow's namespace (the first segment of its keys).
    pub namespace: String,
    /// Zenoh endpoints of its scope (`tcp/127.0.0.1:PORT`); empty when it joined a network
    /// of its own (`zenoh_config`).
    pub connect: Vec<String>,
    /// The Zenoh config file a tool joins with instead, if any: the tools' credentials of a
    /// closed scope, or the network the run joined (`--zenoh-config`).
    pub zenoh_config: Option<String>,
    /// The launcher's pid.
    pub pid: u32,
    /// The dataflow file.
    pub file: String,
    /// The run is lockstep (no clock paced by the wall clock).
    #[serde(default)]
    pub lockstep: bool,
}

impl RunEntry {
    /// The scope a tool joins to see this run.
    pub fn scope(&self) -> ZenohScope {
        match &self.zenoh_config {
            Some(c) => ZenohScope::ConfigFile(c.clone()),
            None => ZenohScope::Connect(self.connect.clone()),
        }
    }
}

/// The registry's folder.
pub fn dir() -> PathBuf {
    if let Some(d) = std::env::var_os("BEAMFLOW_RUNS_DIR") {
        return PathBuf::from(d);
    }
    if let Some(d) = std::env::var_os("XDG_RUNTIME_DIR") {
        return Path::new(&d).join("beamflow/runs");
    }
    // SAFETY: getuid has no preconditions.
    let uid = unsafe { libc::getuid() };
    PathBuf::from(format!("/tmp/beamflow-{uid}/runs"))
}

/// A run's entry, removed when dropped.
pub struct Registered(PathBuf);

impl Drop for Registered {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
        let _ = std::fs::remove_dir_all(self.0.with_extension("state"));
    }
}

/// The folder node `id` of this launcher's run keeps what it needs across its restarts in
/// (`BEAMFLOW_STATE_DIR`, `beamflow_kit::Keep`): `<dir>/<pid>.state/<id>`, removed with the
/// run's entry.
pub fn state_dir(id: &str) -> PathBuf {
    dir().join(format!("{}.state", std::process::id())).join(id)
}

/// Writes this launcher's entry (best effort: a run goes on without one, with a warning).
pub fn register(entry: &RunEntry) -> Option<Registered> {
    let dir = dir();
    let path = dir.join(format!("{}.json", entry.pid));
    let written = std::fs::create_dir_all(&dir).and_then(|_| {
        let tmp = dir.join(format!(".{}.json", entry.pid));
        std::fs::write(&tmp, serde_json::to_vec(entry).unwrap_or_default())?;
        std::fs::rename(&tmp, &path)
    });
    match written {
        Ok(()) => Some(Registered(path)),
        Err(e) => {
            println!(
                "beamflow: warning: could not register the run in {} ({e}); `beamflow topic` will not find it",
                dir.display()
            );
            None
        }
    }
}

/// Whether process `pid` exists.
pub fn alive(pid: u32) -> bool {
    // SAFETY: signal 0 only checks that the process exists.
    unsafe { libc::kill(pid as i32, 0) == 0 }
}

/// Every running dataflow, oldest first; entries of dead launchers are removed.
pub fn list() -> Vec<RunEntry> {
    let Ok(read) = std::fs::read_dir(dir()) else {
        return Vec::new();
    };
    let mut runs = Vec::new();
    for f in read.flatten() {
        let path = f.path();
        if path.extension().is_none_or(|e| e != "json")
            || path
                .file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with('.'))
        {
            continue;
        }
        let Some(entry) = std::fs::read(&path)
            .ok()
            .and_then(|b| serde_json::from_slice::<RunEntry>(&b).ok())
        else {
            continue;
        };
        if alive(entry.pid) {
            runs.push(entry);
        } else {
            let _ = std::fs::remove_file(&path);
            let _ = std::fs::remove_dir_all(path.with_extension("state"));
        }
    }
    runs.sort_by_key(|r| r.pid);
    runs
}

/// The run to inspect: the one of namespace `name`, or the only one running.
pub fn find(name: Option<&str>) -> Result<RunEntry, String> {
    let runs = list();
    let names = || {
        runs.iter()
            .map(|r| format!("`{}` (pid {}, {})", r.namespace, r.pid, r.file))
            .collect::<Vec<_>>()
            .join(", ")
    };
    match name {
        Some(n) => {
            let mut of: Vec<&RunEntry> = runs.iter().filter(|r| r.namespace == n).collect();
            match of.len() {
                0 if runs.is_empty() => Err(format!(
                    "no dataflow is running (registry {})",
                    dir().display()
                )),
                0 => Err(format!(
                    "no running dataflow has namespace `{n}`; running: {}",
                    names()
                )),
                1 => Ok(of.remove(0).clone()),
                _ => Err(format!(
                    "{} runs have namespace `{n}`: {}; stop one",
                    of.len(),
                    names()
                )),
            }
        }
        None => match runs.len() {
            0 => Err(format!(
                "no dataflow is running (registry {})",
                dir().display()
            )),
            1 => Ok(runs[0].clone()),
            _ => Err(format!(
                "{} dataflows are running: {}; name one with --run NAMESPACE",
                runs.len(),
                names()
            )),
        },
    }
}
