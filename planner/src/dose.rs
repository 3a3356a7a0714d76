//! The dose model: how long each cell must be sprayed, and what moving, turning and
//! spraying cost a cleaner.

use site::{CleanerConfig, CleaningConfig};

use crate::PlanError;

/// Below this a speed or acceleration is treated as this, so no time is ever infinite.
pub(crate) const MIN_RATE: f64 = 1e-3;

/// Everything that turns heat into spray seconds and a plan into time and liquid.
///
/// The sprayer has one flow rate; a cell's dose is the time its valve is open over the
/// cell, and the robot must stay over the cell at least that long.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct DoseModel {
    /// Spray seconds the hottest cell needs: the robot paper's uniform per-cell time.
    pub uniform_cell_s: f64,
    /// Litres per second of open valve.
    pub spray_l_per_s: f64,
    /// Cells below this fraction of the hottest cell's heat need nothing.
    pub min_heat_fraction: f64,
    /// The base's top speed.
    pub max_speed_mps: f64,
    /// The base's acceleration and deceleration.
    pub accel_mps2: f64,
    /// Seconds to turn in place by 90 degrees; other angles in proportion.
    pub turn_s_per_90: f64,
}

impl Default for DoseModel {
    /// The robot paper's baseline (its Table 1, 200 m^2: 41.9 min and 1.58 L of zig-zag).
    ///
    /// 0.12 s per 0.1 m cell and 0.00066 L/s give the 1.58 L. The top speed of 1 m/s is
    /// what the paper's selective scheme implies: it saved 19% of the time while most
    /// cells were cold, so cold cells took about 0.8 x 0.12 s, i.e. 0.1 m at 1 m/s.
    fn default() -> Self {
        DoseModel {
            uniform_cell_s: 0.12,
            spray_l_per_s: 0.00066,
            min_heat_fraction: 0.01,
            max_speed_mps: 1.0,
            accel_mps2: 1.0,
            turn_s_per_90: 0.5,
        }
    }
}

impl DoseModel {
    /// The site's dose rule and turn cost with a base's limits.
    pub fn new(cleaning: &CleaningConfig, max_speed_mps: f64, accel_mps2: f64) -> DoseModel {
        DoseModel {
            uniform_cell_s: cleaning.uniform_cell_s,
            spray_l_per_s: cleaning.spray_l_per_s,
            min_heat_fraction: cleaning.min_heat_fraction,
            max_speed_mps,
            accel_mps2,
            turn_s_per_90: cleaning.turn_s_per_90,
        }
    }

    /// The model of one of the site's cleaners.
    /// The base a nozzle bar rides (`[cleaning.tool]`): its driving top speed,
    /// acceleration and in-place turn rate.
    pub fn for_tool(cleaning: &CleaningConfig, tool: &site::ToolConfig) -> DoseModel {
        DoseModel {
            turn_s_per_90: 90.0 / tool.turn_deg_per_s.max(1e-3),
            ..DoseModel::new(cleaning, tool.drive_speed_mps.max(tool.spray_speed_mps), tool.accel_mps2)
        }
    }

    pub fn for_cleaner(cleaning: &CleaningConfig, cleaner: &CleanerConfig) -> DoseModel {
        DoseModel::new(cleaning, cleaner.max_speed_mps, cleaner.accel_mps2)
    }

    /// Refuses parameters that would make times or doses meaningless.
    pub fn check(&self) -> Result<(), PlanError> {
        let positive = [
            ("uniform_cell_s", self.uniform_cell_s),
            ("max_speed_mps", self.max_speed_mps),
            ("accel_mps2", self.accel_mps2),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(PlanError::BadModel { name, value: v });
            }
        }
        let non_negative = [("spray_l_per_s", self.spray_l_per_s), ("turn_s_per_90", self.turn_s_per_90)];
        for (name, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(PlanError::BadModel { name, value: v });
            }
        }
        if !(0.0..=1.0).contains(&self.min_heat_fraction) {
            return Err(PlanError::BadModel { name: "min_heat_fraction", value: self.min_heat_fraction });
        }
        Ok(())
    }

    /// The paper's rule: spray seconds a cell of `heat` needs when the hottest cell has
    /// `max_heat`. The hottest gets `uniform_cell_s`, others in proportion, and cells
    /// below `min_heat_fraction` of the hottest nothing.
    pub fn required_s(&self, heat: f64, max_heat: f64) -> f64 {
        if !(max_heat > 0.0 && heat > 0.0) {
            return 0.0;
        }
        let f = (heat / max_heat).min(1.0);
        if f < self.min_heat_fraction {
            return 0.0;
        }
        self.uniform_cell_s * f
    }

    /// The paper's adaptive velocity: the speed that keeps the robot over a `cell_m`
    /// cell for `spray_s`, capped by the base's top speed; the top speed when nothing
    /// is needed.
    pub fn crossing_speed_mps(&self, spray_s: f64, cell_m: f64) -> f64 {
        let top = self.top_speed();
        if spray_s > 0.0 {
            (cell_m / spray_s).min(top)
        } else {
            top
        }
    }

    /// Seconds to move `dist_m` from rest to rest at up to `speed_mps` (capped by the
    /// top speed): a trapezoid, or a triangle when the move is too short to reach it.
    pub fn move_time_s(&self, dist_m: f64, speed_mps: f64) -> f64 {
        let v = speed_mps.min(self.top_speed()).max(MIN_RATE);
        segment_time_s(dist_m, 0.0, 0.0, v, self.accel())
    }

    /// Seconds to turn in place by `angle_rad`.
    pub fn turn_time_s(&self, angle_rad: f64) -> f64 {
        self.turn_s_per_90 * angle_rad.abs() / std::f64::consts::FRAC_PI_2
    }

    pub(crate) fn top_speed(&self) -> f64 {
        self.max_speed_mps.max(MIN_RATE)
    }

    pub(crate) fn accel(&self) -> f64 {
        self.accel_mps2.max(MIN_RATE)
    }
}

/// Seconds to cover `d` metres entering at speed `u` and leaving at `w`, never above
/// `cap`, accelerating and braking at `a`. The callers guarantee u, w <= cap and that
/// `w` is reachable from `u` within `d`.
pub(crate) fn segment_time_s(d: f64, u: f64, w: f64, cap: f64, a: f64) -> f64 {
    if d <= 0.0 {
        return 0.0;
    }
    let peak = ((2.0 * a * d + u * u + w * w) / 2.0).sqrt().max(u).max(w);
    if peak <= cap {
        return ((peak - u) + (peak - w)) / a;
    }
    let ramps = (cap * cap - u * u) / (2.0 * a) + (cap * cap - w * w) / (2.0 * a);
    ((cap - u) + (cap - w)) / a + (d - ramps).max(0.0) / cap
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base(max_speed_mps: f64, accel_mps2: f64) -> DoseModel {
        DoseModel { max_speed_mps, accel_mps2, ..DoseModel::default() }
    }

    #[test]
    fn moves_are_trapezoids_or_triangles() {
        // (top speed, accel, distance, requested speed, seconds worked by hand)
        let cases = [
            (0.5, 0.5, 0.0, 0.5, 0.0),
            (0.5, 0.5, 2.0, 0.5, 2.0 / 0.5 + 0.5 / 0.5), // cruise 4 s, 1 s lost to ramps
            (0.5, 0.5, 2.0, 9.0, 5.0),                   // capped at the top speed
            (0.5, 0.5, 0.125, 0.5, 2.0 * (0.125f64 / 0.5).sqrt()), // triangle, peak 0.354
            (0.5, 0.5, 0.5, 0.5, 2.0),                   // exactly reaches 0.5 m/s
            (1.0, 1.0, 1.0, 0.25, 1.0 / 0.25 + 0.25),
            (1.0, 2.0, 0.1, 1.0, 2.0 * (0.1f64 / 2.0).sqrt()),
        ];
        for (top, a, d, v, want) in cases {
            let got = base(top, a).move_time_s(d, v);
            assert!((got - want).abs() < 1e-9, "{d} m at {v}: {got} != {want}");
        }
    }

    #[test]
    fn segments_join_moving_ends() {
        let r = 0.5f64.sqrt();
        // (d, u, w, cap, a, seconds)
        let cases = [
            (1.0, 0.5, 0.5, 0.5, 1.0, 2.0), // steady cruise
            // Peak^2 = (2 * 0.375 + 0.25) / 2 = 0.5 stays under the cap: 0 -> 0.707 -> 0.5.
            (0.375, 0.0, 0.5, 1.0, 1.0, r + (r - 0.5)),
            // Reaches the cap: 0.5 s up to 0.5 m/s over 0.125 m, 0.75 m cruise, no ramp down.
            (0.875, 0.0, 0.5, 0.5, 1.0, 0.5 + 0.75 / 0.5),
            (0.1, 0.2, 0.2, 0.2, 1.0, 0.5),
        ];
        for (d, u, w, cap, a, want) in cases {
            let got = segment_time_s(d, u, w, cap, a);
            assert!((got - want).abs() < 1e-9, "{d} m {u}->{w}: {got} != {want}");
        }
    }

    #[test]
    fn the_paper_rule_scales_with_heat_and_cuts_the_cold() {
        let m = DoseModel { min_heat_fraction: 0.1, ..DoseModel::default() };
        // (heat, max heat, spray seconds)
        let cases = [
            (8.0, 8.0, 0.12), // the hottest cell gets the uniform time
            (4.0, 8.0, 0.06), // half the heat, half the time
            (2.0, 8.0, 0.03),
            (0.8, 8.0, 0.012), // exactly at the cut still needs spraying
            (0.79, 8.0, 0.0),  // below the cut needs nothing
            (0.0, 8.0, 0.0),
            (-1.0, 8.0, 0.0),
            (9.0, 8.0, 0.12), // above the reference is capped at the uniform time
            (1.0, 0.0, 0.0),  // no heat anywhere: nothing to do
        ];
        for (heat, max, want) in cases {
            let got = m.required_s(heat, max);
            assert!((got - want).abs() < 1e-12, "{heat}/{max}: {got} != {want}");
        }
    }

    #[test]
    fn crossing_speed_is_the_paper_adaptive_velocity() {
        let m = base(0.5, 0.5);
        // (spray seconds, speed): cell / dwell, capped at the top speed.
        let cases = [(0.4, 0.25), (0.2, 0.5), (0.12, 0.5), (0.0, 0.5)];
        for (spray_s, want) in cases {
            let got = m.crossing_speed_mps(spray_s, 0.1);
            assert!((got - want).abs() < 1e-12, "{spray_s}: {got} != {want}");
        }
        assert!((m.turn_time_s(std::f64::consts::PI) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn bad_models_are_refused() {
        let cases = [
            DoseModel { max_speed_mps: 0.0, ..DoseModel::default() },
            DoseModel { accel_mps2: f64::NAN, ..DoseModel::default() },
            DoseModel { min_heat_fraction: 1.5, ..DoseModel::default() },
            DoseModel { turn_s_per_90: -1.0, ..DoseModel::default() },
        ];
        for m in cases {
            assert!(m.check().is_err(), "{m:?}");
        }
        assert!(DoseModel::default().check().is_ok());
    }
}
