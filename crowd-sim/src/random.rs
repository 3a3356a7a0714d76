//! The few distributions the simulator draws from, written out so that every draw is a
//! fixed function of the ChaCha stream (no platform-dependent sampling code).

use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// A standard normal draw (Box-Muller; one of the pair is discarded for simplicity).
pub(crate) fn normal(rng: &mut ChaCha8Rng) -> f64 {
    // `1 - u` lies in (0, 1], so the logarithm is finite.
    let u1 = 1.0 - rng.gen::<f64>();
    let u2 = rng.gen::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// An exponential draw with the given mean.
pub(crate) fn exponential(rng: &mut ChaCha8Rng, mean: f64) -> f64 {
    -mean * (1.0 - rng.gen::<f64>()).ln()
}

/// A uniform draw in [lo, hi).
pub(crate) fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.gen::<f64>()
}

/// A uniform index in 0..n; `n` must be positive.
pub(crate) fn index(rng: &mut ChaCha8Rng, n: usize) -> usize {
    rng.gen_range(0..n)
}

/// `true` with probability `p`.
pub(crate) fn chance(rng: &mut ChaCha8Rng, p: f64) -> bool {
    rng.gen::<f64>() < p
}

/// A uniformly drawn floor point of a navigation grid's main area.
pub(crate) trait RandomFloor {
    fn random_floor_with(&self, rng: &mut ChaCha8Rng) -> Option<[f64; 2]>;
}

impl RandomFloor for nav::NavGrid {
    fn random_floor_with(&self, rng: &mut ChaCha8Rng) -> Option<[f64; 2]> {
        let floor = self.floor();
        (!floor.is_empty()).then(|| floor[index(rng, floor.len())])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn draws_have_the_right_moments() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let n = 20_000;
        let xs: Vec<f64> = (0..n).map(|_| normal(&mut rng)).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.03 && (var - 1.0).abs() < 0.05, "{mean} {var}");
        let e = (0..n).map(|_| exponential(&mut rng, 4.0)).sum::<f64>() / n as f64;
        assert!((e - 4.0).abs() < 0.15, "{e}");
    }
}
