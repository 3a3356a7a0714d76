//! Transit routes on the floor: straight when the line is clear, else 8-connected A*
//! over the floor cells without cutting corners, string pulled with the exact segment
//! test, so every leg provably stays on free floor.
//!
//! Not `nav::NavGrid`: it plans for bodies on an inflated grid and snaps its ends to
//! the nearest walkable cell with an unchecked leg. Tried first on the demo site, 85% of
//! its paths between needy cells either left the free cells or were not found.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use crate::floor::{Floor, RouteKind};

/// A* buffers kept between searches, so a plan's many transits allocate once; only the
/// cells a search touched are reset.
pub(crate) struct Scratch {
    cost: Vec<f64>,
    came: Vec<usize>,
    touched: Vec<usize>,
    open: BinaryHeap<Open>,
}

impl Scratch {
    pub(crate) fn new(cells: usize) -> Scratch {
        Scratch {
            cost: vec![f64::INFINITY; cells],
            came: vec![usize::MAX; cells],
            touched: Vec::new(),
            open: BinaryHeap::new(),
        }
    }

    fn reset(&mut self) {
        for &k in &self.touched {
            self.cost[k] = f64::INFINITY;
            self.came[k] = usize::MAX;
        }
        self.touched.clear();
        self.open.clear();
    }
}

impl Floor {
    /// A transit from `from` to `to` on the floor: the waypoints after `from`, ending
    /// exactly at `to`. `None` when either end is off the floor or they are not connected.
    pub fn route(&self, from: [f64; 2], to: [f64; 2]) -> Option<(Vec<[f64; 2]>, RouteKind)> {
        self.route_with(&mut Scratch::new(self.grid().len()), from, to, f64::INFINITY)
    }

    /// `route`, giving up (`None`) once the grid path would be longer than `max_cells`.
    pub(crate) fn route_with(
        &self,
        s: &mut Scratch,
        from: [f64; 2],
        to: [f64; 2],
        max_cells: f64,
    ) -> Option<(Vec<[f64; 2]>, RouteKind)> {
        if self.segment_clear(from, to) {
            return Some((vec![to], RouteKind::Direct));
        }
        let cells = self.astar(s, from, to, max_cells)?;
        let g = self.grid();
        let w = g.width as usize;
        let mut pts = Vec::with_capacity(cells.len() + 1);
        pts.push(from);
        let inner = cells.len().saturating_sub(1).max(1);
        pts.extend(cells[1..inner].iter().map(|&k| g.centre((k % w) as u32, (k / w) as u32)));
        pts.push(to);
        // Keep going while the next point is in sight from the last kept one.
        let mut out = Vec::new();
        let mut a = 0;
        while a + 1 < pts.len() {
            let mut b = a + 1;
            while b + 1 < pts.len() && self.segment_clear(pts[a], pts[b + 1]) {
                b += 1;
            }
            out.push(pts[b]);
            a = b;
        }
        Some((out, RouteKind::Around))
    }

    /// The floor cells of a shortest 8-connected path without corner cutting, both ends
    /// included.
    fn astar(&self, s: &mut Scratch, from: [f64; 2], to: [f64; 2], max_cells: f64) -> Option<Vec<usize>> {
        let on_floor = |p: [f64; 2]| self.cell_of(p).filter(|&(i, j)| self.is_floor(i, j));
        let (si, sj) = on_floor(from)?;
        let (gi, gj) = on_floor(to)?;
        let g = self.grid();
        let floor = self.mask();
        let (start, goal) = (g.index(si, sj), g.index(gi, gj));
        let (w, h) = (i64::from(g.width), i64::from(g.height));
        let heuristic = |k: usize| {
            let di = (k as i64 % w - i64::from(gi)).abs();
            let dj = (k as i64 / w - i64::from(gj)).abs();
            let (lo, hi) = (di.min(dj) as f64, di.max(dj) as f64);
            hi - lo + lo * std::f64::consts::SQRT_2
        };
        s.reset();
        s.cost[start] = 0.0;
        s.touched.push(start);
        s.open.push(Open { f: heuristic(start), k: start });
        let mut found = false;
        while let Some(Open { f, k }) = s.open.pop() {
            if k == goal {
                found = true;
                break;
            }
            if f > max_cells {
                break;
            }
            if f > s.cost[k] + heuristic(k) + 1e-9 {
                continue;
            }
            let (i, j) = (k as i64 % w, k as i64 / w);
            for (di, dj) in NEIGHBOURS {
                let (ni, nj) = (i + di, j + dj);
                if ni < 0 || nj < 0 || ni >= w || nj >= h {
                    continue;
                }
                let n = (nj * w + ni) as usize;
                if !floor[n] {
                    continue;
                }
                let diagonal = di != 0 && dj != 0;
                if diagonal && !(floor[(j * w + ni) as usize] && floor[(nj * w + i) as usize]) {
                    continue;
                }
                let c = s.cost[k] + if diagonal { std::f64::consts::SQRT_2 } else { 1.0 };
                if c < s.cost[n] {
                    if s.cost[n].is_infinite() {
                        s.touched.push(n);
                    }
                    s.cost[n] = c;
                    s.came[n] = k;
                    s.open.push(Open { f: c + heuristic(n), k: n });
                }
            }
        }
        if !found {
            return None;
        }
        let mut cells = vec![goal];
        let mut c = goal;
        while c != start {
            c = s.came[c];
            cells.push(c);
        }
        cells.reverse();
        Some(cells)
    }
}

const NEIGHBOURS: [(i64, i64); 8] = [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)];

/// An open-list entry: lowest `f` first, ties by lowest cell index, so the search never
/// depends on anything but the grid.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Open {
    f: f64,
    k: usize,
}

impl Eq for Open {}

impl Ord for Open {
    fn cmp(&self, other: &Self) -> Ordering {
        other.f.total_cmp(&self.f).then_with(|| other.k.cmp(&self.k))
    }
}

impl PartialOrd for Open {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::floor::tests::floor_from_art;

    #[test]
    fn routes_go_around_obstacles_and_give_up_past_their_budget() {
        let f = floor_from_art(
            "
            ......
            .####.
            .#....
            .#.##.
            ......
            ",
        );
        let c = |i: u32, j: u32| f.centre(i, j);
        // (from, to, kind, legs)
        let cases = [
            (c(2, 2), c(0, 4), RouteKind::Around, 3), // down, west along row 0, up
            (c(0, 0), c(5, 0), RouteKind::Direct, 1),
            (c(2, 1), c(5, 4), RouteKind::Around, 3), // up, along row 2, up the east side
        ];
        for (from, to, kind, legs) in cases {
            let (path, got) = f.route(from, to).expect("connected");
            assert_eq!((got, path.len()), (kind, legs), "{from:?} -> {to:?}: {path:?}");
            assert_eq!(path.last(), Some(&to));
            let mut prev = from;
            for p in path {
                assert!(f.segment_clear(prev, p), "{prev:?} -> {p:?}");
                prev = p;
            }
        }
        // The detour from (2, 2) to (0, 4) is 8 cells long: a budget of 5 gives up.
        let mut s = Scratch::new(f.grid().len());
        assert!(f.route_with(&mut s, c(2, 2), c(0, 4), 5.0).is_none());
        assert!(f.route_with(&mut s, c(2, 2), c(0, 4), 20.0).is_some());
        assert_eq!(f.unreachable_free_cells(), 0);
    }
}
