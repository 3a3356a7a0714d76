//! Dose metered from measured motion, for a base that drives itself (`--base ros2`): each
//! section's flow follows the need left in the cell under it and the speed the base
//! really makes, and a cell counts as cleaned only once the dose that landed on it (the
//! commanded flow over the time the section was over it, from the measured poses) reached
//! its need. Pure: poses and times in, flows and cleaned cells out.
//!
//! The need of a sprayed cell is what the plan's dwell gives it at the nozzle's rate
//! (`dwell_s` x `spray_l_per_s`). A base slower than planned gets a lower flow over a
//! longer time (the same dose); one too fast for the nozzle's top flow leaves cells short,
//! and those are never reported, so the hub plans them again.

use std::collections::BTreeMap;

use proto::CleaningPlan;
use site::GridGeometry;

/// The spraying tool as the meter sees it: `sections` side by side across a `swath_m`
/// swath centred on the base, each shut or metered between `min_l_per_s` and
/// `max_l_per_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Nozzle {
    pub sections: u32,
    pub swath_m: f64,
    pub min_l_per_s: f64,
    pub max_l_per_s: f64,
}

/// The least flow of a metered nozzle as a share of its most: a 5:1 turndown, within what
/// pulse-width-modulated spray nozzles hold (ARCHITECTURE.md, "Cleaning tool").
pub const TURNDOWN: f64 = 0.2;

impl Nozzle {
    /// The one-cell nozzle the hub's live plans are made for (the paper's tool): one
    /// section a cell wide, at most the site's spray rate.
    pub fn paper(resolution_m: f64, spray_l_per_s: f64) -> Nozzle {
        Nozzle { sections: 1, swath_m: resolution_m, min_l_per_s: TURNDOWN * spray_l_per_s, max_l_per_s: spray_l_per_s }
    }

    /// Where section `k`'s centre is for a base at (x, y) facing `yaw`.
    fn section_at(&self, k: u32, pose: [f64; 3]) -> [f64; 2] {
        let across = (f64::from(k) + 0.5) / f64::from(self.sections) * self.swath_m - self.swath_m / 2.0;
        // Left of the heading is +across (the first section is the rightmost).
        let (s, c) = pose[2].sin_cos();
        [pose[0] - s * across, pose[1] + c * across]
    }
}

/// Below this measured speed the base counts as this fast when flows are set, so a base
/// standing over a cell still sprays it (in at most cell / `CREEP_MPS` seconds).
const CREEP_MPS: f64 = 0.05;

/// Sub-steps one interval between two poses is split into when the dose is laid down.
const SUBSTEPS: u32 = 8;

/// A section aims to finish its cell in this share of the time it has left over it: the
/// rest is margin for the pose a tick old and the cell's edge.
const AIM: f64 = 0.7;

/// A cell is done once its metered dose is this much over its need. The metered dose is
/// placed from a pose measured tens of milliseconds earlier and a command that takes a
/// few to arrive; against the base's own account (`tests/tests/ros2_cleaner.rs`) the
/// placement is off by up to about 8 % of a cell's dose in a run, which this covers.
const DONE: f64 = 1.08;

#[derive(Debug, Clone)]
pub struct Meter {
    grid: GridGeometry,
    nozzle: Nozzle,
    /// Litres still needed, per sprayed cell of the plan not yet done.
    need: BTreeMap<[u32; 2], f64>,
    /// Litres landed so far on cells not yet done.
    dosed: BTreeMap<[u32; 2], f64>,
    /// Litres sprayed in all (on needy cells or not).
    pub litres: f64,
}

impl Meter {
    /// The sprayed cells of `plan` from step `from` on, less those in `done`.
    pub fn new(
        plan: &CleaningPlan,
        from: usize,
        grid: GridGeometry,
        nozzle: Nozzle,
        spray_l_per_s: f64,
        done: impl Fn([u32; 2]) -> bool,
    ) -> Meter {
        let need = plan
            .steps
            .iter()
            .skip(from)
            .filter(|s| s.dwell_s > 0.0 && !done(s.cell))
            .map(|s| (s.cell, f64::from(s.dwell_s) * spray_l_per_s))
            .collect();
        Meter { grid, nozzle, need, dosed: BTreeMap::new(), litres: 0.0 }
    }

    /// The tool's sections (the length of every flow vector).
    pub fn sections(&self) -> usize {
        self.nozzle.sections as usize
    }

    /// Cells still short of their need.
    pub fn left(&self) -> usize {
        self.need.len()
    }

    fn cell_at(&self, p: [f64; 2]) -> Option<[u32; 2]> {
        self.grid.cell_of(p[0], p[1]).map(|(i, j)| [i, j])
    }

    /// Seconds until a point at `p` moving along `yaw` at `speed` leaves its cell.
    fn time_left(&self, p: [f64; 2], yaw: f64, speed: f64, cell: [u32; 2]) -> f64 {
        let r = self.grid.resolution_m;
        let lo = [self.grid.origin_m[0] + f64::from(cell[0]) * r, self.grid.origin_m[1] + f64::from(cell[1]) * r];
        let (s, c) = yaw.sin_cos();
        let exit = |x: f64, d: f64, lo: f64| {
            if d > 1e-9 {
                (lo + r - x) / d
            } else if d < -1e-9 {
                (x - lo) / -d
            } else {
                f64::INFINITY
            }
        };
        let dist = exit(p[0], c, lo[0]).min(exit(p[1], s, lo[1])).max(0.0);
        dist / speed.max(CREEP_MPS)
    }

    /// The flow (litres per second) of each section for a base at `pose` (x, y, yaw)
    /// making `speed` m/s: the need left under the section over [`AIM`] of the time the
    /// section will still be over that cell, within the section's range (its least flow finishes a cell
    /// under a base that stands still); shut over a cell that needs nothing.
    pub fn flows(&self, pose: [f64; 3], speed: f64) -> Vec<f64> {
        (0..self.nozzle.sections)
            .map(|k| {
                let p = self.nozzle.section_at(k, pose);
                let Some(cell) = self.cell_at(p) else { return 0.0 };
                let Some(need) = self.need.get(&cell) else { return 0.0 };
                let left = need * DONE - self.dosed.get(&cell).copied().unwrap_or(0.0);
                if left <= 0.0 {
                    return 0.0;
                }
                let t = (AIM * self.time_left(p, pose[2], speed, cell)).max(1e-3);
                (left / t).clamp(self.nozzle.min_l_per_s, self.nozzle.max_l_per_s)
            })
            .collect()
    }

    /// The sections sprayed `flows` (litres per second) for `dt` seconds where no
    /// measurement says they landed: the liquid is counted, no cell is credited.
    pub fn spill(&mut self, flows: &[f64], dt: f64) {
        self.litres += flows.iter().take(self.nozzle.sections as usize).map(|q| q.max(0.0)).sum::<f64>() * dt.max(0.0);
    }

    /// The sections sprayed `flows` (litres per second) for `dt` seconds while the base
    /// went from pose `a` to pose `b`: the dose lands where each section was along the
    /// way. Returns the cells that reached their need, in the order they did.
    pub fn apply(&mut self, a: [f64; 3], b: [f64; 3], flows: &[f64], dt: f64) -> Vec<[u32; 2]> {
        let mut done = Vec::new();
        if dt <= 0.0 {
            return done;
        }
        let yaw = b[2];
        for n in 0..SUBSTEPS {
            let f = (f64::from(n) + 0.5) / f64::from(SUBSTEPS);
            let pose = [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f, yaw];
            for (k, &q) in flows.iter().enumerate().take(self.nozzle.sections as usize) {
                if q <= 0.0 {
                    continue;
                }
                let l = q * dt / f64::from(SUBSTEPS);
                self.litres += l;
                let Some(cell) = self.cell_at(self.nozzle.section_at(k as u32, pose)) else { continue };
                let Some(&need) = self.need.get(&cell) else { continue };
                let d = self.dosed.entry(cell).or_insert(0.0);
                *d += l;
                if *d >= need * DONE {
                    self.need.remove(&cell);
                    self.dosed.remove(&cell);
                    done.push(cell);
                }
            }
        }
        done
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::PlanStep;

    const RES: f64 = 0.1;
    const Q: f64 = 0.001;

    fn grid() -> GridGeometry {
        GridGeometry { origin_m: [0.0, 0.0], resolution_m: RES, width: 40, height: 10 }
    }

    /// A row of cells along +x at j = 2: `dwell` s each at the nozzle's rate.
    fn row(n: u32, dwell: f32) -> CleaningPlan {
        CleaningPlan {
            version: proto::VERSION,
            plan_id: 1,
            hub_epoch: 1,
            cleaner: "c".into(),
            stamp_ns: 0,
            lease_until_ns: 0,
            resolution_m: RES,
            steps: (0..n)
                .map(|i| PlanStep {
                    cell: [i + 2, 2],
                    pos_map_m: [(f64::from(i + 2) + 0.5) as f32 * RES as f32, 0.25],
                    dwell_s: dwell,
                    speed_mps: 0.5,
                })
                .collect(),
        }
    }

    /// Drives along y = 0.25 from x = 0.1 at `speed`, metering every 50 ms: the cells done.
    fn drive(m: &mut Meter, speed: f64, until_x: f64) -> Vec<[u32; 2]> {
        let (dt, mut x, mut done) = (0.05, 0.1, Vec::new());
        while x < until_x {
            let a = [x, 0.25, 0.0];
            let q = m.flows(a, speed);
            x += speed * dt;
            done.extend(m.apply(a, [x, 0.25, 0.0], &q, dt));
        }
        done
    }

    #[test]
    fn a_base_at_the_planned_speed_cleans_every_cell_with_its_dose() {
        // 0.2 s a cell: the base must cross a cell in 0.2 s or more, so 0.5 m/s is the
        // fastest that works; at 0.4 m/s every cell is done on about its need.
        let plan = row(10, 0.2);
        let mut m = Meter::new(&plan, 0, grid(), Nozzle::paper(RES, Q), Q, |_| false);
        let done = drive(&mut m, 0.4, 1.5);
        assert_eq!(done.len(), 10, "{done:?}");
        let need = 10.0 * 0.2 * Q;
        assert!(m.litres >= need * DONE && m.litres < need * 1.15, "{} vs {need}", m.litres);
    }

    #[test]
    fn a_slower_base_gets_a_lower_flow_and_the_same_dose() {
        let plan = row(10, 0.2);
        let mut m = Meter::new(&plan, 0, grid(), Nozzle::paper(RES, Q), Q, |_| false);
        let done = drive(&mut m, 0.1, 1.5);
        assert_eq!(done.len(), 10);
        let need = 10.0 * 0.2 * Q;
        assert!(m.litres < need * 1.15, "{} litres for a need of {need}", m.litres);
        assert_eq!(m.flows([0.05, 0.25, 0.0], 0.1), vec![0.0], "nothing needed outside the row");
    }

    #[test]
    fn a_base_too_fast_for_the_nozzle_leaves_cells_short_and_unreported() {
        let plan = row(10, 0.2);
        let mut m = Meter::new(&plan, 0, grid(), Nozzle::paper(RES, Q), Q, |_| false);
        // 1 m/s: 0.1 s over each cell at most, half the need.
        let done = drive(&mut m, 1.0, 1.5);
        assert!(done.is_empty(), "{done:?}");
        assert_eq!(m.left(), 10);
        // Standing still over a cell finishes it.
        let mut still = Meter::new(&plan, 0, grid(), Nozzle::paper(RES, Q), Q, |_| false);
        let p = [0.25, 0.25, 0.0];
        let mut done = Vec::new();
        for _ in 0..100 {
            let q = still.flows(p, 0.0);
            done.extend(still.apply(p, p, &q, 0.05));
        }
        assert_eq!(done, vec![[2, 2]]);
    }

    #[test]
    fn sections_spray_the_cells_under_them() {
        // Three sections over 0.3 m, the base driving +x along y = 0.25: rows j = 1, 2, 3.
        let mut plan = row(5, 0.2);
        let side: Vec<PlanStep> = plan
            .steps
            .iter()
            .flat_map(|s| {
                [1u32, 3].map(|j| PlanStep {
                    cell: [s.cell[0], j],
                    pos_map_m: [s.pos_map_m[0], 0.05 + 0.1 * j as f32],
                    ..*s
                })
            })
            .collect();
        plan.steps.extend(side);
        let nozzle = Nozzle { sections: 3, swath_m: 0.3, min_l_per_s: 0.2 * Q, max_l_per_s: Q };
        let mut m = Meter::new(&plan, 0, grid(), nozzle, Q, |_| false);
        let done = drive(&mut m, 0.4, 1.0);
        assert_eq!(done.len(), 15, "{done:?}");
        // Facing -y, the first (rightmost) section is on the base's -x side.
        assert!(nozzle.section_at(0, [1.0, 1.0, -std::f64::consts::FRAC_PI_2])[0] < 0.95);
        // Cells already done are not needed again.
        let m = Meter::new(&plan, 0, grid(), nozzle, Q, |c| c[1] == 2);
        assert_eq!(m.left(), 10);
    }
}
