//! Heat grids over the site and the kernel a person adds to them.

use site::GridGeometry;

/// Cells within this many sigmas of a person get heat; beyond, the Gaussian is < 1.2e-2.
const TRUNCATE_SIGMAS: f64 = 3.0;

/// A plain isotropic Gaussian, peak 1, as a list of (cell index, value) around a centre.
/// Computed once per observation and added to every grid that wants it.
pub fn gaussian_splat(geom: &GridGeometry, centre: [f64; 2], sigma_m: f64, out: &mut Vec<(usize, f32)>) {
    out.clear();
    let r = TRUNCATE_SIGMAS * sigma_m;
    let res = geom.resolution_m;
    let lo_i = ((centre[0] - r - geom.origin_m[0]) / res).floor().max(0.0) as i64;
    let hi_i = (((centre[0] + r - geom.origin_m[0]) / res).ceil() as i64).min(i64::from(geom.width) - 1);
    let lo_j = ((centre[1] - r - geom.origin_m[1]) / res).floor().max(0.0) as i64;
    let hi_j = (((centre[1] + r - geom.origin_m[1]) / res).ceil() as i64).min(i64::from(geom.height) - 1);
    let inv = 1.0 / (2.0 * sigma_m * sigma_m);
    for j in lo_j..=hi_j {
        for i in lo_i..=hi_i {
            let [x, y] = geom.centre(i as u32, j as u32);
            let d2 = (x - centre[0]).powi(2) + (y - centre[1]).powi(2);
            if d2 <= r * r {
                out.push((geom.index(i as u32, j as u32), (-d2 * inv).exp() as f32));
            }
        }
    }
}

/// Adds `weight` times a splat into `cells`.
pub fn add_splat(cells: &mut [f32], splat: &[(usize, f32)], weight: f32) {
    for &(k, v) in splat {
        cells[k] += v * weight;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_peaks_at_the_person_and_is_truncated() {
        let g = GridGeometry { origin_m: [0.0, 0.0], resolution_m: 0.1, width: 50, height: 50 };
        let mut s = Vec::new();
        gaussian_splat(&g, [2.05, 2.05], 0.3, &mut s);
        let peak = s.iter().max_by(|a, b| a.1.total_cmp(&b.1)).expect("non-empty");
        assert_eq!(peak.0, g.index(20, 20));
        assert!((peak.1 - 1.0).abs() < 1e-6);
        // One cell (0.1 m) away: exp(-0.01 / 0.18).
        let k = g.index(21, 20);
        let v = s.iter().find(|e| e.0 == k).expect("neighbour").1;
        assert!((v - (-0.01f32 / 0.18).exp()).abs() < 1e-6, "{v}");
        // Nothing beyond 0.9 m.
        assert!(s.iter().all(|e| {
            let (i, j) = ((e.0 % 50) as u32, (e.0 / 50) as u32);
            let [x, y] = g.centre(i, j);
            ((x - 2.05).powi(2) + (y - 2.05).powi(2)).sqrt() <= 0.9 + 1e-9
        }));
        // Near an edge the splat is clipped, not wrapped.
        gaussian_splat(&g, [0.02, 0.02], 0.3, &mut s);
        assert!(s.iter().all(|e| e.0 % 50 < 10 && e.0 / 50 < 10));
    }
}
