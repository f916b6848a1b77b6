//! A 2-D pose graph, optimised by Levenberg–Marquardt on sparse normal equations.
//!
//! Each edge says where node `to` is seen from node `from` (`z`, with information `Ω`). Its
//! error is `e = t2v(z⁻¹ (xᵢ⁻¹ xⱼ))` and the Jacobians are those of Grisetti, Kümmerle,
//! Stachniss & Burgard, "A tutorial on graph-based SLAM", IEEE ITS Magazine 2010, §IV–V
//! (eq. 30–32 there, written out in [`error_and_jacobians`]). The normal equations
//! `(H + λ diag H) δ = −b` are solved by the sparse Cholesky factorisation of `nalgebra-sparse`,
//! their variables in a fill-reducing (minimum-degree) order of the nodes
//! (`PoseGraph::ordering`); node 0 is held fixed (the gauge). The damping follows Marquardt
//! (1963) with the update rule of Madsen, Nielsen & Tingleff, *Methods for non-linear least
//! squares problems* (2004), §3.2 (accept and divide λ by 3, or reject and multiply it by 2,
//! then 4, ...).
//!
//! Loop-closure edges are **robust**: a Huber kernel on their squared Mahalanobis error `s`,
//! `ρ(s) = s` up to `k²` and `2k√s − k²` beyond (Huber, "Robust estimation of a location
//! parameter", 1964; Ceres' `HuberLoss`, Cartographer's loop closures), applied by iteratively
//! reweighted least squares (weight `min(1, k/√s)`). It is convex, so right closures found
//! metres from the drifted estimate still pull the loop shut, while a wrong one pulls with a
//! bounded force. After convergence a robust edge whose `s` is still above `outlier_chi2` (χ²
//! with 3 degrees of freedom) is declared an outlier, switched off and counted, and the graph
//! is optimised again without it (the spirit of Sünderhauf & Protzel's switchable
//! constraints, IROS 2012, decided by a test instead of optimised): a wrong closure cannot
//! bend the map.
//!
//! With [`PoseGraph::odometry_bias`], the odometry edges' heading bias per metre is one more
//! variable, last in the state: an odometry edge's heading reads `θ_z − b |t_z|`, so its
//! error's derivative in `b` is `∂e/∂θ_z · (−|t_z|)`, with `∂e/∂θ_z = (e_y, −e_x, −1)` (from
//! `e_t = R_zᵀ v`), under a zero-mean prior. It couples every odometry edge, a last row and
//! column of the normal equations, which the Cholesky factor fills in that row alone.

use beamflow_robots::base::{Pose2, wrap};
use nalgebra::{DVector, Matrix3, Vector3};
use nalgebra_sparse::{CooMatrix, CscMatrix, factorization::CscCholesky};
use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// What made an edge.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EdgeKind {
    /// Consecutive nodes: the front end's relative pose (scan to submap, or odometry).
    Sequential,
    /// A loop closure: a scan matched against an older submap.
    Closure,
    /// Consecutive nodes: the wheel odometry between them.
    Odometry,
}

/// One constraint.
#[derive(Debug, Clone, PartialEq)]
pub struct Edge {
    /// Node the measurement is taken from.
    pub from: usize,
    /// Node measured.
    pub to: usize,
    /// `to` in `from`'s frame.
    pub z: Pose2,
    /// Information (inverse covariance) of `z`, in (x, y, θ) of the error.
    pub info: Matrix3<f64>,
    /// Kind.
    pub kind: EdgeKind,
    /// Under the robust kernel.
    pub robust: bool,
    /// Switched off as an outlier.
    pub outlier: bool,
}

/// A diagonal information matrix from standard deviations.
pub fn info_of(sigma_m: f64, sigma_rad: f64) -> Matrix3<f64> {
    let t = 1.0 / (sigma_m * sigma_m);
    Matrix3::from_diagonal(&Vector3::new(t, t, 1.0 / (sigma_rad * sigma_rad)))
}

/// Optimiser settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimizeConfig {
    /// Levenberg–Marquardt iterations at most, per optimisation.
    pub max_iterations: usize,
    /// Huber threshold `k` of robust edges, in σ (`s` is χ²).
    pub huber_k: f64,
    /// A robust edge with χ² above this after convergence is an outlier (3 DOF: 16.27 is
    /// p = 0.001).
    pub outlier_chi2: f64,
}

impl Default for OptimizeConfig {
    fn default() -> Self {
        Self {
            max_iterations: 30,
            huber_k: 3.0,
            outlier_chi2: 16.27,
        }
    }
}

/// What an optimisation did.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct OptimizeReport {
    /// Iterations taken (accepted and rejected steps).
    pub iterations: usize,
    /// Robustified cost before, ½ Σ ρ(s).
    pub initial_cost: f64,
    /// ... and after.
    pub final_cost: f64,
    /// Robust edges switched off as outliers by this optimisation.
    pub new_outliers: usize,
}

/// The odometry's heading bias, estimated with the poses: a wheel-diameter mismatch turns
/// the odometry by the same angle per metre driven, a systematic error that the edges'
/// zero-mean σ cannot describe (Kümmerle, Grisetti & Burgard, "Simultaneous calibration,
/// localization, and mapping", IROS 2011, there with the whole odometry model).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct OdometryBias {
    /// The estimate, rad per metre: each odometry edge's heading is read as
    /// `θ_z − bias × |t_z|`.
    pub rad_per_m: f64,
    /// σ of its zero-mean prior, rad per metre.
    pub prior_sigma: f64,
}

/// The graph.
#[derive(Debug, Clone, Default)]
pub struct PoseGraph {
    /// Node poses (variables); node 0 is fixed.
    pub poses: Vec<Pose2>,
    /// Constraints.
    pub edges: Vec<Edge>,
    /// With it, the odometry edges' heading bias is one more variable.
    pub odometry_bias: Option<OdometryBias>,
}

/// The error of `e` at `xi`, `xj`, and its Jacobians with respect to each (Grisetti et al.
/// 2010, eq. 30–32): with `Δt = tⱼ − tᵢ`,
/// `eₜ = R_zᵀ (Rᵢᵀ Δt − t_z)`, `e_θ = θⱼ − θᵢ − θ_z`;
/// `A = [−R_zᵀRᵢᵀ, R_zᵀ (∂Rᵢᵀ/∂θᵢ) Δt; 0 0 −1]`, `B = [R_zᵀRᵢᵀ, 0; 0 0 1]`.
pub fn error_and_jacobians(
    xi: &Pose2,
    xj: &Pose2,
    z: &Pose2,
) -> (Vector3<f64>, Matrix3<f64>, Matrix3<f64>) {
    let (si, ci) = xi.theta.sin_cos();
    let (sz, cz) = z.theta.sin_cos();
    let (dx, dy) = (xj.x - xi.x, xj.y - xi.y);
    // Rᵢᵀ Δt and its θᵢ-derivative.
    let (ux, uy) = (ci * dx + si * dy, -si * dx + ci * dy);
    let (dux, duy) = (-si * dx + ci * dy, -ci * dx - si * dy);
    let (vx, vy) = (ux - z.x, uy - z.y);
    let e = Vector3::new(
        cz * vx + sz * vy,
        -sz * vx + cz * vy,
        wrap(xj.theta - xi.theta - z.theta),
    );
    // R_zᵀ Rᵢᵀ = R(θᵢ + θ_z)ᵀ.
    let (s, c) = (xi.theta + z.theta).sin_cos();
    let a = Matrix3::new(
        -c,
        -s,
        cz * dux + sz * duy,
        s,
        -c,
        -sz * dux + cz * duy,
        0.0,
        0.0,
        -1.0,
    );
    let b = Matrix3::new(c, s, 0.0, -s, c, 0.0, 0.0, 0.0, 1.0);
    (e, a, b)
}

impl PoseGraph {
    /// A node; returns its index.
    pub fn add_node(&mut self, p: Pose2) -> usize {
        self.poses.push(p);
        self.poses.len() - 1
    }

    /// An edge.
    pub fn add_edge(&mut self, e: Edge) {
        debug_assert!(e.from < self.poses.len() && e.to < self.poses.len());
        self.edges.push(e);
    }

    /// The measurement of `e` as the bias `b` reads it, and `∂z_θ/∂b` (0 unless odometry).
    fn measured(e: &Edge, b: Option<f64>) -> (Pose2, f64) {
        match b {
            Some(b) if e.kind == EdgeKind::Odometry => {
                let d = e.z.x.hypot(e.z.y);
                (Pose2::new(e.z.x, e.z.y, e.z.theta - b * d), -d)
            }
            _ => (e.z, 0.0),
        }
    }

    fn chi2_at(e: &Edge, poses: &[Pose2], b: Option<f64>) -> f64 {
        let (z, _) = Self::measured(e, b);
        let (r, _, _) = error_and_jacobians(&poses[e.from], &poses[e.to], &z);
        (r.transpose() * e.info * r)[0]
    }

    fn chi2(&self, e: &Edge, poses: &[Pose2]) -> f64 {
        Self::chi2_at(e, poses, self.odometry_bias.map(|c| c.rad_per_m))
    }

    fn rho(s: f64, robust: bool, k: f64) -> f64 {
        if robust && s > k * k {
            2.0 * k * s.sqrt() - k * k
        } else {
            s
        }
    }

    /// The IRLS weight of an edge at χ² `s`.
    fn weight(s: f64, robust: bool, k: f64) -> f64 {
        if robust && s > k * k {
            k / s.sqrt()
        } else {
            1.0
        }
    }

    /// ½ Σ ρ(χ²) over the edges that are on (and the bias's prior).
    pub fn cost(&self, poses: &[Pose2], c: f64) -> f64 {
        self.cost_with(poses, self.odometry_bias, c)
    }

    fn cost_with(&self, poses: &[Pose2], bias: Option<OdometryBias>, c: f64) -> f64 {
        let b = bias.map(|c| c.rad_per_m);
        let prior = bias.map_or(0.0, |c| (c.rad_per_m / c.prior_sigma).powi(2));
        0.5 * (prior
            + self
                .edges
                .iter()
                .filter(|e| !e.outlier)
                .map(|e| Self::rho(Self::chi2_at(e, poses, b), e.robust, c))
                .sum::<f64>())
    }

    /// The variables: three per node but node 0, and the bias last if estimated.
    fn variables(&self) -> usize {
        3 * (self.poses.len() - 1) + usize::from(self.odometry_bias.is_some())
    }

    /// A fill-reducing order of the variables, as `old → new` positions: minimum degree
    /// (Tinney & Walker, "Direct solutions of sparse network equations by optimally ordered
    /// triangular factorization", Proc. IEEE 1967; George & Liu, "The evolution of the minimum
    /// degree ordering algorithm", SIAM Review 1989) on the graph of the nodes, each node's
    /// three variables kept together, the bias (a dense row) last. In the order the nodes were
    /// made, a closure from the last node to an old one fills the factor along the whole loop
    /// between them; eliminated by least degree the chains go first and fill nothing.
    /// Ties go to the lower node, so the order is the same on every run.
    fn ordering(&self) -> Vec<usize> {
        let nodes = self.poses.len();
        let mut adj: Vec<std::collections::BTreeSet<usize>> = vec![Default::default(); nodes];
        for e in self.edges.iter().filter(|e| !e.outlier) {
            if e.from != e.to && e.from > 0 && e.to > 0 {
                adj[e.from].insert(e.to);
                adj[e.to].insert(e.from);
            }
        }
        let mut done = vec![false; nodes];
        done[0] = true;
        let mut inv = vec![0; self.variables()];
        let mut next = 0;
        // The least (degree, node) first; an entry whose degree has changed since is stale.
        let mut heap: BinaryHeap<Reverse<(usize, usize)>> =
            (1..nodes).map(|v| Reverse((adj[v].len(), v))).collect();
        while let Some(Reverse((degree, v))) = heap.pop() {
            if done[v] || adj[v].len() != degree {
                continue;
            }
            done[v] = true;
            let around: Vec<usize> = std::mem::take(&mut adj[v]).into_iter().collect();
            for &a in &around {
                adj[a].remove(&v);
                for &b in &around {
                    if a != b {
                        adj[a].insert(b);
                    }
                }
                heap.push(Reverse((adj[a].len(), a)));
            }
            for k in 0..3 {
                inv[3 * (v - 1) + k] = next + k;
            }
            next += 3;
        }
        if self.odometry_bias.is_some() {
            let last = inv.len() - 1;
            inv[last] = last;
        }
        inv
    }

    /// The normal equations at the current poses (node 0 left out), their rows and columns in
    /// the order `inv` (`old → new`, [`Self::ordering`]): (H, b).
    fn normal_equations(&self, c: f64, inv: &[usize]) -> (CooMatrix<f64>, DVector<f64>) {
        let n = self.variables();
        let mut h = PermutedCoo(CooMatrix::new(n, n), inv);
        let mut b = PermutedVec(DVector::zeros(n), inv);
        let var = |i: usize| (i > 0).then(|| 3 * (i - 1));
        // A diagonal entry on every variable, so the pattern has a full diagonal.
        for k in 0..n {
            h.push(k, k, 0.0);
        }
        let bias = self.odometry_bias.map(|c| c.rad_per_m);
        let vb = n - 1;
        for e in self.edges.iter().filter(|e| !e.outlier) {
            let (z, dz) = Self::measured(e, bias);
            let (r, ja, jb) = error_and_jacobians(&self.poses[e.from], &self.poses[e.to], &z);
            let w = Self::weight((r.transpose() * e.info * r)[0], e.robust, c);
            let om = e.info * w;
            let blocks = [(var(e.from), ja), (var(e.to), jb)];
            for &(vi, ji) in &blocks {
                let Some(vi) = vi else { continue };
                let g = ji.transpose() * om * r;
                for k in 0..3 {
                    b[vi + k] += g[k];
                }
                for &(vj, jj) in &blocks {
                    let Some(vj) = vj else { continue };
                    let m = ji.transpose() * om * jj;
                    for r_ in 0..3 {
                        for c_ in 0..3 {
                            // A heading-only edge couples the headings alone: its zeros
                            // stay out of the pattern, and out of the factor's fill.
                            if m[(r_, c_)] != 0.0 {
                                h.push(vi + r_, vj + c_, m[(r_, c_)]);
                            }
                        }
                    }
                }
            }
            if dz != 0.0 {
                // ∂e/∂b = ∂e/∂θ_z · ∂θ_z/∂b, with ∂e/∂θ_z = (e_y, −e_x, −1).
                let jbias = Vector3::new(r[1], -r[0], -1.0) * dz;
                let g = jbias.transpose() * om * r;
                b[vb] += g[0];
                h.push(vb, vb, (jbias.transpose() * om * jbias)[0]);
                for &(vi, ji) in &blocks {
                    let Some(vi) = vi else { continue };
                    let m = ji.transpose() * om * jbias;
                    for k in 0..3 {
                        h.push(vi + k, vb, m[k]);
                        h.push(vb, vi + k, m[k]);
                    }
                }
            }
        }
        if let Some(cal) = self.odometry_bias {
            let w = 1.0 / (cal.prior_sigma * cal.prior_sigma);
            h.push(vb, vb, w);
            b[vb] += w * cal.rad_per_m;
        }
        (h.0, b.0)
    }

    /// Levenberg–Marquardt until converged (or `max_iterations`), then outliers out and again.
    pub fn optimize(&mut self, cfg: &OptimizeConfig) -> OptimizeReport {
        let mut report = OptimizeReport {
            initial_cost: self.cost(&self.poses, cfg.huber_k),
            ..Default::default()
        };
        if self.poses.len() < 2 {
            report.final_cost = report.initial_cost;
            return report;
        }
        // One order for every round: outliers switched off only take entries away.
        let inv = self.ordering();
        for _round in 0..3 {
            report.iterations += self.levenberg_marquardt(cfg, &inv);
            let out: Vec<usize> = (0..self.edges.len())
                .filter(|&k| {
                    let e = &self.edges[k];
                    e.robust && !e.outlier && self.chi2(e, &self.poses) > cfg.outlier_chi2
                })
                .collect();
            if out.is_empty() {
                break;
            }
            for k in &out {
                self.edges[*k].outlier = true;
            }
            report.new_outliers += out.len();
        }
        report.final_cost = self.cost(&self.poses, cfg.huber_k);
        report
    }

    fn levenberg_marquardt(&mut self, cfg: &OptimizeConfig, inv: &[usize]) -> usize {
        let c = cfg.huber_k;
        let mut cost = self.cost(&self.poses, c);
        let mut lambda = 1e-5;
        let mut nu = 2.0;
        let mut iterations = 0;
        while iterations < cfg.max_iterations {
            iterations += 1;
            let (coo, b) = self.normal_equations(c, inv);
            let mut h = CscMatrix::from(&coo);
            // Marquardt's damping: H + λ diag(H).
            let pattern = h.pattern().clone();
            {
                let (offsets, indices) = (pattern.major_offsets(), pattern.minor_indices());
                let values = h.values_mut();
                for col in 0..pattern.major_dim() {
                    for k in offsets[col]..offsets[col + 1] {
                        if indices[k] == col {
                            values[k] += lambda * values[k].max(1e-9);
                        }
                    }
                }
            }
            let Ok(chol) = CscCholesky::factor(&h) else {
                lambda *= nu;
                nu *= 2.0;
                continue;
            };
            let solved = chol.solve(&(-&b));
            let delta = DVector::from_fn(b.len(), |i, _| solved[inv[i]]);
            let mut trial = self.poses.clone();
            for (i, p) in trial.iter_mut().enumerate().skip(1) {
                let v = 3 * (i - 1);
                *p = Pose2::new(
                    p.x + delta[v],
                    p.y + delta[v + 1],
                    wrap(p.theta + delta[v + 2]),
                );
            }
            let trial_bias = self.odometry_bias.map(|c| OdometryBias {
                rad_per_m: c.rad_per_m + delta[delta.len() - 1],
                ..c
            });
            let new_cost = self.cost_with(&trial, trial_bias, c);
            if new_cost.is_finite() && new_cost < cost {
                let gain = (cost - new_cost) / cost.max(1e-300);
                self.poses = trial;
                self.odometry_bias = trial_bias;
                cost = new_cost;
                lambda = (lambda / 3.0).max(1e-12);
                nu = 2.0;
                let step = delta.amax();
                if gain < 1e-9 || step < 1e-9 {
                    break;
                }
            } else {
                lambda *= nu;
                nu *= 2.0;
                if lambda > 1e8 {
                    break;
                }
            }
        }
        iterations
    }
}

/// A COO matrix written in old positions and stored in new ones (`inv`: old → new).
struct PermutedCoo<'a>(CooMatrix<f64>, &'a [usize]);

impl PermutedCoo<'_> {
    fn push(&mut self, i: usize, j: usize, v: f64) {
        self.0.push(self.1[i], self.1[j], v);
    }
}

/// A vector written in old positions and stored in new ones.
struct PermutedVec<'a>(DVector<f64>, &'a [usize]);

impl std::ops::Index<usize> for PermutedVec<'_> {
    type Output = f64;
    fn index(&self, i: usize) -> &f64 {
        &self.0[self.1[i]]
    }
}

impl std::ops::IndexMut<usize> for PermutedVec<'_> {
    fn index_mut(&mut self, i: usize) -> &mut f64 {
        &mut self.0[self.1[i]]
    }
}

#[cfg(test)]
mod tests;
