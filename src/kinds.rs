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
