//! Where a body may go: an inflated free-floor grid, A* over it, and string-pulled paths.
//!
//! Built once from the occupancy map, so no planning happens per step; a plan is made once
//! per leg. Shared by the crowd simulator (people) and the robots (bases).

pub mod astar;

use std::collections::VecDeque;

use astar::neighbours;

use site::{GridGeometry, OccupancyMap};

/// Planning cell size.
const CELL_M: f64 = 0.1;
/// People: paths keep about a body's half width from obstacles.
pub const PERSON_PLAN_CLEARANCE_M: f64 = 0.25;
/// People: a body centre never comes closer than this to an obstacle.
pub const PERSON_STEP_CLEARANCE_M: f64 = 0.1;
/// Near a path's two ends, segments may use the hard limit instead of the plan clearance,
/// because seats' approach points and queue slots sit closer to furniture than 0.25 m.
const END_SLACK_M: f64 = 0.45;
/// How far from a point to look for a plannable cell to start or end on.
const SNAP_RADIUS_M: f64 = 1.0;

pub struct NavGrid {
    geom: GridGeometry,
    /// Free with the plan clearance around the cell.
    walk: Vec<bool>,
    /// Free with the step (hard) clearance around the cell.
    hard: Vec<bool>,
    /// Centres of the walkable cells in the largest connected area, for random destinations.
    floor: Vec<[f64; 2]>,
    /// Whether each cell is in that largest area.
    area: Vec<bool>,
}

impl NavGrid {
    /// A grid for a body that plans `plan_clearance_m` from obstacles and never comes
    /// closer than `step_clearance_m`.
    pub fn new(map: &OccupancyMap, plan_clearance_m: f64, step_clearance_m: f64) -> NavGrid {
        let geom = GridGeometry::over_map(map, CELL_M);
        let h = CELL_M / 2.0;
        let free_with = |clearance: f64| -> Vec<bool> {
            (0..geom.height)
                .flat_map(|j| (0..geom.width).map(move |i| (i, j)))
                .map(|(i, j)| {
                    let [x, y] = geom.centre(i, j);
                    map.box_is_free(x - h, y - h, x + h, y + h, clearance)
                })
                .collect()
        };
        let walk = free_with(plan_clearance_m);
        let hard = free_with(step_clearance_m);
        let mut nav = NavGrid { geom, walk, hard, floor: Vec::new(), area: Vec::new() };
        let cells = nav.largest_area();
        nav.area = vec![false; nav.walk.len()];
        for &k in &cells {
            nav.area[k] = true;
        }
        nav.floor = cells.into_iter().map(|k| nav.centre(k)).collect();
        nav
    }

    /// Keeps only the random destinations for which `keep` holds.
    pub fn restrict_floor(&mut self, keep: impl Fn([f64; 2]) -> bool) {
        self.floor.retain(|&p| keep(p));
    }

    /// Whether a body centre may be at `p`.
    pub fn can_stand(&self, p: [f64; 2]) -> bool {
        self.cell(p).is_some_and(|k| self.hard[k])
    }

    /// Walkable floor points (cell centres) of the largest connected area, for random
    /// destinations.
    pub fn floor(&self) -> &[[f64; 2]] {
        &self.floor
    }

    /// The grid's extent: (x0, y0, x1, y1).
    pub fn bounds(&self) -> (f64, f64, f64, f64) {
        let g = &self.geom;
        (
            g.origin_m[0],
            g.origin_m[1],
            g.origin_m[0] + f64::from(g.width) * g.resolution_m,
            g.origin_m[1] + f64::from(g.height) * g.resolution_m,
        )
    }

    /// The walkable stretches [x_start, x_end] (cell centres) of the row at height `y`,
    /// west to east; empty off the grid.
    pub fn free_stretches_x(&self, y: f64) -> Vec<(f64, f64)> {
        let g = &self.geom;
        let Some((_, j)) = g.cell_of(g.origin_m[0], y) else {
            return Vec::new();
        };
        let mut out = Vec::new();
        let mut start: Option<u32> = None;
        for i in 0..=g.width {
            let walkable = i < g.width && self.walk[g.index(i, j)] && self.floor_has(i, j);
            match (walkable, start) {
                (true, None) => start = Some(i),
                (false, Some(s)) => {
                    out.push((g.centre(s, j)[0], g.centre(i - 1, j)[0]));
                    start = None;
                }
                _ => {}
            }
        }
        out
    }

    fn floor_has(&self, i: u32, j: u32) -> bool {
        self.area[self.geom.index(i, j)]
    }

    /// A path from `from` to `to`: the waypoints after `from`, ending exactly at `to`.
    /// `None` when a body cannot stand at either end, either end is far from walkable
    /// floor, or no route exists.
    pub fn plan(&self, from: [f64; 2], to: [f64; 2]) -> Option<Vec<[f64; 2]>> {
        if !(self.can_stand(from) && self.can_stand(to)) {
            return None;
        }
        let s = self.snap(from)?;
        let g = self.snap(to)?;
        let cells = self.astar(s, g)?;
        let mut pts = Vec::with_capacity(cells.len() + 2);
        pts.push(from);
        pts.extend(cells.iter().map(|&k| self.centre(k)));
        pts.push(to);
        Some(self.pull(&pts, from, to))
    }

    /// Whether the straight segment p-q keeps the plan clearance, relaxed near the ends.
    fn clear(&self, p: [f64; 2], q: [f64; 2], ends: ([f64; 2], [f64; 2])) -> bool {
        let len = dist(p, q);
        let n = (len / 0.05).ceil().max(1.0) as usize;
        (0..=n).all(|k| {
            let t = k as f64 / n as f64;
            let x = [p[0] + (q[0] - p[0]) * t, p[1] + (q[1] - p[1]) * t];
            match self.cell(x) {
                Some(c) if self.walk[c] => true,
                Some(c) => self.hard[c] && (dist(x, ends.0) < END_SLACK_M || dist(x, ends.1) < END_SLACK_M),
                None => false,
            }
        })
    }

    /// String pulling: from each kept point, keep going while the next point is in sight.
    fn pull(&self, pts: &[[f64; 2]], from: [f64; 2], to: [f64; 2]) -> Vec<[f64; 2]> {
        let mut out = Vec::new();
        let mut a = 0;
        while a + 1 < pts.len() {
            let mut b = a + 1;
            while b + 1 < pts.len() && self.clear(pts[a], pts[b + 1], (from, to)) {
                b += 1;
            }
            out.push(pts[b]);
            a = b;
        }
        out
    }

    fn cell(&self, p: [f64; 2]) -> Option<usize> {
        self.geom.cell_of(p[0], p[1]).map(|(i, j)| self.geom.index(i, j))
    }

    fn centre(&self, k: usize) -> [f64; 2] {
        let w = self.geom.width as usize;
        self.geom.centre((k % w) as u32, (k / w) as u32)
    }

    /// The walkable cell nearest to `p` within `SNAP_RADIUS_M` (ties: lowest index).
    fn snap(&self, p: [f64; 2]) -> Option<usize> {
        if let Some(k) = self.cell(p).filter(|&k| self.walk[k]) {
            return Some(k);
        }
        let r = (SNAP_RADIUS_M / CELL_M).ceil() as i64;
        let (w, h) = (i64::from(self.geom.width), i64::from(self.geom.height));
        let ci = ((p[0] - self.geom.origin_m[0]) / CELL_M).floor() as i64;
        let cj = ((p[1] - self.geom.origin_m[1]) / CELL_M).floor() as i64;
        let mut best: Option<(f64, usize)> = None;
        for j in (cj - r).max(0)..=(cj + r).min(h - 1) {
            for i in (ci - r).max(0)..=(ci + r).min(w - 1) {
                let k = (j * w + i) as usize;
                if !self.walk[k] {
                    continue;
                }
                let d = dist(p, self.centre(k));
                if d <= SNAP_RADIUS_M && best.is_none_or(|(bd, _)| d < bd) {
                    best = Some((d, k));
                }
            }
        }
        best.map(|(_, k)| k)
    }

    /// 8-connected A* without corner cutting over the walkable cells; costs in cells.
    fn astar(&self, s: usize, g: usize) -> Option<Vec<usize>> {
        let mut scratch = astar::Scratch::new(self.walk.len());
        astar::astar(&mut scratch, self.geom.width, self.geom.height, |k| self.walk[k], s, g, f64::INFINITY)
    }

    /// The cells of the largest 8-connected walkable area, in index order.
    fn largest_area(&self) -> Vec<usize> {
        let w = self.geom.width as i64;
        let h = self.geom.height as i64;
        let mut label = vec![usize::MAX; self.walk.len()];
        let mut best: Vec<usize> = Vec::new();
        for start in 0..self.walk.len() {
            if !self.walk[start] || label[start] != usize::MAX {
                continue;
            }
            let mut area = vec![start];
            let mut queue = VecDeque::from([start]);
            label[start] = start;
            while let Some(k) = queue.pop_front() {
                for (n, _, _) in neighbours(k, w, h) {
                    if self.walk[n] && label[n] == usize::MAX {
                        label[n] = start;
                        area.push(n);
                        queue.push_back(n);
                    }
                }
            }
            if area.len() > best.len() {
                best = area;
            }
        }
        best.sort_unstable();
        best
    }
}

pub fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_avoid_furniture_and_end_at_the_goal() {
        let site = site::Site::load(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt"))
            .expect("site");
        let nav = NavGrid::new(&site.map, PERSON_PLAN_CLEARANCE_M, PERSON_STEP_CLEARANCE_M);
        // South door to the middle stall's service point, across the seating area.
        let cases = [([7.5, 0.5], [7.8, 10.6]), ([0.5, 4.75], [13.8, 10.6]), ([15.0, 1.0], [2.0, 2.6])];
        for (from, to) in cases {
            let path = nav.plan(from, to).expect("route exists");
            assert_eq!(path.last().copied(), Some(to));
            let mut prev = from;
            for &p in &path {
                let n = (dist(prev, p) / 0.02).ceil() as usize;
                for k in 0..=n {
                    let t = k as f64 / n.max(1) as f64;
                    let x = prev[0] + (p[0] - prev[0]) * t;
                    let y = prev[1] + (p[1] - prev[1]) * t;
                    assert!(site.map.box_is_free(x, y, x, y, 0.08), "({x:.2}, {y:.2}) on {path:?}");
                }
                prev = p;
            }
            // String pulling leaves few corners on this open floor.
            assert!(path.len() < 8, "{path:?}");
        }
        // A table top is no destination.
        assert!(nav.plan([7.5, 0.5], [3.2, 2.6]).is_none());
        assert!(!nav.can_stand([3.2, 2.6]) && nav.can_stand([2.0, 2.6]));
    }
}
