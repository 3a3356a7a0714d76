//! The three nozzle-bar planners side by side on one heat, each against the lower bound,
//! and `proxemap` shared among 2-4 cleaners: what `table1` prints for the sprayer.

use site::ToolConfig;

use crate::floor::Floor;
use crate::swath::{
    lower_bound_s, min_dose_ratio, swath_need, swath_plan, swath_split, uncovered, SwathPlan, SwathPlanner,
};
use crate::PlanError;

/// One planner's cost on the sprayer.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct SwathCosted {
    pub time_min: f64,
    pub liquid_l: f64,
    /// Time over the lower bound.
    pub bound_ratio: f64,
    /// Over the needy cells it reaches: the smallest dose over the need (>= 1 keeps the
    /// paper's rule).
    pub min_dose_ratio: f64,
}

/// `proxemap` shared among `cleaners`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct SwathShare {
    pub cleaners: usize,
    /// The longest cleaner's time.
    pub makespan_min: f64,
    /// The longest drive from a cleaner's start to its first pass.
    pub transit_to_work_min: f64,
    /// The makespan less the longest transit to the work, over one cleaner's time /
    /// cleaners (the goal is at most 1.15).
    pub over_ideal: f64,
}

/// The sprayer's planners compared on one heat.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SwathComparison {
    pub uniform: SwathCosted,
    pub paper: SwathCosted,
    pub proxemap: SwathCosted,
    pub bound_min: f64,
    pub needy_cells: usize,
    /// Needy cells no pass reaches (under the bar only where the body fits): missed by
    /// all three planners alike.
    pub uncovered_cells: usize,
    pub shares: Vec<SwathShare>,
}

fn costed(plan: &SwathPlan, need: &[f64], bound_s: f64) -> SwathCosted {
    SwathCosted {
        time_min: plan.cost.time_s / 60.0,
        liquid_l: plan.cost.liquid_l,
        bound_ratio: plan.cost.time_s / bound_s.max(1e-9),
        min_dose_ratio: min_dose_ratio(plan, need),
    }
}

/// Compares the planners over `heat` with `tool`; `starts[0]` starts the single-cleaner
/// plans, and `proxemap` is shared among the first k starts for every k in `share_counts`
/// (each at most `starts.len()`).
pub fn swath_compare(
    floor: &Floor,
    tool: &ToolConfig,
    min_heat_fraction: f64,
    heat: &[f64],
    starts: &[[f64; 2]],
    share_counts: &[usize],
) -> Result<SwathComparison, PlanError> {
    let start = *starts.first().ok_or(PlanError::NoVariant)?;
    let need = swath_need(floor, tool, min_heat_fraction, heat)?;
    let bound = lower_bound_s(floor, tool, &need, start);
    let u = swath_plan(floor, tool, &need, SwathPlanner::Uniform, start)?;
    let p = swath_plan(floor, tool, &need, SwathPlanner::Paper, start)?;
    let x = swath_plan(floor, tool, &need, SwathPlanner::Proxemap, start)?;
    let one = x.cost.time_s;
    let mut shares = Vec::new();
    for &k in share_counts {
        let k = k.min(starts.len());
        let plans = swath_split(floor, tool, &need, &starts[..k])?;
        let span = plans.iter().map(|q| q.cost.time_s).fold(0.0, f64::max);
        let to_work = plans.iter().map(|q| q.cost.to_work_s).fold(0.0, f64::max);
        shares.push(SwathShare {
            cleaners: k,
            makespan_min: span / 60.0,
            transit_to_work_min: to_work / 60.0,
            over_ideal: (span - to_work) / (one / k as f64),
        });
    }
    Ok(SwathComparison {
        uniform: costed(&u, &need, bound),
        paper: costed(&p, &need, bound),
        proxemap: costed(&x, &need, bound),
        bound_min: bound / 60.0,
        needy_cells: need.iter().filter(|n| **n > 0.0).count(),
        uncovered_cells: uncovered(&p, &need),
        shares,
    })
}
