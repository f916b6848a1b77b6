//! The map of the SLAM: its submaps laid in at their optimised places.

use crate::grid::{L_MAX, L_MIN, LogOddsGrid};

use super::Slam;

impl Slam {
    /// The map: every submap laid in through its placement (log-odds summed, clamped). The
    /// finished submaps' layer is kept until the next optimisation moves them, so a map costs
    /// the two active submaps and a copy.
    pub fn map(&self) -> LogOddsGrid {
        let finished = self.submaps.iter().take_while(|s| s.is_finished()).count();
        let mut layer = match self.finished_layer.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        let stale = !matches!(&*layer, Some((v, n, _)) if *v == self.version && *n <= finished);
        if stale {
            let res = self.cfg.front_end.resolution_m;
            let start = self.graph.poses.first().copied().unwrap_or(self.local_pose);
            let grid = LogOddsGrid::new(res, start.x, start.y, self.cfg.front_end.initial_size_m);
            *layer = Some((self.version, 0, grid));
        }
        if let Some((_, n, grid)) = layer.as_mut() {
            for j in *n..finished {
                self.lay(grid, j);
            }
            *n = finished;
        }
        let mut out = match &*layer {
            Some((_, _, g)) => g.clone(),
            None => LogOddsGrid::new(self.cfg.front_end.resolution_m, 0.0, 0.0, 1.0),
        };
        drop(layer);
        for j in finished..self.submaps.len() {
            self.lay(&mut out, j);
        }
        out
    }

    /// Lays submap `j` into `out` through its placement.
    fn lay(&self, out: &mut LogOddsGrid, j: usize) {
        let res = out.resolution;
        let place = self.placement(j);
        let g = self.submaps[j].map();
        // The submap's corners in the map frame.
        let (w, h) = (
            g.width as f64 * g.resolution,
            g.height as f64 * g.resolution,
        );
        let corners = [[0.0, 0.0], [w, 0.0], [0.0, h], [w, h]]
            .map(|c| place.apply([g.origin_x + c[0], g.origin_y + c[1]]));
        let (x0, x1) = corners
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), c| (a.min(c[0]), b.max(c[0])));
        let (y0, y1) = corners
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), c| (a.min(c[1]), b.max(c[1])));
        if !(x1 - x0 < crate::mapper::MAX_MAP_M && y1 - y0 < crate::mapper::MAX_MAP_M) {
            return;
        }
        out.ensure(x0, y0, x1, y1);
        let inv = place.inverse();
        let (c0, c1) = (
            ((x0 - out.origin_x) / res).floor().max(0.0) as usize,
            (((x1 - out.origin_x) / res).ceil() as usize).min(out.width),
        );
        let (r0, r1) = (
            ((y0 - out.origin_y) / res).floor().max(0.0) as usize,
            (((y1 - out.origin_y) / res).ceil() as usize).min(out.height),
        );
        for row in r0..r1 {
            let y = out.origin_y + (row as f64 + 0.5) * res;
            for col in c0..c1 {
                let x = out.origin_x + (col as f64 + 0.5) * res;
                let q = inv.apply([x, y]);
                let Some((sc, sr)) = g.cell_of(q[0], q[1]) else {
                    continue;
                };
                let v = g.at(sc, sr);
                if v.is_nan() {
                    continue;
                }
                let c = &mut out.cells[row * out.width + col];
                let l = if c.is_nan() { 0.0 } else { *c };
                *c = (l + v).clamp(L_MIN, L_MAX);
            }
        }
    }
}
