//! `beamflow run FILE --rerun MODE`: where the Rerun mirror sends the recording, whatever the
//! dataflow file says.
//!
//! - `save:FILE.rrd` — a recording file (a relative path is taken against the current
//!   directory, as any path on a command line: `save:out/a.rrd` run from the repository writes
//!   `out/a.rrd` there, whichever folder the dataflow file is in);
//! - `connect[:ADDR]` — a running viewer (default `rerun+http://127.0.0.1:9876/proxy`, the
//!   viewer's standard local gRPC address);
//! - `spawn` — start the `rerun` viewer from PATH (a clear message if it is not installed);
//! - `web[:PORT]` — serve the web viewer from the mirror itself (rerun's `web_viewer` feature)
//!   on PORT (default: a free one) and print its URL: live viewing with nothing installed;
//! - `off` — no mirror.
//!
//! The dataflow's `rerun-mirror` nodes get the new `sink`; a dataflow without one gets a mirror
//! node `rerun`, configured from the dataflow itself: the arm model of its `arm-plant`, the
//! world of its `base-plant`, the odometry origin from its `grid-mapper`'s `initial_pose`.

use crate::dataflow::{Dataflow, NodeDecl};

/// The viewer's standard local gRPC address.
pub const DEFAULT_VIEWER: &str = "rerun+http://127.0.0.1:9876/proxy";

/// A parsed `--rerun` mode.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RerunMode {
    /// Write a `.rrd`.
    Save(String),
    /// Stream to a viewer.
    Connect(String),
    /// Spawn the viewer.
    Spawn,
    /// Serve the web viewer on this HTTP port (0: a free one).
    Web(u16),
    /// No mirror.
    Off,
}

/// Parses `save:FILE`, `connect[:ADDR]`, `spawn`, `web[:PORT]` or `off`.
pub fn parse(s: &str) -> Result<RerunMode, String> {
    match s.split_once(':') {
        Some(("save", f)) if !f.is_empty() => Ok(RerunMode::Save(f.to_owned())),
        Some(("connect", a)) if !a.is_empty() => Ok(RerunMode::Connect(a.to_owned())),
        None if s == "connect" => Ok(RerunMode::Connect(DEFAULT_VIEWER.to_owned())),
        None if s == "spawn" => Ok(RerunMode::Spawn),
        None if s == "web" => Ok(RerunMode::Web(0)),
        Some(("web", port)) => port
            .parse()
            .map(RerunMode::Web)
            .map_err(|_| format!("`{s}`: the web viewer's port must be a number (web:9090)")),
        None if s == "off" => Ok(RerunMode::Off),
        _ => Err(format!(
            "`{s}`: expected save:FILE.rrd, connect[:ADDR], spawn, web[:PORT] or off"
        )),
    }
}

fn param<'a>(df: &'a Dataflow, kind: &str, name: &str) -> Option<&'a serde_yaml_ng::Value> {
    df.nodes
        .iter()
        .filter(|n| n.node.as_deref() == Some(kind))
        .find_map(|n| n.params.get(name))
}

/// A mirror's parameters for a dataflow that has none, from the dataflow itself: the arm
/// model of its `arm-plant`, the world of its `base-plant`, the odometry origin from its
/// `grid-mapper`'s `initial_pose`; and the map view when there is a grid-mapper.
pub fn mirror_params(df: &Dataflow) -> serde_yaml_ng::Mapping {
    let mut params = serde_yaml_ng::Mapping::new();
    for (key, kind, name) in [
        ("model", "arm-plant", "model"),
        ("world", "base-plant", "world"),
        ("odom_start", "grid-mapper", "initial_pose"),
    ] {
        if let Some(v) = param(df, kind, name) {
            params.insert(key.into(), v.clone());
        }
    }
    if df
        .nodes
        .iter()
        .any(|n| n.node.as_deref() == Some("grid-mapper"))
    {
        params.insert("map_view".into(), true.into());
    }
    params
}

/// Applies `mode` to the dataflow.
pub fn apply(df: &mut Dataflow, mode: &RerunMode) -> Result<(), String> {
    let is_mirror = |n: &NodeDecl| n.node.as_deref() == Some("rerun-mirror");
    if *mode == RerunMode::Off {
        df.nodes.retain(|n| !is_mirror(n));
        return Ok(());
    }
    let sink = match mode {
        RerunMode::Save(f) => {
            let path = std::path::Path::new(f);
            let path = if path.is_relative() {
                std::env::current_dir()
                    .map_err(|e| format!("--rerun save:{f}: the current directory: {e}"))?
                    .join(path)
            } else {
                path.to_path_buf()
            };
            serde_yaml_ng::to_value(serde_json::json!({ "save": path.display().to_string() }))
        }
        RerunMode::Connect(a) => serde_yaml_ng::to_value(serde_json::json!({ "connect": a })),
        RerunMode::Spawn => serde_yaml_ng::to_value("spawn"),
        RerunMode::Web(port) => {
            serde_yaml_ng::to_value(serde_json::json!({ "web": { "web_port": port } }))
        }
        RerunMode::Off => unreachable!(),
    }
    .map_err(|e| e.to_string())?;
    if !df.nodes.iter().any(is_mirror) {
        let params = mirror_params(df);
        let decl =
            serde_yaml_ng::to_value(serde_json::json!({ "id": "rerun", "node": "rerun-mirror" }))
                .map_err(|e| e.to_string())?;
        let mut decl: NodeDecl = serde_yaml_ng::from_value(decl).map_err(|e| e.to_string())?;
        decl.params = serde_yaml_ng::Value::Mapping(params);
        df.nodes.push(decl);
    }
    for n in df.nodes.iter_mut().filter(|n| is_mirror(n)) {
        if !n.params.is_mapping() {
            n.params = serde_yaml_ng::Value::Mapping(Default::default());
        }
        if let Some(m) = n.params.as_mapping_mut() {
            m.insert("sink".into(), sink.clone());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_parse() {
        assert_eq!(
            parse("save:out/a.rrd"),
            Ok(RerunMode::Save("out/a.rrd".into()))
        );
        assert_eq!(
            parse("connect"),
            Ok(RerunMode::Connect(DEFAULT_VIEWER.into()))
        );
        assert_eq!(
            parse("connect:rerun+http://10.0.0.2:9876/proxy"),
            Ok(RerunMode::Connect(
                "rerun+http://10.0.0.2:9876/proxy".into()
            ))
        );
        assert_eq!(parse("spawn"), Ok(RerunMode::Spawn));
        assert_eq!(parse("web"), Ok(RerunMode::Web(0)));
        assert_eq!(parse("web:9090"), Ok(RerunMode::Web(9090)));
        assert!(parse("web:x").is_err());
        assert_eq!(parse("off"), Ok(RerunMode::Off));
        assert!(parse("save:").is_err() && parse("web2").is_err());
    }

    #[test]
    fn a_relative_save_path_is_taken_against_the_current_directory() {
        let mut df: Dataflow =
            serde_yaml_ng::from_str("nodes:\n  - id: base\n    node: base-plant\n").expect("df");
        apply(&mut df, &RerunMode::Save("out/a.rrd".into())).expect("apply");
        let mirror = df.nodes.iter().find(|n| n.id == "rerun").expect("a mirror");
        let save = mirror.params["sink"]["save"].as_str().expect("save");
        let want = std::env::current_dir().expect("cwd").join("out/a.rrd");
        assert_eq!(save, want.display().to_string());
        let mut df: Dataflow = serde_yaml_ng::from_str("nodes: []\n").expect("df");
        apply(&mut df, &RerunMode::Save("/tmp/b.rrd".into())).expect("apply");
        assert_eq!(
            df.nodes[0].params["sink"]["save"].as_str(),
            Some("/tmp/b.rrd")
        );
    }
}
