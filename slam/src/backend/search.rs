//! The closure search of each new node in the older submaps.
//!
//! The front end picks the candidates (every finished submap left `closure_min_travel_m` ago,
//! with the node's pose in its frame by the current placements) and the [`Searcher`] searches
//! them. The searcher owns the finished submaps' grids and search grids, so it can run on a
//! thread of its own ([`super::worker`]) while the front end goes on.

use beamflow_robots::base::Pose2;

use crate::closure::{ClosureGrid, SearchCost};
use crate::mapper::{Mapper, ScanIn};

use super::{Slam, SlamConfig};

/// A finished submap as the search needs it.
#[derive(Debug)]
struct Searchable {
    /// Its grid: the matcher that refines a placement.
    grid: Mapper,
    /// The search grid built from it.
    closure: ClosureGrid,
    /// Its first node.
    anchor: usize,
    /// The front end's poses of its nodes, `anchor` first.
    locals: Vec<Pose2>,
}

/// A finished submap handed to the searcher.
#[derive(Debug)]
pub(super) struct Finished {
    /// Its index.
    pub j: usize,
    /// Its grid.
    pub grid: Mapper,
    /// Its first node.
    pub anchor: usize,
    /// The front end's poses of its nodes, `anchor` first.
    pub locals: Vec<Pose2>,
}

/// One node to search for.
#[derive(Debug)]
pub(super) struct Job {
    /// The node.
    pub i: usize,
    /// Its scan.
    pub scan: ScanIn,
    /// The submaps to search, each with the node's pose in the submap's frame.
    pub candidates: Vec<(usize, Pose2)>,
}

/// A closure the search found: an edge to add.
#[derive(Debug, Clone, Copy)]
pub(super) struct Found {
    /// The submap's node nearest the match.
    pub from: usize,
    /// The node's pose seen from `from`.
    pub z: Pose2,
    /// The search's score.
    pub score: f64,
    /// The walls fix its heading alone ([`SlamConfig::heading_closures`]).
    pub heading_only: bool,
}

/// What one job found, with its counters.
#[derive(Debug, Default)]
pub(super) struct Searched {
    /// The node searched for.
    pub i: usize,
    /// The closures, in the order of the submaps.
    pub found: Vec<Found>,
    /// Searches run (one submap each).
    pub searches: u64,
    /// Candidates scored.
    pub candidates: u64,
    /// Placements found but refused.
    pub ambiguous: u64,
}

/// The finished submaps and the search in them.
#[derive(Debug)]
pub(super) struct Searcher {
    cfg: SlamConfig,
    submaps: Vec<Option<Searchable>>,
}

impl Searcher {
    pub fn new(cfg: SlamConfig) -> Self {
        Self {
            cfg,
            submaps: Vec::new(),
        }
    }

    /// Takes a finished submap and builds its search grid.
    pub fn finish(&mut self, f: Finished) {
        let closure = ClosureGrid::new(f.grid.map(), &self.cfg.closure);
        if self.submaps.len() <= f.j {
            self.submaps.resize_with(f.j + 1, || None);
        }
        self.submaps[f.j] = Some(Searchable {
            grid: f.grid,
            closure,
            anchor: f.anchor,
            locals: f.locals,
        });
    }

    /// Searches a node in its candidate submaps.
    pub fn search(&mut self, job: &Job) -> Searched {
        let cfg = &self.cfg;
        let mut out = Searched {
            i: job.i,
            ..Searched::default()
        };
        for &(j, guess) in &job.candidates {
            let Some(Some(s)) = self.submaps.get_mut(j) else {
                continue;
            };
            if !s.closure.contains(guess.x, guess.y) {
                continue;
            }
            out.searches += 1;
            let grid = &mut s.grid;
            // The scan's points, through the matcher (which keeps them).
            let _ = grid.on_scan_no_integrate(&job.scan, guess);
            let points = crate::closure::thin(grid.points(), cfg.closure.voxel_m);
            let mut cost = SearchCost::default();
            let hit = s.closure.search(&points, guess, &cfg.closure, &mut cost);
            out.candidates += cost.scored;
            let Some(hit) = hit else { continue };
            // Refine on the fine grid with a loose prior around the search's pose.
            let keep = grid.cfg;
            grid.cfg.prior_m = cfg.closure.resolution_m;
            grid.cfg.prior_rad = 0.05;
            let refined = grid.on_scan_no_integrate(&job.scan, hit.pose);
            grid.cfg = keep;
            let Some(m) = refined else { continue };
            let fit = grid.fit_at(m);
            // Walls that do not pin the position down (a corridor: the scan slides along it)
            // still fix the heading.
            let heading_only = fit.constraint < cfg.closure.min_constraint;
            if fit.inlier_share < cfg.closure.min_inliers || (heading_only && !cfg.heading_closures)
            {
                out.ambiguous += 1;
                continue;
            }
            // From the submap's node nearest the match: the relation then spans metres of
            // the submap, not its whole length (over which the local frame drifts).
            let d = |l: &Pose2| (l.x - m.x).hypot(l.y - m.y);
            let (k, local) = s
                .locals
                .iter()
                .enumerate()
                .min_by(|(_, p), (_, q)| d(p).total_cmp(&d(q)))
                .map_or((0, Pose2::default()), |(k, l)| (k, *l));
            out.found.push(Found {
                from: s.anchor + k,
                z: local.between(&m),
                score: hit.score,
                heading_only,
            });
        }
        out
    }
}

impl Slam {
    /// The submaps node `i` is searched in, each with the node's pose in its frame.
    pub(super) fn candidates(&self, i: usize) -> Vec<(usize, Pose2)> {
        let gi = self.graph.poses[i];
        (0..self.submaps.len())
            .filter(|&j| {
                let s = &self.submaps[j];
                s.is_finished()
                    && self.nodes[i].travel_m - self.nodes[s.last].travel_m
                        >= self.cfg.closure_min_travel_m
            })
            .map(|j| (j, self.placement(j).between(&gi)))
            .collect()
    }
}
