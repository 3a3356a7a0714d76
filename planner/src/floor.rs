//! The floor a cleaner may use: the free heat cells of the site's main area, an exact
//! test that a straight move stays on them, and transit routes around obstacles.
//!
//! Routes (in `route.rs`) are checked leg by leg with the segment test here.

use std::collections::VecDeque;

use site::{GridGeometry, OccupancyMap, Site};

use crate::sim::dist;

/// How far a start position may be from the floor and still be snapped onto it.
pub const SNAP_RADIUS_M: f64 = 1.0;

/// How a transit was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RouteKind {
    /// The straight line was clear.
    Direct,
    /// Around obstacles, by A*.
    Around,
}

/// Counts of the transits of a plan by how they were found.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct RouteStats {
    pub direct: u32,
    pub around: u32,
}

impl RouteStats {
    pub(crate) fn add(&mut self, kind: RouteKind) {
        match kind {
            RouteKind::Direct => self.direct += 1,
            RouteKind::Around => self.around += 1,
        }
    }
}

/// The cells a plan may stand on, and how to get between them.
pub struct Floor {
    grid: GridGeometry,
    /// Free cells: every map pixel inside is free.
    free: Vec<bool>,
    /// Free cells of the largest 4-connected free area: the floor.
    floor: Vec<bool>,
}

impl Floor {
    /// The floor of a site's map under its heat grid.
    pub fn new(map: &OccupancyMap, grid: GridGeometry) -> Floor {
        Floor::from_mask(grid, grid.free_cells(map))
    }

    pub fn of_site(site: &Site) -> Floor {
        Floor::new(&site.map, site.grid)
    }

    /// A floor from a free-cell mask (as `GridGeometry::free_cells` makes).
    pub fn from_mask(grid: GridGeometry, free: Vec<bool>) -> Floor {
        let floor = largest_area(&grid, &free);
        Floor { grid, free, floor }
    }

    pub fn grid(&self) -> &GridGeometry {
        &self.grid
    }

    /// Per cell, whether a plan may use it.
    pub fn mask(&self) -> &[bool] {
        &self.floor
    }

    pub fn is_floor(&self, i: u32, j: u32) -> bool {
        i < self.grid.width && j < self.grid.height && self.floor[self.grid.index(i, j)]
    }

    /// Free cells that are cut off from the main area, so no plan reaches them.
    pub fn unreachable_free_cells(&self) -> usize {
        self.free.iter().zip(&self.floor).filter(|(f, r)| **f && !**r).count()
    }

    pub(crate) fn cell_of(&self, p: [f64; 2]) -> Option<(u32, u32)> {
        self.grid.cell_of(p[0], p[1])
    }

    pub(crate) fn centre(&self, i: u32, j: u32) -> [f64; 2] {
        self.grid.centre(i, j)
    }

    /// The floor cell holding `p`, or the nearest within `SNAP_RADIUS_M` (ties: lowest
    /// index).
    pub fn snap(&self, p: [f64; 2]) -> Option<(u32, u32)> {
        if let Some((i, j)) = self.cell_of(p).filter(|&(i, j)| self.is_floor(i, j)) {
            return Some((i, j));
        }
        let g = &self.grid;
        let r = (SNAP_RADIUS_M / g.resolution_m).ceil() as i64;
        let ci = ((p[0] - g.origin_m[0]) / g.resolution_m).floor() as i64;
        let cj = ((p[1] - g.origin_m[1]) / g.resolution_m).floor() as i64;
        let mut best: Option<(f64, (u32, u32))> = None;
        for j in (cj - r).max(0)..=(cj + r).min(i64::from(g.height) - 1) {
            for i in (ci - r).max(0)..=(ci + r).min(i64::from(g.width) - 1) {
                let (i, j) = (i as u32, j as u32);
                if !self.is_floor(i, j) {
                    continue;
                }
                let d = dist(p, self.centre(i, j));
                if d <= SNAP_RADIUS_M && best.is_none_or(|(bd, _)| d < bd) {
                    best = Some((d, (i, j)));
                }
            }
        }
        best.map(|(_, c)| c)
    }

    /// Where a base at `p` can be routed from: `p` itself on a floor cell, else the centre
    /// of the floor cell [`Floor::snap`] finds (a base's reported position may lie just
    /// over furniture or a wall, where no route starts); `None` when none is near.
    pub fn route_start(&self, p: [f64; 2]) -> Option<[f64; 2]> {
        if self.cell_of(p).is_some_and(|(i, j)| self.is_floor(i, j)) {
            return Some(p);
        }
        self.snap(p).map(|(i, j)| self.centre(i, j))
    }

    /// Whether the straight segment p-q lies on floor cells only. Passing exactly
    /// through a cell corner needs all four cells there.
    pub fn segment_clear(&self, p: [f64; 2], q: [f64; 2]) -> bool {
        let g = &self.grid;
        let to_grid = |p: [f64; 2]| [(p[0] - g.origin_m[0]) / g.resolution_m, (p[1] - g.origin_m[1]) / g.resolution_m];
        let (a, b) = (to_grid(p), to_grid(q));
        let inside = |x: f64, y: f64| x >= 0.0 && y >= 0.0 && x < f64::from(g.width) && y < f64::from(g.height);
        if !(inside(a[0], a[1]) && inside(b[0], b[1])) {
            return false;
        }
        let ok = |i: i64, j: i64| {
            i >= 0 && j >= 0 && i < i64::from(g.width) && j < i64::from(g.height) && {
                self.floor[g.index(i as u32, j as u32)]
            }
        };
        let (mut i, mut j) = (a[0].floor() as i64, a[1].floor() as i64);
        let (ie, je) = (b[0].floor() as i64, b[1].floor() as i64);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let (si, sj) = (dx.signum() as i64, dy.signum() as i64);
        let next = |x: f64, d: f64, k: i64| -> f64 {
            if d > 0.0 {
                (k as f64 + 1.0 - x) / d
            } else if d < 0.0 {
                (x - k as f64) / -d
            } else {
                f64::INFINITY
            }
        };
        let mut tx = next(a[0], dx, i);
        let mut ty = next(a[1], dy, j);
        let (dtx, dty) = (1.0 / dx.abs(), 1.0 / dy.abs());
        let budget = (ie - i).abs() + (je - j).abs() + 2;
        for _ in 0..=budget {
            if !ok(i, j) {
                return false;
            }
            if i == ie && j == je {
                return true;
            }
            if (tx - ty).abs() < 1e-9 {
                if !(ok(i + si, j) && ok(i, j + sj)) {
                    return false;
                }
                i += si;
                j += sj;
                tx += dtx;
                ty += dty;
            } else if tx < ty {
                i += si;
                tx += dtx;
            } else {
                j += sj;
                ty += dty;
            }
            if tx.min(ty) > 1.0 + 1e-9 && !(i == ie && j == je) {
                // Rounding walked past the end cell; the cells seen so far were clear.
                return ok(ie, je);
            }
        }
        false
    }
}

/// The largest 4-connected area of `free` (ties: the one found first).
fn largest_area(grid: &GridGeometry, free: &[bool]) -> Vec<bool> {
    let (w, h) = (grid.width as usize, grid.height as usize);
    let mut label = vec![usize::MAX; free.len()];
    let mut best: (usize, usize) = (0, usize::MAX);
    for start in 0..free.len() {
        if !free[start] || label[start] != usize::MAX {
            continue;
        }
        let mut size = 0;
        let mut queue = VecDeque::from([start]);
        label[start] = start;
        while let Some(k) = queue.pop_front() {
            size += 1;
            let (i, j) = (k % w, k / w);
            let mut visit = |n: usize| {
                if free[n] && label[n] == usize::MAX {
                    label[n] = start;
                    queue.push_back(n);
                }
            };
            if i > 0 {
                visit(k - 1);
            }
            if i + 1 < w {
                visit(k + 1);
            }
            if j > 0 {
                visit(k - w);
            }
            if j + 1 < h {
                visit(k + w);
            }
        }
        if size > best.0 {
            best = (size, start);
        }
    }
    label.iter().map(|&l| l == best.1).collect()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A floor drawn as text, top row first: `#` is an obstacle, anything else free.
    pub(crate) fn floor_from_art(art: &str) -> Floor {
        let rows: Vec<&str> = art.lines().map(str::trim).filter(|l| !l.is_empty()).collect();
        let height = rows.len() as u32;
        let width = rows[0].len() as u32;
        let grid = GridGeometry { origin_m: [0.0, 0.0], resolution_m: 0.1, width, height };
        let mut free = vec![false; grid.len()];
        for (r, row) in rows.iter().enumerate() {
            let j = height - 1 - r as u32;
            for (i, ch) in row.chars().enumerate() {
                free[grid.index(i as u32, j)] = ch != '#';
            }
        }
        Floor::from_mask(grid, free)
    }

    #[test]
    fn segments_are_clear_only_over_floor_cells() {
        let f = floor_from_art(
            "
            .....
            ..#..
            .....
            #....
            ",
        );
        let c = |i: u32, j: u32| f.centre(i, j);
        // (from, to, clear)
        let cases = [
            (c(0, 1), c(4, 1), true),  // the row under the block
            (c(0, 2), c(4, 2), false), // through the block at (2, 2)
            (c(1, 1), c(3, 3), false), // exactly through the block's corner
            (c(1, 3), c(3, 3), true),
            (c(0, 1), c(1, 0), false), // through the corner of (0, 0)
            (c(1, 0), c(4, 3), false), // diagonal past the block's corner at (3, 2)
            (c(4, 0), c(4, 3), true),
            ([-0.1, 0.05], c(1, 0), false), // off the grid
        ];
        for (p, q, want) in cases {
            assert_eq!(f.segment_clear(p, q), want, "{p:?} -> {q:?}");
            assert_eq!(f.segment_clear(q, p), want, "{q:?} -> {p:?}");
        }
    }
}
