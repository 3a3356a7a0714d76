//! The three planners side by side on one heat: each one's time and liquid, the smallest
//! ratio of the dose `proxemap` gives a needy cell to the dose `paper` gives it, and the
//! makespan of one cleaner against several. What the hub's report and `table1` print.

use std::collections::BTreeMap;

use crate::dose::DoseModel;
use crate::floor::Floor;
use crate::heat::demand;
use crate::plans::{paper, proxemap_for, uniform, Plan};
use crate::sim::simulate;
use crate::split::{split, Cleaner};
use crate::PlanError;

/// One planner's cost.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Costed {
    pub time_min: f64,
    pub liquid_l: f64,
}

/// The planners compared on one heat.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Comparison {
    pub uniform: Costed,
    pub paper: Costed,
    pub proxemap: Costed,
    /// Over the cells that need spraying: min of proxemap's dose over paper's.
    pub min_dose_ratio: f64,
    pub needy_cells: usize,
    /// `proxemap` by one cleaner from the first start.
    pub makespan_one_min: f64,
    /// The work split among cleaners at every start: the longest one's time.
    pub makespan_split_min: f64,
    pub cleaners: usize,
}

impl From<&Plan> for Costed {
    fn from(p: &Plan) -> Costed {
        Costed { time_min: p.cost.time_s / 60.0, liquid_l: p.cost.liquid_l }
    }
}

/// Spray seconds delivered per cell by `plan`, as the simulator measures them.
pub fn dose_by_cell(plan: &Plan, model: &DoseModel, cell_m: f64) -> BTreeMap<[u32; 2], f64> {
    let sim = simulate(model, cell_m, plan.start_m, &plan.steps);
    let mut out = BTreeMap::new();
    for (s, d) in plan.steps.iter().zip(&sim.dose_s) {
        if s.spray {
            *out.entry(s.cell).or_insert(0.0) += d;
        }
    }
    out
}

/// Compares the planners over `heat` with `model`'s base; the split is among cleaners at
/// `starts` (the first also starts the single-cleaner plans).
pub fn compare(floor: &Floor, model: &DoseModel, heat: &[f64], starts: &[[f64; 2]]) -> Result<Comparison, PlanError> {
    let start = *starts.first().ok_or(PlanError::NoVariant)?;
    let need = demand(floor, model, heat)?;
    let u = uniform(floor, model, start)?;
    let p = paper(floor, model, heat, start)?;
    let x = proxemap_for(floor, model, &need, start)?;
    let c = floor.grid().resolution_m;
    let (dp, dx) = (dose_by_cell(&p, model, c), dose_by_cell(&x, model, c));
    let g = floor.grid();
    let mut min_ratio = f64::INFINITY;
    let mut needy = 0;
    for (k, n) in need.iter().enumerate() {
        if *n <= 0.0 {
            continue;
        }
        needy += 1;
        let cell = [(k as u32) % g.width, (k as u32) / g.width];
        let paper_dose = dp.get(&cell).copied().unwrap_or(0.0);
        let ours = dx.get(&cell).copied().unwrap_or(0.0);
        if paper_dose > 0.0 {
            min_ratio = min_ratio.min(ours / paper_dose);
        }
    }
    let cleaners: Vec<Cleaner> = starts.iter().map(|&pos_map_m| Cleaner { pos_map_m, model: *model }).collect();
    let s = split(floor, &need, &cleaners)?;
    let span = s.makespans_s().into_iter().fold(0.0, f64::max);
    Ok(Comparison {
        uniform: (&u).into(),
        paper: (&p).into(),
        proxemap: (&x).into(),
        min_dose_ratio: if min_ratio.is_finite() { min_ratio } else { 1.0 },
        needy_cells: needy,
        makespan_one_min: x.cost.time_s / 60.0,
        makespan_split_min: span / 60.0,
        cleaners: starts.len(),
    })
}
