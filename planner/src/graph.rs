//! The two graph algorithms behind the lane cover (`lanes::cover`), on a bipartite graph
//! given as `adj[left] = [right, ...]`: a maximum matching (Kuhn's augmenting paths; König's
//! theorem turns it into the smallest vertex cover) and the cheapest weighted cover with a
//! penalty for edges covered from both sides (a minimum s-t cut, Dinic). Both are checked
//! against brute force on every small graph of a seeded sample.

/// A maximum matching of the bipartite graph `adj` (left to right, `right` vertices), by
/// augmenting paths (Kuhn), iteratively. Returns each side's partner or `usize::MAX`.
pub(crate) fn max_matching(adj: &[Vec<usize>], right: usize) -> (Vec<usize>, Vec<usize>) {
    let mut mx = vec![usize::MAX; adj.len()];
    let mut my = vec![usize::MAX; right];
    // Greedy start, then augment from each free left vertex.
    for x in 0..adj.len() {
        if let Some(&y) = adj[x].iter().find(|&&y| my[y] == usize::MAX) {
            mx[x] = y;
            my[y] = x;
        }
    }
    let mut seen = vec![usize::MAX; right];
    for root in 0..adj.len() {
        if mx[root] != usize::MAX {
            continue;
        }
        // Depth-first search for an augmenting path; `path` holds (x, next edge index).
        let mut path: Vec<(usize, usize)> = vec![(root, 0)];
        let mut via: Vec<usize> = Vec::new();
        let mut found = false;
        while let Some(&(x, e)) = path.last() {
            if e >= adj[x].len() {
                path.pop();
                via.pop();
                continue;
            }
            let y = adj[x][e];
            if let Some(top) = path.last_mut() {
                top.1 += 1;
            }
            if seen[y] == root {
                continue;
            }
            seen[y] = root;
            via.push(y);
            if my[y] == usize::MAX {
                found = true;
                break;
            }
            path.push((my[y], 0));
        }
        if found {
            for (k, &(x, _)) in path.iter().enumerate() {
                let y = via[k];
                mx[x] = y;
                my[y] = x;
            }
        }
    }
    (mx, my)
}

/// The cheapest cover of the bipartite graph `adj` (left runs to right runs, one edge
/// per wanted cell): run costs `wx` and `wy`, and `both` more for each edge with both ends
/// chosen. A minimum s-t cut (Dinic): a left run is chosen when on the sink side, a right
/// run when on the source side; an uncovered edge is an infinite cut, a doubly covered
/// one cuts `both`. Returns which runs of each side are chosen.
pub(crate) fn cheapest_cover(adj: &[Vec<usize>], wx: &[f64], wy: &[f64], both: f64) -> (Vec<bool>, Vec<bool>) {
    let (nx, ny) = (wx.len(), wy.len());
    let (s, t) = (nx + ny, nx + ny + 1);
    let mut f = Flow::new(nx + ny + 2);
    for (x, &w) in wx.iter().enumerate() {
        f.add(s, x, w, 0.0);
    }
    for (y, &w) in wy.iter().enumerate() {
        f.add(nx + y, t, w, 0.0);
    }
    for (x, ys) in adj.iter().enumerate() {
        for &y in ys {
            f.add(x, nx + y, f64::INFINITY, both);
        }
    }
    f.max_flow(s, t);
    let source = f.reachable(s);
    ((0..nx).map(|x| !source[x]).collect(), (0..ny).map(|y| source[nx + y]).collect())
}

/// A flow network for `cheapest_cover`: edges in pairs, `e ^ 1` the reverse of `e`.
struct Flow {
    first: Vec<usize>,
    to: Vec<usize>,
    next: Vec<usize>,
    cap: Vec<f64>,
}

impl Flow {
    fn new(n: usize) -> Flow {
        Flow { first: vec![usize::MAX; n], to: Vec::new(), next: Vec::new(), cap: Vec::new() }
    }

    fn add(&mut self, a: usize, b: usize, cap: f64, back: f64) {
        for (u, v, c) in [(a, b, cap), (b, a, back)] {
            self.to.push(v);
            self.cap.push(c);
            self.next.push(self.first[u]);
            self.first[u] = self.to.len() - 1;
        }
    }

    fn levels(&self, s: usize) -> Vec<usize> {
        let mut level = vec![usize::MAX; self.first.len()];
        level[s] = 0;
        let mut queue = std::collections::VecDeque::from([s]);
        while let Some(u) = queue.pop_front() {
            let mut e = self.first[u];
            while e != usize::MAX {
                let v = self.to[e];
                if self.cap[e] > 1e-12 && level[v] == usize::MAX {
                    level[v] = level[u] + 1;
                    queue.push_back(v);
                }
                e = self.next[e];
            }
        }
        level
    }

    fn reachable(&self, s: usize) -> Vec<bool> {
        self.levels(s).iter().map(|&l| l != usize::MAX).collect()
    }

    fn max_flow(&mut self, s: usize, t: usize) {
        loop {
            let level = self.levels(s);
            if level[t] == usize::MAX {
                return;
            }
            let mut it = self.first.clone();
            while self.push(s, t, &level, &mut it) > 1e-12 {}
        }
    }

    /// One augmenting path of the level graph, depth first, iteratively.
    fn push(&mut self, s: usize, t: usize, level: &[usize], it: &mut [usize]) -> f64 {
        let mut path: Vec<usize> = Vec::new();
        let mut u = s;
        loop {
            if u == t {
                let f = path.iter().map(|&e| self.cap[e]).fold(f64::INFINITY, f64::min);
                for &e in &path {
                    self.cap[e] -= f;
                    self.cap[e ^ 1] += f;
                }
                return f;
            }
            let mut advanced = false;
            while it[u] != usize::MAX {
                let e = it[u];
                let v = self.to[e];
                if self.cap[e] > 1e-12 && level[v] == level[u] + 1 {
                    path.push(e);
                    u = v;
                    advanced = true;
                    break;
                }
                it[u] = self.next[e];
            }
            if !advanced {
                // Dead end: retreat and skip the edge that led here.
                let Some(e) = path.pop() else { return 0.0 };
                u = self.to[e ^ 1];
                it[u] = self.next[it[u]];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// A random bipartite graph of at most 6 x 6 vertices.
    fn graph(rng: &mut rand_chacha::ChaCha8Rng) -> (Vec<Vec<usize>>, usize) {
        let (nx, ny) = (rng.gen_range(1..=6), rng.gen_range(1..=6));
        let p = rng.gen_range(0.1..0.8);
        let adj = (0..nx).map(|_| (0..ny).filter(|_| rng.gen_bool(p)).collect()).collect();
        (adj, ny)
    }

    fn edges(adj: &[Vec<usize>]) -> Vec<(usize, usize)> {
        adj.iter().enumerate().flat_map(|(x, ys)| ys.iter().map(move |&y| (x, y))).collect()
    }

    /// The largest matching by trying every subset of edges.
    fn brute_matching(adj: &[Vec<usize>]) -> usize {
        let e = edges(adj);
        (0u32..1 << e.len())
            .filter(|m| {
                let picked: Vec<_> = (0..e.len()).filter(|k| m >> k & 1 == 1).map(|k| e[k]).collect();
                let mut xs: Vec<_> = picked.iter().map(|p| p.0).collect();
                let mut ys: Vec<_> = picked.iter().map(|p| p.1).collect();
                xs.sort_unstable();
                ys.sort_unstable();
                xs.windows(2).all(|w| w[0] != w[1]) && ys.windows(2).all(|w| w[0] != w[1])
            })
            .map(u32::count_ones)
            .max()
            .unwrap_or(0) as usize
    }

    #[test]
    fn the_matching_is_maximum_on_every_small_graph() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..300 {
            let (adj, ny) = graph(&mut rng);
            if edges(&adj).len() > 16 {
                continue;
            }
            let (mx, my) = max_matching(&adj, ny);
            // A matching: partners agree and every pair is an edge.
            for (x, &y) in mx.iter().enumerate() {
                if y != usize::MAX {
                    assert_eq!(my[y], x);
                    assert!(adj[x].contains(&y), "{adj:?}");
                }
            }
            let size = mx.iter().filter(|&&y| y != usize::MAX).count();
            assert_eq!(size, brute_matching(&adj), "{adj:?}");
        }
    }

    #[test]
    fn the_cover_is_the_cheapest_on_every_small_graph() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for _ in 0..300 {
            let (adj, ny) = graph(&mut rng);
            let nx = adj.len();
            let wx: Vec<f64> = (0..nx).map(|_| f64::from(rng.gen_range(1..6u8))).collect();
            let wy: Vec<f64> = (0..ny).map(|_| f64::from(rng.gen_range(1..6u8))).collect();
            let both = f64::from(rng.gen_range(0..4u8));
            let e = edges(&adj);
            let cost = |cx: &dyn Fn(usize) -> bool, cy: &dyn Fn(usize) -> bool| -> Option<f64> {
                if !e.iter().all(|&(x, y)| cx(x) || cy(y)) {
                    return None;
                }
                let runs: f64 = (0..nx).filter(|&x| cx(x)).map(|x| wx[x]).sum::<f64>()
                    + (0..ny).filter(|&y| cy(y)).map(|y| wy[y]).sum::<f64>();
                Some(runs + both * e.iter().filter(|&&(x, y)| cx(x) && cy(y)).count() as f64)
            };
            let mut best = f64::INFINITY;
            for sx in 0u32..1 << nx {
                for sy in 0u32..1 << ny {
                    if let Some(c) = cost(&|x| sx >> x & 1 == 1, &|y| sy >> y & 1 == 1) {
                        best = best.min(c);
                    }
                }
            }
            let (cx, cy) = cheapest_cover(&adj, &wx, &wy, both);
            let got = cost(&|x| cx[x], &|y| cy[y]).unwrap_or_else(|| panic!("not a cover: {adj:?}"));
            assert!((got - best).abs() < 1e-9, "cost {got} where {best} is possible: {adj:?} {wx:?} {wy:?} {both}");
        }
    }
}
