//! The closure search of each new node in the older submaps.

use crate::closure::SearchCost;
use crate::graph::{Edge, EdgeKind, info_of};

use super::{Closure, Slam};

impl Slam {
    /// Searches node `i` in every finished submap it is not part of and that lies near it.
    pub(super) fn search_closures(&mut self, i: usize) -> usize {
        let mut found = 0;
        let gi = self.graph.poses[i];
        let scan = self.nodes[i].scan.clone();
        for j in 0..self.submaps.len() {
            let s = &self.submaps[j];
            if s.closure.is_none()
                || self.nodes[i].travel_m - self.nodes[s.last].travel_m
                    < self.cfg.closure_min_travel_m
            {
                continue;
            }
            let place = self.placement(j);
            let guess = place.between(&gi);
            let sm = &mut self.submaps[j];
            let (Some(cg), grid) = (&sm.closure, &mut sm.grid) else {
                continue;
            };
            if !cg.contains(guess.x, guess.y) {
                continue;
            }
            self.counts.closure_searches += 1;
            // The scan's points, through the matcher (which keeps them).
            let _ = grid.on_scan_no_integrate(&scan, guess);
            let points = crate::closure::thin(grid.points(), self.cfg.closure.voxel_m);
            let mut cost = SearchCost::default();
            let hit = cg.search(&points, guess, &self.cfg.closure, &mut cost);
            self.counts.closure_candidates += cost.scored;
            let Some(hit) = hit else { continue };
            // Refine on the fine grid with a loose prior around the search's pose.
            let keep = grid.cfg;
            grid.cfg.prior_m = self.cfg.closure.resolution_m;
            grid.cfg.prior_rad = 0.05;
            let refined = grid.on_scan_no_integrate(&scan, hit.pose);
            grid.cfg = keep;
            let Some(m) = refined else { continue };
            let fit = grid.fit_at(m);
            if fit.inlier_share < self.cfg.closure.min_inliers
                || fit.constraint < self.cfg.closure.min_constraint
            {
                self.counts.closures_ambiguous += 1;
                continue;
            }
            // From the submap's node nearest the match: the relation then spans metres of
            // the submap, not its whole length (over which the local frame drifts).
            let (a, b) = (self.submaps[j].anchor, self.submaps[j].last);
            let anchor = (a..=b)
                .min_by(|&p, &q| {
                    let d = |k: usize| {
                        let l = self.nodes[k].local;
                        (l.x - m.x).hypot(l.y - m.y)
                    };
                    d(p).total_cmp(&d(q))
                })
                .unwrap_or(a);
            let z = self.nodes[anchor].local.between(&m);
            self.graph.add_edge(Edge {
                from: anchor,
                to: i,
                z,
                info: info_of(self.cfg.closure_sigma_m, self.cfg.closure_sigma_rad),
                kind: EdgeKind::Closure,
                robust: true,
                outlier: false,
            });
            self.closures.push(Closure {
                from: anchor,
                to: i,
                score: hit.score,
                outlier: false,
            });
            self.counts.closures += 1;
            self.pending += 1;
            found += 1;
        }
        found
    }
}
