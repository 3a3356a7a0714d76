//! A simulated person as the sensors and tests see them, and how their body is drawn.

use proto::{MaskState, Posture};
use rand_chacha::ChaCha8Rng;

use crate::random;

/// One person present in the world at the current step.
#[derive(Debug, Clone, PartialEq)]
pub struct SimPerson {
    /// 1, 2, 3, ... in order of appearance; never reused.
    pub id: u64,
    /// Where the person stands (or the seat they sit on), map frame.
    pub pos_m: [f64; 2],
    /// Radians CCW from map +x.
    pub facing_rad: f64,
    /// Current speed; 0 when standing or sitting.
    pub speed_mps: f64,
    pub height_m: f64,
    pub shoulder_m: f64,
    pub hip_m: f64,
    pub posture: Posture,
    pub mask: MaskState,
}

/// A person's fixed body measurements and mask, drawn once when they appear.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Body {
    pub height_m: f64,
    pub shoulder_m: f64,
    pub hip_m: f64,
    pub mask: MaskState,
}

impl Body {
    /// Heights around 1.70 m (sd 9 cm) clipped to 1.50-1.90 m; widths grow with height.
    pub fn draw(rng: &mut ChaCha8Rng, mask_share: f64) -> Body {
        let height_m = (1.70 + 0.09 * random::normal(rng)).clamp(1.50, 1.90);
        let shoulder_m = (0.42 + 0.25 * (height_m - 1.70) + 0.015 * random::normal(rng)).clamp(0.36, 0.48);
        let hip_m = (0.33 + 0.2 * (height_m - 1.70) + 0.012 * random::normal(rng)).clamp(0.28, 0.38);
        let mask = if random::chance(rng, mask_share) { MaskState::Masked } else { MaskState::Unmasked };
        Body { height_m, shoulder_m, hip_m, mask }
    }

    pub fn person(&self, id: u64, pos_m: [f64; 2], facing_rad: f64) -> SimPerson {
        SimPerson {
            id,
            pos_m,
            facing_rad,
            speed_mps: 0.0,
            height_m: self.height_m,
            shoulder_m: self.shoulder_m,
            hip_m: self.hip_m,
            posture: Posture::Standing,
            mask: self.mask,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn bodies_stay_in_their_ranges_and_masks_follow_the_share() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let bodies: Vec<Body> = (0..2000).map(|_| Body::draw(&mut rng, 0.25)).collect();
        for b in &bodies {
            assert!((1.50..=1.90).contains(&b.height_m), "{b:?}");
            assert!((0.36..=0.48).contains(&b.shoulder_m), "{b:?}");
            assert!((0.28..=0.38).contains(&b.hip_m), "{b:?}");
        }
        let masked = bodies.iter().filter(|b| b.mask == MaskState::Masked).count();
        assert!((400..600).contains(&masked), "{masked}");
    }
}
