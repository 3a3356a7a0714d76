//! The bench behind `plan-bench`: every planner over one heat, their costs and savings
//! against `uniform`, and the split among N cleaners, with planning wall times.

use std::fmt::Write;
use std::time::Instant;

use crate::dose::DoseModel;
use crate::floor::{Floor, RouteStats};
use crate::heat::demand;
use crate::plans::{paper, paper_valved, proxemap_for, proxemap_variant, uniform, Plan, Variant};
use crate::split::{split, Cleaner};
use crate::PlanError;

/// One planner's line of the table.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BenchRow {
    pub planner: String,
    pub time_min: f64,
    pub liquid_l: f64,
    pub travel_m: f64,
    pub turns: u32,
    pub cells_sprayed: u32,
    pub steps: usize,
    pub routes: RouteStats,
    /// Wall time to make (and cost) the plan.
    pub plan_ms: f64,
}

/// How the work split among several cleaners.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SplitReport {
    pub cleaners: usize,
    pub starts_m: Vec<[f64; 2]>,
    pub makespans_min: Vec<f64>,
    pub liquid_l: Vec<f64>,
    pub cells_sprayed: Vec<u32>,
    /// Longest over shortest makespan.
    pub balance: f64,
    pub rounds: u32,
    pub plan_ms: f64,
}

/// What a planner saves against `uniform`, in percent.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Saving {
    pub planner: String,
    pub time_pct: f64,
    pub liquid_pct: f64,
}

/// Everything `plan-bench` prints.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BenchReport {
    pub site: String,
    pub heat: String,
    pub model: DoseModel,
    pub floor_cells: usize,
    pub unreachable_free_cells: usize,
    pub needy_cells: usize,
    pub rows: Vec<BenchRow>,
    /// Against `uniform`.
    pub savings: Vec<Saving>,
    pub split: SplitReport,
}

/// Runs every planner from `start`, and the split among cleaners at `split_starts`.
/// `variants` adds a row per `proxemap` variant.
///
/// Long by design: one row per planner and per split, in the table's order.
#[allow(clippy::too_many_arguments)]
pub fn bench(
    site: &str,
    heat_label: &str,
    floor: &Floor,
    model: &DoseModel,
    heat: &[f64],
    start: [f64; 2],
    split_starts: &[[f64; 2]],
    variants: bool,
) -> Result<BenchReport, PlanError> {
    let need = demand(floor, model, heat)?;
    let bar = progress_bar::bar(Some(4 + if variants { Variant::all().len() as u64 } else { 0 }), "plan-bench");
    let timed = |f: &dyn Fn() -> Result<Plan, PlanError>| -> Result<(Plan, f64), PlanError> {
        let t = Instant::now();
        let p = f()?;
        bar.inc(1);
        Ok((p, t.elapsed().as_secs_f64() * 1e3))
    };
    let mut plans = vec![
        timed(&|| uniform(floor, model, start))?,
        timed(&|| paper(floor, model, heat, start))?,
        timed(&|| paper_valved(floor, model, heat, start))?,
        timed(&|| proxemap_for(floor, model, &need, start))?,
    ];
    if let Some((p, _)) = plans.last_mut() {
        p.label = format!("proxemap ({})", p.label.trim_start_matches("proxemap/"));
    }
    if variants {
        for v in Variant::all() {
            plans.push(timed(&|| proxemap_variant(floor, model, &need, start, v))?);
        }
    }
    bar.finish_and_clear();
    let rows: Vec<BenchRow> = plans
        .iter()
        .map(|(p, ms)| BenchRow {
            planner: p.label.clone(),
            time_min: p.cost.time_s / 60.0,
            liquid_l: p.cost.liquid_l,
            travel_m: p.cost.travel_m,
            turns: p.cost.turns,
            cells_sprayed: p.cost.cells_sprayed,
            steps: p.steps.len(),
            routes: p.routes,
            plan_ms: *ms,
        })
        .collect();
    let base = &plans[0].0.cost;
    let pct = |new: f64, old: f64| if old > 0.0 { 100.0 * (1.0 - new / old) } else { 0.0 };
    let savings = plans[1..4]
        .iter()
        .map(|(p, _)| Saving {
            planner: p.label.clone(),
            time_pct: pct(p.cost.time_s, base.time_s),
            liquid_pct: pct(p.cost.liquid_l, base.liquid_l),
        })
        .collect();
    let cleaners: Vec<Cleaner> = split_starts.iter().map(|&pos_map_m| Cleaner { pos_map_m, model: *model }).collect();
    let t = Instant::now();
    let s = split(floor, &need, &cleaners)?;
    let split_ms = t.elapsed().as_secs_f64() * 1e3;
    Ok(BenchReport {
        site: site.to_string(),
        heat: heat_label.to_string(),
        model: *model,
        floor_cells: floor.mask().iter().filter(|f| **f).count(),
        unreachable_free_cells: floor.unreachable_free_cells(),
        needy_cells: need.iter().filter(|n| **n > 0.0).count(),
        rows,
        savings,
        split: SplitReport {
            cleaners: cleaners.len(),
            starts_m: split_starts.to_vec(),
            makespans_min: s.makespans_s().iter().map(|t| t / 60.0).collect(),
            liquid_l: s.plans.iter().map(|p| p.cost.liquid_l).collect(),
            cells_sprayed: s.plans.iter().map(|p| p.cost.cells_sprayed).collect(),
            balance: s.balance(),
            rounds: s.rounds,
            plan_ms: split_ms,
        },
    })
}

/// `n` start positions: the `configured` ones first, then points spread west to east
/// across the middle of the floor.
pub fn extra_starts(floor: &Floor, configured: &[[f64; 2]], n: usize) -> Vec<[f64; 2]> {
    let mut out: Vec<[f64; 2]> = configured.iter().copied().take(n).collect();
    let extra = n - out.len();
    let g = floor.grid();
    let (w, h) = (f64::from(g.width) * g.resolution_m, f64::from(g.height) * g.resolution_m);
    for e in 0..extra {
        let x = g.origin_m[0] + w * (e as f64 + 0.5) / extra as f64;
        let y = g.origin_m[1] + h / 2.0;
        let p = floor.snap([x, y]).map(|(i, j)| floor.centre(i, j)).unwrap_or([x, y]);
        out.push(p);
    }
    out
}

impl BenchReport {
    /// The report as a text table.
    pub fn table(&self) -> String {
        let m = &self.model;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "site {}, heat {}: {} floor cells ({} free but unreachable), {} need spraying",
            self.site, self.heat, self.floor_cells, self.unreachable_free_cells, self.needy_cells
        );
        let _ = writeln!(
            s,
            "dose model: {} s per cell at the hottest, {} L/s, cut below {}; base {} m/s, {} m/s^2, {} s per 90 deg",
            m.uniform_cell_s, m.spray_l_per_s, m.min_heat_fraction, m.max_speed_mps, m.accel_mps2, m.turn_s_per_90
        );
        let _ = writeln!(
            s,
            "{:<34} {:>8} {:>8} {:>9} {:>6} {:>8} {:>7} {:>15} {:>8}",
            "planner", "time min", "liquid L", "travel m", "turns", "sprayed", "steps", "direct/around", "ms"
        );
        for r in &self.rows {
            let routes = format!("{}/{}", r.routes.direct, r.routes.around);
            let _ = writeln!(
                s,
                "{:<34} {:>8.2} {:>8.3} {:>9.1} {:>6} {:>8} {:>7} {:>15} {:>8.1}",
                r.planner, r.time_min, r.liquid_l, r.travel_m, r.turns, r.cells_sprayed, r.steps, routes, r.plan_ms
            );
        }
        for v in &self.savings {
            let _ = writeln!(
                s,
                "saved vs uniform by {:<34} time {:5.1}%   liquid {:5.1}%",
                v.planner, v.time_pct, v.liquid_pct
            );
        }
        let sp = &self.split;
        let spans: Vec<String> = sp.makespans_min.iter().map(|t| format!("{t:.2}")).collect();
        let cells: Vec<String> = sp.cells_sprayed.iter().map(|c| c.to_string()).collect();
        let _ = writeln!(
            s,
            "split among {} cleaners: makespans {} min (max/min {:.3}), cells {}, {} rounds, {:.0} ms",
            sp.cleaners,
            spans.join(" / "),
            sp.balance,
            cells.join(" + "),
            sp.rounds,
            sp.plan_ms
        );
        s
    }
}
