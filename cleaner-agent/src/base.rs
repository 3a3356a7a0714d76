//! A simulated differential base: straight moves under speed and acceleration limits.

/// Speed and acceleration limits of a base.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseLimits {
    pub max_speed_mps: f64,
    pub accel_mps2: f64,
}

impl BaseLimits {
    /// Time to move `dist_m` from rest to rest at up to `speed_mps` (capped by the
    /// base's own limit): a trapezoidal profile, or a triangle when too short to reach it.
    pub fn move_time_s(&self, dist_m: f64, speed_mps: f64) -> f64 {
        let v = speed_mps.min(self.max_speed_mps).max(1e-3);
        let a = self.accel_mps2.max(1e-3);
        if dist_m <= 0.0 {
            return 0.0;
        }
        if dist_m >= v * v / a {
            dist_m / v + v / a
        } else {
            2.0 * (dist_m / a).sqrt()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trapezoid_and_triangle_profiles() {
        let b = BaseLimits { max_speed_mps: 0.5, accel_mps2: 0.5 };
        // (distance, requested speed, expected seconds)
        let cases = [
            (0.0, 0.5, 0.0),
            (2.0, 0.5, 2.0 / 0.5 + 1.0), // cruise 4 s plus 1 s lost to ramps
            (2.0, 9.0, 5.0),             // capped at the base's limit
            (0.125, 0.5, 2.0 * 0.5),     // triangle: 2 * sqrt(0.125 / 0.5)
            (1.0, 0.25, 1.0 / 0.25 + 0.5),
        ];
        for (d, v, want) in cases {
            let got = b.move_time_s(d, v);
            assert!((got - want).abs() < 1e-9, "{d} m at {v}: {got} != {want}");
        }
    }
}
