//! The robot paper's personal-space kernel (its Algorithm 1): an asymmetric Gaussian in
//! the form of Kirby (2010), wider in front than behind, scaled by body size, turned to
//! the person's facing. Values below `CUTOFF` are not plotted.

use std::f64::consts::{PI, TAU};
use std::ops::Range;

use site::GridGeometry;

/// The kernel is truncated where it falls below this.
pub const CUTOFF: f64 = 1e-3;

/// Reference body: 1.50 m tall, 0.40 m between shoulders, 0.30 m between hips.
pub const REF_HEIGHT_M: f64 = 1.50;
pub const REF_SHOULDER_M: f64 = 0.40;
pub const REF_HIP_M: f64 = 0.30;

/// Kernel widths for the reference-size person.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sigmas {
    /// In front (the paper's σ_h).
    pub head_m: f64,
    /// To the sides (σ_s).
    pub side_m: f64,
    /// Behind (σ_r).
    pub rear_m: f64,
}

impl Default for Sigmas {
    /// The paper's Fig. 7 values.
    fn default() -> Self {
        Sigmas { head_m: 2.0, side_m: 4.0 / 3.0, rear_m: 1.0 }
    }
}

/// The size factor of eq. 3: the measured height × shoulder × hip product over the
/// reference product, each missing measure counting as the reference, clamped to
/// `[lo, hi]`. No measure at all gives exactly 1.
pub fn size_factor(height_m: Option<f64>, shoulder_m: Option<f64>, hip_m: Option<f64>, lo: f64, hi: f64) -> f64 {
    let ratio = |v: Option<f64>, r: f64| v.filter(|v| *v > 0.0).map(|v| v / r).unwrap_or(1.0);
    let f = ratio(height_m, REF_HEIGHT_M) * ratio(shoulder_m, REF_SHOULDER_M) * ratio(hip_m, REF_HIP_M);
    f.clamp(lo, hi)
}

/// Normalises an angle to (−π, π].
pub fn wrap_pi(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(TAU) - PI;
    if w <= -PI {
        w + TAU
    } else {
        w
    }
}

/// The kernel's value at (x, y) for a person at `c` facing `theta`, with widths `s`
/// (already scaled). `symmetric` (unknown facing) uses σ_s in every direction.
pub fn value(x: f64, y: f64, c: [f64; 2], theta: f64, s: &Sigmas, symmetric: bool) -> f64 {
    let (dx, dy) = (x - c[0], y - c[1]);
    if symmetric {
        let inv = 1.0 / (2.0 * s.side_m * s.side_m);
        return (-(dx * dx + dy * dy) * inv).exp();
    }
    let alpha = wrap_pi(dy.atan2(dx) - theta + PI / 2.0);
    let sigma = if alpha > 0.0 { s.head_m } else { s.rear_m };
    let (sin, cos) = theta.sin_cos();
    let sin2 = (2.0 * theta).sin();
    let (s2, ss2) = (sigma * sigma, s.side_m * s.side_m);
    let a = cos * cos / (2.0 * s2) + sin * sin / (2.0 * ss2);
    let b = sin2 / (4.0 * s2) - sin2 / (4.0 * ss2);
    let cc = sin * sin / (2.0 * s2) + cos * cos / (2.0 * ss2);
    (-(a * dx * dx + 2.0 * b * dx * dy + cc * dy * dy)).exp()
}

/// Writes the kernel's non-negligible cells (value ≥ `CUTOFF`) into `out`.
pub fn splat(geom: &GridGeometry, c: [f64; 2], theta: f64, s: &Sigmas, symmetric: bool, out: &mut Vec<(usize, f32)>) {
    out.clear();
    let widest = if symmetric { s.side_m } else { s.head_m.max(s.side_m).max(s.rear_m) };
    let r = widest * (2.0 * (1.0 / CUTOFF).ln()).sqrt();
    let res = geom.resolution_m;
    let lo_i = ((c[0] - r - geom.origin_m[0]) / res).floor().max(0.0) as i64;
    let hi_i = (((c[0] + r - geom.origin_m[0]) / res).ceil() as i64).min(i64::from(geom.width) - 1);
    let lo_j = ((c[1] - r - geom.origin_m[1]) / res).floor().max(0.0) as i64;
    let hi_j = (((c[1] + r - geom.origin_m[1]) / res).ceil() as i64).min(i64::from(geom.height) - 1);
    for j in lo_j..=hi_j {
        for i in lo_i..=hi_i {
            let [x, y] = geom.centre(i as u32, j as u32);
            let v = value(x, y, c, theta, s, symmetric);
            if v >= CUTOFF {
                out.push((geom.index(i as u32, j as u32), v as f32));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The formula worked by hand for θ = 0 (facing +x): a = 1/(2σ²), b = 0,
    /// c = 1/(2σ_s²), so a point 1 m ahead is exp(−1/(2·2²)) = exp(−0.125), 1 m behind
    /// exp(−1/2), 1 m to either side exp(−1/(2·(4/3)²)) = exp(−0.28125).
    #[test]
    fn values_match_the_formula_by_hand() {
        let s = Sigmas::default();
        let c = [5.0, 5.0];
        let cases = [
            // (x, y, theta, expected)
            (6.0, 5.0, 0.0, (-0.125f64).exp()),
            (4.0, 5.0, 0.0, (-0.5f64).exp()),
            (5.0, 6.0, 0.0, (-0.28125f64).exp()),
            (5.0, 4.0, 0.0, (-0.28125f64).exp()),
            (5.0, 5.0, 0.0, 1.0),
            // Facing +y: ahead is +y.
            (5.0, 6.0, PI / 2.0, (-0.125f64).exp()),
            (5.0, 4.0, PI / 2.0, (-0.5f64).exp()),
            (6.0, 5.0, PI / 2.0, (-0.28125f64).exp()),
        ];
        for (x, y, th, want) in cases {
            let got = value(x, y, c, th, &s, false);
            assert!((got - want).abs() < 1e-12, "({x}, {y}) θ={th}: {got} != {want}");
        }
        // θ = π/4, a point 1 m ahead along the diagonal: a·dx² + 2b·dx·dy + c·dy² with
        // dx = dy = 1/√2 reduces to 1/(2σ_h²) = 0.125.
        let d = std::f64::consts::FRAC_1_SQRT_2;
        let got = value(5.0 + d, 5.0 + d, c, PI / 4.0, &s, false);
        assert!((got - (-0.125f64).exp()).abs() < 1e-12, "{got}");
        // Unknown facing: symmetric with σ_s.
        let got = value(6.0, 5.0, c, 1.0, &s, true);
        assert!((got - (-0.28125f64).exp()).abs() < 1e-12);
    }

    #[test]
    fn size_factor_follows_eq_3_and_is_clamped() {
        let cases = [
            (None, None, None, 1.0),
            (Some(1.5), Some(0.4), Some(0.3), 1.0),
            (Some(1.8), Some(0.4), Some(0.3), 1.2),
            (Some(1.8), Some(0.48), Some(0.36), 1.728),
            (Some(1.8), None, None, 1.2),
            (Some(3.0), Some(1.2), Some(0.9), 2.0),
            (Some(0.5), Some(0.1), Some(0.1), 0.5),
        ];
        for (h, s, p, want) in cases {
            let got = size_factor(h, s, p, 0.5, 2.0);
            assert!((got - want).abs() < 1e-12, "{h:?} {s:?} {p:?}: {got}");
        }
    }

    #[test]
    fn stencils_added_in_bands_on_any_threads_are_the_serial_sums() {
        let g = GridGeometry { origin_m: [0.0, 0.0], resolution_m: 0.1, width: 210, height: 170 };
        let mut cache = StencilCache::new(0.1, Sigmas::default(), 0.8, 1.25);
        let stencils: Vec<(u32, u32, std::sync::Arc<Stencil>)> = (0..40u32)
            .map(|k| ((k * 37) % 210, (k * 53) % 170, cache.get(f64::from(k) * 0.7, 1.0, k % 5 == 0)))
            .collect();
        let mut serial = vec![0.0f32; g.len()];
        for (ci, cj, st) in &stencils {
            st.add_to(&g, *ci, *cj, 0.5, &mut serial);
        }
        for threads in [1, 3] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a pool");
            let mut banded = vec![0.0f32; g.len()];
            let wrote = pool.install(|| add_stencils(&g, &stencils, 0.5, &mut banded));
            let bits = |v: &[f32]| v.iter().map(|c| c.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&banded), bits(&serial), "{threads} threads");
            // Every cell written is inside a range it gave.
            for (k, c) in banded.iter().enumerate() {
                assert!(*c == 0.0 || wrote.iter().any(|r| r.contains(&k)), "cell {k}");
            }
        }
    }

    #[test]
    fn splat_is_truncated_at_the_cutoff_and_wider_in_front() {
        let g = GridGeometry { origin_m: [0.0, 0.0], resolution_m: 0.1, width: 300, height: 300 };
        let mut out = Vec::new();
        splat(&g, [15.05, 15.05], 0.0, &Sigmas::default(), false, &mut out);
        assert!(out.iter().all(|e| f64::from(e.1) >= CUTOFF));
        let reach = |sign: f64| {
            out.iter()
                .filter(|e| (e.0 / 300) == 150)
                .map(|e| g.centre((e.0 % 300) as u32, 150)[0] - 15.05)
                .filter(|d| d * sign > 0.0)
                .map(f64::abs)
                .fold(0.0, f64::max)
        };
        // Ahead reaches σ_h·√(2 ln 1000) ≈ 7.43 m, behind σ_r·3.72 ≈ 3.72 m.
        assert!((reach(1.0) - 7.4).abs() < 0.11, "{}", reach(1.0));
        assert!((reach(-1.0) - 3.7).abs() < 0.11, "{}", reach(-1.0));
    }
}

/// Facing is quantised to this many directions for the stencil cache (5 degrees).
pub const DIRECTIONS: u32 = 72;
/// Size factors are quantised to this many log-spaced levels over the clamp range.
pub const SIZE_LEVELS: u32 = 24;

/// One row of a precomputed kernel: cells `di0..di0+vals.len()` of row `dj`, relative to
/// the person's cell.
#[derive(Debug, Clone)]
struct Span {
    dj: i32,
    di0: i32,
    vals: Vec<f32>,
}

/// A kernel precomputed on the grid, for a person at a cell centre.
#[derive(Debug, Clone)]
pub struct Stencil {
    spans: Vec<Span>,
}

impl Stencil {
    fn compute(res: f64, theta: f64, s: &Sigmas, symmetric: bool) -> Stencil {
        let widest = if symmetric { s.side_m } else { s.head_m.max(s.side_m).max(s.rear_m) };
        let r = (widest * (2.0 * (1.0 / CUTOFF).ln()).sqrt() / res).ceil() as i32;
        let mut spans = Vec::new();
        for dj in -r..=r {
            let mut span: Option<Span> = None;
            for di in -r..=r {
                let v = value(f64::from(di) * res, f64::from(dj) * res, [0.0, 0.0], theta, s, symmetric);
                if v >= CUTOFF {
                    span.get_or_insert_with(|| Span { dj, di0: di, vals: Vec::new() }).vals.push(v as f32);
                } else if let Some(sp) = span.take() {
                    spans.push(sp);
                }
            }
            spans.extend(span);
        }
        Stencil { spans }
    }

    /// Number of cells the stencil covers.
    pub fn len(&self) -> usize {
        self.spans.iter().map(|s| s.vals.len()).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.spans.is_empty()
    }

    /// How many cells of the grid the stencil centred on cell (ci, cj) writes: what
    /// `add_to` adds to, the stencil clipped to the grid.
    pub fn cells_on(&self, geom: &GridGeometry, ci: u32, cj: u32) -> usize {
        let (w, h) = (i64::from(geom.width), i64::from(geom.height));
        let on = |sp: &Span| {
            let j = i64::from(cj) + i64::from(sp.dj);
            let i0 = i64::from(ci) + i64::from(sp.di0);
            let (lo, hi) = ((-i0).max(0), (sp.vals.len() as i64).min(w - i0));
            if (0..h).contains(&j) && lo < hi {
                (hi - lo) as usize
            } else {
                0
            }
        };
        self.spans.iter().map(on).sum()
    }

    /// Adds `weight` × the stencil centred on cell (ci, cj) into `cells`, clipped to the grid.
    pub fn add_to(
        &self,
        geom: &GridGeometry,
        ci: u32,
        cj: u32,
        weight: f32,
        cells: &mut [f32],
    ) -> Option<Range<usize>> {
        self.add_rows(geom, ci, cj, weight, cells, 0..i64::from(geom.height))
    }

    /// The grid rows the stencil centred on row `cj` reaches (before clipping).
    pub fn rows(&self, cj: u32) -> Range<i64> {
        match (self.spans.first(), self.spans.last()) {
            (Some(a), Some(b)) => i64::from(cj) + i64::from(a.dj)..i64::from(cj) + i64::from(b.dj) + 1,
            _ => 0..0,
        }
    }

    /// `add_to` of the stencil's part in grid rows `rows`, into `band`: the cells of those
    /// rows only. Gives the range of the grid's cells written.
    pub fn add_rows(
        &self,
        geom: &GridGeometry,
        ci: u32,
        cj: u32,
        weight: f32,
        band: &mut [f32],
        rows: Range<i64>,
    ) -> Option<Range<usize>> {
        let (w, h) = (geom.width as i64, geom.height as i64);
        let base = rows.start * w;
        let mut wrote: Option<Range<usize>> = None;
        for sp in &self.spans {
            let j = i64::from(cj) + i64::from(sp.dj);
            if j < 0 || j >= h || j < rows.start {
                continue;
            }
            if j >= rows.end {
                break;
            }
            let i0 = i64::from(ci) + i64::from(sp.di0);
            let lo = (-i0).max(0) as usize;
            let hi = (sp.vals.len() as i64).min(w - i0).max(0) as usize;
            if lo >= hi {
                continue;
            }
            let start = (j * w + i0 + lo as i64) as usize;
            let at = start - base as usize;
            let dst = &mut band[at..at + (hi - lo)];
            for (d, v) in dst.iter_mut().zip(&sp.vals[lo..hi]) {
                *d += v * weight;
            }
            let end = start + (hi - lo);
            wrote = Some(wrote.map_or(start..end, |r| r.start.min(start)..r.end.max(end)));
        }
        wrote
    }
}

/// Rows per band of `add_stencils`' parallel work.
const BAND_ROWS: usize = 16;

/// Adds `weight` x each stencil at its cell into `cells`, in parallel over bands of
/// rows. Every cell takes the stencils in their order, whatever the threads, so the sums
/// are the same bits as `add_to` one after another. Gives the ranges written.
pub fn add_stencils(
    geom: &GridGeometry,
    stencils: &[(u32, u32, std::sync::Arc<Stencil>)],
    weight: f32,
    cells: &mut [f32],
) -> Vec<Range<usize>> {
    use rayon::prelude::*;
    let (w, h) = (geom.width as usize, geom.height as i64);
    if w == 0 || stencils.is_empty() {
        return Vec::new();
    }
    let wrote: Vec<Vec<Range<usize>>> = cells
        .par_chunks_mut(BAND_ROWS * w)
        .enumerate()
        .map(|(b, band)| {
            let rows = (b * BAND_ROWS) as i64..(((b + 1) * BAND_ROWS) as i64).min(h);
            stencils
                .iter()
                .filter(|(_, cj, st)| {
                    let r = st.rows(*cj);
                    r.start < rows.end && r.end > rows.start
                })
                .filter_map(|(ci, cj, st)| st.add_rows(geom, *ci, *cj, weight, band, rows.clone()))
                .collect()
        })
        .collect();
    wrote.into_iter().flatten().collect()
}

/// Precomputed kernels by (facing, size, symmetric), made on first use. A person's
/// position snaps to its cell centre (at most half a cell off), facing to 5 degrees and
/// size to about 3 %: far below what perception can measure.
#[derive(Debug, Clone)]
pub struct StencilCache {
    res: f64,
    sigmas: Sigmas,
    lo: f64,
    hi: f64,
    cache: std::collections::HashMap<(u32, i32, bool), std::sync::Arc<Stencil>>,
}

impl StencilCache {
    pub fn new(res: f64, sigmas: Sigmas, size_lo: f64, size_hi: f64) -> StencilCache {
        StencilCache { res, sigmas, lo: size_lo, hi: size_hi.max(size_lo * 1.0001), cache: Default::default() }
    }

    /// The stencil for facing `theta`, size factor `factor` (clamped), or symmetric.
    /// Sizes are quantised on a log grid anchored at 1, so an unmeasured person
    /// (factor exactly 1) gets the reference kernel exactly.
    pub fn get(&mut self, theta: f64, factor: f64, symmetric: bool) -> std::sync::Arc<Stencil> {
        let step = (self.hi / self.lo).ln() / f64::from(SIZE_LEVELS - 1);
        let level = (factor.clamp(self.lo, self.hi).ln() / step).round() as i32;
        let dir = if symmetric {
            0
        } else {
            ((theta.rem_euclid(TAU) / TAU) * f64::from(DIRECTIONS)).round() as u32 % DIRECTIONS
        };
        let key = (dir, level, symmetric);
        let (res, sigmas) = (self.res, self.sigmas);
        self.cache
            .entry(key)
            .or_insert_with(|| {
                let fq = (f64::from(level) * step).exp();
                let s = Sigmas { head_m: sigmas.head_m * fq, side_m: sigmas.side_m * fq, rear_m: sigmas.rear_m * fq };
                let th = f64::from(dir) * TAU / f64::from(DIRECTIONS);
                std::sync::Arc::new(Stencil::compute(res, th, &s, symmetric))
            })
            .clone()
    }
}

#[cfg(test)]
mod stencil_tests {
    use super::*;

    #[test]
    fn stencils_equal_the_formula_at_cell_centres() {
        let g = GridGeometry { origin_m: [0.0, 0.0], resolution_m: 0.1, width: 200, height: 150 };
        let mut cache = StencilCache::new(0.1, Sigmas::default(), 0.5, 2.0);
        for (theta, sym) in [(0.0, false), (PI / 2.0, false), (70f64.to_radians(), false), (0.0, true)] {
            let st = cache.get(theta, 1.0, sym);
            let mut cells = vec![0.0f32; g.len()];
            st.add_to(&g, 100, 75, 1.0, &mut cells);
            let c = g.centre(100, 75);
            // Size 1 is the reference kernel, exactly.
            let s = Sigmas::default();
            for (k, got) in cells.iter().enumerate() {
                let (i, j) = ((k % 200) as u32, (k / 200) as u32);
                let [x, y] = g.centre(i, j);
                let want = value(x, y, c, theta, &s, sym);
                let want = if want >= CUTOFF { want } else { 0.0 };
                assert!(
                    (f64::from(*got) - want).abs() < 1e-6,
                    "θ={theta} sym={sym} at ({x:.2},{y:.2}): {got} vs {want}"
                );
            }
        }
        // Clipping at the grid's corner neither panics nor wraps.
        let st = cache.get(0.3, 2.0, false);
        let mut cells = vec![0.0f32; g.len()];
        st.add_to(&g, 0, 0, 1.0, &mut cells);
        st.add_to(&g, 199, 149, 1.0, &mut cells);
        assert!(cells[0] > 0.99 && cells[g.len() - 1] > 0.99);
    }

    /// `cells_on` is the number of cells `add_to` writes: all of the stencil in the
    /// middle of the grid, less where a wall or corner clips it.
    #[test]
    fn cells_on_counts_what_add_to_writes() {
        let g = GridGeometry { origin_m: [0.0, 0.0], resolution_m: 0.1, width: 200, height: 150 };
        let mut cache = StencilCache::new(0.1, Sigmas::default(), 0.5, 2.0);
        let st = cache.get(1.1, 0.7, false);
        for (ci, cj) in [(100, 75), (0, 0), (199, 149), (3, 140), (150, 1)] {
            let mut cells = vec![0.0f32; g.len()];
            st.add_to(&g, ci, cj, 1.0, &mut cells);
            let wrote = cells.iter().filter(|c| **c > 0.0).count();
            assert_eq!(st.cells_on(&g, ci, cj), wrote, "at ({ci}, {cj})");
            assert!(wrote <= st.len());
        }
        assert!(st.cells_on(&g, 0, 0) < st.cells_on(&g, 100, 75));
    }
}
