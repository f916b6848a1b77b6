//! `beamflow rerun FILE.mcap [--out FILE.rrd]`: a recording turned into a Rerun recording
//! through the mirror's own code ([`beamflow_node_rerun_mirror::Mirror`]), so one MCAP file
//! serves both replay and viewing.
//!
//! The mirror is set up as the recorded dataflow's `rerun-mirror` node was (its parameters but
//! the sink and summary), or, for a dataflow without one, as `--rerun` would add it (the arm
//! model, the world and the odometry origin of the dataflow's own nodes); paths are taken
//! against the folder the dataflow file was in. Each message is logged in the order it was
//! received, at its simulated stamp (`sim_time`) and its receive time relative to the first
//! (`wall_time`), and decimated as live: the mirror's decimation runs on simulated stamps, so
//! the converted file draws the same samples a live mirror of the same run drew.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use beamflow_messages::MEDIA_TYPE;
use beamflow_node_rerun_mirror::{Mirror, Params, Scene, file_sink};

use crate::{check, dataflow, replay, rerun_mode};

/// What a conversion did.
#[derive(Debug, Clone, PartialEq)]
pub struct Converted {
    /// The `.rrd` written.
    pub out: PathBuf,
    /// Messages read from the recording.
    pub messages: u64,
    /// Keys (channels) among them.
    pub keys: usize,
    /// Samples the mirror drew (after decimation).
    pub drawn: u64,
    /// Samples that did not decode as their schema.
    pub undecodable: u64,
}

/// The default output: the recording's path with the extension `.rrd`.
pub fn default_out(mcap: &Path) -> PathBuf {
    mcap.with_extension("rrd")
}

/// Converts the recording at `mcap` into the Rerun recording `out`.
pub fn convert(mcap: &Path, out: &Path) -> anyhow::Result<Converted> {
    let bytes = std::fs::read(mcap).with_context(|| format!("reading {}", mcap.display()))?;
    let rec = replay::read(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", mcap.display()))?;
    let base = dataflow::base_dir(&rec.file);
    let df = check::check_source(&rec.dataflow, &base).map_err(|problems| {
        let name = format!("{} (recorded in {})", rec.file.display(), mcap.display());
        let text: Vec<String> = problems.iter().map(|p| p.render(&name)).collect();
        anyhow::anyhow!("the recorded dataflow does not load:\n{}", text.join("\n"))
    })?;
    let mut yaml = df
        .nodes
        .iter()
        .find(|n| n.node.as_deref() == Some("rerun-mirror"))
        .and_then(|n| n.params.as_mapping().cloned())
        .unwrap_or_else(|| rerun_mode::mirror_params(&df));
    for live_only in ["sink", "summary_path"] {
        yaml.remove(live_only);
    }
    let params = Params::parse(&serde_json::to_value(&yaml)?)
        .map_err(|e| anyhow::anyhow!("the recorded mirror's parameters: {e}"))?;
    let resolve = |f: &str| {
        let p = Path::new(f);
        if p.is_relative() {
            base.join(p)
        } else {
            p.to_path_buf()
        }
    };
    let mut scene = Scene::load(&params, resolve)?;
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let stream =
        rerun::RecordingStreamBuilder::new("beamflow").set_sinks((file_sink(out, true)?,))?;
    let mut mirror = Mirror::new(stream, &rec.namespace, scene.model.take(), &params);
    scene.send(&mirror)?;
    let mut first_log = None;
    let mut messages = 0u64;
    for m in mcap::MessageStream::new(&bytes)? {
        let m = m.with_context(|| format!("reading the messages of {}", mcap.display()))?;
        let meta = &m.channel.metadata;
        let key = meta
            .get("zenoh_key")
            .cloned()
            .unwrap_or_else(|| format!("{}/{}", rec.namespace, m.channel.topic));
        let encoding = meta.get("encoding").cloned().unwrap_or_else(|| {
            let schema = m.channel.schema.as_ref().map(|s| s.name.as_str());
            format!("{MEDIA_TYPE};{}", schema.unwrap_or(""))
        });
        let t0 = *first_log.get_or_insert(m.log_time);
        mirror.set_wall_time(Duration::from_nanos(m.log_time.saturating_sub(t0)));
        mirror.sample(&key, &encoding, &m.data)?;
        messages += 1;
    }
    mirror.draw_last()?;
    mirror.stream().flush_blocking()?;
    let drawn = mirror.counts.values().map(|c| c.drawn).sum();
    let undecodable = mirror.counts.values().map(|c| c.undecodable).sum();
    Ok(Converted {
        out: out.to_path_buf(),
        messages,
        keys: mirror.counts.len(),
        drawn,
        undecodable,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_output_sits_next_to_the_recording() {
        assert_eq!(
            default_out(Path::new("out/run.mcap")),
            PathBuf::from("out/run.rrd")
        );
    }

    #[test]
    fn a_file_that_is_not_a_recording_is_a_clear_error() {
        let dir = std::env::temp_dir().join(format!("beamflow-rerun-file-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let bad = dir.join("bad.mcap");
        std::fs::write(&bad, b"not an mcap file").expect("write");
        let err = convert(&bad, &dir.join("bad.rrd")).expect_err("not a recording");
        assert!(
            err.to_string().contains("not a readable MCAP file"),
            "{err}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
