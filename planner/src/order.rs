//! The order a cleaner visits lanes in: boustrophedon regions zig-zagged and chained
//! nearest-first, or lanes chained greedily one by one. "Nearest" is the estimated time
//! along the real route, turns included, not the straight-line distance.

use crate::dose::DoseModel;
use crate::floor::Floor;
use crate::lanes::{ends, Lane, Visit};
use crate::route::Scratch;
use crate::sim::dist;

/// Picks where to go next: estimated seconds to get somewhere and set off along a lane.
struct Chooser<'a> {
    floor: &'a Floor,
    model: &'a DoseModel,
    scratch: Scratch,
}

impl<'a> Chooser<'a> {
    fn new(floor: &'a Floor, model: &'a DoseModel) -> Chooser<'a> {
        Chooser { floor, model, scratch: Scratch::new(floor.grid().len()) }
    }

    /// Seconds of turning (and the stop before it) from heading `a` to `b`.
    fn turn_s(&self, a: Option<[f64; 2]>, b: [f64; 2]) -> f64 {
        let Some(a) = a else { return 0.0 };
        let angle = (a[0] * b[0] + a[1] * b[1]).clamp(-1.0, 1.0).acos();
        if angle > 1e-3 {
            self.model.turn_time_s(angle) + self.model.top_speed() / self.model.accel()
        } else {
            0.0
        }
    }

    /// Travel at top speed along the route from `from` to `to`, plus the turns on the way
    /// and onto `dir`; `None` when the route is sure to take longer than `cap_s`.
    fn transfer_s(
        &mut self,
        from: [f64; 2],
        heading: Option<[f64; 2]>,
        to: [f64; 2],
        dir: [f64; 2],
        cap_s: f64,
    ) -> Option<f64> {
        // Grid paths are at most ~8% longer than the pulled ones: keep a margin.
        let max_cells = cap_s * self.model.top_speed() / self.floor.grid().resolution_m * 1.1 + 2.0;
        let (path, _) = self.floor.route_with(&mut self.scratch, from, to, max_cells)?;
        let (mut t, mut prev, mut h) = (0.0, from, heading);
        for p in path {
            let d = dist(prev, p);
            if d > 1e-9 {
                let u = [(p[0] - prev[0]) / d, (p[1] - prev[1]) / d];
                t += d / self.model.top_speed() + self.turn_s(h, u);
                h = Some(u);
            }
            prev = p;
        }
        Some(t + self.turn_s(h, dir))
    }

    /// A lower bound of `transfer_s`: the straight line at top speed, and the net change
    /// of heading (the turns sum to at least that), with one stop if any turn is needed.
    fn bound_s(&self, from: [f64; 2], heading: Option<[f64; 2]>, to: [f64; 2], dir: [f64; 2]) -> f64 {
        let d = dist(from, to);
        let travel = d / self.model.top_speed();
        let Some(h) = heading else { return travel };
        let ahead = d < 1e-9 || {
            let u = [(to[0] - from[0]) / d, (to[1] - from[1]) / d];
            h[0] * u[0] + h[1] * u[1] > 1.0 - 1e-9
        };
        let net = (h[0] * dir[0] + h[1] * dir[1]).clamp(-1.0, 1.0).acos();
        if net > 1e-3 || !ahead {
            travel + self.model.turn_time_s(net) + self.model.top_speed() / self.model.accel()
        } else {
            travel
        }
    }

    /// The cheapest candidate (entry point, lane direction, payload) from `pos`.
    /// Candidates are tried in the order of their lower bounds and only routed while
    /// they could still win. Ties: the first given.
    fn best<T: Copy>(
        &mut self,
        pos: [f64; 2],
        heading: Option<[f64; 2]>,
        cands: &mut [(f64, [f64; 2], [f64; 2], T)],
    ) -> Option<T> {
        for c in cands.iter_mut() {
            c.0 = self.bound_s(pos, heading, c.1, c.2);
        }
        cands.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut best: Option<(f64, T)> = None;
        for &(bound, entry, dir, payload) in cands.iter() {
            if best.is_some_and(|b| bound >= b.0) {
                break;
            }
            let cap = best.map_or(f64::INFINITY, |b| b.0);
            if let Some(est) = self.transfer_s(pos, heading, entry, dir, cap) {
                if est < cap {
                    best = Some((est, payload));
                }
            }
        }
        best.map(|b| b.1)
    }
}

/// Zig-zag through each region, regions chained nearest-first: from wherever the robot
/// is, the region and entry corner (bottom or top, either end) cheapest to reach.
pub(crate) fn order_regions(
    floor: &Floor,
    lanes: &[Lane],
    regions: &[Vec<usize>],
    model: &DoseModel,
    start: [f64; 2],
) -> Vec<Visit> {
    let g = floor.grid();
    let centre = |c: (u32, u32)| g.centre(c.0, c.1);
    let mut chooser = Chooser::new(floor, model);
    let tour = |r: &[usize], from_bottom: bool, first_forward: bool| -> Vec<Visit> {
        let mut idx: Vec<usize> = r.to_vec();
        if !from_bottom {
            idx.reverse();
        }
        idx.into_iter().enumerate().map(|(k, lane)| Visit { lane, forward: first_forward == (k % 2 == 0) }).collect()
    };
    let mut done = vec![false; regions.len()];
    let mut out = Vec::new();
    let (mut pos, mut heading) = (start, None);
    let mut cands = Vec::with_capacity(4 * regions.len());
    for _ in 0..regions.len() {
        cands.clear();
        for (r, reg) in regions.iter().enumerate() {
            if done[r] {
                continue;
            }
            for from_bottom in [true, false] {
                for first_forward in [true, false] {
                    let l = &lanes[if from_bottom { reg[0] } else { reg[reg.len() - 1] }];
                    let (entry, _) = ends(l, first_forward);
                    cands.push((0.0, centre(entry), l.axis.unit(first_forward), (r, from_bottom, first_forward)));
                }
            }
        }
        let Some((r, from_bottom, first_forward)) = chooser.best(pos, heading, &mut cands) else {
            break;
        };
        done[r] = true;
        let visits = tour(&regions[r], from_bottom, first_forward);
        if let Some(last) = visits.last() {
            let l = &lanes[last.lane];
            let (_, exit) = ends(l, last.forward);
            pos = centre(exit);
            heading = Some(l.axis.unit(last.forward));
        }
        out.extend(visits);
    }
    out
}

/// Lanes chained one at a time: from wherever the robot is, the lane and direction
/// cheapest to reach and start.
pub(crate) fn order_greedy(floor: &Floor, lanes: &[Lane], model: &DoseModel, start: [f64; 2]) -> Vec<Visit> {
    let g = floor.grid();
    let centre = |c: (u32, u32)| g.centre(c.0, c.1);
    let mut chooser = Chooser::new(floor, model);
    let mut done = vec![false; lanes.len()];
    let mut out = Vec::with_capacity(lanes.len());
    let (mut pos, mut heading) = (start, None);
    let mut cands = Vec::with_capacity(2 * lanes.len());
    for _ in 0..lanes.len() {
        cands.clear();
        for (k, lane) in lanes.iter().enumerate() {
            if done[k] {
                continue;
            }
            for forward in [true, false] {
                let (entry, _) = ends(lane, forward);
                cands.push((0.0, centre(entry), lane.axis.unit(forward), Visit { lane: k, forward }));
            }
        }
        let Some(v) = chooser.best(pos, heading, &mut cands) else {
            break;
        };
        done[v.lane] = true;
        let l = &lanes[v.lane];
        let (_, exit) = ends(l, v.forward);
        pos = centre(exit);
        heading = Some(l.axis.unit(v.forward));
        out.push(v);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::floor::tests::floor_from_art;
    use crate::lanes::{lanes, regions, Axis, Bounds};

    #[test]
    fn regions_are_zigzagged_from_the_nearest_corner() {
        // (floor art, top row first; start; the lanes in visiting order as (row, forward))
        type Case<'a> = (&'a str, [f64; 2], Vec<(u32, bool)>);
        let cases: [Case; 3] = [
            // From the south-west corner: east, west, east.
            ("....\n....\n....", [0.05, 0.05], vec![(0, true), (1, false), (2, true)]),
            // From the north-east corner: west along the top first.
            ("....\n....\n....", [0.35, 0.25], vec![(2, false), (1, true), (0, false)]),
            // Around a block: east along row 0, the east part of row 1 back west, row 2
            // from its east end (entering it from the west would mean going round the
            // block), then down to the cell west of the block.
            ("....\n.#..\n....", [0.05, 0.05], vec![(0, true), (1, false), (2, false), (1, false)]),
        ];
        for (art, start, want) in cases {
            let floor = floor_from_art(art);
            let g = *floor.grid();
            let ls = lanes(Bounds::all(&g), Axis::X, |i, j| floor.is_floor(i, j), |_, _| false, 0);
            let regs = regions(&ls);
            let order = order_regions(&floor, &ls, &regs, &DoseModel::default(), start);
            let got: Vec<(u32, bool)> = order.iter().map(|v| (ls[v.lane].line, v.forward)).collect();
            assert_eq!(got, want, "{art:?} from {start:?}");
            let greedy = order_greedy(&floor, &ls, &DoseModel::default(), start);
            let mut seen: Vec<usize> = greedy.iter().map(|v| v.lane).collect();
            seen.sort_unstable();
            assert_eq!(seen, (0..ls.len()).collect::<Vec<_>>(), "greedy visits every lane once");
        }
    }
}
