//! Least-cost assignment (the Hungarian method, shortest augmenting paths, O(n^2 m)):
//! rows to columns, each used at most once; an infinite cost is a pair that may not match.

/// Costs standing for "may not match" inside the solver; pairs at or above it are dropped.
const FORBIDDEN: f64 = 1e12;

/// For each row of `cost` (rows x columns, all rows the same length), the column it is
/// assigned, or `None`. The total cost of the matched pairs is least among assignments
/// that match as many allowed pairs as possible.
pub fn assign(cost: &[Vec<f64>]) -> Vec<Option<usize>> {
    let n = cost.len();
    let m = cost.first().map_or(0, Vec::len);
    if n == 0 || m == 0 {
        return vec![None; n];
    }
    let at = |r: usize, c: usize| {
        let v = cost[r][c];
        if v.is_finite() {
            v.min(FORBIDDEN)
        } else {
            FORBIDDEN
        }
    };
    // The solver wants rows <= columns: solve the transpose otherwise.
    let pairs: Vec<(usize, usize)> =
        if n <= m { solve(n, m, at) } else { solve(m, n, |r, c| at(c, r)).into_iter().map(|(c, r)| (r, c)).collect() };
    let mut out = vec![None; n];
    for (r, c) in pairs {
        if at(r, c) < FORBIDDEN {
            out[r] = Some(c);
        }
    }
    out
}

/// Rows 0..n to columns 0..m (n <= m), every row matched; returns (row, column) pairs.
fn solve(n: usize, m: usize, a: impl Fn(usize, usize) -> f64) -> Vec<(usize, usize)> {
    let mut u = vec![0.0; n + 1];
    let mut v = vec![0.0; m + 1];
    let mut p = vec![0usize; m + 1];
    let mut way = vec![0usize; m + 1];
    for i in 1..=n {
        p[0] = i;
        let mut j0 = 0;
        let mut minv = vec![f64::INFINITY; m + 1];
        let mut used = vec![false; m + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = f64::INFINITY;
            let mut j1 = 0;
            for j in 1..=m {
                if !used[j] {
                    let cur = a(i0 - 1, j - 1) - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=m {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    (1..=m).filter(|&j| p[j] != 0).map(|j| (p[j] - 1, j - 1)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const X: f64 = f64::INFINITY;

    fn check(cost: &[&[f64]], expected: &[Option<usize>]) {
        let c: Vec<Vec<f64>> = cost.iter().map(|r| r.to_vec()).collect();
        assert_eq!(assign(&c), expected, "{cost:?}");
    }

    #[test]
    fn least_total_cost_not_greedy() {
        // Greedy would take (0,0)=1 and leave row 1 with 10; the optimum is 2 + 3.
        check(&[&[1.0, 2.0], &[3.0, 10.0]], &[Some(1), Some(0)]);
        check(&[&[4.0, 1.0, 3.0], &[2.0, 0.0, 5.0], &[3.0, 2.0, 2.0]], &[Some(1), Some(0), Some(2)]);
    }

    #[test]
    fn forbidden_pairs_and_rectangles() {
        check(&[&[X, 1.0], &[X, 2.0]], &[Some(1), None]);
        check(&[&[1.0], &[0.5], &[X]], &[None, Some(0), None]);
        check(&[&[X, X, 0.3]], &[Some(2)]);
        check(&[&[X]], &[None]);
        check(&[], &[]);
    }

    /// (pairs matched, their total cost) of the best assignment, by trying them all.
    fn brute(cost: &[Vec<f64>], row: usize, used: &mut Vec<bool>) -> (usize, f64) {
        if row == cost.len() {
            return (0, 0.0);
        }
        let mut best = brute(cost, row + 1, used);
        for c in 0..used.len() {
            if !used[c] && cost[row][c].is_finite() {
                used[c] = true;
                let (n, t) = brute(cost, row + 1, used);
                used[c] = false;
                let cand = (n + 1, t + cost[row][c]);
                if cand.0 > best.0 || (cand.0 == best.0 && cand.1 < best.1 - 1e-9) {
                    best = cand;
                }
            }
        }
        best
    }

    #[test]
    fn the_assignment_is_the_best_on_every_small_matrix() {
        // A seeded sample of matrices up to 5 x 5, a fifth of their pairs forbidden.
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = |n: u64| {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            seed % n
        };
        for _ in 0..2000 {
            let (rows, cols) = (1 + next(5) as usize, 1 + next(5) as usize);
            let cost: Vec<Vec<f64>> = (0..rows)
                .map(|_| (0..cols).map(|_| if next(5) == 0 { X } else { next(10) as f64 }).collect())
                .collect();
            let got = assign(&cost);
            let mut cols_used = vec![false; cols];
            for (r, c) in got.iter().enumerate() {
                if let Some(c) = *c {
                    assert!(cost[r][c].is_finite() && !cols_used[c], "{cost:?} -> {got:?}");
                    cols_used[c] = true;
                }
            }
            let n = got.iter().flatten().count();
            let total: f64 = got.iter().enumerate().filter_map(|(r, c)| c.map(|c| cost[r][c])).sum();
            let (bn, bt) = brute(&cost, 0, &mut vec![false; cols]);
            assert_eq!(n, bn, "{cost:?} -> {got:?}");
            assert!((total - bt).abs() < 1e-9, "{cost:?} -> {got:?}: {total} where {bt}");
        }
    }
}
