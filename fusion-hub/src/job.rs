//! A split to plan, copied out of the planner so the seconds of planning run off the
//! hub's lock: the `proxemap` split cut to `max_plan_s`, or the paper's whole-floor
//! baselines for one cleaner; for the site's nozzle bar or the paper's one-cell nozzle.

use std::sync::Arc;

use planner::{
    split, swath_plan, swath_split_within, swath_wire, Cleaner, DoseModel, Floor, Plan, SwathPlanner, WirePlan,
};
use site::{PlannerKind, ToolConfig};

/// One cleaner's plan as a job made it.
#[derive(Debug, Clone)]
pub enum Made {
    /// For the one-cell nozzle: its steps, sprayed ones the cells it cleans.
    Cell(Plan),
    /// For a nozzle bar: the base's path, and the cells it cleans with their need.
    Bar(WirePlan),
}

/// A split to plan: the need and the cleaners, copied out of the planner so the
/// seconds of planning need not hold the hub's lock.
pub struct Job {
    pub(crate) who: Vec<String>,
    pub(crate) need: Vec<f64>,
    pub(crate) cleaners: Vec<Cleaner>,
    pub(crate) kind: PlannerKind,
    /// The nozzle bar plans are made for; `None`: the one-cell nozzle (`paper-table1`).
    /// With a bar, `need` is litres per square metre (`planner::swath_need`), else spray
    /// seconds (`planner::demand`).
    pub(crate) tool: Option<ToolConfig>,
    pub(crate) max_plan_s: f64,
    pub(crate) floor: Arc<Floor>,
    /// `Planner::splits` when it was made.
    pub(crate) splits: u64,
}

impl Job {
    /// One plan per cleaner of the job (in order; missing ones have nothing). `proxemap`
    /// plans are cut to `max_plan_s` so cleaners follow fresh soiling; the paper's
    /// baselines are one whole pass, as the paper's robot makes (a cut zig-zag planned
    /// again from where it stopped would start the nearest region over).
    pub fn run(&self) -> Vec<Made> {
        if let Some(tool) = &self.tool {
            return self.run_bar(tool);
        }
        let made = match self.kind {
            PlannerKind::Proxemap => match split(&self.floor, &self.need, &self.cleaners) {
                Ok(s) => s.plans.into_iter().zip(&self.cleaners).map(|(p, c)| self.cut(&c.model, p)).collect(),
                Err(error) => {
                    tracing::warn!(%error, "No split");
                    Vec::new()
                }
            },
            // The paper's baselines clean the whole floor with one robot: the first
            // cleaner gets it, the others wait for the next pull.
            PlannerKind::Paper | PlannerKind::Uniform => {
                let Some(c) = self.cleaners.first() else { return Vec::new() };
                if !self.need.iter().any(|n| *n > 0.0) {
                    return Vec::new();
                }
                let made = if self.kind == PlannerKind::Paper {
                    // The dose rule is linear in heat, so the need is a heat of its own.
                    planner::paper(&self.floor, &c.model, &self.need, c.pos_map_m)
                } else {
                    planner::uniform(&self.floor, &c.model, c.pos_map_m)
                };
                match made {
                    Ok(p) => vec![p],
                    Err(error) => {
                        tracing::warn!(%error, "No plan");
                        Vec::new()
                    }
                }
            }
        };
        made.into_iter().map(Made::Cell).collect()
    }

    /// [`Job::run`] for a nozzle bar: `proxemap` split among the cleaners and each share
    /// cut to `max_plan_s`; the baselines whole, for the first cleaner.
    fn run_bar(&self, tool: &ToolConfig) -> Vec<Made> {
        if !self.need.iter().any(|n| *n > 0.0) || self.cleaners.is_empty() {
            return Vec::new();
        }
        let starts: Vec<[f64; 2]> = self.cleaners.iter().map(|c| c.pos_map_m).collect();
        let made = match self.kind {
            PlannerKind::Proxemap => swath_split_within(&self.floor, tool, &self.need, &starts, self.max_plan_s),
            PlannerKind::Paper => {
                swath_plan(&self.floor, tool, &self.need, SwathPlanner::Paper, starts[0]).map(|p| vec![p])
            }
            PlannerKind::Uniform => {
                swath_plan(&self.floor, tool, &self.need, SwathPlanner::Uniform, starts[0]).map(|p| vec![p])
            }
        };
        match made {
            Ok(plans) => plans.iter().map(|p| Made::Bar(swath_wire(&self.floor, tool, &self.need, p))).collect(),
            Err(error) => {
                tracing::warn!(%error, "No plan for the nozzle bar");
                Vec::new()
            }
        }
    }

    /// The longest prefix of `p` that fits in `max_plan_s`.
    fn cut(&self, model: &DoseModel, mut p: Plan) -> Plan {
        if p.cost.time_s <= self.max_plan_s || p.steps.is_empty() {
            return p;
        }
        let res = self.floor.grid().resolution_m;
        let fits = |n: usize| planner::simulate(model, res, p.start_m, &p.steps[..n]).cost.time_s <= self.max_plan_s;
        let (mut lo, mut hi) = (1usize, p.steps.len());
        while lo < hi {
            let mid = (lo + hi).div_ceil(2);
            if fits(mid) {
                lo = mid;
            } else {
                hi = mid - 1;
            }
        }
        p.steps.truncate(lo);
        p.cost = planner::simulate(model, res, p.start_m, &p.steps).cost;
        p
    }
}
