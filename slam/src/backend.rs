//! SLAM that closes its loops: the front end matches each scan to a local submap, the back end
//! keeps a pose graph of the scans and closes loops against older submaps (Hess et al., "Real-
//! time loop closure in 2D LIDAR SLAM", ICRA 2016, whose design this follows in small).
//!
//! - **Front end.** Each scan is predicted from odometry and matched (the mapper's
//!   point-to-line matcher, [`Mapper`]) against the older of the two active submaps, in the
//!   *local* frame: the front end's own, which drifts. A scan that moved the motion filter's
//!   distance or angle (`node_min_*`) since the last node becomes a node and is inserted into
//!   the active submaps. A submap takes `submap_scans` nodes; the next one starts
//!   when the newest is half full, so two always overlap.
//! - **Back end.** Consecutive nodes are joined by the front end's relative pose, whose σ grows
//!   with the distance between them. Each new node is searched for in every finished submap
//!   near its estimate ([`crate::closure::ClosureGrid`], branch and bound over a window); a
//!   placement scoring `min_score` or more is refined by the point-to-line matcher and becomes
//!   a robust closure edge from the submap's node nearest the match. Where the submap's walls
//!   do not pin the placement down (a corridor: the scan slides along it; the degeneracy test
//!   of Zhang, Kaess & Singh, ICRA 2016), the edge holds the heading alone, which the walls
//!   still fix (`heading_closures`). With odometry edges, the odometry's heading bias per
//!   metre is a variable of the graph too ([`crate::graph::OdometryBias`]). Every `optimize_every`
//!   closures of the whole pose (and at the end) the graph is optimised
//!   ([`PoseGraph::optimize`]); heading-only ones wait for the next; nodes added later follow
//!   the last correction.
//! - **Beside the front end.** The search and the optimisations run on a thread of their own
//!   (`closure_lag_nodes` ≥ 1, the default 2; `worker`): a node's closures, and an optimisation
//!   of the graph as it stood at a node, join the graph `closure_lag_nodes` nodes later, and
//!   are waited for then if the thread is behind. So the front end's step does not wait for
//!   them while the thread keeps up, and the result is the same on any machine at any load.
//!   With 0 they run in the step, as each node comes.
//! - **A finished submap** is cropped to the cells it knows and handed to the search, which
//!   owns its matcher from then on; the map keeps its log-odds alone.
//! - **The map** is the submaps *re-placed*: each submap's grid, built once in the local frame,
//!   is laid into the global map through its placement ([`Slam::map`]).

use beamflow_robots::base::Pose2;

use crate::graph::{Edge, EdgeKind, OdometryBias, OptimizeReport, PoseGraph, info_of};
use crate::grid::LogOddsGrid;
use crate::mapper::{Mapper, ScanIn};

mod config;
mod join;
mod render;
mod search;
mod worker;

pub use config::SlamConfig;
use search::{Finished, Found, Job, Searched};
use worker::Back;

/// A submap: a grid in the local frame and the nodes inserted into it.
#[derive(Debug)]
struct Submap {
    grid: SubmapGrid,
    /// Its first node: the submap is placed by that node's pose.
    anchor: usize,
    /// Its last node.
    last: usize,
    nodes: usize,
    /// Travel from its first node to its last, m.
    travel_m: f64,
}

/// A submap's grid: the front end's while it is active; once finished, the closure search
/// owns the matcher and the map keeps the log-odds alone (without the per-cell hit sums,
/// six times their size).
#[derive(Debug)]
enum SubmapGrid {
    Active(Box<Mapper>),
    Finished(LogOddsGrid),
}

impl Submap {
    fn is_finished(&self) -> bool {
        matches!(self.grid, SubmapGrid::Finished(_))
    }

    /// Its finest grid.
    fn map(&self) -> &LogOddsGrid {
        match &self.grid {
            SubmapGrid::Active(m) => m.map(),
            SubmapGrid::Finished(g) => g,
        }
    }
}

/// One node of the graph.
#[derive(Debug, Clone)]
struct Node {
    /// The front end's pose (local frame).
    local: Pose2,
    /// Stamp, ns.
    stamp_ns: u64,
    /// Travel from the first node, m (front end).
    travel_m: f64,
    /// The odometry at the node.
    odom: Pose2,
}

/// A closure found: for the summary and the recording.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Closure {
    /// The submap's node nearest the match.
    pub from: usize,
    /// The node matched.
    pub to: usize,
    /// The search's score.
    pub score: f64,
    /// The optimiser switched it off as an outlier.
    pub outlier: bool,
    /// Its walls fixed the heading alone (a corridor): no information in the position.
    pub heading_only: bool,
}

/// Counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct SlamCounts {
    /// Scans seen.
    pub scans: u64,
    /// Front-end matches kept.
    pub matched: u64,
    /// Front-end matches rejected (the prediction kept).
    pub match_rejected: u64,
    /// Nodes.
    pub nodes: u64,
    /// Submaps.
    pub submaps: u64,
    /// Closure searches (one node against one submap).
    pub closure_searches: u64,
    /// Candidates the searches scored.
    pub closure_candidates: u64,
    /// Placements found but refused: too few points on the submap's walls, or (without
    /// [`SlamConfig::heading_closures`]) a scan that does not pin its position down.
    pub closures_ambiguous: u64,
    /// Closures found.
    pub closures: u64,
    /// ... of which heading-only: a scan of a corridor, which slides along it.
    pub closures_heading_only: u64,
    /// Closures the optimiser switched off as outliers.
    pub closures_rejected: u64,
    /// Optimisations.
    pub optimizations: u64,
    /// Scans not inserted because the map would have grown too large.
    pub out_of_bounds: u64,
}

/// What one scan did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SlamOutcome {
    /// The base's pose in `map` (the last optimisation's correction applied).
    pub pose: Pose2,
    /// The front end's match was kept.
    pub matched: bool,
    /// The scan became a node.
    pub node: bool,
    /// Closures found with it.
    pub closures: usize,
    /// The graph was optimised after it.
    pub optimized: bool,
}

/// The SLAM.
#[derive(Debug)]
pub struct Slam {
    /// Settings.
    pub cfg: SlamConfig,
    graph: PoseGraph,
    nodes: Vec<Node>,
    submaps: Vec<Submap>,
    closures: Vec<Closure>,
    local_pose: Pose2,
    last_odom: Option<Pose2>,
    pending: usize,
    /// Heading-only closures since the last optimisation: they do not call for one.
    pending_heading: usize,
    /// Counters.
    pub counts: SlamCounts,
    /// The last optimisation.
    pub last_optimization: Option<OptimizeReport>,
    /// Optimisations so far: the placements' version.
    version: u64,
    /// The finished submaps laid in at the placements of `version`: (version, how many, grid).
    finished_layer: std::sync::Mutex<Option<(u64, usize, LogOddsGrid)>>,
    /// The closure search and the optimisations: in the step or on their thread.
    back: Back,
}

impl Slam {
    /// A SLAM that goes on from `pose` (frame `map`) seen at odometry `odom`, with a new graph:
    /// a restarted node's. Its first scan is placed by the odometry since `odom`.
    pub fn resumed(cfg: SlamConfig, pose: Pose2, odom: Pose2) -> Self {
        let mut s = Self::new(cfg, pose);
        s.last_odom = Some(odom);
        s
    }

    /// A SLAM whose map frame puts the first pose at `initial`.
    pub fn new(cfg: SlamConfig, initial: Pose2) -> Self {
        Self {
            cfg,
            graph: PoseGraph {
                odometry_bias: (cfg.odometry_sigma_per_m > 0.0 && cfg.odometry_bias_sigma > 0.0)
                    .then_some(OdometryBias {
                        rad_per_m: 0.0,
                        prior_sigma: cfg.odometry_bias_sigma,
                    }),
                ..PoseGraph::default()
            },
            nodes: Vec::new(),
            submaps: Vec::new(),
            closures: Vec::new(),
            local_pose: initial,
            last_odom: None,
            pending: 0,
            pending_heading: 0,
            counts: SlamCounts::default(),
            last_optimization: None,
            version: 0,
            finished_layer: std::sync::Mutex::new(None),
            back: Back::new(cfg),
        }
    }

    /// Global pose of a local pose, through the last node's correction.
    fn to_global(&self, local: &Pose2) -> Pose2 {
        match self.nodes.last() {
            Some(n) => {
                let g = self.graph.poses[self.nodes.len() - 1];
                g.compose(&n.local.between(local))
            }
            None => *local,
        }
    }

    /// The submap frame → map transform of submap `j`.
    fn placement(&self, j: usize) -> Pose2 {
        let s = &self.submaps[j];
        // Through its middle node: the submap's drift is split either side.
        let k = (s.anchor + s.last) / 2;
        self.graph.poses[k].compose(&self.nodes[k].local.inverse())
    }

    /// One scan (stamped `stamp_ns`) with the odometry pose at its stamp.
    pub fn on_scan(&mut self, scan: &ScanIn, odom: Pose2, stamp_ns: u64) -> SlamOutcome {
        self.counts.scans += 1;
        let predicted = match self.last_odom {
            Some(prev) => self.local_pose.compose(&prev.between(&odom)),
            None => self.local_pose,
        };
        self.last_odom = Some(odom);
        let mut out = SlamOutcome::default();
        // The older active submap, if it holds anything.
        let matcher = self
            .submaps
            .iter()
            .position(|s| !s.is_finished() && s.nodes > 0);
        let grid = matcher.and_then(|j| match &mut self.submaps[j].grid {
            SubmapGrid::Active(m) => Some(m),
            SubmapGrid::Finished(_) => None,
        });
        let local = match grid {
            Some(grid) if self.cfg.front_end.matching => {
                match grid.on_scan_no_integrate(scan, predicted) {
                    Some(p) => {
                        self.counts.matched += 1;
                        out.matched = true;
                        p
                    }
                    None => {
                        self.counts.match_rejected += 1;
                        predicted
                    }
                }
            }
            _ => predicted,
        };
        self.local_pose = local;
        let due = match self.nodes.last() {
            None => true,
            Some(n) => {
                let d = n.local.between(&local);
                d.x.hypot(d.y) >= self.cfg.node_min_m || d.theta.abs() >= self.cfg.node_min_rad
            }
        };
        if due {
            out.node = true;
            out.closures = self.add_node(scan, local, odom, stamp_ns);
            let i = self.nodes.len() - 1;
            for a in self.back.due_at(i) {
                let (closures, optimized) = self.take(a);
                out.closures += closures;
                out.optimized |= optimized;
            }
            if self.pending >= self.cfg.optimize_every.max(1) && !self.back.optimizing() {
                if self.back.optimize(&self.graph, i) {
                    // The closures so far are in that optimisation.
                    self.pending = 0;
                    self.pending_heading = 0;
                } else {
                    self.optimize();
                    out.optimized = true;
                }
            }
        }
        out.pose = self.to_global(&local);
        out
    }

    fn add_node(&mut self, scan: &ScanIn, local: Pose2, odom: Pose2, stamp_ns: u64) -> usize {
        let i = self.nodes.len();
        let global = self.to_global(&local);
        self.graph.add_node(global);
        if let Some(prev) = self.nodes.last() {
            let z = prev.local.between(&local);
            let d = z.x.hypot(z.y);
            let c = &self.cfg;
            self.graph.add_edge(Edge {
                from: i - 1,
                to: i,
                z,
                info: info_of(
                    c.sequential_sigma_m + c.sequential_sigma_per_m * d,
                    c.sequential_sigma_rad + c.sequential_sigma_rad_per_m * d,
                ),
                kind: EdgeKind::Sequential,
                robust: false,
                outlier: false,
            });
            if c.odometry_sigma_per_m > 0.0 {
                let zo = prev.odom.between(&odom);
                let d = zo.x.hypot(zo.y);
                self.graph.add_edge(Edge {
                    from: i - 1,
                    to: i,
                    z: zo,
                    info: info_of(
                        0.005 + c.odometry_sigma_per_m * d,
                        0.002
                            + c.odometry_sigma_per_rad * zo.theta.abs()
                            + c.odometry_sigma_rad_per_m * d,
                    ),
                    kind: EdgeKind::Odometry,
                    robust: false,
                    outlier: false,
                });
            }
        }
        let travel_m = self.nodes.last().map_or(0.0, |n| {
            let d = n.local.between(&local);
            n.travel_m + d.x.hypot(d.y)
        });
        self.nodes.push(Node {
            local,
            stamp_ns,
            travel_m,
            odom,
        });
        self.counts.nodes += 1;
        // A new submap when none is active or the newest is half full.
        let half = (self.cfg.submap_scans / 2).max(1);
        let half_m = 0.5 * self.cfg.submap_max_m;
        let newest_active = self.submaps.last().filter(|s| !s.is_finished());
        if newest_active.is_none_or(|s| s.nodes >= half || s.travel_m >= half_m) {
            let mut grid = Mapper::new(self.cfg.front_end, local);
            grid.cfg.levels = 1;
            self.submaps.push(Submap {
                grid: SubmapGrid::Active(Box::new(grid)),
                anchor: i,
                last: i,
                nodes: 0,
                travel_m: 0.0,
            });
            self.counts.submaps += 1;
        }
        let full = self.cfg.submap_scans.max(1);
        let step = match i {
            0 => 0.0,
            _ => {
                let d = self.nodes[i - 1].local.between(&local);
                d.x.hypot(d.y)
            }
        };
        for j in 0..self.submaps.len() {
            let s = &mut self.submaps[j];
            let SubmapGrid::Active(grid) = &mut s.grid else {
                continue;
            };
            if !grid.integrate(scan, &local) {
                self.counts.out_of_bounds += 1;
            }
            if s.nodes > 0 {
                s.travel_m += step;
            }
            s.nodes += 1;
            s.last = i;
            if s.nodes >= full || s.travel_m >= self.cfg.submap_max_m {
                // To what it saw, in whole blocks of the closure search's cells: the search
                // grid, the matcher's and the map's layer then cover that alone.
                let block = (self.cfg.closure.resolution_m / self.cfg.front_end.resolution_m)
                    .round()
                    .max(1.0) as usize;
                for level in &mut grid.levels {
                    level.crop_to_known(block);
                }
                let layer = without_hits(grid.map());
                if let SubmapGrid::Active(grid) =
                    std::mem::replace(&mut s.grid, SubmapGrid::Finished(layer))
                {
                    let (anchor, last) = (s.anchor, s.last);
                    self.back.finish(Finished {
                        j,
                        grid: *grid,
                        anchor,
                        locals: self.nodes[anchor..=last].iter().map(|n| n.local).collect(),
                    });
                }
            }
        }
        let answered = if i.is_multiple_of(self.cfg.closure_every.max(1)) {
            let job = Job {
                i,
                scan: scan.clone(),
                candidates: self.candidates(i),
            };
            self.back.search(job)
        } else {
            None
        };
        answered.map_or(0, |s| self.join(s))
    }

    /// The nodes' stamps and optimised poses.
    pub fn trajectory(&self) -> Vec<(u64, Pose2)> {
        self.nodes
            .iter()
            .zip(&self.graph.poses)
            .map(|(n, p)| (n.stamp_ns, *p))
            .collect()
    }

    /// The closures found.
    pub fn closures(&self) -> &[Closure] {
        &self.closures
    }

    /// The graph (for drawing its edges).
    pub fn graph(&self) -> &PoseGraph {
        &self.graph
    }

    /// Adds a closure edge by hand (tests: a wrong candidate).
    pub fn inject_closure(&mut self, from: usize, to: usize, z: Pose2) {
        self.join(Searched {
            i: to,
            found: vec![Found {
                from,
                z,
                score: 0.0,
                heading_only: false,
            }],
            ..Searched::default()
        });
    }
}

/// A grid's log-odds without its hit sums.
fn without_hits(g: &LogOddsGrid) -> LogOddsGrid {
    LogOddsGrid {
        resolution: g.resolution,
        origin_x: g.origin_x,
        origin_y: g.origin_y,
        width: g.width,
        height: g.height,
        cells: g.cells.clone(),
        hits: Vec::new(),
    }
}
