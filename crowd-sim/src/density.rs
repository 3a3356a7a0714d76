//! Ground-truth heat: person-seconds spread by a peak-1 Gaussian on the site's grid.

use site::GridGeometry;

/// Standard deviation of each person's footprint.
pub const TRUTH_SIGMA_M: f64 = 0.3;
/// The footprint is cut off at this many sigmas.
const CUTOFF_SIGMAS: f64 = 3.0;

pub(crate) struct Density {
    geom: GridGeometry,
    cells: Vec<f32>,
    /// Per-axis Gaussian factors, reused between deposits to avoid allocating.
    gx: Vec<(f64, f64)>,
    gy: Vec<(f64, f64)>,
}

impl Density {
    pub fn new(geom: GridGeometry) -> Density {
        Density { geom, cells: vec![0.0; geom.len()], gx: Vec::new(), gy: Vec::new() }
    }

    pub fn cells(&self) -> &[f32] {
        &self.cells
    }

    pub fn geometry(&self) -> &GridGeometry {
        &self.geom
    }

    /// Adds `weight` times exp(-r²/2σ²) at every cell centre within 3σ of `p`. The
    /// Gaussian is separable, so the exponentials are computed once per row and column;
    /// the squared offsets are kept beside them for the round cut-off.
    pub fn deposit(&mut self, p: [f64; 2], weight: f64) {
        let g = self.geom;
        let res = g.resolution_m;
        let cutoff = CUTOFF_SIGMAS * TRUTH_SIGMA_M;
        let inv = 1.0 / (2.0 * TRUTH_SIGMA_M * TRUTH_SIGMA_M);
        let lo = |v: f64, o: f64| ((v - cutoff - o) / res - 0.5).ceil().max(0.0);
        let hi = |v: f64, o: f64, n: u32| ((v + cutoff - o) / res - 0.5).floor().min(f64::from(n) - 1.0);
        let (i0, i1) = (lo(p[0], g.origin_m[0]), hi(p[0], g.origin_m[0], g.width));
        let (j0, j1) = (lo(p[1], g.origin_m[1]), hi(p[1], g.origin_m[1], g.height));
        if i0 > i1 || j0 > j1 {
            return;
        }
        let (i0, i1, j0, j1) = (i0 as u32, i1 as u32, j0 as u32, j1 as u32);
        // exp(-a d²) along evenly spaced d by recurrence: the ratio of neighbours is
        // itself geometric, so each axis costs three exponentials instead of nineteen.
        let step_ratio = (-2.0 * inv * res * res).exp();
        let axis = |out: &mut Vec<(f64, f64)>, from: u32, to: u32, o: f64, v: f64| {
            out.clear();
            let d0 = o + (f64::from(from) + 0.5) * res - v;
            let mut e = (-d0 * d0 * inv).exp();
            let mut q = (-inv * (2.0 * d0 * res + res * res)).exp();
            for k in 0..=(to - from) {
                let d = d0 + f64::from(k) * res;
                out.push((d * d, e));
                e *= q;
                q *= step_ratio;
            }
        };
        axis(&mut self.gx, i0, i1, g.origin_m[0], p[0]);
        axis(&mut self.gy, j0, j1, g.origin_m[1], p[1]);
        let cut2 = cutoff * cutoff;
        for (b, &(dy2, ey)) in self.gy.iter().enumerate() {
            let row = g.index(i0, j0 + b as u32);
            let wy = weight * ey;
            for (a, &(dx2, ex)) in self.gx.iter().enumerate() {
                if dx2 + dy2 <= cut2 {
                    self.cells[row + a] += (wy * ex) as f32;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_deposit_peaks_at_weight_and_integrates_to_the_gaussian_volume() {
        let geom = GridGeometry { origin_m: [0.0, 0.0], resolution_m: 0.1, width: 40, height: 40 };
        let mut d = Density::new(geom);
        d.deposit([2.05, 1.95], 0.5);
        let peak = d.cells()[geom.index(20, 19)];
        assert!((peak - 0.5).abs() < 1e-6, "{peak}");
        let volume: f64 = d.cells().iter().map(|&c| f64::from(c)).sum::<f64>() * 0.01;
        let expected = 0.5 * std::f64::consts::TAU * 0.09 * (1.0 - (-4.5f64).exp());
        assert!((volume / expected - 1.0).abs() < 0.01, "{volume} {expected}");
        // Nothing beyond 3 sigma.
        assert_eq!(d.cells()[geom.index(20 + 10, 19)], 0.0);
        assert!(d.cells()[geom.index(20 + 8, 19)] > 0.0);
    }

    #[test]
    fn deposits_off_the_grid_are_clipped() {
        let geom = GridGeometry { origin_m: [0.0, 0.0], resolution_m: 0.1, width: 10, height: 10 };
        let mut d = Density::new(geom);
        d.deposit([-5.0, 0.5], 1.0);
        d.deposit([0.05, 0.05], 1.0);
        assert!(d.cells().iter().all(|c| c.is_finite()));
        assert!((d.cells()[0] - 1.0).abs() < 1e-6);
    }
}
