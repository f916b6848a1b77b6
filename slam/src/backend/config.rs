//! The SLAM's settings.

use crate::closure::ClosureConfig;
use crate::graph::OptimizeConfig;
use crate::mapper::MapperConfig;

/// Settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlamConfig {
    /// The front end: grids and matcher (its `update_min_*` are not used: see `node_min_*`).
    pub front_end: MapperConfig,
    /// A scan becomes a node after the base moved this far since the last node, m ...
    pub node_min_m: f64,
    /// ... or turned this much, rad.
    pub node_min_rad: f64,
    /// Nodes per submap, at most.
    pub submap_scans: usize,
    /// A submap is also finished once its nodes span this much travel, m (logs whose scans
    /// are a metre apart, as ACES, would otherwise make submaps too long to stay straight).
    pub submap_max_m: f64,
    /// σ of a sequential edge: a floor, m ...
    pub sequential_sigma_m: f64,
    /// ... plus this per metre between the nodes.
    pub sequential_sigma_per_m: f64,
    /// Heading σ of a sequential edge: a floor, rad ...
    pub sequential_sigma_rad: f64,
    /// ... plus this per metre between the nodes.
    pub sequential_sigma_rad_per_m: f64,
    /// Odometry edges beside the front end's, with σ per metre travelled (m/m); 0: none.
    /// The odometry is then counted twice (the front end predicts from it), but the front
    /// end's matches bend where the walls say little, and the wheels do not.
    pub odometry_sigma_per_m: f64,
    /// ... heading σ per radian turned (rad/rad) ...
    pub odometry_sigma_per_rad: f64,
    /// ... and heading σ per metre travelled (rad/m).
    pub odometry_sigma_rad_per_m: f64,
    /// With odometry edges, the odometry's heading bias (rad/m) is estimated with the poses,
    /// under a zero-mean prior of this σ (rad/m); 0: not estimated.
    pub odometry_bias_sigma: f64,
    /// σ of a closure, m.
    pub closure_sigma_m: f64,
    /// Heading σ of a closure, rad.
    pub closure_sigma_rad: f64,
    /// The closure search.
    pub closure: ClosureConfig,
    /// A placement whose walls do not pin its position down (`closure.min_constraint`: a
    /// corridor, along which the scan slides) joins the graph as a closure of the heading
    /// alone, with no information in the position; `false`: it is refused.
    pub heading_closures: bool,
    /// Search for closures with every n-th node.
    pub closure_every: usize,
    /// 0: the closure search and the optimisations run in the step, as each node comes.
    /// n ≥ 1: on a thread beside the front end; a node's closures, and an optimisation of the
    /// graph as it stood at a node, join the graph when the node n later is added (waited for
    /// then, so the result does not depend on the thread's speed).
    pub closure_lag_nodes: usize,
    /// Only in submaps left this much travel ago, m (the sequential edges hold the recent
    /// past together; a closure is for coming back).
    pub closure_min_travel_m: f64,
    /// Optimise after this many new closures of the whole pose (heading-only ones join the
    /// next optimisation, or the last).
    pub optimize_every: usize,
    /// The optimiser.
    pub optimize: OptimizeConfig,
}

impl Default for SlamConfig {
    fn default() -> Self {
        Self {
            front_end: MapperConfig::default(),
            node_min_m: 0.1,
            node_min_rad: 0.1,
            submap_scans: 40,
            submap_max_m: 10.0,
            sequential_sigma_m: 0.01,
            sequential_sigma_per_m: 0.02,
            sequential_sigma_rad: 0.005,
            sequential_sigma_rad_per_m: 0.01,
            odometry_sigma_per_m: 0.0,
            odometry_sigma_per_rad: 0.03,
            odometry_sigma_rad_per_m: 0.01,
            odometry_bias_sigma: 0.05,
            closure_sigma_m: 0.03,
            closure_sigma_rad: 0.01,
            closure: ClosureConfig::default(),
            heading_closures: true,
            closure_every: 2,
            closure_lag_nodes: 2,
            closure_min_travel_m: 10.0,
            optimize_every: 1,
            optimize: OptimizeConfig::default(),
        }
    }
}
