//! `beamflow run FILE --record FILE.mcap`: an `mcap-recorder` node added to the dataflow,
//! recording every key of the namespace, with the dataflow file attached. `beamflow record
//! FILE.mcap` runs the same node in this process against a dataflow that is already running
//! (found in `crate::runs`), from the sample it joins at until the run ends.

use std::path::Path;

use crate::dataflow::{Dataflow, NodeDecl};

/// Adds the recorder: `mcap` (or `mcap_`, … when that id is taken) writing `mcap` (a relative
/// path is taken against the current directory, as any path on a command line), with `file`
/// (the dataflow) as its attachment.
pub fn apply(df: &mut Dataflow, mcap: &Path, file: &Path) -> Result<(), String> {
    let cwd = std::env::current_dir().map_err(|e| format!("the current directory: {e}"))?;
    let absolute = |p: &Path| {
        if p.is_relative() {
            cwd.join(p)
        } else {
            p.to_path_buf()
        }
    };
    let mut id = "mcap".to_owned();
    while df.node(&id).is_some() {
        id.push('_');
    }
    let decl = serde_json::json!({
        "id": id,
        "node": "mcap-recorder",
        "params": {
            "path": absolute(mcap).display().to_string(),
            "dataflow_file": absolute(file).display().to_string(),
        },
    });
    let decl: NodeDecl = serde_yaml_ng::to_value(decl)
        .and_then(serde_yaml_ng::from_value)
        .map_err(|e| e.to_string())?;
    df.nodes.push(decl);
    Ok(())
}

/// The environment of a recorder joining the running dataflow `entry`: its scope and
/// namespace, the file and `topics`. (Not its launcher's pid: the kit takes that for its
/// parent; [`stop_with`] ends the recording with the run instead.)
pub fn env_for(
    entry: &crate::runs::RunEntry,
    mcap: &Path,
    topics: &[String],
) -> Result<beamflow_kit::NodeEnv, String> {
    let cwd = std::env::current_dir().map_err(|e| format!("the current directory: {e}"))?;
    let id = "beamflow-record".to_owned();
    Ok(beamflow_kit::NodeEnv {
        stats_key: beamflow_kit::NodeEnv::stats_key_of(&entry.namespace, &id),
        id,
        kind: "mcap-recorder".into(),
        namespace: entry.namespace.clone(),
        params: serde_json::json!({
            "path": cwd.join(mcap).display().to_string(),
            "topics": topics,
            "dataflow_file": entry.file,
        }),
        zenoh: entry.scope(),
        launcher_pid: None,
        reliable: entry.lockstep,
        dataflow_dir: Some(cwd.display().to_string()),
        ..Default::default()
    })
}

/// Sends this process SIGTERM (the kit's stop) once the process `pid` is gone: the recording
/// of a running dataflow ends with its launcher.
pub fn stop_with(pid: u32) {
    std::thread::spawn(move || {
        // SAFETY: signal 0 only checks that the process exists.
        while unsafe { libc::kill(pid as i32, 0) } == 0 {
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
        // SAFETY: raising a signal at this process has no memory-safety preconditions.
        unsafe { libc::kill(libc::getpid(), libc::SIGTERM) };
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_recorder_gets_absolute_paths_and_an_id_of_its_own() {
        let mut df: Dataflow =
            serde_yaml_ng::from_str("nodes:\n  - id: mcap\n    node: base-plant\n").expect("df");
        apply(&mut df, Path::new("out/a.mcap"), Path::new("dataflow.yaml")).expect("apply");
        let rec = df.node("mcap_").expect("the recorder");
        assert_eq!(rec.node.as_deref(), Some("mcap-recorder"));
        let cwd = std::env::current_dir().expect("cwd");
        assert_eq!(
            rec.params["path"].as_str(),
            Some(cwd.join("out/a.mcap").display().to_string().as_str())
        );
        assert_eq!(
            rec.params["dataflow_file"].as_str(),
            Some(cwd.join("dataflow.yaml").display().to_string().as_str())
        );
        assert!(rec.is_recorder());
    }
}
