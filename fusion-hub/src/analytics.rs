//! The CCTV paper's analytics over the people present: DBSCAN groups, distance
//! violations, the per-person risk weight (its eqs. 1-2), and the KDE bandwidth.

use proto::{MaskState, Posture};

pub use perception::groups::{dbscan, violations};

/// The risk factors of the CCTV paper's eq. 1.
#[derive(Debug, Clone, PartialEq)]
pub struct RiskConfig {
    pub tau_dist: f64,
    pub tau_mask: f64,
    pub tau_pose: f64,
    pub risky_postures: Vec<Posture>,
}

/// α_risk = I_vio · [τ_dist + I_nomask·τ_mask + I_pose·τ_pose]: zero for a well-distanced
/// person (eq. 2; the paper's code forgot to zero them).
pub fn risk_weight(in_violation: bool, mask: MaskState, posture: Posture, cfg: &RiskConfig) -> f64 {
    if !in_violation {
        return 0.0;
    }
    let nomask = if mask == MaskState::Unmasked { cfg.tau_mask } else { 0.0 };
    let pose = if cfg.risky_postures.contains(&posture) { cfg.tau_pose } else { 0.0 };
    cfg.tau_dist + nomask + pose
}

/// Scott's rule for a 2-D KDE, n^(-1/6) times the mean per-axis standard deviation,
/// scaled by `scale` (the CCTV paper's code uses seaborn's Scott rule × 0.4) and clamped.
pub fn scott_bandwidth(points: &[[f64; 2]], scale: f64, lo: f64, hi: f64) -> f64 {
    let n = points.len();
    if n < 2 {
        return hi.min(1.0).max(lo);
    }
    let nf = n as f64;
    let sd = |k: usize| {
        let m = points.iter().map(|p| p[k]).sum::<f64>() / nf;
        (points.iter().map(|p| (p[k] - m).powi(2)).sum::<f64>() / (nf - 1.0)).sqrt()
    };
    let s = (sd(0) + sd(1)) / 2.0;
    (scale * s * nf.powf(-1.0 / 6.0)).clamp(lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dbscan_on_known_layouts() {
        // (points, eps, min_samples, expected labels)
        type Case = (Vec<[f64; 2]>, Vec<Option<usize>>);
        let cases: Vec<Case> = vec![
            (vec![], vec![]),
            (vec![[0.0, 0.0]], vec![None]),
            (vec![[0.0, 0.0], [0.8, 0.0]], vec![Some(0), Some(0)]),
            (vec![[0.0, 0.0], [1.2, 0.0]], vec![None, None]),
            // A chain 0.9 m apart is one group; a far pair is another; a loner is noise.
            (
                vec![[0.0, 0.0], [0.9, 0.0], [1.8, 0.0], [10.0, 10.0], [10.5, 10.0], [5.0, 5.0]],
                vec![Some(0), Some(0), Some(0), Some(1), Some(1), None],
            ),
        ];
        for (pts, want) in cases {
            assert_eq!(dbscan(&pts, 1.0, 2), want, "{pts:?}");
        }
        // min_samples 3: a pair is not a group, a triangle is.
        assert_eq!(dbscan(&[[0.0, 0.0], [0.5, 0.0]], 1.0, 3), vec![None, None]);
        assert_eq!(dbscan(&[[0.0, 0.0], [0.5, 0.0], [0.2, 0.4]], 1.0, 3), vec![Some(0); 3]);
    }

    #[test]
    fn violations_are_pairs_under_the_distance() {
        let pts = [[0.0, 0.0], [1.5, 0.0], [3.2, 0.0], [3.2, 1.6]];
        assert_eq!(violations(&pts, 1.6), vec![(0, 1)]);
        assert_eq!(violations(&pts, 1.61), vec![(0, 1), (2, 3)]);
        assert_eq!(violations(&pts, 1.75), vec![(0, 1), (1, 2), (2, 3)]);
    }

    #[test]
    fn risk_weights_follow_eq_1_and_2() {
        let cfg = RiskConfig {
            tau_dist: 1.0,
            tau_mask: 0.5,
            tau_pose: 0.5,
            risky_postures: vec![Posture::Sitting, Posture::Lying],
        };
        let cases = [
            (false, MaskState::Unmasked, Posture::Sitting, 0.0),
            (true, MaskState::Masked, Posture::Standing, 1.0),
            (true, MaskState::Unknown, Posture::Walking, 1.0),
            (true, MaskState::Unmasked, Posture::Standing, 1.5),
            (true, MaskState::Masked, Posture::Sitting, 1.5),
            (true, MaskState::Unmasked, Posture::Lying, 2.0),
            (true, MaskState::Unmasked, Posture::Other, 1.5),
        ];
        for (vio, m, p, want) in cases {
            assert_eq!(risk_weight(vio, m, p, &cfg), want, "{vio} {m:?} {p:?}");
        }
    }

    #[test]
    fn scott_bandwidth_scales_with_spread_and_count() {
        let pts: Vec<[f64; 2]> = (0..64).map(|k| [f64::from(k % 8), f64::from(k / 8)]).collect();
        // Sample sd of 0..7 (each 8 times, n = 64) is sqrt(5.25 * 64 / 63) = 2.3094;
        // 64^(-1/6) = 0.5; × 0.4 → 0.4619.
        let h = scott_bandwidth(&pts, 0.4, 0.1, 5.0);
        assert!((h - 0.4 * (5.25f64 * 64.0 / 63.0).sqrt() * 0.5).abs() < 1e-9, "{h}");
        assert_eq!(scott_bandwidth(&pts, 0.4, 0.6, 5.0), 0.6);
    }
}
