//! The one grid A* of the workspace: 8-connected, no corner cutting, costs in cells,
//! deterministic ties. `NavGrid` runs it over its inflated cells and the cleaning
//! planner over its floor cells; buffers live in a `Scratch` so many searches allocate once.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// The eight neighbours of a cell, straight ones first.
pub const NEIGHBOURS: [(i64, i64); 8] = [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)];

/// The 8-neighbours of cell `k` inside a `w` x `h` grid: (cell, di, dj).
pub fn neighbours(k: usize, w: i64, h: i64) -> impl Iterator<Item = (usize, i64, i64)> {
    let (i, j) = (k as i64 % w, k as i64 / w);
    NEIGHBOURS.into_iter().filter_map(move |(di, dj)| {
        let (ni, nj) = (i + di, j + dj);
        (ni >= 0 && nj >= 0 && ni < w && nj < h).then_some(((nj * w + ni) as usize, di, dj))
    })
}

/// A* buffers kept between searches; only the cells a search touched are reset.
pub struct Scratch {
    cost: Vec<f64>,
    came: Vec<usize>,
    touched: Vec<usize>,
    open: BinaryHeap<Open>,
}

impl Scratch {
    pub fn new(cells: usize) -> Scratch {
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

/// The cells of a shortest path from `start` to `goal` (both included) over a
/// `width` x `height` row-major grid whose `passable` cells may be used, moving to the
/// eight neighbours without cutting a corner. Gives up (`None`) once the path would be
/// longer than `max_cells`, or when no path exists.
pub fn astar(
    s: &mut Scratch,
    width: u32,
    height: u32,
    passable: impl Fn(usize) -> bool,
    start: usize,
    goal: usize,
    max_cells: f64,
) -> Option<Vec<usize>> {
    let (w, h) = (i64::from(width), i64::from(height));
    if s.cost.len() < (w * h) as usize {
        *s = Scratch::new((w * h) as usize);
    }
    let (gi, gj) = (goal as i64 % w, goal as i64 / w);
    let heuristic = |k: usize| {
        let di = (k as i64 % w - gi).abs();
        let dj = (k as i64 / w - gj).abs();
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
        for (n, di, dj) in neighbours(k, w, h) {
            if !passable(n) {
                continue;
            }
            let diagonal = di != 0 && dj != 0;
            if diagonal && !(passable((j * w + i + di) as usize) && passable(((j + dj) * w + i) as usize)) {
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

/// An open-list entry; the heap pops the lowest `f`, ties by lowest cell index, so the
/// search order never depends on anything but the grid.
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

    #[test]
    fn paths_go_around_walls_without_cutting_corners() {
        // 4 x 3, top row last in the string order below: `#` blocked.
        //   ....
        //   .##.
        //   ....
        let rows = ["....", ".##.", "...."];
        let pass = |k: usize| rows[2 - k / 4].as_bytes()[k % 4] != b'#';
        let mut s = Scratch::new(12);
        // (start, goal, path length in cells or None)
        let cases = [(4usize, 7usize, Some(6usize)), (0, 3, Some(4)), (0, 0, Some(1))];
        for (a, b, want) in cases {
            let got = astar(&mut s, 4, 3, pass, a, b, f64::INFINITY).map(|p| p.len());
            assert_eq!(got, want, "{a} -> {b}");
        }
        assert!(astar(&mut s, 4, 3, pass, 4, 7, 2.0).is_none(), "over budget");
        assert_eq!(astar(&mut s, 4, 3, |_| true, 4, 7, f64::INFINITY).map(|p| p.len()), Some(4));
        assert!(astar(&mut s, 4, 3, |k| k % 4 != 2, 4, 7, f64::INFINITY).is_none(), "wall");
    }
}
