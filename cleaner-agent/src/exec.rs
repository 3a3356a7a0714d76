//! Executing a plan on the base model, cell by cell: when each step is done (the
//! planner's simulator on this cleaner's base), what was sprayed and what it cost, and
//! the progress reports. Pure: no clock, no I/O.
//!
//! Only sprayed steps (`dwell_s` > 0) are cleaning: a cell passed over or a transit
//! waypoint is never reported as cleaned and costs no liquid.

use planner::{simulate, DoseModel, Step};
use proto::{CleanerState, CleaningPlan, Progress};

/// Steps ahead [`Run::advance`] looks at: a base a few cells off its path still finds it.
const ADVANCE_WINDOW: usize = 50;

/// A plan being carried out, and where in it the cleaner is.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Run {
    pub plan: CleaningPlan,
    /// Simulated seconds from the plan's start at which each step is done.
    pub done_s: Vec<f64>,
    /// The next step to carry out.
    pub next: usize,
    pub cells_done: u32,
    pub litres: f64,
    /// Simulated seconds spent on this plan so far.
    pub elapsed_s: f64,
    /// Cleaned cells not yet in a progress report.
    pub fresh: Vec<[u32; 2]>,
}

/// What the cleaner did at one cell boundary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Did {
    pub pos_map_m: [f64; 2],
    pub sprayed: bool,
    /// Simulated seconds the step took.
    pub took_s: f64,
}

impl Run {
    /// Starts `plan` from `pos` on the base of `model`.
    pub fn new(plan: CleaningPlan, model: &DoseModel, pos: [f64; 2]) -> Run {
        let steps: Vec<Step> = plan
            .steps
            .iter()
            .map(|s| Step {
                cell: s.cell,
                pos_map_m: [f64::from(s.pos_map_m[0]), f64::from(s.pos_map_m[1])],
                dwell_s: f64::from(s.dwell_s),
                speed_mps: f64::from(s.speed_mps),
                spray: s.dwell_s > 0.0,
            })
            .collect();
        let done_s = simulate(model, plan.resolution_m, pos, &steps).done_s;
        Run { plan, done_s, next: 0, cells_done: 0, litres: 0.0, elapsed_s: 0.0, fresh: Vec::new() }
    }

    pub fn finished(&self) -> bool {
        self.next >= self.plan.steps.len()
    }

    /// Sprayed steps in the plan.
    pub fn cells_total(&self) -> u32 {
        self.plan.steps.iter().filter(|s| s.dwell_s > 0.0).count() as u32
    }

    /// Carries out the next step: `None` when the plan is finished.
    pub fn step(&mut self, spray_l_per_s: f64) -> Option<Did> {
        let s = self.plan.steps.get(self.next)?;
        let before = if self.next == 0 { 0.0 } else { self.done_s[self.next - 1] };
        let took_s = (self.done_s[self.next] - before).max(0.0);
        let sprayed = s.dwell_s > 0.0;
        if sprayed {
            self.cells_done += 1;
            self.litres += spray_l_per_s * f64::from(s.dwell_s);
            self.fresh.push(s.cell);
        }
        self.elapsed_s += took_s;
        self.next += 1;
        Some(Did { pos_map_m: [f64::from(s.pos_map_m[0]), f64::from(s.pos_map_m[1])], sprayed, took_s })
    }

    /// Cells a base that meters its own dose finished (`--base ros2`), the litres it
    /// sprayed and the seconds it took.
    pub fn credit(&mut self, cells: &[[u32; 2]], litres: f64, took_s: f64) {
        self.cells_done += cells.len() as u32;
        self.fresh.extend_from_slice(cells);
        self.litres += litres;
        self.elapsed_s += took_s;
    }

    /// A base that drives itself is at `pos`: the next step is the nearest of the few
    /// ahead once the base is within a cell of it (never back).
    pub fn advance(&mut self, pos: [f64; 2]) {
        let r = self.plan.resolution_m;
        let near = self
            .plan
            .steps
            .iter()
            .enumerate()
            .skip(self.next)
            .take(ADVANCE_WINDOW)
            .map(|(k, s)| (k, (f64::from(s.pos_map_m[0]) - pos[0]).hypot(f64::from(s.pos_map_m[1]) - pos[1])));
        if let Some((k, d)) = near.min_by(|a, b| a.1.total_cmp(&b.1)) {
            if d <= r {
                self.next = self.next.max(k);
            }
        }
    }

    /// The plan ends here (its goal ended): what is not done stays unreported.
    pub fn end(&mut self) {
        self.next = self.plan.steps.len();
    }

    /// The progress report of everything since the last one.
    pub fn report(&mut self, cleaner: &str, seq: u64, stamp_ns: u64, pos: [f64; 2]) -> Progress {
        let state = if self.finished() { CleanerState::Done } else { CleanerState::Cleaning };
        Progress {
            version: proto::VERSION,
            cleaner: cleaner.to_string(),
            plan_id: self.plan.plan_id,
            seq,
            stamp_ns,
            state,
            pos_map_m: [pos[0] as f32, pos[1] as f32],
            cells_done: self.cells_done,
            cells_total: self.cells_total(),
            litres_used: self.litres as f32,
            elapsed_s: self.elapsed_s as f32,
            cells_done_new: std::mem::take(&mut self.fresh),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::PlanStep;

    fn plan(steps: &[(u32, f32)]) -> CleaningPlan {
        CleaningPlan {
            version: proto::VERSION,
            plan_id: 7,
            hub_epoch: 1,
            cleaner: "c".into(),
            stamp_ns: 0,
            lease_until_ns: 0,
            resolution_m: 0.1,
            steps: steps
                .iter()
                .map(|&(i, dwell_s)| PlanStep {
                    cell: [i, 0],
                    pos_map_m: [0.05 + 0.1 * i as f32, 0.05],
                    dwell_s,
                    speed_mps: 0.5,
                })
                .collect(),
        }
    }

    #[test]
    fn only_sprayed_steps_count_as_cleaned() {
        // (dwell per step, cells reported, litres at 1 L/s)
        type Case<'a> = (&'a [(u32, f32)], Vec<[u32; 2]>, f64);
        let cases: [Case; 3] = [
            (&[(0, 0.2), (1, 0.0), (2, 0.2)], vec![[0, 0], [2, 0]], 0.4),
            (&[(0, 0.0), (1, 0.0)], vec![], 0.0),
            (&[(3, 0.5)], vec![[3, 0]], 0.5),
        ];
        let model = DoseModel { max_speed_mps: 0.5, accel_mps2: 0.5, ..DoseModel::default() };
        for (steps, want, litres) in cases {
            let mut run = Run::new(plan(steps), &model, [0.05, 0.05]);
            while run.step(1.0).is_some() {}
            let p = run.report("c", 1, 0, [0.0, 0.0]);
            assert_eq!(p.cells_done_new, want, "{steps:?}");
            assert_eq!(p.cells_done as usize, want.len());
            assert_eq!(p.cells_total as usize, want.len());
            assert!((f64::from(p.litres_used) - litres).abs() < 1e-6, "{steps:?}: {}", p.litres_used);
            assert_eq!(p.state, CleanerState::Done);
            assert!(p.elapsed_s > 0.0 || steps.len() == 1);
        }
    }

    #[test]
    fn step_times_add_up_to_the_planned_time() {
        let model = DoseModel { max_speed_mps: 0.5, accel_mps2: 0.5, ..DoseModel::default() };
        let mut run = Run::new(plan(&[(0, 0.2), (1, 0.2), (2, 0.0), (3, 0.2)]), &model, [0.05, 0.05]);
        let mut total = 0.0;
        while let Some(d) = run.step(0.0) {
            total += d.took_s;
        }
        let want = run.done_s.last().copied().unwrap_or(0.0);
        assert!((total - want).abs() < 1e-9 && want > 0.0, "{total} vs {want}");
        // Half-way through, a report lists only what is new since the previous one.
        let mut run = Run::new(plan(&[(0, 0.2), (1, 0.2), (2, 0.2)]), &model, [0.05, 0.05]);
        run.step(0.0);
        assert_eq!(run.report("c", 1, 0, [0.0; 2]).cells_done_new, vec![[0, 0]]);
        run.step(0.0);
        let p = run.report("c", 2, 0, [0.0; 2]);
        assert_eq!((p.cells_done_new, p.cells_done, p.state), (vec![[1, 0]], 2, CleanerState::Cleaning));
    }
}
