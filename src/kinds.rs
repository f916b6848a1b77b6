//! The built-in node kinds, each declared by its own crate under `nodes/`.

use beamflow_kit::KindSpec;

static ALL: &[&KindSpec] = &[
    &beamflow_node_target_motion::SPEC,
    &beamflow_node_ik_tracker::SPEC,
    &beamflow_node_joint_pid::SPEC,
    &beamflow_node_arm_plant::SPEC,
    &beamflow_node_rerun_mirror::SPEC,
    &beamflow_node_base_plant::SPEC,
    &beamflow_node_lidar_sim::SPEC,
    &beamflow_node_grid_mapper::SPEC,
    &beamflow_node_explorer::SPEC,
    &beamflow_node_teleop::SPEC,
    &beamflow_node_carmen_replay::SPEC,
    &beamflow_node_evaluator::SPEC,
    &beamflow_node_proximity_monitor::SPEC,
    &beamflow_node_treatment::SPEC,
    &beamflow_node_couch_plant::SPEC,
    &beamflow_node_dose::SPEC,
    &beamflow_node_lds01_driver::SPEC,
    &beamflow_node_lds01_emulator::SPEC,
    &beamflow_node_ros2_bridge::SPEC,
    &beamflow_node_mcap_recorder::SPEC,
    &beamflow_node_mcap_player::SPEC,
];

/// Every built-in kind.
pub fn all() -> &'static [&'static KindSpec] {
    ALL
}

/// The kind called `name`.
pub fn find(name: &str) -> Option<&'static KindSpec> {
    all().iter().copied().find(|k| k.kind == name)
}

/// Names of every built-in kind.
pub fn names() -> impl Iterator<Item = &'static str> + Clone {
    all().iter().map(|k| k.kind)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// dora's node-hub rule: each node's README lists its ports with their schemas and shows a
    /// YAML snippet. Every port a kind declares must have a table row `| `name` | … schema … |`
    /// in `nodes/<kind>/README.md`, and a ```yaml block must use the kind.
    #[test]
    fn every_kind_readme_has_a_row_per_port_with_its_schema_and_a_yaml_snippet() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut missing = Vec::new();
        for spec in all() {
            let path = root.join("nodes").join(spec.kind).join("README.md");
            let Ok(text) = std::fs::read_to_string(&path) else {
                missing.push(format!("{}: no README", spec.kind));
                continue;
            };
            for port in spec.inputs.iter().chain(spec.outputs) {
                let row = format!("| `{}` |", port.name);
                if !text
                    .lines()
                    .any(|l| l.starts_with(&row) && l.contains(port.schema))
                {
                    missing.push(format!(
                        "{}: port `{}` ({})",
                        spec.kind, port.name, port.schema
                    ));
                }
            }
            let snippet = text.split("```yaml").skip(1).any(|block| {
                block
                    .split("```")
                    .next()
                    .is_some_and(|b| b.contains(&format!("node: {}", spec.kind)))
            });
            if !snippet {
                missing.push(format!(
                    "{}: no ```yaml snippet with `node: {}`",
                    spec.kind, spec.kind
                ));
            }
        }
        assert!(missing.is_empty(), "node READMEs lack: {missing:#?}");
    }

    /// The parameter names a kind accepts, from serde's own message for an unknown one
    /// ("unknown field `x`, expected one of `a`, `b`"; "expected `a`" for one; "there are no
    /// fields" for none), so the list cannot drift from the parameter struct.
    fn param_names(spec: &KindSpec) -> Vec<String> {
        let probe = serde_json::json!({ "__no_such_parameter__": 0 });
        let Err(e) = (spec.check_params)(&probe) else {
            panic!("{}: an unknown parameter was accepted", spec.kind);
        };
        let Some((_, expected)) = e.message.split_once("expected") else {
            return Vec::new();
        };
        expected
            .split('`')
            .skip(1)
            .step_by(2)
            .map(str::to_owned)
            .collect()
    }

    /// Every parameter of every kind is named in its README, in backticks (a table row or the
    /// text), so a user reading the README sees all a kind takes.
    #[test]
    fn every_kind_readme_names_each_of_its_parameters() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut missing = Vec::new();
        let mut total = 0;
        for spec in all() {
            let path = root.join("nodes").join(spec.kind).join("README.md");
            let text = std::fs::read_to_string(&path).unwrap_or_default();
            for name in param_names(spec) {
                total += 1;
                if !text.contains(&format!("`{name}`")) && !text.contains(&format!("{name}:")) {
                    missing.push(format!("{}: parameter `{name}`", spec.kind));
                }
            }
        }
        assert!(total >= 40, "parameters found: {total}");
        assert!(missing.is_empty(), "node READMEs lack: {missing:#?}");
    }
}
