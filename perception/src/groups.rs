//! Groups and distance violations among people on the floor (the CCTV paper): shared by
//! the hub's statistics and the camera's own overlay.

/// DBSCAN in metres. Returns a group label per point (`None`: noise, not in a group).
/// A point is a core point when at least `min_samples` points (itself included) lie within
/// `eps`; groups are the core points' connected neighbourhoods.
pub fn dbscan(points: &[[f64; 2]], eps: f64, min_samples: usize) -> Vec<Option<usize>> {
    let n = points.len();
    let near = |a: usize| -> Vec<usize> {
        (0..n).filter(|&b| (points[a][0] - points[b][0]).hypot(points[a][1] - points[b][1]) <= eps).collect()
    };
    let mut label: Vec<Option<usize>> = vec![None; n];
    let mut visited = vec![false; n];
    let mut next = 0;
    for start in 0..n {
        if visited[start] {
            continue;
        }
        visited[start] = true;
        let seeds = near(start);
        if seeds.len() < min_samples {
            continue;
        }
        let g = next;
        next += 1;
        label[start] = Some(g);
        let mut queue = seeds;
        while let Some(q) = queue.pop() {
            if label[q].is_none() {
                label[q] = Some(g);
            }
            if !visited[q] {
                visited[q] = true;
                let nq = near(q);
                if nq.len() >= min_samples {
                    queue.extend(nq);
                }
            }
        }
    }
    label
}

/// Every pair closer than `within_m`.
pub fn violations(points: &[[f64; 2]], within_m: f64) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for a in 0..points.len() {
        for b in a + 1..points.len() {
            if (points[a][0] - points[b][0]).hypot(points[a][1] - points[b][1]) < within_m {
                out.push((a, b));
            }
        }
    }
    out
}
