//! A split to plan, copied out of the planner so the seconds of planning run off the
//! hub's lock: the `proxemap` split cut to `max_plan_s`, or the paper's whole-floor
//! baselines for one cleaner.

use std::sync::Arc;

use planner::{split, Cleaner, DoseModel, Floor, Plan};
use site::PlannerKind;

/// A split to plan: the need and the cleaners, copied out of the planner so the
/// seconds of planning need not hold the hub's lock.
pub struct Job {
    pub(crate) who: Vec<String>,
    pub(crate) need: Vec<f64>,
    pub(crate) cleaners: Vec<Cleaner>,
    pub(crate) kind: PlannerKind,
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
    pub fn run(&self) -> Vec<Plan> {
        match self.kind {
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
