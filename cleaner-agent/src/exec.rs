//! Executing a plan on the base model, cell by cell: when each step is done (the
//! planner's simulator on this cleaner's base), what was sprayed and what it cost, and
//! the progress reports. Pure: no clock, no I/O.
//!
//! On the one-cell nozzle only sprayed steps (`dwell_s` > 0) are cleaning: a cell passed
//! over or a transit waypoint is never reported as cleaned and costs no liquid. On a
//! nozzle bar the simulated base meters its own spray as a real one does (`meter.rs`):
//! each section's flow follows the need under it at the speed the base makes, and a
//! target counts once the liquid that landed on it reached its need (with the meter's
//! margin). Where a section would need more than its top flow, the simulated base slows
//! there, as a sprayer's rate controller holds its base (`Meter::governed`): the plan sets
//! the hottest cells' speed for exactly their need at the top flow, and the margin is
//! paid in time on those cells alone.

use std::collections::BTreeSet;

use planner::{simulate, DoseModel, Step};
use proto::{CleanerState, CleaningPlan, Progress};
use site::GridGeometry;

use crate::meter::{Meter, Nozzle};

/// A step of a bar plan is metered in pieces at most this share of a cell long.
const PIECE_CELLS: f64 = 0.25;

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
    /// Every cell reported cleaned in this run (a bar plan's targets are not metered
    /// again after a restart).
    #[serde(default)]
    pub credited: BTreeSet<[u32; 2]>,
    /// Where the simulated base is, and its heading.
    #[serde(default)]
    pub at: Option<[f64; 3]>,
    /// A bar plan's meter: made at its first step, again after a restart (the liquid on
    /// cells not yet done is lost then, so they are given their whole need again).
    #[serde(skip)]
    meter: Option<Meter>,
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
        let bar = plan.tool.is_some();
        let steps: Vec<Step> = plan
            .steps
            .iter()
            .map(|s| Step {
                cell: s.cell,
                pos_map_m: [f64::from(s.pos_map_m[0]), f64::from(s.pos_map_m[1])],
                dwell_s: if bar { 0.0 } else { f64::from(s.dwell_s) },
                speed_mps: f64::from(s.speed_mps),
                spray: !bar && s.dwell_s > 0.0,
            })
            .collect();
        let done_s = simulate(model, plan.resolution_m, pos, &steps).done_s;
        Run {
            plan,
            done_s,
            next: 0,
            cells_done: 0,
            litres: 0.0,
            elapsed_s: 0.0,
            fresh: Vec::new(),
            credited: BTreeSet::new(),
            at: Some([pos[0], pos[1], 0.0]),
            meter: None,
        }
    }

    pub fn finished(&self) -> bool {
        self.next >= self.plan.steps.len()
    }

    /// The cells the plan cleans: a bar plan's targets, or the sprayed steps.
    pub fn cells_total(&self) -> u32 {
        match self.plan.tool {
            Some(_) => self.plan.targets.len() as u32,
            None => self.plan.steps.iter().filter(|s| s.dwell_s > 0.0).count() as u32,
        }
    }

    /// Carries out the next step on the simulated base: `None` when the plan is finished.
    /// `grid` is the hub's (bar plans' targets are metered on it).
    pub fn step(&mut self, spray_l_per_s: f64, grid: &GridGeometry) -> Option<Did> {
        let s = self.plan.steps.get(self.next)?.clone();
        let before = if self.next == 0 { 0.0 } else { self.done_s[self.next - 1] };
        let took_s = (self.done_s[self.next] - before).max(0.0);
        if self.plan.tool.is_some() {
            let (sprayed, took_s) = self.meter_step(&s, took_s, spray_l_per_s, grid);
            self.elapsed_s += took_s;
            self.next += 1;
            return Some(Did { pos_map_m: [f64::from(s.pos_map_m[0]), f64::from(s.pos_map_m[1])], sprayed, took_s });
        }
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

    /// A bar plan's step on the simulated base: the base goes from where it is to the
    /// step in `took_s` (longer where it slows for the dose), metering in pieces a quarter
    /// of a cell long. Whether it sprayed, and the seconds it took.
    fn meter_step(&mut self, s: &proto::PlanStep, took_s: f64, spray_l_per_s: f64, grid: &GridGeometry) -> (bool, f64) {
        let to = [f64::from(s.pos_map_m[0]), f64::from(s.pos_map_m[1])];
        let from = self.at.unwrap_or([to[0], to[1], 0.0]);
        let (dx, dy) = (to[0] - from[0], to[1] - from[1]);
        let d = dx.hypot(dy);
        let yaw = if d > 1e-9 { dy.atan2(dx) } else { from[2] };
        self.at = Some([to[0], to[1], yaw]);
        if took_s <= 0.0 {
            return (false, 0.0);
        }
        let credited = &self.credited;
        let plan = &self.plan;
        let meter = self.meter.get_or_insert_with(|| {
            Meter::new(plan, 0, *grid, Nozzle::of_plan(plan, spray_l_per_s), spray_l_per_s, |c| credited.contains(&c))
        });
        // A step's dwell is its station's crossing, half in the cell before: the step to the
        // next station after the last sprayed one is still over that cell (an approach
        // waypoint is farther).
        let after_spray = self.next.checked_sub(1).is_some_and(|k| self.plan.steps[k].dwell_s > 0.0);
        let in_pass = s.dwell_s > 0.0 || (after_spray && d <= 1.01 * grid.resolution_m);
        let before = meter.litres;
        let pieces = ((d / (PIECE_CELLS * grid.resolution_m)).ceil() as usize).max(1);
        let (dt, speed) = (took_s / pieces as f64, d / took_s);
        let mut done = Vec::new();
        let mut took = 0.0;
        for i in 0..pieces {
            let at = |f: f64| [from[0] + dx * f, from[1] + dy * f, yaw];
            let (a, b) = (at(i as f64 / pieces as f64), at((i + 1) as f64 / pieces as f64));
            // Set from the piece's middle: its start may lie on the edge of the cell before.
            let mid = at((i as f64 + 0.5) / pieces as f64);
            // In a pass, the base slows where a section would need more than its top flow.
            let v = if in_pass { meter.governed(mid, speed) } else { speed };
            let dt = if v < speed { dt * speed / v } else { dt };
            let flows = meter.flows(mid, v);
            done.extend(meter.apply(a, b, &flows, dt));
            took += dt;
        }
        let litres = meter.litres - before;
        self.credit(&done, litres, 0.0);
        (litres > 0.0, took)
    }

    /// Cells a base that meters its own dose finished (`--base ros2`), the litres it
    /// sprayed and the seconds it took.
    pub fn credit(&mut self, cells: &[[u32; 2]], litres: f64, took_s: f64) {
        self.cells_done += cells.len() as u32;
        self.fresh.extend_from_slice(cells);
        self.credited.extend(cells.iter().copied());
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
            tool: None,
            targets: Vec::new(),
        }
    }

    fn grid() -> GridGeometry {
        GridGeometry { origin_m: [0.0, 0.0], resolution_m: 0.1, width: 40, height: 10 }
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
            while run.step(1.0, &grid()).is_some() {}
            let p = run.report("c", 1, 0, [0.0, 0.0]);
            assert_eq!(p.cells_done_new, want, "{steps:?}");
            assert_eq!(p.cells_done as usize, want.len());
            assert_eq!(p.cells_total as usize, want.len());
            assert!((f64::from(p.litres_used) - litres).abs() < 1e-6, "{steps:?}: {}", p.litres_used);
            assert_eq!(p.state, CleanerState::Done);
            assert!(p.elapsed_s > 0.0 || steps.len() == 1);
        }
    }

    /// A `proxemap` plan for the food court's nozzle bar over two patches of soiling, on
    /// the wire as the hub sends it.
    fn bar_plan() -> (CleaningPlan, site::Site, [f64; 2], f64) {
        let site = site::Site::load(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt"))
            .expect("site");
        let floor = planner::Floor::of_site(&site);
        let g = site.grid;
        let heat: Vec<f64> = (0..g.len())
            .map(|k| {
                let [x, y] = g.centre((k % g.width as usize) as u32, (k / g.width as usize) as u32);
                let blob = |cx: f64, cy: f64| 10.0 * (-((x - cx).powi(2) + (y - cy).powi(2)) / 0.8).exp();
                blob(3.0, 1.5) + blob(12.0, 8.0)
            })
            .collect();
        let start = [1.0, 1.0];
        let (plan, made) = wire_plan(&site, &floor, &heat, start);
        (plan, site, start, made.cost.liquid_l)
    }

    /// A `proxemap` plan for `site`'s bar over `heat` from `start`, as the hub sends it,
    /// and the plan it came from.
    pub(super) fn wire_plan(
        site: &site::Site,
        floor: &planner::Floor,
        heat: &[f64],
        start: [f64; 2],
    ) -> (CleaningPlan, planner::SwathPlan) {
        let tool = &site.config.cleaning.tool;
        let need = planner::swath_need(floor, tool, 0.01, heat).expect("need");
        let made = planner::swath_plan(floor, tool, &need, planner::SwathPlanner::Proxemap, start).expect("plan");
        let wire = planner::swath_wire(floor, tool, &need, &made);
        let plan = CleaningPlan {
            steps: wire.steps.clone(),
            tool: Some(wire.tool),
            targets: wire.proto_targets(floor),
            ..plan(&[])
        };
        (plan, made)
    }

    #[test]
    fn a_simulated_base_meters_a_nozzle_bar_plan_and_reports_every_target_once_dosed() {
        let (plan, site, start, planned_l) = bar_plan();
        let need_l: f64 = plan.targets.iter().map(|t| f64::from(t.need_l)).sum();
        assert!(plan.targets.len() > 200, "{} targets", plan.targets.len());
        let model = DoseModel::for_tool(&site.config.cleaning, &site.config.cleaning.tool);
        let mut run = Run::new(plan.clone(), &model, start);
        assert_eq!(run.cells_total() as usize, plan.targets.len());
        let mut reported = Vec::new();
        while run.step(site.config.cleaning.spray_l_per_s, &site.grid).is_some() {
            reported.extend(run.report("c", 1, 0, [0.0; 2]).cells_done_new);
        }
        let mut want: Vec<[u32; 2]> = plan.targets.iter().map(|t| t.cell).collect();
        let mut got = reported.clone();
        want.sort_unstable();
        got.sort_unstable();
        got.dedup();
        assert_eq!(got.len(), reported.len(), "a cell reported twice");
        let missed: Vec<&[u32; 2]> = want.iter().filter(|c| got.binary_search(c).is_err()).collect();
        let short = run.meter.as_ref().map(Meter::shortfall).unwrap_or_default();
        assert!(missed.is_empty(), "{} of {} targets short: {short:?}", missed.len(), want.len());
        assert_eq!(got, want);
        // The liquid is the plan's (a section sprays both its cells at the needier one's
        // rate) and the meter's margin, not a flood.
        assert!(
            run.litres >= need_l && run.litres < 1.25 * planned_l,
            "{} L for a need of {need_l} L, planned {planned_l} L",
            run.litres
        );
    }

    #[test]
    fn a_bar_plan_resumed_after_a_restart_meters_only_what_is_left() {
        let (plan, site, start, _) = bar_plan();
        let model = DoseModel::for_tool(&site.config.cleaning, &site.config.cleaning.tool);
        let q = site.config.cleaning.spray_l_per_s;
        let mut run = Run::new(plan.clone(), &model, start);
        let mut first = Vec::new();
        for _ in 0..plan.steps.len() / 2 {
            run.step(q, &site.grid);
        }
        first.extend(run.report("c", 1, 0, [0.0; 2]).cells_done_new);
        assert!(!first.is_empty());
        // The state file round trip drops the meter; the credited cells stay done.
        let mut back: Run = serde_json::from_str(&serde_json::to_string(&run).expect("json")).expect("back");
        let mut rest = Vec::new();
        while back.step(q, &site.grid).is_some() {}
        rest.extend(back.report("c", 2, 0, [0.0; 2]).cells_done_new);
        assert!(first.iter().all(|c| !rest.contains(c)), "a cell reported again after the restart");
        assert!(!rest.is_empty());
    }

    #[test]
    fn step_times_add_up_to_the_planned_time() {
        let model = DoseModel { max_speed_mps: 0.5, accel_mps2: 0.5, ..DoseModel::default() };
        let mut run = Run::new(plan(&[(0, 0.2), (1, 0.2), (2, 0.0), (3, 0.2)]), &model, [0.05, 0.05]);
        let mut total = 0.0;
        while let Some(d) = run.step(0.0, &grid()) {
            total += d.took_s;
        }
        let want = run.done_s.last().copied().unwrap_or(0.0);
        assert!((total - want).abs() < 1e-9 && want > 0.0, "{total} vs {want}");
        // Half-way through, a report lists only what is new since the previous one.
        let mut run = Run::new(plan(&[(0, 0.2), (1, 0.2), (2, 0.2)]), &model, [0.05, 0.05]);
        run.step(0.0, &grid());
        assert_eq!(run.report("c", 1, 0, [0.0; 2]).cells_done_new, vec![[0, 0]]);
        run.step(0.0, &grid());
        let p = run.report("c", 2, 0, [0.0; 2]);
        assert_eq!((p.cells_done_new, p.cells_done, p.state), (vec![[1, 0]], 2, CleanerState::Cleaning));
    }
}

#[cfg(test)]
mod soiling {
    use super::*;

    /// Random soiling (three blobs of random place, size and strength, a random start),
    /// planned by `proxemap` for the food court's bar and metered on the simulated base:
    /// every target of every plan reaches its dose. (Before the base slowed for its top
    /// flow, 2 in 100,000 targets came out between 1.0 and 1.08 of their need; before a
    /// pass of one station was driven along its lane, cells at the end of a cross-axis
    /// lane got nothing.)
    #[test]
    fn every_target_of_plans_over_random_soiling_gets_its_dose() {
        let site = site::Site::load(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt"))
            .expect("site");
        let floor = planner::Floor::of_site(&site);
        let g = site.grid;
        let tool = &site.config.cleaning.tool;
        let model = DoseModel::for_tool(&site.config.cleaning, tool);
        let mut seed = 12345u64;
        let mut rnd = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let (mut targets, mut plans) = (0, 0);
        // (seconds, litres): run, planned
        let (mut run_sum, mut plan_sum) = ([0.0; 2], [0.0; 2]);
        for trial in 0..30 {
            let blobs: Vec<[f64; 4]> = (0..3)
                .map(|_| [1.0 + 14.0 * rnd(), 1.0 + 8.0 * rnd(), 1.0 + 20.0 * rnd(), 0.2 + 2.0 * rnd()])
                .collect();
            let heat: Vec<f64> = (0..g.len())
                .map(|k| {
                    let [x, y] = g.centre((k % g.width as usize) as u32, (k / g.width as usize) as u32);
                    blobs.iter().map(|&[cx, cy, a, w]| a * (-((x - cx).powi(2) + (y - cy).powi(2)) / w).exp()).sum()
                })
                .collect();
            let start = [1.0 + 10.0 * rnd(), 1.0 + 5.0 * rnd()];
            let (plan, made) = tests::wire_plan(&site, &floor, &heat, start);
            let mut run = Run::new(plan.clone(), &model, start);
            let mut reported = BTreeSet::new();
            while run.step(site.config.cleaning.spray_l_per_s, &site.grid).is_some() {
                reported.extend(run.report("c", 1, 0, [0.0; 2]).cells_done_new);
            }
            let short = run.meter.as_ref().map(Meter::shortfall).unwrap_or_default();
            assert!(short.is_empty(), "trial {trial}: targets short (cell, share of need): {short:?}");
            assert_eq!(reported.len(), plan.targets.len(), "trial {trial}");
            targets += plan.targets.len();
            plans += 1;
            run_sum = [run_sum[0] + run.elapsed_s, run_sum[1] + run.litres];
            plan_sum = [plan_sum[0] + made.cost.time_s, plan_sum[1] + made.cost.liquid_l];
        }
        assert!(plans == 30 && targets > 30_000, "{plans} plans, {targets} targets");
        println!(
            "{plans} plans, {targets} targets: run / planned: time {:.3}, liquid {:.3}",
            run_sum[0] / plan_sum[0],
            run_sum[1] / plan_sum[1]
        );
        assert!(run_sum[1] < 1.25 * plan_sum[1], "liquid {run_sum:?} against planned {plan_sum:?}");
    }
}
