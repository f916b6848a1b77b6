//! The layers hold by construction (ARCHITECTURE.md, "Crates by layer"): read from
//! `cargo metadata`, no node crate depends on another node crate, and no library crate
//! (`messages`, `robots`, `slam`, the kit) depends on a node crate, in any kind of dependency
//! (normal, build or dev). Only the binary (`beamflow`, the registry of kinds) sees them all.

use std::collections::BTreeMap;

#[test]
fn no_node_crate_depends_on_another_and_libraries_sit_below_nodes() {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_owned());
    let out = std::process::Command::new(cargo)
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo metadata");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    let packages = meta["packages"].as_array().expect("packages");
    let deps: BTreeMap<String, Vec<String>> = packages
        .iter()
        .map(|p| {
            let name = p["name"].as_str().expect("name").to_owned();
            let on = p["dependencies"]
                .as_array()
                .expect("dependencies")
                .iter()
                .filter_map(|d| d["name"].as_str())
                .filter(|d| d.starts_with("beamflow"))
                .map(str::to_owned)
                .collect();
            (name, on)
        })
        .collect();
    let is_node = |n: &str| n.starts_with("beamflow-node-");
    let libraries = [
        "beamflow-messages",
        "beamflow-robots",
        "beamflow-slam",
        "beamflow-treatment",
        "beamflow-dose",
        "beamflow-kit",
    ];
    assert!(
        deps.keys().filter(|n| is_node(n)).count() >= 10,
        "the node crates: {deps:?}"
    );
    for lib in libraries {
        assert!(deps.contains_key(lib), "{lib} is a workspace member");
    }
    let mut wrong = Vec::new();
    for (crate_name, on) in &deps {
        for d in on {
            let node_on_node = is_node(crate_name) && is_node(d);
            let library_on_node = libraries.contains(&crate_name.as_str()) && is_node(d);
            if node_on_node || library_on_node {
                wrong.push(format!("{crate_name} → {d}"));
            }
        }
    }
    assert!(wrong.is_empty(), "layering broken: {wrong:?}");
    // The wire and the models know nothing of Zenoh or Rerun.
    for pure in [
        "beamflow-messages",
        "beamflow-robots",
        "beamflow-slam",
        "beamflow-treatment",
    ] {
        let p = packages
            .iter()
            .find(|p| p["name"] == pure)
            .expect("package");
        let names: Vec<&str> = p["dependencies"]
            .as_array()
            .expect("deps")
            .iter()
            .filter_map(|d| d["name"].as_str())
            .collect();
        for forbidden in ["zenoh", "rerun", "tokio", "beamflow-kit"] {
            assert!(!names.contains(&forbidden), "{pure} depends on {forbidden}");
        }
    }
}

/// Long files mix seams (issue 12): no source file of the workspace holds more than
/// `MAX_LINES` lines before its unit tests (the first `#[cfg(test)]` at the start of a line).
/// Integration tests, benchmarks and build output are not counted.
#[test]
fn no_source_file_is_over_500_lines_outside_its_tests() {
    const MAX_LINES: usize = 500;
    fn walk(dir: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let p = e.path();
            let name = e.file_name().to_string_lossy().into_owned();
            if p.is_dir() {
                let skipped = ["target", "tests", "benches", "out", ".git", "node_modules"];
                if !skipped.contains(&name.as_str()) && !name.starts_with('.') {
                    walk(&p, out);
                }
            } else if name.ends_with(".rs") {
                out.push(p);
            }
        }
    }
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    for top in [
        "src",
        "nodes",
        "messages",
        "robots",
        "slam",
        "treatment",
        "dose",
    ] {
        walk(&root.join(top), &mut files);
    }
    assert!(files.len() >= 40, "found only {} source files", files.len());
    let mut long = Vec::new();
    for f in &files {
        let text = std::fs::read_to_string(f).expect("read a source file");
        let lines = text
            .lines()
            .take_while(|l| !l.starts_with("#[cfg(test)]"))
            .count();
        if lines > MAX_LINES {
            long.push(format!("{} ({lines} lines)", f.display()));
        }
    }
    assert!(long.is_empty(), "files over {MAX_LINES} lines: {long:?}");
}
