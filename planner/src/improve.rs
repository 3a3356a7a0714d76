//! Local search over the order lanes are driven in, after chaining: 2-opt (a stretch of
//! the tour driven backwards, each of its lanes the other way) and Or-opt (one to three
//! consecutive lanes moved elsewhere, either way round), while either shortens the
//! estimated time of the joins between lanes.
//!
//! A join is the move from one lane's last cell to the next one's first, along the route
//! the plan would take, estimated as the simulator costs it: a stop wherever the heading
//! changes (half of `top / accel` to brake out of the lane before it, half to set off
//! again after it, and the turn in place), and between stops the fastest rest-to-rest
//! profile. So a U-turn onto the next line costs two stops and two 90° turns (2.6 s on a
//! 1 m/s, 1 m/s² base at 0.5 s per 90°), an L onto a lane of the other axis one stop and
//! one turn (1.6 s), and a straight run on into a lane ahead only its cells at top speed.
//! The estimate is symmetric: a join driven backwards costs the same, which is what lets
//! 2-opt reverse a stretch without re-costing its inside.

use std::collections::HashMap;

use crate::dose::{segment_time_s, DoseModel};
use crate::floor::Floor;
use crate::lanes::{ends, Lane, Visit};
use crate::route::Scratch;
use crate::sim::dist;

/// Direction changes below this are straight on, as in the simulator.
const STRAIGHT_RAD: f64 = 1e-3;
/// Gains below this are not taken: the estimates are sums in different orders.
const EPS_S: f64 = 1e-6;
/// Or-opt moves stretches of up to this many lanes.
const SEGMENT: usize = 3;
/// Passes over the whole tour at most (each pass tries every move once).
const MAX_PASSES: usize = 60;

/// A node of the tour: lane `k` driven forward is `2k + 1`, backward `2k`. The other way
/// round is `node ^ 1`.
type Node = usize;
/// Where the robot sets off from, at rest and facing nowhere in particular.
const START: Node = usize::MAX;

fn node(v: Visit) -> Node {
    2 * v.lane + usize::from(v.forward)
}

fn visit(n: Node) -> Visit {
    Visit { lane: n / 2, forward: n % 2 == 1 }
}

fn angle(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] * b[0] + a[1] * b[1]).clamp(-1.0, 1.0).acos()
}

/// Estimated join times between lane ends, computed as asked and remembered.
pub(crate) struct Joins<'a> {
    floor: &'a Floor,
    model: &'a DoseModel,
    lanes: &'a [Lane],
    start: [f64; 2],
    scratch: Scratch,
    joins: HashMap<(Node, Node), f64>,
    /// Routes between two cells (grid indices, lower first): the polyline from the
    /// lower one's centre to the higher one's, both included; `None` if unconnected.
    routes: HashMap<(usize, usize), Option<Vec<[f64; 2]>>>,
}

impl<'a> Joins<'a> {
    pub(crate) fn new(floor: &'a Floor, model: &'a DoseModel, lanes: &'a [Lane], start: [f64; 2]) -> Joins<'a> {
        // A start beside the floor first steps onto it, as `build` does.
        let on_floor = floor.cell_of(start).is_some_and(|(i, j)| floor.is_floor(i, j));
        let start = match floor.snap(start) {
            Some((i, j)) if !on_floor => floor.centre(i, j),
            _ => start,
        };
        Joins {
            floor,
            model,
            lanes,
            start,
            scratch: Scratch::new(floor.grid().len()),
            joins: HashMap::new(),
            routes: HashMap::new(),
        }
    }

    /// The first (entry) or last (exit) cell of a node, its centre, and the heading.
    fn end(&self, n: Node, exit: bool) -> (usize, [f64; 2], [f64; 2]) {
        let v = visit(n);
        let lane = &self.lanes[v.lane];
        let (entry, last) = ends(lane, v.forward);
        let c = if exit { last } else { entry };
        (self.floor.grid().index(c.0, c.1), self.floor.centre(c.0, c.1), lane.axis.unit(v.forward))
    }

    /// Estimated seconds from cruising out of `from` (or setting off from the start)
    /// to cruising along `to`.
    pub(crate) fn join(&mut self, from: Node, to: Node) -> f64 {
        if let Some(&t) = self.joins.get(&(from, to)) {
            return t;
        }
        let (cell_b, q, hb) = self.end(to, false);
        let t = if from == START {
            let pts = self.floor.route(self.start, q).map(|(path, _)| {
                let mut pts = vec![self.start];
                pts.extend(path);
                pts
            });
            pts.map_or(f64::INFINITY, |pts| best_path(self.floor, self.model, pts, None, hb).1)
        } else {
            let (cell_a, _, ha) = self.end(from, true);
            match self.route(cell_a, cell_b) {
                Some(pts) => best_path(self.floor, self.model, pts, Some(ha), hb).1,
                None => f64::INFINITY,
            }
        };
        self.joins.insert((from, to), t);
        t
    }

    /// The routed polyline from cell `a`'s centre to cell `b`'s (see [`routed`]).
    fn route(&mut self, a: usize, b: usize) -> Option<Vec<[f64; 2]>> {
        let (lo, hi) = (a.min(b), a.max(b));
        if !self.routes.contains_key(&(lo, hi)) {
            let pts = routed(self.floor, &mut self.scratch, lo, hi);
            self.routes.insert((lo, hi), pts);
        }
        let mut pts = self.routes.get(&(lo, hi)).cloned().flatten()?;
        if a != lo {
            pts.reverse();
        }
        Some(pts)
    }

    /// A lower bound of `join`: the straight line at top speed, the net change of
    /// heading, and half a stop's ramps if any stop is needed.
    fn bound(&self, from: Node, to: Node) -> f64 {
        let (_, q, hb) = self.end(to, false);
        let top = self.model.top_speed();
        if from == START {
            return dist(self.start, q) / top;
        }
        let (_, p, ha) = self.end(from, true);
        let d = dist(p, q);
        let net = angle(ha, hb);
        let ahead = d < 1e-9 || {
            let u = [(q[0] - p[0]) / d, (q[1] - p[1]) / d];
            angle(ha, u) <= STRAIGHT_RAD
        };
        if net > STRAIGHT_RAD || !ahead {
            d / top + self.model.turn_time_s(net) + top / (2.0 * self.model.accel())
        } else {
            d / top
        }
    }

    /// Per node, the `k` nodes whose starts are nearest its end (not its own lane's),
    /// nearest first; last, those nearest the start.
    fn nearest(&self, k: usize, lanes: &[bool]) -> Vec<Vec<Node>> {
        let nodes: Vec<Node> = (0..2 * self.lanes.len()).filter(|&x| lanes[x / 2]).collect();
        let starts: Vec<[f64; 2]> = nodes.iter().map(|&x| self.end(x, false).1).collect();
        let pick = |p: [f64; 2], skip: usize| -> Vec<Node> {
            let mut c: Vec<(f64, Node)> =
                nodes.iter().zip(&starts).filter(|(x, _)| **x / 2 != skip).map(|(&x, &q)| (dist(p, q), x)).collect();
            let k = k.min(c.len());
            if k < c.len() {
                c.select_nth_unstable_by(k, |a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                c.truncate(k);
            }
            c.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            c.into_iter().map(|(_, x)| x).collect()
        };
        let mut out: Vec<Vec<Node>> = (0..2 * self.lanes.len())
            .map(|x| if lanes[x / 2] { pick(self.end(x, true).1, x / 2) } else { Vec::new() })
            .collect();
        out.push(pick(self.start, usize::MAX));
        out
    }

    /// The estimated time of all joins of `tour`, from the start.
    #[cfg(test)]
    pub(crate) fn tour_s(&mut self, tour: &[Visit]) -> f64 {
        let mut prev = START;
        let mut t = 0.0;
        for &v in tour {
            t += self.join(prev, node(v));
            prev = node(v);
        }
        t
    }
}

/// The route between the centres of cells `a` and `b` (grid indices) as a polyline, both
/// ends included, always searched from the lower index, so that a join driven backwards
/// takes the same path; `None` when they are not connected.
pub(crate) fn routed(floor: &Floor, scratch: &mut Scratch, a: usize, b: usize) -> Option<Vec<[f64; 2]>> {
    let g = floor.grid();
    let w = g.width as usize;
    let centre = |k: usize| g.centre((k % w) as u32, (k / w) as u32);
    let (lo, hi) = (a.min(b), a.max(b));
    let (p, q) = (centre(lo), centre(hi));
    let mut pts = if lo == hi {
        vec![p]
    } else {
        let (path, _) = floor.route_with(scratch, p, q, f64::INFINITY)?;
        let mut pts = vec![p];
        pts.extend(path);
        pts
    };
    if a != lo {
        pts.reverse();
    }
    Some(pts)
}

/// The path a join takes and its estimated seconds: the cheapest of `routed` (the
/// shortest route, from its first point to its last) and the two rectilinear L paths
/// between the same ends (along x then y, along y then x) whose legs are on the floor.
/// Shortest is not fastest: a stop costs a second of ramps, so running on a few cells to
/// turn once beats cutting across with two turns.
pub(crate) fn best_path(
    floor: &Floor,
    model: &DoseModel,
    routed: Vec<[f64; 2]>,
    h0: Option<[f64; 2]>,
    hb: [f64; 2],
) -> (Vec<[f64; 2]>, f64) {
    let t = polyline_s(model, &routed, h0, hb);
    let (Some(&p), Some(&q)) = (routed.first(), routed.last()) else { return (routed, t) };
    let mut best = (routed, t);
    for corner in [[q[0], p[1]], [p[0], q[1]]] {
        if dist(corner, p) < 1e-9 || dist(corner, q) < 1e-9 {
            continue;
        }
        if !(floor.segment_clear(p, corner) && floor.segment_clear(corner, q)) {
            continue;
        }
        let path = vec![p, corner, q];
        let t = polyline_s(model, &path, h0, hb);
        if t < best.1 - EPS_S {
            best = (path, t);
        }
    }
    best
}

/// Estimated seconds along the polyline `pts` from heading `h0` (`None`: at rest) into a
/// lane heading `hb`, counted from cruising to cruising (see the module docs).
fn polyline_s(model: &DoseModel, pts: &[[f64; 2]], h0: Option<[f64; 2]>, hb: [f64; 2]) -> f64 {
    let top = model.top_speed();
    let a = model.accel();
    let half_stop = top / (2.0 * a);
    let legs: Vec<(f64, [f64; 2])> = pts
        .windows(2)
        .filter_map(|w| {
            let d = dist(w[0], w[1]);
            (d > 1e-9).then(|| (d, [(w[1][0] - w[0][0]) / d, (w[1][1] - w[0][1]) / d]))
        })
        .collect();
    let first = legs.first().map_or(hb, |l| l.1);
    let mut t = 0.0;
    let stop0 = h0.is_none_or(|h| angle(h, first) > STRAIGHT_RAD);
    if let Some(h) = h0.filter(|_| stop0) {
        t += half_stop + model.turn_time_s(angle(h, first));
    }
    if legs.is_empty() {
        // Turning on the spot (or going straight on from the same cell).
        return if stop0 { t + half_stop } else { t };
    }
    // `closed`: the current stretch set off from a stop.
    let (mut stretch, mut closed) = (0.0, stop0);
    for (k, &(d, u)) in legs.iter().enumerate() {
        stretch += d;
        let next = legs.get(k + 1).map_or(hb, |l| l.1);
        let turn = angle(u, next);
        if turn > STRAIGHT_RAD {
            t += if closed { segment_time_s(stretch, 0.0, 0.0, top, a) } else { stretch / top + half_stop };
            t += model.turn_time_s(turn);
            if k + 1 == legs.len() {
                // The next lane sets off from rest.
                t += half_stop;
            }
            (stretch, closed) = (0.0, true);
        }
    }
    if stretch > 0.0 {
        t += stretch / top + if closed { half_stop } else { 0.0 };
    }
    t
}

/// `tour` improved by 2-opt and Or-opt moves on the estimated join times, until no move
/// gains or `MAX_PASSES` passes; never costs more (by [`Joins::tour_s`]) than it did.
/// Moves are tried where one of their new joins links a lane end to one of its `NEAR`
/// nearest lane starts, and one lane at a time the other way round.
pub(crate) fn improve(joins: &mut Joins, tour: &[Visit]) -> Vec<Visit> {
    let n = tour.len();
    if n < 2 {
        return tour.to_vec();
    }
    let mut in_tour = vec![false; joins.lanes.len()];
    tour.iter().for_each(|v| in_tour[v.lane] = true);
    let mut s =
        Search { t: tour.iter().map(|&v| node(v)).collect(), pos: Vec::new(), near: joins.nearest(NEAR, &in_tour) };
    s.reindex(joins.lanes.len());
    for _ in 0..MAX_PASSES {
        let mut gained = false;
        for i in 0..n {
            gained |= s.two_opt(joins, i);
        }
        for i in 0..n {
            for len in 1..=SEGMENT.min(n - i) {
                if s.or_opt(joins, i, i + len - 1) {
                    gained = true;
                    break;
                }
            }
        }
        if !gained {
            break;
        }
    }
    s.t.into_iter().map(visit).collect()
}

/// Lane starts tried after each lane end in `improve`.
const NEAR: usize = 20;

struct Search {
    /// The tour.
    t: Vec<Node>,
    /// Per lane, its position in the tour.
    pos: Vec<usize>,
    /// Per node (and last, the start), the nearest lane starts to its end.
    near: Vec<Vec<Node>>,
}

impl Search {
    fn reindex(&mut self, lanes: usize) {
        self.pos = vec![usize::MAX; lanes];
        for (k, &x) in self.t.iter().enumerate() {
            self.pos[x / 2] = k;
        }
    }

    fn before(&self, i: usize) -> Node {
        if i == 0 {
            START
        } else {
            self.t[i - 1]
        }
    }

    fn near_of(&self, a: Node) -> &[Node] {
        if a == START {
            self.near.last().map_or(&[], |v| v.as_slice())
        } else {
            &self.near[a]
        }
    }

    /// 2-opt moves replacing the join into `t[i]`.
    fn two_opt(&mut self, joins: &mut Joins, i: usize) -> bool {
        let n = self.t.len();
        let mut gained = self.reverse(joins, i, i);
        // The new join t[i - 1] -> t[j] backwards, for j >= i.
        let cands: Vec<Node> = self.near_of(self.before(i)).to_vec();
        for x in cands {
            let j = self.pos[x / 2];
            if j >= i && j < n && self.t[j] == x ^ 1 {
                gained |= self.reverse(joins, i, j);
            }
        }
        // The new join t[i] backwards -> t[q], for q > i.
        let cands: Vec<Node> = self.near[self.t[i] ^ 1].clone();
        for x in cands {
            let q = self.pos[x / 2];
            if q > i && q < n && self.t[q] == x {
                gained |= self.reverse(joins, i, q - 1);
            }
        }
        gained
    }

    /// Drives `t[i..=j]` backwards if that gains.
    fn reverse(&mut self, joins: &mut Joins, i: usize, j: usize) -> bool {
        let t = &self.t;
        let prev = self.before(i);
        let next = t.get(j + 1).copied();
        let old = joins.join(prev, t[i]) + next.map_or(0.0, |b| joins.join(t[j], b));
        let bound = joins.bound(prev, t[j] ^ 1) + next.map_or(0.0, |b| joins.bound(t[i] ^ 1, b));
        if bound >= old - EPS_S {
            return false;
        }
        let new = joins.join(prev, t[j] ^ 1) + next.map_or(0.0, |b| joins.join(t[i] ^ 1, b));
        if new >= old - EPS_S {
            return false;
        }
        self.t[i..=j].reverse();
        for k in i..=j {
            self.t[k] ^= 1;
            self.pos[self.t[k] / 2] = k;
        }
        true
    }

    /// Moves `t[i..=j]` to wherever (and whichever way round) gains most, if anywhere
    /// does; the places tried are next to the ends nearest its ends.
    fn or_opt(&mut self, joins: &mut Joins, i: usize, j: usize) -> bool {
        let t = &self.t;
        let prev = self.before(i);
        let next = t.get(j + 1).copied();
        let gain = joins.join(prev, t[i]) + next.map_or(0.0, |b| joins.join(t[j], b) - joins.join(prev, b));
        if gain <= EPS_S {
            return false;
        }
        let (s1, s2) = (t[i], t[j]);
        // Insertion points as the node to follow (START: first): by symmetry, `a` has
        // `x` among its nearest starts when `x ^ 1` has `a ^ 1` among its own.
        let mut after: Vec<Node> = Vec::with_capacity(4 * NEAR);
        for x in [s1, s2 ^ 1] {
            after.extend(self.near[x ^ 1].iter().map(|&y| y ^ 1));
        }
        for y in [s2, s1 ^ 1] {
            after.extend(self.near[y].iter().map(|&b| self.before(self.pos[b / 2])));
        }
        if i > 0 {
            after.push(START);
        }
        after.sort_unstable();
        after.dedup();
        let mut best: Option<(f64, Node, bool)> = None;
        for a in after {
            // `a` is the node to follow: not in the segment, and (for a lane) in the tour
            // the way given.
            let b = if a == START {
                Some(t[0])
            } else {
                let p = self.pos[a / 2];
                if p >= i && p <= j || t[p] != a {
                    continue;
                }
                if p + 1 == i {
                    continue;
                }
                t.get(p + 1).copied()
            };
            if a == prev || b == Some(s1) {
                continue;
            }
            let base = b.map_or(0.0, |b| joins.join(a, b));
            let budget = gain + base - EPS_S - best.map_or(0.0, |b| b.0);
            for rev in [false, true] {
                let (x, y) = if rev { (s2 ^ 1, s1 ^ 1) } else { (s1, s2) };
                let bound = joins.bound(a, x) + b.map_or(0.0, |b| joins.bound(y, b));
                if bound >= budget {
                    continue;
                }
                let add = joins.join(a, x) + b.map_or(0.0, |b| joins.join(y, b));
                if add < budget {
                    best = Some((gain + base - add, a, rev));
                }
            }
        }
        let Some((_, a, rev)) = best else { return false };
        let mut seg: Vec<Node> = self.t[i..=j].to_vec();
        if rev {
            seg.reverse();
            seg.iter_mut().for_each(|x| *x ^= 1);
        }
        self.t.drain(i..=j);
        let at = if a == START { 0 } else { self.t.iter().position(|&x| x == a).map_or(self.t.len(), |k| k + 1) };
        self.t.splice(at..at, seg);
        let lanes = self.pos.len();
        self.reindex(lanes);
        true
    }
}

#[cfg(test)]
#[path = "improve_tests.rs"]
mod tests;
