//! Plan files (`plans/*.yaml`): the target, the prescription, the nodes and paths, and the
//! beams — each a node, a collimator cone and its monitor units — in delivery order.
//!
//! The collimator is one of the CyberKnife's twelve fixed cones, 5 to 60 mm in diameter at
//! 800 mm SAD (Kilby et al., "The CyberKnife robotic radiosurgery system in 2010", Technol.
//! Cancer Res. Treat. 9(5), 2010, 433–452: "12 fixed circular collimators … 5 to 60 mm"; the
//! sizes are Accuray's: 5, 7.5, 10, 12.5, 15, 20, 25, 30, 35, 40, 50, 60 mm).
//!
//! [`Plan::from_nodes`] spreads the monitor units over the beams with a fixed, stated pattern
//! of weights and cones; `beamflow plan` then scales them so the planned dose meets the
//! prescription ([`crate::dose_plan::normalise`]: 95 % of the PTV at the prescription). The
//! weights are not optimised beam by beam: it is a forward-planned, normalised plan.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::plan::{NodeSet, PlanNode};

/// The CyberKnife's fixed cones, diameter at 800 mm SAD, mm.
pub const CONES_MM: [f64; 12] = [
    5.0, 7.5, 10.0, 12.5, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 50.0, 60.0,
];

/// The prescription.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Prescription {
    /// Dose to the target's prescription isodose, Gy, over all fractions.
    pub dose_gy: f64,
    /// Number of fractions.
    pub fractions: u32,
}

/// One beam: a node, a cone and its monitor units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanBeam {
    /// Id of the node (`PlanNode::id`).
    pub node: usize,
    /// Cone diameter, mm (one of [`CONES_MM`]).
    pub collimator_mm: f64,
    /// Monitor units.
    pub mu: f64,
}

/// A treatment plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Plan {
    /// Name.
    pub name: String,
    /// The target in the robot world frame, m (the machine centre).
    pub target_m: [f64; 3],
    /// Source-to-axis distance, m.
    pub sad_m: f64,
    /// The clearance the nodes were planned with, m.
    pub clearance_m: f64,
    /// The prescription.
    pub prescription: Prescription,
    /// The nodes.
    pub nodes: Vec<PlanNode>,
    /// Paths: node ids in travel order.
    pub paths: Vec<Vec<usize>>,
    /// The beams, in delivery order.
    pub beams: Vec<PlanBeam>,
}

/// A plan that does not hold together.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// The file cannot be read or parsed.
    #[error("{path}: {why}")]
    File {
        /// The file.
        path: String,
        /// Why.
        why: String,
    },
    /// A field is wrong.
    #[error("plan `{plan}`: {why}")]
    Invalid {
        /// The plan's name.
        plan: String,
        /// What is wrong.
        why: String,
    },
}

impl Plan {
    /// Reads and checks a plan file.
    pub fn load(path: &Path) -> Result<Plan, PlanError> {
        let file = |why: String| PlanError::File {
            path: path.display().to_string(),
            why,
        };
        let text = std::fs::read_to_string(path).map_err(|e| file(e.to_string()))?;
        let plan: Plan = serde_yaml_ng::from_str(&text).map_err(|e| file(e.to_string()))?;
        plan.check()?;
        Ok(plan)
    }

    /// Checks that every beam is on a known node with a real cone and positive, finite MU,
    /// and that the nodes' directions are unit vectors.
    pub fn check(&self) -> Result<(), PlanError> {
        let bad = |why: String| PlanError::Invalid {
            plan: self.name.clone(),
            why,
        };
        if !(self.sad_m > 0.0 && self.target_m.iter().all(|v| v.is_finite())) {
            return Err(bad("sad_m must be > 0 and target_m finite".into()));
        }
        if self.beams.is_empty() {
            return Err(bad("no beams".into()));
        }
        for n in &self.nodes {
            let d = n.direction.iter().map(|v| v * v).sum::<f64>().sqrt();
            if (d - 1.0).abs() > 1e-6 || n.q_rad.iter().any(|q| !q.is_finite()) {
                return Err(bad(format!(
                    "node {}: direction not unit or joints not finite",
                    n.id
                )));
            }
        }
        for (i, b) in self.beams.iter().enumerate() {
            if self.node(b.node).is_none() {
                return Err(bad(format!("beam {i}: no node {}", b.node)));
            }
            if !CONES_MM.contains(&b.collimator_mm) {
                return Err(bad(format!(
                    "beam {i}: collimator {} mm is not one of the 12 cones {CONES_MM:?}",
                    b.collimator_mm
                )));
            }
            if !(b.mu.is_finite() && b.mu > 0.0) {
                return Err(bad(format!("beam {i}: MU must be > 0, got {}", b.mu)));
            }
        }
        for p in &self.paths {
            if let Some(id) = p.iter().find(|id| self.node(**id).is_none()) {
                return Err(bad(format!(
                    "path names node {id}, which is not in the plan"
                )));
            }
        }
        Ok(())
    }

    /// The node with id `id`.
    pub fn node(&self, id: usize) -> Option<&PlanNode> {
        self.nodes.iter().find(|n| n.id == id)
    }

    /// The total monitor units.
    pub fn total_mu(&self) -> f64 {
        self.beams.iter().map(|b| b.mu).sum()
    }

    /// A plan of `beams` beams over the nodes of `set`, visited path by path: each node gets
    /// `beams / nodes` beams and the first `beams % nodes` one more; cones cycle through the
    /// `cones` in turn; `total_mu` is spread over the beams with weights 0.75–1.25 in a fixed
    /// pattern.
    pub fn from_nodes(
        name: &str,
        set: &NodeSet,
        beams: usize,
        cones: &[f64],
        total_mu: f64,
        prescription: Prescription,
    ) -> Plan {
        let order: Vec<usize> = set.paths.iter().flatten().copied().collect();
        let n = order.len().max(1);
        let mut out = Vec::with_capacity(beams);
        for (k, &idx) in order.iter().enumerate() {
            let here = beams / n + usize::from(k < beams % n);
            for _ in 0..here {
                let i = out.len();
                out.push(PlanBeam {
                    node: set.nodes[idx].id,
                    collimator_mm: cones
                        .get(i % cones.len().max(1))
                        .copied()
                        .unwrap_or(CONES_MM[0]),
                    mu: 0.75 + 0.5 * ((i * 7) % 10) as f64 / 9.0,
                });
            }
        }
        let weight: f64 = out.iter().map(|b| b.mu).sum();
        for b in &mut out {
            // Rounded to 0.1 MU, as a treatment console shows them.
            b.mu = (b.mu / weight * total_mu * 10.0).round() / 10.0;
        }
        Plan {
            name: name.to_owned(),
            target_m: set.target_m,
            sad_m: set.sad_m,
            clearance_m: set.clearance_m,
            prescription,
            nodes: set.nodes.clone(),
            paths: set
                .paths
                .iter()
                .map(|p| p.iter().map(|&i| set.nodes[i].id).collect())
                .collect(),
            beams: out,
        }
    }
}
