//! Transit routes on the floor: straight when the line is clear, else 8-connected A*
//! over the floor cells without cutting corners, string pulled with the exact segment
//! test, so every leg provably stays on free floor.
//!
//! The search itself is `nav::astar`, shared with `nav::NavGrid`; not `NavGrid::plan`,
//! which plans for bodies on an inflated grid and snaps its ends to the nearest walkable
//! cell with an unchecked leg (tried first on the demo site, 85% of its paths between
//! needy cells either left the free cells or were not found).

use nav::astar::astar;
pub(crate) use nav::astar::Scratch;

use crate::floor::{Floor, RouteKind};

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
    /// included: `nav`'s A* over the floor mask.
    fn astar(&self, s: &mut Scratch, from: [f64; 2], to: [f64; 2], max_cells: f64) -> Option<Vec<usize>> {
        let on_floor = |p: [f64; 2]| self.cell_of(p).filter(|&(i, j)| self.is_floor(i, j));
        let (si, sj) = on_floor(from)?;
        let (gi, gj) = on_floor(to)?;
        let g = self.grid();
        let floor = self.mask();
        astar(s, g.width, g.height, |k| floor[k], g.index(si, sj), g.index(gi, gj), max_cells)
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
