//! What the back end found, joined to the graph: closures, optimisations, the end of the run.

use crate::graph::{Edge, EdgeKind, OptimizeReport, PoseGraph, info_of};

use super::search::Searched;
use super::worker::Answer;
use super::{Closure, Slam};

impl Slam {
    /// Adds what a search found to the graph; returns how many closures.
    pub(super) fn join(&mut self, s: Searched) -> usize {
        self.counts.closure_searches += s.searches;
        self.counts.closure_candidates += s.candidates;
        self.counts.closures_ambiguous += s.ambiguous;
        for f in &s.found {
            let mut info = info_of(self.cfg.closure_sigma_m, self.cfg.closure_sigma_rad);
            if f.heading_only {
                // No information in the position: its error there costs nothing.
                info[(0, 0)] = 0.0;
                info[(1, 1)] = 0.0;
                self.counts.closures_heading_only += 1;
            }
            self.graph.add_edge(Edge {
                from: f.from,
                to: s.i,
                z: f.z,
                info,
                kind: EdgeKind::Closure,
                robust: true,
                outlier: false,
            });
            self.closures.push(Closure {
                from: f.from,
                to: s.i,
                score: f.score,
                outlier: false,
                heading_only: f.heading_only,
            });
            self.counts.closures += 1;
            // A corridor's heading closures come at nearly every node searched there: they
            // wait for the next optimisation (or the last) instead of calling for one each.
            if f.heading_only {
                self.pending_heading += 1;
            } else {
                self.pending += 1;
            }
        }
        s.found.len()
    }

    /// Optimises the graph now (after taking what the back end's thread still owes).
    pub fn optimize(&mut self) -> OptimizeReport {
        self.take_owed();
        let r = self.graph.optimize(&self.cfg.optimize);
        self.pending = 0;
        self.pending_heading = 0;
        self.optimized(r);
        r
    }

    /// Waits for what the back end's thread still owes and joins it to the graph.
    fn take_owed(&mut self) {
        for a in self.back.drain() {
            self.take(a);
        }
    }

    /// Joins one answer of the thread: (closures added, whether the graph was optimised).
    pub(super) fn take(&mut self, a: Answer) -> (usize, bool) {
        match a {
            Answer::Searched(s) => (self.join(s), false),
            Answer::Optimized(g, r) => {
                self.apply(&g, r);
                (0, true)
            }
        }
    }

    /// Takes the thread's optimisation of the graph as it stood at its last node `n`: the
    /// poses up to `n` from it, the nodes added since moved by `n`'s correction (as each new
    /// node follows the last), and the outlier flags of the edges it had.
    fn apply(&mut self, g: &PoseGraph, r: OptimizeReport) {
        let n = g.poses.len() - 1;
        let correction = g.poses[n].compose(&self.graph.poses[n].inverse());
        for p in &mut self.graph.poses[n + 1..] {
            *p = correction.compose(p);
        }
        self.graph.poses[..=n].copy_from_slice(&g.poses);
        self.graph.odometry_bias = g.odometry_bias;
        for (e, o) in self.graph.edges.iter_mut().zip(&g.edges) {
            e.outlier = o.outlier;
        }
        self.optimized(r);
    }

    /// After an optimisation: counters, the placements' version, the closures' flags.
    fn optimized(&mut self, r: OptimizeReport) {
        self.counts.optimizations += 1;
        self.version += 1;
        // The closures' outlier flags, in the order they were added.
        let closure_edges = self
            .graph
            .edges
            .iter()
            .filter(|e| e.kind == EdgeKind::Closure);
        for (c, e) in self.closures.iter_mut().zip(closure_edges) {
            c.outlier = e.outlier;
        }
        self.counts.closures_rejected = self.closures.iter().filter(|c| c.outlier).count() as u64;
        self.last_optimization = Some(r);
    }

    /// Joins the searches still owed and optimises once more if closures (heading-only ones
    /// too) came since the last optimisation.
    pub fn finish(&mut self) {
        self.take_owed();
        if self.pending > 0 || self.pending_heading > 0 {
            self.optimize();
        }
    }
}
