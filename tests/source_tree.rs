//! Runs write under `out/`, never into the source tree (issue 12): every shipped dataflow is run
//! briefly from the checkout, as a user runs it, and `git status --porcelain` must read the same
//! after as before.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};

use common::*;

fn git_status(root: &Path) -> Option<String> {
    let out = Command::new("git")
        .args(["status", "--porcelain", "--untracked-files=all"])
        .current_dir(root)
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).into_owned())
}

#[test]
fn running_each_shipped_dataflow_leaves_the_source_tree_as_it_was() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let Some(before) = git_status(root) else {
        eprintln!("skipped: {} is not a git checkout", root.display());
        return;
    };
    let mut files = vec![root.join("dataflow.yaml")];
    let mut shipped: Vec<_> = std::fs::read_dir(root.join("dataflows"))
        .expect("dataflows/")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "yaml"))
        .collect();
    shipped.sort();
    files.extend(shipped);
    assert!(files.len() >= 6, "{files:?}");
    // `command: [python3, …]` nodes need the tests' Python (cbor2, zenoh) first on the PATH.
    let mut path = std::env::var_os("PATH").unwrap_or_default();
    if let Some(bin) = std::env::var_os("BEAMFLOW_PYTHON")
        .map(std::path::PathBuf::from)
        .and_then(|p| p.parent().map(Path::to_path_buf))
    {
        let mut dirs = vec![bin];
        dirs.extend(std::env::split_paths(&path));
        path = std::env::join_paths(dirs).expect("PATH");
    }
    for file in &files {
        // From the checkout, as the README runs them; standard input is not a terminal.
        let out = Command::new(beamflow())
            .arg("run")
            .arg(file)
            .args(["--for", "2s", "--timeout", "120s"])
            .current_dir(root)
            .env("PATH", &path)
            .stdin(Stdio::null())
            .output()
            .expect("beamflow run");
        assert!(
            out.status.success(),
            "{}: {}{}",
            file.display(),
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        let after = git_status(root).expect("git status");
        assert_eq!(
            after,
            before,
            "running {} changed the source tree (git status --porcelain)",
            file.display()
        );
    }
}
