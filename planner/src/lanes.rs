//! Lanes (straight runs of cells along one axis), the connected areas they come from,
//! and their grouping into boustrophedon regions.

use site::GridGeometry;

use crate::graph::{cheapest_cover, max_matching};

/// Which way lanes run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Axis {
    /// Along rows: west-east lanes.
    X,
    /// Along columns: south-north lanes.
    Y,
}

impl Axis {
    /// The cell at position `at` of line `line`.
    pub(crate) fn cell(self, line: u32, at: u32) -> (u32, u32) {
        match self {
            Axis::X => (at, line),
            Axis::Y => (line, at),
        }
    }

    /// The unit vector of driving along a lane, forward or back.
    pub(crate) fn unit(self, forward: bool) -> [f64; 2] {
        let s = if forward { 1.0 } else { -1.0 };
        match self {
            Axis::X => [s, 0.0],
            Axis::Y => [0.0, s],
        }
    }
}

/// Cells `lo..=hi` of one line along `axis`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Lane {
    pub axis: Axis,
    pub line: u32,
    pub lo: u32,
    pub hi: u32,
}

impl Lane {
    /// The cells in driving order.
    pub(crate) fn cells(&self, forward: bool) -> impl Iterator<Item = (u32, u32)> + '_ {
        let n = self.hi - self.lo;
        (0..=n).map(move |k| {
            let at = if forward { self.lo + k } else { self.hi - k };
            self.axis.cell(self.line, at)
        })
    }
}

/// The cells `lanes` may take: those of a box `[i0, i1] x [j0, j1]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Bounds {
    pub i0: u32,
    pub j0: u32,
    pub i1: u32,
    pub j1: u32,
}

impl Bounds {
    pub(crate) fn all(g: &GridGeometry) -> Bounds {
        Bounds { i0: 0, j0: 0, i1: g.width.saturating_sub(1), j1: g.height.saturating_sub(1) }
    }
}

/// A lane and the way it is driven: forward is increasing position along the line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Visit {
    pub lane: usize,
    pub forward: bool,
}

/// The runs of `want` cells along `axis` within `b`, sorted by line then position. Runs
/// of one line separated by at most `max_gap` cells, all of them `bridge`, become one
/// lane.
pub(crate) fn lanes(
    b: Bounds,
    axis: Axis,
    want: impl Fn(u32, u32) -> bool,
    bridge: impl Fn(u32, u32) -> bool,
    max_gap: u32,
) -> Vec<Lane> {
    let (lines, along) = match axis {
        Axis::X => (b.j0..=b.j1, b.i0..=b.i1),
        Axis::Y => (b.i0..=b.i1, b.j0..=b.j1),
    };
    let mut out: Vec<Lane> = Vec::new();
    for line in lines {
        let first = out.len();
        let mut start: Option<u32> = None;
        let end = *along.end() + 1;
        for at in *along.start()..=end {
            let hit = at < end && {
                let (i, j) = axis.cell(line, at);
                want(i, j)
            };
            match (hit, start) {
                (true, None) => start = Some(at),
                (false, Some(lo)) => {
                    let run = Lane { axis, line, lo, hi: at - 1 };
                    let merged = out[first..].last_mut().filter(|prev| {
                        run.lo - prev.hi - 1 <= max_gap
                            && (prev.hi + 1..run.lo).all(|k| {
                                let (i, j) = axis.cell(line, k);
                                bridge(i, j)
                            })
                    });
                    match merged {
                        Some(prev) => prev.hi = run.hi,
                        None => out.push(run),
                    }
                    start = None;
                }
                _ => {}
            }
        }
    }
    out
}

/// The fewest lanes covering every `want` cell, drawn from the runs of both axes: each
/// wanted cell lies on one X run and one Y run, so the runs are the two sides of a
/// bipartite graph whose edges are the wanted cells, and a smallest set of runs touching
/// every cell is a minimum vertex cover (König: from a maximum matching). Fewer lanes is
/// fewer lane ends, and each lane end costs a stop, a U-turn and the ramps on both sides.
/// The chosen lanes are then trimmed at their ends where the cells are wanted by no one
/// or already covered by a chosen lane of the other axis. Returns the X lanes and the Y
/// lanes, each sorted by line then position.
///
/// With `weights`, the cover is the cheapest instead of the smallest: each run costs
/// `lane_s` and `cell_s` per bridged cell, and each wanted cell in both a chosen X and a
/// chosen Y run `cell_s` more (it is crossed twice), a minimum cut (`cheapest_cover`).
/// The smallest cover of the demo floor crosses 15% of its needy cells twice.
///
/// Long by design: one construction: the runs of both axes, König's cover from the matching or the
/// min cut, then the trim.
pub(crate) fn cover(
    b: Bounds,
    g: &GridGeometry,
    want: impl Fn(u32, u32) -> bool + Copy,
    bridge: impl Fn(u32, u32) -> bool + Copy,
    max_gap: u32,
    weights: Option<CoverCost>,
) -> (Vec<Lane>, Vec<Lane>) {
    let xs = lanes(b, Axis::X, want, bridge, max_gap);
    let ys = lanes(b, Axis::Y, want, bridge, max_gap);
    let mut x_of = vec![usize::MAX; g.len()];
    let mut y_of = vec![usize::MAX; g.len()];
    for (k, l) in xs.iter().enumerate() {
        for (i, j) in l.cells(true) {
            x_of[g.index(i, j)] = k;
        }
    }
    for (k, l) in ys.iter().enumerate() {
        for (i, j) in l.cells(true) {
            y_of[g.index(i, j)] = k;
        }
    }
    // Edges X run -> Y runs, one per wanted cell.
    let mut adj: Vec<Vec<usize>> = vec![Vec::new(); xs.len()];
    for (k, l) in xs.iter().enumerate() {
        for (i, j) in l.cells(true) {
            let y = y_of[g.index(i, j)];
            if want(i, j) && y != usize::MAX {
                adj[k].push(y);
            }
        }
    }
    let (match_x, match_y) = max_matching(&adj, ys.len());
    // König: Z = vertices reachable from unmatched X runs by alternating paths; the cover
    // is the X runs outside Z and the Y runs inside it.
    let mut zx = vec![false; xs.len()];
    let mut zy = vec![false; ys.len()];
    let mut stack: Vec<usize> = (0..xs.len()).filter(|&k| match_x[k] == usize::MAX).collect();
    for &k in &stack {
        zx[k] = true;
    }
    while let Some(x) = stack.pop() {
        for &y in &adj[x] {
            if zy[y] {
                continue;
            }
            zy[y] = true;
            let x2 = match_y[y];
            if x2 != usize::MAX && !zx[x2] {
                zx[x2] = true;
                stack.push(x2);
            }
        }
    }
    if let Some(w) = weights {
        // By cost: a run costs its ends and its bridged cells, a cell in two chosen runs
        // its second crossing.
        let cost = |l: &Lane| w.lane_s + w.cell_s * l.cells(true).filter(|&(i, j)| !want(i, j)).count() as f64;
        let wx: Vec<f64> = xs.iter().map(cost).collect();
        let wy: Vec<f64> = ys.iter().map(cost).collect();
        let (chosen_x, chosen_y) = cheapest_cover(&adj, &wx, &wy, w.cell_s);
        zx = chosen_x.iter().map(|c| !c).collect();
        zy = chosen_y;
    }
    let mut cx: Vec<Lane> = xs.iter().enumerate().filter(|(k, _)| !zx[*k]).map(|(_, l)| *l).collect();
    let mut cy: Vec<Lane> = ys.iter().enumerate().filter(|(k, _)| zy[*k]).map(|(_, l)| *l).collect();
    // Trim the Y lanes by the X lanes, then the X lanes by what the Y lanes still hold:
    // a cell trimmed from one side is always held by the other.
    let mut held = vec![false; g.len()];
    for l in &cx {
        for (i, j) in l.cells(true) {
            held[g.index(i, j)] = true;
        }
    }
    trim(&mut cy, g, want, &held);
    held.iter_mut().for_each(|h| *h = false);
    for l in &cy {
        for (i, j) in l.cells(true) {
            held[g.index(i, j)] = true;
        }
    }
    trim(&mut cx, g, want, &held);
    (cx, cy)
}

/// What a lane costs beyond its cells, for [`cover`] by cost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct CoverCost {
    /// Seconds of a lane's two ends: the join to the next lane.
    pub lane_s: f64,
    /// Seconds to cross a cell at top speed: a bridged cell, or a cell crossed twice.
    pub cell_s: f64,
}

/// Drops lane ends whose cells are not wanted or are `held` elsewhere, and lanes left
/// with nothing.
fn trim(ls: &mut Vec<Lane>, g: &GridGeometry, want: impl Fn(u32, u32) -> bool, held: &[bool]) {
    let spare = |l: &Lane, at: u32| {
        let (i, j) = l.axis.cell(l.line, at);
        !want(i, j) || held[g.index(i, j)]
    };
    ls.retain_mut(|l| {
        while l.lo <= l.hi && spare(l, l.lo) {
            l.lo += 1;
        }
        while l.hi >= l.lo && spare(l, l.hi) {
            if l.hi == 0 {
                return false;
            }
            l.hi -= 1;
        }
        l.lo <= l.hi
    });
}

/// Where a visit starts and ends, as cells.
pub(crate) fn ends(lane: &Lane, forward: bool) -> ((u32, u32), (u32, u32)) {
    let (a, b) = if forward { (lane.lo, lane.hi) } else { (lane.hi, lane.lo) };
    (lane.axis.cell(lane.line, a), lane.axis.cell(lane.line, b))
}

/// The 8-connected areas of `want` cells: per cell its area (or `usize::MAX`), and
/// each area's bounding box, numbered in the order their first cells come in the grid.
pub(crate) fn areas(g: &GridGeometry, want: impl Fn(u32, u32) -> bool) -> (Vec<usize>, Vec<Bounds>) {
    let (w, h) = (g.width as i64, g.height as i64);
    let mut label = vec![usize::MAX; g.len()];
    let mut boxes: Vec<Bounds> = Vec::new();
    for start in 0..g.len() {
        let (si, sj) = ((start as i64 % w) as u32, (start as i64 / w) as u32);
        if label[start] != usize::MAX || !want(si, sj) {
            continue;
        }
        let id = boxes.len();
        let mut b = Bounds { i0: si, j0: sj, i1: si, j1: sj };
        label[start] = id;
        let mut stack = vec![start];
        while let Some(k) = stack.pop() {
            let (i, j) = (k as i64 % w, k as i64 / w);
            b.i0 = b.i0.min(i as u32);
            b.i1 = b.i1.max(i as u32);
            b.j0 = b.j0.min(j as u32);
            b.j1 = b.j1.max(j as u32);
            for dj in -1..=1 {
                for di in -1..=1 {
                    let (ni, nj) = (i + di, j + dj);
                    if ni < 0 || nj < 0 || ni >= w || nj >= h {
                        continue;
                    }
                    let n = (nj * w + ni) as usize;
                    if label[n] == usize::MAX && want(ni as u32, nj as u32) {
                        label[n] = id;
                        stack.push(n);
                    }
                }
            }
        }
        boxes.push(b);
    }
    (label, boxes)
}

/// Lanes (of one axis, sorted by line) grouped into boustrophedon regions: stacks of
/// lanes on consecutive lines, one per line, where neither neighbour line splits or
/// merges.
pub(crate) fn regions(lanes: &[Lane]) -> Vec<Vec<usize>> {
    let mut regions: Vec<Vec<usize>> = Vec::new();
    let mut region_of = vec![usize::MAX; lanes.len()];
    let overlaps = |a: &Lane, b: &Lane| a.lo <= b.hi && b.lo <= a.hi;
    // Lanes are sorted by line, so each line is one slice.
    let mut line_start = vec![0usize];
    for k in 1..lanes.len() {
        if lanes[k].line != lanes[k - 1].line {
            line_start.push(k);
        }
    }
    line_start.push(lanes.len());
    for w in 0..line_start.len() - 1 {
        let cur = line_start[w]..line_start[w + 1];
        let prev = if w > 0 { line_start[w - 1]..line_start[w] } else { 0..0 };
        for c in cur.clone() {
            let l = &lanes[c];
            let below: Vec<usize> =
                prev.clone().filter(|&p| lanes[p].line + 1 == l.line && overlaps(&lanes[p], l)).collect();
            let joined = match below.as_slice() {
                [p] => {
                    let above = cur.clone().filter(|&q| overlaps(&lanes[*p], &lanes[q])).count();
                    (above == 1).then_some(region_of[*p])
                }
                _ => None,
            };
            match joined {
                Some(r) => {
                    regions[r].push(c);
                    region_of[c] = r;
                }
                None => {
                    region_of[c] = regions.len();
                    regions.push(vec![c]);
                }
            }
        }
    }
    regions
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(width: u32, height: u32) -> GridGeometry {
        GridGeometry { origin_m: [0.0, 0.0], resolution_m: 0.1, width, height }
    }

    /// Cells drawn as text, bottom row LAST (as on a map): `x` wanted, `.` bridgeable,
    /// `#` neither.
    fn art(rows: &[&str]) -> (GridGeometry, Vec<char>) {
        let g = grid(rows[0].len() as u32, rows.len() as u32);
        let mut cells = vec!['#'; g.len()];
        for (r, row) in rows.iter().enumerate() {
            let j = rows.len() as u32 - 1 - r as u32;
            for (i, ch) in row.chars().enumerate() {
                cells[g.index(i as u32, j)] = ch;
            }
        }
        (g, cells)
    }

    #[test]
    fn lanes_bridge_short_free_gaps_only() {
        // (rows, axis, max gap, lanes as (line, lo, hi))
        type Case<'a> = (&'a [&'a str], Axis, u32, Vec<(u32, u32, u32)>);
        let cases: [Case; 4] = [
            (&["xx..xx#x"], Axis::X, 0, vec![(0, 0, 1), (0, 4, 5), (0, 7, 7)]),
            (&["xx..xx#x"], Axis::X, 2, vec![(0, 0, 5), (0, 7, 7)]),
            (&["xx..xx#x"], Axis::X, 1, vec![(0, 0, 1), (0, 4, 5), (0, 7, 7)]),
            (&["x.", "xx"], Axis::Y, 0, vec![(0, 0, 1), (1, 0, 0)]),
        ];
        for (rows, axis, gap, want) in cases {
            let (g, cells) = art(rows);
            let got: Vec<(u32, u32, u32)> = lanes(
                Bounds::all(&g),
                axis,
                |i, j| cells[g.index(i, j)] == 'x',
                |i, j| cells[g.index(i, j)] != '#',
                gap,
            )
            .iter()
            .map(|l| (l.line, l.lo, l.hi))
            .collect();
            assert_eq!(got, want, "{rows:?} {axis:?} gap {gap}");
        }
    }

    #[test]
    fn the_cover_takes_the_fewest_lanes_of_both_axes_and_each_cell_once() {
        // (rows, lanes X-only, Y-only, cover's (X, Y), cells in two lanes)
        type Case<'a> = (&'a [&'a str], usize, usize, (usize, usize), usize);
        let cases: [Case; 3] = [
            // An L: a column and a row, trimmed where they meet.
            (&["x.......", "x.......", "x.......", "xxxxxxxx"], 4, 8, (1, 1), 0),
            // A plus: two long strokes crossing in the middle (sprayed once, passed once).
            (&["...x...", "...x...", "xxxxxxx", "...x...", "...x..."], 5, 7, (1, 1), 1),
            // A plain block: its short side's lanes.
            (&["xxxxxx", "xxxxxx"], 2, 6, (2, 0), 0),
        ];
        for (rows, nx, ny, want, twice) in cases {
            let (g, cells) = art(rows);
            let want_cell = |i: u32, j: u32| cells[g.index(i, j)] == 'x';
            let bridge = |i: u32, j: u32| cells[g.index(i, j)] != '#';
            assert_eq!(lanes(Bounds::all(&g), Axis::X, want_cell, bridge, 0).len(), nx, "{rows:?}");
            assert_eq!(lanes(Bounds::all(&g), Axis::Y, want_cell, bridge, 0).len(), ny, "{rows:?}");
            let (x, y) = cover(Bounds::all(&g), &g, want_cell, bridge, 0, None);
            assert_eq!((x.len(), y.len()), want, "{rows:?}");
            let mut times = vec![0; g.len()];
            for l in x.iter().chain(&y) {
                for (i, j) in l.cells(true) {
                    times[g.index(i, j)] += 1;
                }
            }
            for k in 0..g.len() {
                let w = if cells[k] == 'x' { 1..=2 } else { 0..=0 };
                assert!(w.contains(&times[k]), "{rows:?}: cell {k} in {} lanes", times[k]);
            }
            assert_eq!(times.iter().filter(|t| **t == 2).count(), twice, "{rows:?}");
        }
    }

    #[test]
    fn the_cheapest_cover_weighs_lanes_against_cells_crossed_twice() {
        // A column through two rows: the smallest cover is the two rows and the column,
        // crossing twice; when a crossing costs as much as a lane, four row lanes (the
        // column's ends as lanes of one cell) are cheaper.
        let rows = ["...x...", "xxxxxxx", "xxxxxxx", "...x..."];
        let (g, cells) = art(&rows);
        let want = |i: u32, j: u32| cells[g.index(i, j)] == 'x';
        let bridge = |i: u32, j: u32| cells[g.index(i, j)] != '#';
        // (weights, lanes (X, Y), cells in two lanes)
        let cases = [
            (None, (2, 1), 2),
            (Some(CoverCost { lane_s: 2.63, cell_s: 0.1 }), (2, 1), 2),
            (Some(CoverCost { lane_s: 1.0, cell_s: 1.0 }), (4, 0), 0),
        ];
        for (w, want_lanes, want_twice) in cases {
            let (x, y) = cover(Bounds::all(&g), &g, want, bridge, 0, w);
            let mut times = vec![0; g.len()];
            for l in x.iter().chain(&y) {
                for (i, j) in l.cells(true) {
                    times[g.index(i, j)] += 1;
                }
            }
            for k in 0..g.len() {
                assert_eq!(times[k] > 0, cells[k] == 'x', "{w:?}: cell {k} covered {} times", times[k]);
            }
            assert_eq!((x.len(), y.len()), want_lanes, "{w:?}");
            assert_eq!(times.iter().filter(|t| **t == 2).count(), want_twice, "{w:?}");
        }
    }

    #[test]
    fn regions_split_where_an_obstacle_splits_the_lines() {
        // A block in the middle: below it one region, beside it two, above it one.
        let rows = ["xxxxxx", "xx##xx", "xx##xx", "xxxxxx"];
        let (g, cells) = art(&rows);
        let ls = lanes(Bounds::all(&g), Axis::X, |i, j| cells[g.index(i, j)] == 'x', |_, _| false, 0);
        let regs = regions(&ls);
        let shape: Vec<Vec<(u32, u32)>> =
            regs.iter().map(|r| r.iter().map(|&k| (ls[k].line, ls[k].lo)).collect()).collect();
        assert_eq!(shape, vec![vec![(0, 0)], vec![(1, 0), (2, 0)], vec![(1, 4), (2, 4)], vec![(3, 0)],]);
    }
}
