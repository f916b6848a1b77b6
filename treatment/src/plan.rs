//! Beam plans: candidate nodes on the sphere of radius SAD around the target, each kept only if
//! the arm reaches it (IK to 1e-6 m and 1e-6 rad), within its joint limits by a margin, and with
//! every body clear of every obstacle by a stated clearance; the kept nodes grouped into paths.
//!
//! CyberKnife's workspace is "discretized into specific points, referred to as nodes, which are
//! grouped into larger sets, referred to as paths" (the report, section 4); its source-to-axis
//! distance is 800 mm (Accuray's standard SAD, and this repo's `sad_m`). Candidates are spread
//! over the sphere by the Fibonacci lattice (González, "Measurement of areas on a sphere using
//! Fibonacci and latitude–longitude lattices", Math. Geosci. 42, 2010), beams coming from above
//! the target up to `max_polar_deg` from the vertical. The rotation about the beam is free: it
//! is searched in `roll_steps` steps.

use beamflow_robots::arm::{JVec, Pose, SolveOptions, solve_ik, tool_pose};
use nalgebra::{Matrix3, Vector3};
use serde::Serialize;

use crate::geometry::P3;
use crate::room::Scene;

/// Settings of the plan generator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanSettings {
    /// Source-to-axis distance, m.
    pub sad_m: f64,
    /// Candidates on the whole sphere (those below `max_polar_deg` are tried).
    pub candidates: usize,
    /// Largest angle of a beam's source from the vertical above the target, degrees.
    pub max_polar_deg: f64,
    /// Joint positions must stay this far inside their limits, rad.
    pub limit_margin_rad: f64,
    /// Every arm body must clear every obstacle and every other body by this much, m.
    pub clearance_m: f64,
    /// Rotations about the beam tried per node.
    pub roll_steps: usize,
    /// Number of paths the kept nodes are grouped into (by the source's azimuth).
    pub paths: usize,
}

impl Default for PlanSettings {
    fn default() -> Self {
        Self {
            sad_m: 0.8,
            candidates: 200,
            max_polar_deg: 80.0,
            limit_margin_rad: 5f64.to_radians(),
            clearance_m: 0.05,
            roll_steps: 12,
            paths: 3,
        }
    }
}

/// Why a candidate node was not kept.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "reason")]
pub enum Rejection {
    /// No rotation about the beam gave a converged IK solution.
    Unreachable {
        /// Smallest position residual over the rotations tried, m.
        residual_m: f64,
    },
    /// Reached, but only with a joint within the margin of its limit.
    JointLimit {
        /// The joint.
        joint: String,
    },
    /// Reached within limits, but a pair of bodies is closer than the clearance.
    Collision {
        /// The arm body.
        a: String,
        /// The other body.
        b: String,
        /// Their signed distance, m.
        distance_m: f64,
    },
}

/// A kept node: where the source is and the arm's joint positions there.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct PlanNode {
    /// Index among the candidates.
    pub id: usize,
    /// Source position, robot world frame, m.
    pub source_m: [f64; 3],
    /// Beam direction (source → target), unit.
    pub direction: [f64; 3],
    /// Joint positions, rad.
    pub q_rad: Vec<f64>,
    /// Smallest clearance of the arm at this node, m, and its pair.
    pub clearance_m: f64,
    /// The closest pair.
    pub closest: (String, String),
}

/// A rejected candidate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Rejected {
    /// Index among the candidates.
    pub id: usize,
    /// Source position, m.
    pub source_m: [f64; 3],
    /// Why.
    #[serde(flatten)]
    pub why: Rejection,
}

/// A generated set of nodes and paths.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NodeSet {
    /// The target, robot world frame, m.
    pub target_m: [f64; 3],
    /// SAD, m.
    pub sad_m: f64,
    /// Clearance every node keeps, m.
    pub clearance_m: f64,
    /// Candidates tried (above `max_polar_deg`).
    pub tried: usize,
    /// The kept nodes.
    pub nodes: Vec<PlanNode>,
    /// Paths: node indices into `nodes`, in travel order.
    pub paths: Vec<Vec<usize>>,
    /// The rejected candidates.
    pub rejected: Vec<Rejected>,
}

impl NodeSet {
    /// Rejections counted by reason: (unreachable, joint limit, collision).
    pub fn rejected_by(&self) -> (usize, usize, usize) {
        self.rejected
            .iter()
            .fold((0, 0, 0), |(u, l, c), r| match r.why {
                Rejection::Unreachable { .. } => (u + 1, l, c),
                Rejection::JointLimit { .. } => (u, l + 1, c),
                Rejection::Collision { .. } => (u, l, c + 1),
            })
    }
}

/// The tool orientation with z along `beam` (unit) and the rotation `roll` about it.
pub fn beam_rotation(beam: &Vector3<f64>, roll: f64) -> Matrix3<f64> {
    let z = beam.normalize();
    let helper = if z.z.abs() < 0.9 {
        Vector3::z()
    } else {
        Vector3::x()
    };
    let x0 = helper.cross(&z).normalize();
    let y0 = z.cross(&x0);
    let x = x0 * roll.cos() + y0 * roll.sin();
    let y = z.cross(&x);
    Matrix3::from_columns(&[x, y, z])
}

/// The `i`-th of `n` Fibonacci-lattice directions (unit vectors), z from +1 down to −1.
pub fn fibonacci_direction(i: usize, n: usize) -> Vector3<f64> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let z = 1.0 - (2.0 * i as f64 + 1.0) / n as f64;
    let r = (1.0 - z * z).max(0.0).sqrt();
    let phi = golden * i as f64;
    Vector3::new(r * phi.cos(), r * phi.sin(), z)
}

/// Checks one node: the source at `source`, the beam toward `target`. The joint positions of
/// the best rotation about the beam (the one with the largest clearance), or why none works.
pub fn check_node(
    scene: &Scene,
    target: &P3,
    source: &P3,
    seed: &JVec,
    s: &PlanSettings,
) -> Result<(JVec, f64, (String, String)), Rejection> {
    let beam = (target - source).normalize();
    let options = SolveOptions {
        max_iterations: 300,
        tolerance_m: 1e-9,
        tolerance_rad: 1e-9,
    };
    let model = &scene.model;
    let mut best: Option<(JVec, f64, (String, String))> = None;
    let mut worst_reason: Option<Rejection> = None;
    let mut residual = f64::INFINITY;
    for k in 0..s.roll_steps.max(1) {
        let roll = k as f64 * std::f64::consts::TAU / s.roll_steps.max(1) as f64;
        let target_pose = Pose {
            rotation: beam_rotation(&beam, roll),
            translation: *source,
        };
        let sol = match solve_ik(model, &target_pose, seed, &options) {
            Ok(sol) => sol,
            Err(beamflow_robots::arm::IkError::NotConverged { residual_m, .. }) => {
                residual = residual.min(residual_m);
                continue;
            }
        };
        if sol.residual_m > 1e-6 || sol.residual_rad > 1e-6 {
            residual = residual.min(sol.residual_m);
            continue;
        }
        if let Some(j) = model.joints.iter().enumerate().find(|(i, j)| {
            sol.q[*i] < j.limits.lower_rad + s.limit_margin_rad
                || sol.q[*i] > j.limits.upper_rad - s.limit_margin_rad
        }) {
            if !matches!(worst_reason, Some(Rejection::Collision { .. })) {
                worst_reason = Some(Rejection::JointLimit {
                    joint: j.1.name.clone(),
                });
            }
            continue;
        }
        let c = scene.closest(&sol.q, &[]);
        if c.distance_m < s.clearance_m {
            let closer = match &worst_reason {
                Some(Rejection::Collision { distance_m, .. }) => c.distance_m > *distance_m,
                _ => true,
            };
            if closer {
                worst_reason = Some(Rejection::Collision {
                    a: c.a.to_owned(),
                    b: c.b.to_owned(),
                    distance_m: c.distance_m,
                });
            }
            continue;
        }
        if best.as_ref().is_none_or(|b| c.distance_m > b.1) {
            best = Some((sol.q, c.distance_m, (c.a.to_owned(), c.b.to_owned())));
        }
    }
    best.ok_or_else(|| {
        worst_reason.unwrap_or(Rejection::Unreachable {
            residual_m: residual,
        })
    })
}

/// Generates the node set for `target` (robot world frame) in `scene`, seeding IK at `seed`.
pub fn generate(scene: &Scene, target: &P3, seed: &JVec, s: &PlanSettings) -> NodeSet {
    let min_z = s.max_polar_deg.to_radians().cos();
    let mut nodes = Vec::new();
    let mut rejected = Vec::new();
    let mut tried = 0;
    for i in 0..s.candidates {
        let u = fibonacci_direction(i, s.candidates);
        if u.z < min_z {
            continue;
        }
        tried += 1;
        let source = target + u * s.sad_m;
        match check_node(scene, target, &source, seed, s) {
            Ok((q, clearance, closest)) => {
                let beam = -u;
                nodes.push(PlanNode {
                    id: i,
                    source_m: source.into(),
                    direction: beam.into(),
                    q_rad: scene.model.slice(&q).to_vec(),
                    clearance_m: clearance,
                    closest,
                });
            }
            Err(why) => rejected.push(Rejected {
                id: i,
                source_m: source.into(),
                why,
            }),
        }
    }
    let paths = group_into_paths(&nodes, target, s.paths.max(1));
    NodeSet {
        target_m: (*target).into(),
        sad_m: s.sad_m,
        clearance_m: s.clearance_m,
        tried,
        nodes,
        paths,
        rejected,
    }
}

/// Paths: the nodes cut into `count` sectors of the source's azimuth about the target (equal
/// numbers of nodes), each travelled by nearest neighbour in joint space from its first node.
fn group_into_paths(nodes: &[PlanNode], target: &P3, count: usize) -> Vec<Vec<usize>> {
    if nodes.is_empty() {
        return Vec::new();
    }
    let azimuth = |n: &PlanNode| (n.source_m[1] - target.y).atan2(n.source_m[0] - target.x);
    let mut order: Vec<usize> = (0..nodes.len()).collect();
    order.sort_by(|&a, &b| azimuth(&nodes[a]).total_cmp(&azimuth(&nodes[b])));
    let count = count.min(nodes.len());
    let per = nodes.len().div_ceil(count);
    order
        .chunks(per)
        .map(|sector| {
            let mut left: Vec<usize> = sector.to_vec();
            let mut path = vec![left.remove(0)];
            while !left.is_empty() {
                let last = &nodes[*path.last().unwrap_or(&0)].q_rad;
                let (k, _) = left
                    .iter()
                    .enumerate()
                    .map(|(k, &n)| {
                        let d: f64 = nodes[n]
                            .q_rad
                            .iter()
                            .zip(last)
                            .map(|(a, b)| (a - b).abs())
                            .fold(0.0, f64::max);
                        (k, d)
                    })
                    .fold((0, f64::INFINITY), |b, c| if c.1 < b.1 { c } else { b });
                path.push(left.remove(k));
            }
            path
        })
        .collect()
}

/// The tool pose at a node's joint positions (for checks from outside the generator).
pub fn node_tool_pose(scene: &Scene, node: &PlanNode) -> Option<Pose> {
    scene
        .model
        .jvec(&node.q_rad)
        .map(|q| tool_pose(&scene.model, &q))
}
