//! Dose metered from measured motion, for a base that drives itself (`--base ros2`): each
//! section's flow follows the need left in the cell under it and the speed the base
//! really makes, and a cell counts as cleaned only once the dose that landed on it (the
//! commanded flow over the time the section was over it, from the measured poses) reached
//! its need. Pure: poses and times in, flows and cleaned cells out.
//!
//! The need of a cell: a nozzle-bar plan's `targets` say it in litres; on the one-cell
//! nozzle it is what the plan's dwell gives it at the nozzle's rate (`dwell_s` x
//! `spray_l_per_s`). A base slower than planned gets a lower flow over a longer time (the
//! same dose); one too fast for the nozzle's top flow leaves cells short, and those are
//! never reported, so the hub plans them again.
//!
//! A section's liquid spreads evenly across its width: a section wider than a cell is
//! sampled at points across it, each taking an equal share, so a cell under half a
//! 0.2 m section gets half of its liquid.

use std::collections::BTreeMap;

use proto::CleaningPlan;
use site::GridGeometry;

/// The spraying tool as the meter sees it: `sections` side by side across a `swath_m`
/// swath centred on the base, each shut or metered between `min_l_per_s` and
/// `max_l_per_s`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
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

    /// The tool a plan was made for: its nozzle bar, or the one-cell nozzle at the
    /// site's spray rate.
    pub fn of_plan(plan: &CleaningPlan, spray_l_per_s: f64) -> Nozzle {
        match plan.tool {
            Some(t) => Nozzle {
                sections: t.sections.max(1),
                swath_m: f64::from(t.swath_m),
                min_l_per_s: f64::from(t.flow_lpm[0]) / 60.0,
                max_l_per_s: f64::from(t.flow_lpm[1]) / 60.0,
            },
            None => Nozzle::paper(plan.resolution_m, spray_l_per_s),
        }
    }

    /// Points each section is sampled at across its width, on cells of `cell_m`: one for
    /// a section no wider than a cell, else two per cell it spans.
    fn samples(&self, cell_m: f64) -> u32 {
        let w = self.swath_m / f64::from(self.sections);
        if w <= cell_m * 1.001 {
            1
        } else {
            2 * (w / cell_m - 1e-9).ceil() as u32
        }
    }

    /// Where section `k`'s centre is for a base at (x, y) facing `yaw`.
    #[cfg(test)]
    fn section_at(&self, k: u32, pose: [f64; 3]) -> [f64; 2] {
        self.point_at(k, 0, 1, pose)
    }

    /// Sample `s` of `n` across section `k`, for a base at (x, y) facing `yaw`.
    fn point_at(&self, k: u32, s: u32, n: u32, pose: [f64; 3]) -> [f64; 2] {
        let w = self.swath_m / f64::from(self.sections);
        let across = f64::from(k) * w + (f64::from(s) + 0.5) / f64::from(n) * w - self.swath_m / 2.0;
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

/// The base slows for a section at its top flow to finish its cell in this share of the
/// time left over it: less margin than [`AIM`] (a slowed base is slower everywhere under
/// the bar, and the other sections spray at least their least flow for that time).
const GOVERN: f64 = 0.9;

/// A cell is done once its metered dose is this much over its need. The metered dose is
/// placed from a pose measured tens of milliseconds earlier and a command that takes a
/// few to arrive; against the base's own account (`tests/tests/ros2_cleaner.rs`) the
/// placement is off by up to about 8 % of a cell's dose in a run, which this covers.
const DONE: f64 = 1.08;

#[derive(Debug, Clone, PartialEq)]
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
    /// The cells `plan` cleans, less those in `done`: a bar plan's targets, or the
    /// one-cell nozzle's sprayed steps from step `from` on.
    pub fn new(
        plan: &CleaningPlan,
        from: usize,
        grid: GridGeometry,
        nozzle: Nozzle,
        spray_l_per_s: f64,
        done: impl Fn([u32; 2]) -> bool,
    ) -> Meter {
        let need = match plan.tool {
            Some(_) => plan
                .targets
                .iter()
                .filter(|t| t.need_l > 0.0 && !done(t.cell))
                .map(|t| (t.cell, f64::from(t.need_l)))
                .collect(),
            None => plan
                .steps
                .iter()
                .skip(from)
                .filter(|s| s.dwell_s > 0.0 && !done(s.cell))
                .map(|s| (s.cell, f64::from(s.dwell_s) * spray_l_per_s))
                .collect(),
        };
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

    /// Each cell still short of its need, with the share of it that landed.
    pub fn shortfall(&self) -> Vec<([u32; 2], f64)> {
        self.need.iter().map(|(c, n)| (*c, self.dosed.get(c).copied().unwrap_or(0.0) / n.max(1e-12))).collect()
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
    ///
    /// Across a section wider than a cell, each cell under it gets the share of its
    /// samples that fall on it: the section's flow is what its neediest cell asks for at
    /// that share.
    pub fn flows(&self, pose: [f64; 3], speed: f64) -> Vec<f64> {
        self.wants(pose, speed)
            .into_iter()
            .map(|want| if want > 0.0 { want.clamp(self.nozzle.min_l_per_s, self.nozzle.max_l_per_s) } else { 0.0 })
            .collect()
    }

    /// The most a base at `pose` may make, up to `speed`, for every section to finish the
    /// cells under it at its top flow in [`GOVERN`] of the time it is still over them (what
    /// a sprayer's rate controller holds the base to), and never below the creep speed.
    pub fn governed(&self, pose: [f64; 3], speed: f64) -> f64 {
        let top = self.nozzle.max_l_per_s;
        // A want is the flow that finishes in AIM of the time left.
        let share = self
            .wants(pose, speed)
            .into_iter()
            .map(|w| w * AIM / GOVERN)
            .filter(|&w| w > top)
            .map(|w| top / w)
            .fold(1.0, f64::min);
        (speed * share).max(CREEP_MPS.min(speed))
    }

    /// Each section's flow before its range is applied: what its neediest cell asks for.
    fn wants(&self, pose: [f64; 3], speed: f64) -> Vec<f64> {
        let n = self.nozzle.samples(self.grid.resolution_m);
        (0..self.nozzle.sections)
            .map(|k| {
                // (cell, samples on it, seconds left over it)
                let mut under: Vec<([u32; 2], u32, f64)> = Vec::new();
                for s in 0..n {
                    let p = self.nozzle.point_at(k, s, n, pose);
                    let Some(cell) = self.cell_at(p) else { continue };
                    let t = self.time_left(p, pose[2], speed, cell);
                    match under.iter_mut().find(|u| u.0 == cell) {
                        Some(u) => (u.1, u.2) = (u.1 + 1, u.2.min(t)),
                        None => under.push((cell, 1, t)),
                    }
                }
                under
                    .iter()
                    .filter_map(|&(cell, on, t)| {
                        let need = self.need.get(&cell)?;
                        let left = need * DONE - self.dosed.get(&cell).copied().unwrap_or(0.0);
                        (left > 0.0).then(|| left * f64::from(n) / f64::from(on) / (AIM * t).max(1e-3))
                    })
                    .fold(0.0, f64::max)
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
        let samples = self.nozzle.samples(self.grid.resolution_m);
        for n in 0..SUBSTEPS {
            let f = (f64::from(n) + 0.5) / f64::from(SUBSTEPS);
            let pose = [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f, yaw];
            for (k, &q) in flows.iter().enumerate().take(self.nozzle.sections as usize) {
                if q <= 0.0 {
                    continue;
                }
                let l = q * dt / f64::from(SUBSTEPS);
                self.litres += l;
                for s in 0..samples {
                    let Some(cell) = self.cell_at(self.nozzle.point_at(k as u32, s, samples, pose)) else { continue };
                    let Some(&need) = self.need.get(&cell) else { continue };
                    let d = self.dosed.entry(cell).or_insert(0.0);
                    *d += l / f64::from(samples);
                    if *d >= need * DONE {
                        self.need.remove(&cell);
                        self.dosed.remove(&cell);
                        done.push(cell);
                    }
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
            tool: None,
            targets: Vec::new(),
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
