//! `beamflow check` on one broken file per mistake (under `tests/dataflows/broken/`), and on
//! every dataflow the project ships.
//!
//! Each broken file's first line says what must be reported:
//! `# expect: LINE:COL | fragment | fragment ...` — the diagnostic must be at that position and
//! contain every fragment.

mod common;

use std::path::{Path, PathBuf};

use common::beamflow_cmd;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn yaml_files(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "yaml"))
        .collect();
    files.sort();
    files
}

#[test]
fn each_broken_file_reports_its_mistake_at_its_line_and_column() {
    let files = yaml_files(&root().join("tests/dataflows/broken"));
    assert!(files.len() >= 12, "one file per mistake: {}", files.len());
    for file in files {
        let text = std::fs::read_to_string(&file).expect("read");
        let expect = text
            .lines()
            .next()
            .and_then(|l| l.strip_prefix("# expect: "))
            .unwrap_or_else(|| panic!("{}: no `# expect:` line", file.display()));
        let mut parts = expect.split(" | ");
        let at = parts.next().expect("position");
        let name = file.to_string_lossy();
        let out = beamflow_cmd(&["check", &name]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{name}: exit code\n{stderr}");
        let located = format!("{name}:{at}: error: ");
        let line = stderr
            .lines()
            .find(|l| l.starts_with(&located))
            .unwrap_or_else(|| panic!("{name}: no diagnostic at {at}:\n{stderr}"));
        // The fragments may be in the message or its hint (the next line).
        let block = &stderr[stderr.find(line).expect("line")..];
        let block: String = block.lines().take(2).collect::<Vec<_>>().join("\n");
        for fragment in parts {
            assert!(
                block.contains(fragment),
                "{name}: `{fragment}` not in:\n{block}"
            );
        }
    }
}

#[test]
fn every_shipped_dataflow_passes() {
    let mut files = vec![root().join("dataflow.yaml")];
    files.extend(yaml_files(&root().join("dataflows")));
    assert!(files.len() >= 2);
    for file in files {
        let out = beamflow_cmd(&["check", &file.to_string_lossy()]);
        assert!(
            out.status.success(),
            "{}:\n{}",
            file.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

#[test]
fn graph_draws_every_node_and_wire() {
    let file = root().join("tests/dataflows/broken/../../../dataflows/tracking-circle.yaml");
    let out = beamflow_cmd(&["graph", &file.to_string_lossy()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.starts_with("flowchart LR"), "{text}");
    assert!(
        text.contains("target[\"<b>target</b><br/><i>target-motion</i>\"]"),
        "{text}"
    );
    assert!(
        text.contains("target -->|\"truth → target<br/>Target/v1\"| logger"),
        "{text}"
    );
}
