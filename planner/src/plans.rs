//! The three planners over the same heat: `uniform` (the paper's baseline zig-zag),
//! `paper` (the same zig-zag with the paper's dwell rule and adaptive velocity) and
//! `proxemap` (needy cells only, in lanes ordered to save turns and dead travel).

use crate::dose::DoseModel;
use crate::floor::{Floor, RouteKind, RouteStats};
use crate::heat::demand;
use crate::improve::{best_path, improve, routed, Joins};
use crate::lanes::{areas, cover, ends, lanes, regions, Axis, Bounds, CoverCost, Lane, Visit};
use crate::order::{order_greedy, order_regions};
use crate::route::Scratch;
use crate::sim::{simulate, PlanCost, Step};
use crate::PlanError;

/// A plan and what it costs under the dose model it was made for.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Plan {
    /// Which planner and variant made it.
    pub label: String,
    pub start_m: [f64; 2],
    pub steps: Vec<Step>,
    /// As measured by [`crate::simulate`].
    pub cost: PlanCost,
    /// How its transits were routed.
    pub routes: RouteStats,
}

impl Plan {
    /// The steps as the wire carries them. Steps not sprayed have `dwell_s` 0; a
    /// cleaner must not report those cells as cleaned.
    pub fn to_proto_steps(&self) -> Vec<proto::PlanStep> {
        self.steps
            .iter()
            .map(|s| proto::PlanStep {
                cell: s.cell,
                pos_map_m: [s.pos_map_m[0] as f32, s.pos_map_m[1] as f32],
                dwell_s: if s.spray { s.dwell_s as f32 } else { 0.0 },
                speed_mps: s.speed_mps as f32,
            })
            .collect()
    }
}

/// How `proxemap` groups and orders its lanes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Order {
    /// Boustrophedon regions, each zig-zagged, chained nearest-first.
    Regions,
    /// Lanes chained one by one, nearest-first, each in the cheaper direction.
    Greedy,
}

/// Which way `proxemap`'s lanes run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Lanes {
    /// West-east everywhere.
    X,
    /// South-north everywhere.
    Y,
    /// Per connected needy area, whichever way gives it fewer lanes (so fewer turns).
    PerArea,
    /// Lanes of both axes, cell by cell: the fewest lanes that cover every needy cell
    /// (a minimum vertex cover of runs against cells), so each part of the floor is swept
    /// the way its obstacles and heat leave the longest lanes.
    Cover,
    /// Lanes of both axes, the cheapest cover instead of the smallest: a lane costs its
    /// ends (a U-turn's time) and its bridged cells, a cell crossed twice its crossing.
    CheapCover,
}

/// One way of making a `proxemap` plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Variant {
    pub lanes: Lanes,
    pub order: Order,
    /// Needy runs of a line this close (in free cells) are driven as one lane, passing
    /// the gap with the valve closed instead of ending the lane.
    pub max_gap_cells: u32,
}

impl Variant {
    pub fn label(&self) -> String {
        let order = match self.order {
            Order::Regions => "regions",
            Order::Greedy => "greedy",
        };
        format!("{order}-{:?}-gap{}", self.lanes, self.max_gap_cells).to_lowercase()
    }

    /// Every combination the bench can list.
    pub fn all() -> Vec<Variant> {
        let mut out = Vec::new();
        for order in [Order::Regions, Order::Greedy] {
            for lanes in [Lanes::X, Lanes::Y, Lanes::PerArea, Lanes::Cover, Lanes::CheapCover] {
                for max_gap_cells in [0, 4, 8, 15, 30] {
                    out.push(Variant { lanes, order, max_gap_cells });
                }
            }
        }
        out
    }
}

/// The variants `proxemap` tries; it keeps the fastest. Chosen by measurement on the
/// demo site (`plan-bench --variants`, synthetic and recorded heat, both bases):
/// bridging gaps of 8-30 cells beats not bridging by 5-15%, the best lane direction
/// depends on the heat, and greedy chaining comes within 1% of regions (either side)
/// at two to four times the planning time.
///
/// `Cover` (lanes of both axes, the fewest that cover the needy cells) has 15-25% fewer
/// lanes than either axis alone on the demo site, but lanes of two axes leave more dead
/// travel between them; chained greedily it beats the best single-axis plan by 0-3%
/// (Table 1 heat, seed 1: 0.846 vs 0.816 on map 1, 0.860 vs 0.879 on map 2, 0.834 vs
/// 0.843 on map 3, as fractions of `paper`'s time), so it is tried alongside. Greedy
/// chaining of X and Y lanes wins on some heats of the 200 m^2 map (0.856 vs 0.864 and
/// 0.828 vs 0.834 on seeds 2 and 3), so those two are tried too.
///
/// The smallest cover crosses many needy cells twice where its X and Y lanes cross (1605
/// of 10 527 on map 2, seed 2: 160 s); `CheapCover` weighs a lane (a U-turn's 2.6 s)
/// against those crossings, with 9% more lanes and a fifth of the crossings, and wins on
/// some heats (map 2 seed 2: 0.863 vs 0.903 for `Cover`; map 3 seed 3: 0.817 vs 0.819
/// for the best before). It took the places of regions X and per-area lanes at gap 8,
/// which won on none of the nine Table 1 heats tried (seeds 1-3, maps 1-3).
///
/// Every variant's chaining is then improved by local search (`improve.rs`: 2-opt and
/// Or-opt on the estimated join times, joins shaped as the cheaper of the route and an
/// L), and the better of the chained and the improved plan by the simulator is kept.
pub const VARIANTS: [Variant; 10] = {
    const fn v(lanes: Lanes, max_gap_cells: u32) -> Variant {
        Variant { lanes, order: Order::Regions, max_gap_cells }
    }
    const fn g(lanes: Lanes, max_gap_cells: u32) -> Variant {
        Variant { lanes, order: Order::Greedy, max_gap_cells }
    }
    [
        v(Lanes::Y, 8),
        v(Lanes::X, 15),
        v(Lanes::Y, 15),
        v(Lanes::PerArea, 15),
        g(Lanes::X, 15),
        g(Lanes::Y, 15),
        g(Lanes::Cover, 15),
        g(Lanes::Cover, 30),
        v(Lanes::CheapCover, 15),
        g(Lanes::CheapCover, 15),
    ]
};

/// The baseline: a zig-zag over every floor cell, each sprayed for `uniform_cell_s`
/// (or longer where the top speed cannot cross it that fast).
pub fn uniform(floor: &Floor, model: &DoseModel, start: [f64; 2]) -> Result<Plan, PlanError> {
    model.check()?;
    let c = floor.grid().resolution_m;
    let speed = model.crossing_speed_mps(model.uniform_cell_s, c);
    zigzag(floor, model, start, "uniform", |_, _| Step { dwell_s: c / speed, speed_mps: speed, spray: true, ..blank() })
}

/// The robot paper's selective cleaning: the same zig-zag, each cell crossed at the
/// speed that sprays it for its needed time (capped at the top speed), so a cell's
/// dwell is the longer of its need and a crossing at top speed. Its sprayer has no
/// valve per cell and sprays the whole way, cells needing nothing included: Table 1's
/// litres per minute are the same for regular and selective cleaning within 5% on all
/// three maps (map 3: 0.038 and 0.040), so its liquid follows its time.
pub fn paper(floor: &Floor, model: &DoseModel, heat: &[f64], start: [f64; 2]) -> Result<Plan, PlanError> {
    paper_with(floor, model, heat, start, true)
}

/// `paper` with a valve: closed over cells needing nothing. Not the paper's robot; it
/// shows how much of `proxemap`'s saving the valve alone would give.
pub fn paper_valved(floor: &Floor, model: &DoseModel, heat: &[f64], start: [f64; 2]) -> Result<Plan, PlanError> {
    paper_with(floor, model, heat, start, false)
}

fn paper_with(
    floor: &Floor,
    model: &DoseModel,
    heat: &[f64],
    start: [f64; 2],
    spray_cold: bool,
) -> Result<Plan, PlanError> {
    model.check()?;
    let need = demand(floor, model, heat)?;
    let g = *floor.grid();
    let c = g.resolution_m;
    let label = if spray_cold { "paper" } else { "paper-valved" };
    zigzag(floor, model, start, label, |i, j| {
        let need = need[g.index(i, j)];
        let speed = model.crossing_speed_mps(need, c);
        let spray = spray_cold || need > 0.0;
        Step { dwell_s: if spray { c / speed } else { 0.0 }, speed_mps: speed, spray, ..blank() }
    })
}

/// Proxemap's plan: only the cells whose heat needs spraying, each getting at least
/// what `paper` gives it, in lanes ordered to save turns and dead travel, moving between
/// lanes along routes around obstacles with the valve closed. The fastest of
/// [`VARIANTS`].
pub fn proxemap(floor: &Floor, model: &DoseModel, heat: &[f64], start: [f64; 2]) -> Result<Plan, PlanError> {
    model.check()?;
    let need = demand(floor, model, heat)?;
    proxemap_for(floor, model, &need, start)
}

/// `proxemap` over a demand map (spray seconds per cell, as [`crate::demand`] makes;
/// 0 = nothing), e.g. the cells still outstanding.
pub fn proxemap_for(floor: &Floor, model: &DoseModel, need: &[f64], start: [f64; 2]) -> Result<Plan, PlanError> {
    let mut best: Option<Plan> = None;
    for v in VARIANTS {
        let p = proxemap_variant(floor, model, need, start, v)?;
        if best.as_ref().is_none_or(|b| p.cost.time_s < b.cost.time_s) {
            best = Some(p);
        }
    }
    best.ok_or(PlanError::NoVariant)
}

/// `proxemap` made one particular way.
pub fn proxemap_variant(
    floor: &Floor,
    model: &DoseModel,
    need: &[f64],
    start: [f64; 2],
    variant: Variant,
) -> Result<Plan, PlanError> {
    model.check()?;
    let g = *floor.grid();
    if need.len() != g.len() {
        return Err(PlanError::HeatSize { got: need.len(), want: g.len() });
    }
    let c = g.resolution_m;
    let (ls, regs) = variant_lanes(floor, model, need, variant);
    let start = snapped(floor, start)?;
    let order = match variant.order {
        Order::Regions => order_regions(floor, &ls, &regs, model, start),
        Order::Greedy => order_greedy(floor, &ls, model, start),
    };
    let label = format!("proxemap/{}", variant.label());
    let step = |i: u32, j: u32| {
        let need = need[g.index(i, j)];
        let speed = model.crossing_speed_mps(need, c);
        Step { dwell_s: if need > 0.0 { c / speed } else { 0.0 }, speed_mps: speed, spray: need > 0.0, ..blank() }
    };
    let chained = build(floor, model, start, &label, &ls, &order, true, step)?;
    let mut joins = Joins::new(floor, model, &ls, start);
    let better = improve(&mut joins, &order);
    let improved = build(floor, model, start, &label, &ls, &better, true, step)?;
    Ok(if improved.cost.time_s < chained.cost.time_s { improved } else { chained })
}

/// The lanes of `variant` over the cells `need` holds, and their boustrophedon regions.
pub(crate) fn variant_lanes(
    floor: &Floor,
    model: &DoseModel,
    need: &[f64],
    variant: Variant,
) -> (Vec<Lane>, Vec<Vec<usize>>) {
    let g = *floor.grid();
    let needy = |i: u32, j: u32| floor.is_floor(i, j) && need[g.index(i, j)] > 0.0;
    let bridge = |i: u32, j: u32| floor.is_floor(i, j);
    let gap = variant.max_gap_cells;
    let mut ls: Vec<Lane> = Vec::new();
    let mut regs: Vec<Vec<usize>> = Vec::new();
    let mut add = |more: Vec<Lane>| {
        let base = ls.len();
        for r in regions(&more) {
            regs.push(r.into_iter().map(|k| k + base).collect());
        }
        ls.extend(more);
    };
    match variant.lanes {
        Lanes::X => add(lanes(Bounds::all(&g), Axis::X, needy, bridge, gap)),
        Lanes::Y => add(lanes(Bounds::all(&g), Axis::Y, needy, bridge, gap)),
        Lanes::PerArea => {
            let (label, boxes) = areas(&g, needy);
            for (id, b) in boxes.into_iter().enumerate() {
                let mine = |i: u32, j: u32| label[g.index(i, j)] == id;
                let x = lanes(b, Axis::X, mine, bridge, gap);
                let y = lanes(b, Axis::Y, mine, bridge, gap);
                add(if y.len() < x.len() { y } else { x });
            }
        }
        Lanes::Cover | Lanes::CheapCover => {
            let top = model.top_speed();
            let c = g.resolution_m;
            // A lane's ends cost about a U-turn onto the next line: two stops, half a turn
            // and a cell's move from rest to rest.
            let weights = (variant.lanes == Lanes::CheapCover).then(|| CoverCost {
                lane_s: top / model.accel() + model.turn_time_s(std::f64::consts::PI) + model.move_time_s(c, top),
                cell_s: c / top,
            });
            let (x, y) = cover(Bounds::all(&g), &g, needy, bridge, gap, weights);
            add(x);
            add(y);
        }
    }
    (ls, regs)
}

/// The baseline zig-zag: lanes of every floor cell along rows, in boustrophedon regions.
fn zigzag(
    floor: &Floor,
    model: &DoseModel,
    start: [f64; 2],
    label: &str,
    step: impl Fn(u32, u32) -> Step,
) -> Result<Plan, PlanError> {
    let g = *floor.grid();
    let ls = lanes(Bounds::all(&g), Axis::X, |i, j| floor.is_floor(i, j), |_, _| false, 0);
    let start = snapped(floor, start)?;
    let regs = regions(&ls);
    let order = order_regions(floor, &ls, &regs, model, start);
    build(floor, model, start, label, &ls, &order, false, step)
}

/// Where a plan starts: `start` itself on a floor cell, else the nearest floor cell's
/// centre (`Floor::route_start`: no route leaves a point over furniture), else refused
/// when too far from the floor.
fn snapped(floor: &Floor, start: [f64; 2]) -> Result<[f64; 2], PlanError> {
    floor.route_start(start).ok_or(PlanError::StartOffFloor { x: start[0], y: start[1] })
}

fn blank() -> Step {
    Step { cell: [0, 0], pos_map_m: [0.0, 0.0], dwell_s: 0.0, speed_mps: 0.0, spray: false }
}

/// Lays the visits out as steps, with transits between lanes that are not adjacent, and
/// costs the result. Transits are the shortest routes, or with `shaped` the paths the
/// local search costed (the cheaper of the route and the L paths, `improve::best_path`);
/// the paper's zig-zags keep the shortest routes.
#[allow(clippy::too_many_arguments)]
fn build(
    floor: &Floor,
    model: &DoseModel,
    start: [f64; 2],
    label: &str,
    lanes: &[Lane],
    order: &[Visit],
    shaped: bool,
    step: impl Fn(u32, u32) -> Step,
) -> Result<Plan, PlanError> {
    let top = model.top_speed();
    let mut steps: Vec<Step> = Vec::new();
    let mut routes = RouteStats::default();
    let mut scratch = Scratch::new(floor.grid().len());
    let mut sprayed = vec![false; floor.grid().len()];
    let mut pos = start;
    let mut at: Option<(u32, u32)> = None;
    let mut heading: Option<[f64; 2]> = None;
    // A start beside the floor (a robot pressed against furniture) first steps onto it.
    let on_floor = floor.cell_of(start).is_some_and(|(i, j)| floor.is_floor(i, j));
    if let Some((i, j)) = floor.snap(start).filter(|_| !on_floor) {
        pos = floor.centre(i, j);
        steps.push(Step { cell: [i, j], pos_map_m: pos, speed_mps: top, ..blank() });
        at = Some((i, j));
    }
    for v in order {
        let lane = &lanes[v.lane];
        let (entry, _) = ends(lane, v.forward);
        let adjacent = at.is_some_and(|(i, j)| i.abs_diff(entry.0) + j.abs_diff(entry.1) <= 1);
        if !adjacent {
            // The path the local search costed (`improve::best_path`): between lanes the
            // route searched from the lower cell, from the start the route from there.
            let target = floor.centre(entry.0, entry.1);
            let unreachable = PlanError::Unreachable { cell: [entry.0, entry.1] };
            let path = match (at, heading) {
                (Some(c), Some(_)) if shaped => {
                    let g = floor.grid();
                    routed(floor, &mut scratch, g.index(c.0, c.1), g.index(entry.0, entry.1)).ok_or(unreachable)?
                }
                _ => {
                    let (path, _) = floor.route_with(&mut scratch, pos, target, f64::INFINITY).ok_or(unreachable)?;
                    std::iter::once(pos).chain(path).collect()
                }
            };
            let path = if shaped { best_path(floor, model, path, heading, lane.axis.unit(v.forward)).0 } else { path };
            routes.add(if path.len() <= 2 { RouteKind::Direct } else { RouteKind::Around });
            for &wp in &path[1..path.len().saturating_sub(1)] {
                let (i, j) = floor.cell_of(wp).unwrap_or(entry);
                steps.push(Step { cell: [i, j], pos_map_m: wp, speed_mps: top, ..blank() });
            }
        }
        heading = Some(lane.axis.unit(v.forward));
        for (i, j) in lane.cells(v.forward) {
            let centre = floor.centre(i, j);
            // Lanes of two axes may cross: a cell sprayed once is passed the next time.
            let k = floor.grid().index(i, j);
            let s = if sprayed[k] { Step { speed_mps: top, ..blank() } } else { step(i, j) };
            sprayed[k] |= s.spray;
            steps.push(Step { cell: [i, j], pos_map_m: centre, ..s });
            pos = centre;
            at = Some((i, j));
        }
    }
    let cost = simulate(model, floor.grid().resolution_m, start, &steps).cost;
    Ok(Plan { label: label.to_string(), start_m: start, steps, cost, routes })
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use crate::heat::synthetic_heat;

    #[test]
    fn the_local_search_keeps_every_needy_cell_sprayed_once_and_never_slows_a_plan() {
        let site = site::Site::load(Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt"))
            .expect("demo site loads");
        let floor = Floor::of_site(&site);
        let model = DoseModel::for_cleaner(&site.config.cleaning, &site.config.cleaners[0]);
        let heat = synthetic_heat(&site.grid, &site.config.sim, 7);
        let need = demand(&floor, &model, &heat).expect("demand");
        let g = *floor.grid();
        let c = g.resolution_m;
        let start = [1.0, 1.0];
        let step = |i: u32, j: u32| {
            let n = need[g.index(i, j)];
            let speed = model.crossing_speed_mps(n, c);
            Step { dwell_s: if n > 0.0 { c / speed } else { 0.0 }, speed_mps: speed, spray: n > 0.0, ..blank() }
        };
        for v in [VARIANTS[0], VARIANTS[8]] {
            let (ls, regs) = variant_lanes(&floor, &model, &need, v);
            let order = match v.order {
                Order::Regions => order_regions(&floor, &ls, &regs, &model, start),
                Order::Greedy => order_greedy(&floor, &ls, &model, start),
            };
            let mut joins = Joins::new(&floor, &model, &ls, start);
            let better = improve(&mut joins, &order);
            let (before, after) = (joins.tour_s(&order), joins.tour_s(&better));
            assert!(after <= before + 1e-9, "{}: joins {after} s > {before} s", v.label());
            let chained = build(&floor, &model, start, "chained", &ls, &order, true, step).expect("chained");
            let plan = proxemap_variant(&floor, &model, &need, start, v).expect("plan");
            assert!(plan.cost.time_s <= chained.cost.time_s, "{}: slower than its chaining", v.label());
            let mut sprayed: Vec<[u32; 2]> = plan.steps.iter().filter(|s| s.spray).map(|s| s.cell).collect();
            sprayed.sort_unstable();
            let mut needy: Vec<[u32; 2]> = (0..g.len())
                .filter(|&k| floor.mask()[k] && need[k] > 0.0)
                .map(|k| [(k as u32) % g.width, (k as u32) / g.width])
                .collect();
            needy.sort_unstable();
            assert_eq!(sprayed, needy, "{}: every needy cell sprayed once, nothing else", v.label());
        }
    }
}
