//! Plans for a nozzle bar (`site::ToolConfig`, issue 16): a swath cut into sections, each
//! switched and metered on its own, on a base that sprays up to one speed and drives up to
//! another. The one-cell planners (`plans`) stay for the robot paper's own tool.
//!
//! Geometry. Lanes run along one axis, a swath wide, the first against the floor's edge.
//! At each cell along a lane the robot's centre is a *station*; the cells across the
//! swath there are shared among the sections (row r of m goes to section r·n/m). A station
//! is drivable when the robot's centre is on the floor, as for the one-cell planners and
//! the transit routes (the site's floor is where the centre may go); the bar sprays the
//! floor cells under it. A *pass* is a run of drivable stations. The three planners use
//! the same passes, so a cell no pass reaches is missed by all three alike and counted
//! as `uncovered`.
//!
//! Dose. A cell's dose is the liquid that lands on it, litres per square metre: its
//! section's flow times the time the section is over it, over the section's width times
//! the cell's length, i.e. flow / (speed x section width), the sprayer makers' application
//! rate. The need is the robot paper's rule on this tool: the hottest cell needs the
//! uniform dose (`dose_ml_per_m2`), the others in proportion to heat, cells under
//! `min_heat_fraction` of the hottest nothing.
//!
//! - `uniform`: every pass at the speed that gives the uniform dose at full flow (capped
//!   at the spraying top speed, the flow then lowered to match), every section open.
//! - `paper`: every pass with the uniform flow, the speed per station set so the neediest
//!   cell under the swath gets its need (slower where hotter), as the paper's adaptive
//!   velocity does with its one nozzle.
//! - `proxemap`: only the needy stretches of the passes (split at gaps over `GAP_SPLIT_M`),
//!   each station as fast as the neediest section allows at full flow, each section's
//!   flow metered to the need under it at the speed the base really makes there (shut
//!   where nothing is needed), gaps driven with every section shut, stretches ordered as a
//!   tour (nearest neighbour, then 2-opt with reversals).
//!
//! Every planner takes the cheapest of its lane layouts: both axes, each with the lanes
//! moved back by every other cell of the swath (lanes that miss the furniture break into
//! fewer passes). Cells the main lanes leave (the floor for `uniform` and `paper`, needy
//! cells for `proxemap`) are given by a second family half a swath over, and what both
//! leave by lanes along the other axis.
//!
//! Motion. Each pass starts and ends at rest; between stations the speed follows the
//! caps within the acceleration (a forward and a backward sweep), each cell crossed at
//! constant acceleration. Transits are routed on the floor (`Floor::route`) at the
//! driving speed, rest to rest on every leg, turning in place at every change of heading.
//!
//! Lower bound (`lower_bound_s`): no plan for this tool and need, from its start, with
//! straight passes along either axis, beats it. It adds three things that are apart in
//! time:
//! - spraying: the swath is over a needy cell at least as long as the larger of crossing
//!   it at the spraying top speed and putting its need down at full flow, and one station
//!   covers at most as many needy cells as the most any station over that cell covers;
//! - driving between needy areas: the areas (needy cells closer than two bar reaches and a
//!   cell) must all be reached, from the start, so the base drives at least their minimum
//!   spanning tree, each edge less the reach, at the driving top speed;
//! - turning: each change of lane turns the base by at least 180 degrees in place, with
//!   at least as many lanes as the fewest swath-wide strips that hold every needy cell
//!   (greedy interval cover, optimal in one dimension).
//!
//! It still charges nothing for speeding up and slowing down, for detours round the
//! furniture, or for the passes the furniture cuts a lane into.

use std::f64::consts::PI;

use site::ToolConfig;

use crate::dose::segment_time_s;
use crate::floor::Floor;
use crate::heat::heat_fraction;
use crate::sim::dist;
use crate::PlanError;

/// Below this a rate is treated as this, so no time is ever infinite.
const MIN_RATE: f64 = 1e-3;
/// A needy stretch is cut in two at a gap longer than this: the tour may then visit the
/// halves from different sides.
pub const GAP_SPLIT_M: f64 = 2.0;

/// Which way lanes run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LaneAxis {
    X,
    Y,
}

/// The swath planners.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SwathPlanner {
    Uniform,
    Paper,
    Proxemap,
}

/// One cell's crossing: where the robot's centre is, the speed it makes (after the
/// acceleration limits), how long it takes, and each section's flow.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Station {
    pub pos_m: [f64; 2],
    pub speed_mps: f64,
    pub time_s: f64,
    pub flow_lpm: Vec<f64>,
}

/// One straight sprayed stretch of a lane, in driving order.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Pass {
    pub lane: u32,
    /// The transit into the pass: its waypoints from where the base was, the pass's
    /// first station left out.
    pub approach: Vec<[f64; 2]>,
    /// Unit heading.
    pub heading: [f64; 2],
    pub stations: Vec<Station>,
}

/// What a plan costs.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct SwathCost {
    pub time_s: f64,
    /// Driving the passes (sections open or, over gaps, shut).
    pub pass_s: f64,
    pub transit_s: f64,
    pub turn_s: f64,
    pub liquid_l: f64,
    pub travel_m: f64,
    pub passes: usize,
    /// Changes of lane: consecutive passes in different lanes.
    pub lane_changes: usize,
    /// From the start to the first pass: driving and turning.
    pub to_work_s: f64,
}

/// A plan for a nozzle bar.
#[derive(Debug, Clone, PartialEq)]
pub struct SwathPlan {
    pub planner: SwathPlanner,
    pub axis: LaneAxis,
    /// How many cells back from the floor's edge the lanes are laid (see `runs`).
    pub phase: usize,
    pub start_m: [f64; 2],
    pub passes: Vec<Pass>,
    pub cost: SwathCost,
    /// The dose each grid cell got, litres per square metre.
    pub dose: Vec<f64>,
}

/// The dose each floor cell needs, litres per square metre (see the module's note).
pub fn swath_need(
    floor: &Floor,
    tool: &ToolConfig,
    min_heat_fraction: f64,
    heat: &[f64],
) -> Result<Vec<f64>, PlanError> {
    check(tool)?;
    let uniform = tool.dose_ml_per_m2 / 1000.0;
    Ok(heat_fraction(floor, heat, min_heat_fraction)?.into_iter().map(|f| f * uniform).collect())
}

fn check(tool: &ToolConfig) -> Result<(), PlanError> {
    tool.problem().map_or(Ok(()), |why| Err(PlanError::BadTool(why)))
}

/// A station's place and the grid cells under each of its sections.
struct Spot {
    pos_m: [f64; 2],
    sections: Vec<Vec<usize>>,
}

/// A run of drivable stations along a lane, in the lane's + direction.
struct Run {
    lane: u32,
    /// The lane's + direction (a unit vector along its axis).
    along: [f64; 2],
    spots: Vec<Spot>,
}

/// The tool's constants in SI units.
#[derive(Clone, Copy)]
struct Units {
    cell: f64,
    section_m: f64,
    q_min: f64,
    q_max: f64,
    v_spray: f64,
    v_drive: f64,
    accel: f64,
    turn_rad_s: f64,
    uniform: f64,
}

impl Units {
    fn of(tool: &ToolConfig, cell: f64) -> Units {
        Units {
            cell,
            section_m: tool.section_m(),
            q_min: tool.flow_lpm[0] / 60.0,
            q_max: (tool.flow_lpm[1] / 60.0).max(1e-9),
            v_spray: tool.spray_speed_mps.max(MIN_RATE),
            v_drive: tool.drive_speed_mps.max(tool.spray_speed_mps).max(MIN_RATE),
            accel: tool.accel_mps2.max(MIN_RATE),
            turn_rad_s: tool.turn_deg_per_s.to_radians().max(MIN_RATE),
            uniform: tool.dose_ml_per_m2 / 1000.0,
        }
    }

    /// The uniform zig-zag's speed and per-section flow (litres per second).
    fn uniform_speed_flow(&self) -> (f64, f64) {
        let v = self.v_spray.min(self.q_max / (self.section_m * self.uniform));
        (v, self.uniform * self.section_m * v)
    }

    /// The fastest speed at which full flow still puts `need` down.
    fn speed_for(&self, need: f64) -> f64 {
        if need > 0.0 {
            self.v_spray.min(self.q_max / (self.section_m * need))
        } else {
            self.v_spray
        }
    }
}

/// Cells across the swath: the swath in cells, at least one per section.
fn across(tool: &ToolConfig, cell: f64) -> usize {
    ((tool.swath_m / cell).round() as usize).max(tool.sections as usize)
}

/// Lane ids of the second family (half a swath over) start here.
const SHIFTED: u32 = 1 << 20;

/// The drivable runs of every lane along `axis`. Lanes tile the floor across the axis
/// from its first row, moved `phase` cells back (0..swath cells); the second family, half a
/// swath over, has ids from `SHIFTED`.
fn runs(floor: &Floor, tool: &ToolConfig, axis: LaneAxis, phase: usize, shifted: bool) -> Vec<Run> {
    let g = floor.grid();
    let (w, h) = (g.width as usize, g.height as usize);
    let m = across(tool, g.resolution_m);
    let n = tool.sections as usize;
    // (along, across) -> grid index, or None off the grid.
    let (along_len, across_len) = match axis {
        LaneAxis::X => (w, h),
        LaneAxis::Y => (h, w),
    };
    let index = |a: usize, c: i64| -> Option<usize> {
        let c = usize::try_from(c).ok()?;
        let (i, j) = match axis {
            LaneAxis::X => (a, c),
            LaneAxis::Y => (c, a),
        };
        (i < w && j < h).then(|| j * w + i)
    };
    let mask = floor.mask();
    // The first lane starts at the first row (across) that holds floor.
    let first = (0..across_len).find(|&c| (0..along_len).any(|a| index(a, c as i64).is_some_and(|k| mask[k])));
    let Some(first) = first else { return Vec::new() };
    let mut out = Vec::new();
    let mut lane = if shifted { SHIFTED } else { 0 };
    let along = match axis {
        LaneAxis::X => [1.0, 0.0],
        LaneAxis::Y => [0.0, 1.0],
    };
    let mut c0 = first as i64 - (phase % m) as i64 + if shifted { (m / 2) as i64 } else { 0 };
    while c0 < across_len as i64 {
        let mut run: Vec<Spot> = Vec::new();
        let flush = |run: &mut Vec<Spot>, out: &mut Vec<Run>| {
            if !run.is_empty() {
                out.push(Run { lane, along, spots: std::mem::take(run) });
            }
        };
        for a in 0..along_len {
            // The robot's centre (the middle cell, or both middle cells of an even swath)
            // on the floor; the bar sprays the floor cells under it.
            let centre = [(m - 1) / 2, m / 2];
            let drivable = centre.iter().all(|&r| index(a, c0 + r as i64).is_some_and(|k| mask[k]));
            match drivable {
                true => {
                    let mut sections = vec![Vec::new(); n];
                    for r in 0..m {
                        if let Some(k) = index(a, c0 + r as i64).filter(|&k| mask[k]) {
                            sections[r * n / m].push(k);
                        }
                    }
                    let (ia, ic) = (a as f64 + 0.5, c0 as f64 + m as f64 / 2.0);
                    let pos_m = match axis {
                        LaneAxis::X => [g.origin_m[0] + ia * g.resolution_m, g.origin_m[1] + ic * g.resolution_m],
                        LaneAxis::Y => [g.origin_m[0] + ic * g.resolution_m, g.origin_m[1] + ia * g.resolution_m],
                    };
                    run.push(Spot { pos_m, sections });
                }
                false => flush(&mut run, &mut out),
            }
        }
        flush(&mut run, &mut out);
        lane += 1;
        c0 += m as i64;
    }
    out
}

/// Lane ids of the family along the other axis start here.
const CROSS: u32 = 1 << 21;

/// The lanes along the axis other than `axis`, for the cells no lane along `axis` reaches.
fn cross_runs(floor: &Floor, tool: &ToolConfig, axis: LaneAxis) -> Vec<Run> {
    let other = match axis {
        LaneAxis::X => LaneAxis::Y,
        LaneAxis::Y => LaneAxis::X,
    };
    let mut out = runs(floor, tool, other, 0, false);
    out.iter_mut().for_each(|r| r.lane += CROSS);
    out
}

/// A stretch to drive: spots of one run, in driving order.
#[derive(Clone)]
struct Stretch<'a> {
    lane: u32,
    /// The direction it is driven in along its lane's axis (what a stretch of one spot
    /// is driven in too).
    along: [f64; 2],
    spots: Vec<&'a Spot>,
}

impl Stretch<'_> {
    fn first(&self) -> [f64; 2] {
        self.spots[0].pos_m
    }

    fn last(&self) -> [f64; 2] {
        self.spots[self.spots.len() - 1].pos_m
    }

    fn reversed(&self) -> Self {
        Stretch { lane: self.lane, along: neg(self.along), spots: self.spots.iter().rev().copied().collect() }
    }
}

/// The need under each section of a spot: the neediest of its cells, less what `given`
/// has already put down there.
fn section_needs(spot: &Spot, need: &[f64], given: Option<&[f64]>) -> Vec<f64> {
    let left = |k: usize| given.map_or(need[k], |g| if g[k] >= need[k] * (1.0 - 1e-9) { 0.0 } else { need[k] - g[k] });
    spot.sections.iter().map(|cells| cells.iter().map(|&k| left(k)).fold(0.0, f64::max)).collect()
}

/// Speeds after the acceleration limits, from rest to rest, under per-station `caps`:
/// each station's crossing time.
fn crossing_times(caps: &[f64], u: &Units) -> Vec<f64> {
    let n = caps.len();
    if n == 0 {
        return Vec::new();
    }
    // Boundary speeds: b[0] and b[n] at rest, b[i] between station i - 1 and i.
    let mut b = vec![0.0; n + 1];
    for i in 1..n {
        b[i] = caps[i - 1].min(caps[i]);
    }
    for i in 1..=n {
        b[i] = f64::min(b[i], (b[i - 1] * b[i - 1] + 2.0 * u.accel * u.cell).sqrt());
    }
    for i in (0..n).rev() {
        b[i] = f64::min(b[i], (b[i + 1] * b[i + 1] + 2.0 * u.accel * u.cell).sqrt());
    }
    (0..n).map(|i| segment_time_s(u.cell, b[i], b[i + 1], caps[i], u.accel)).collect()
}

/// Drives `stretch` for `planner`: speeds, flows, and the doses it puts down.
fn drive(stretch: &Stretch, need: &[f64], planner: SwathPlanner, u: &Units, dose: &mut [f64]) -> Pass {
    // proxemap meters each section to what its cells still need (a shifted lane over
    // cells a main lane has dosed sprays only the rest); the others spray everything.
    let given = (planner == SwathPlanner::Proxemap).then_some(&*dose);
    let needs: Vec<Vec<f64>> = stretch.spots.iter().map(|s| section_needs(s, need, given)).collect();
    let most = |v: &Vec<f64>| v.iter().copied().fold(0.0, f64::max);
    let (v_u, q_u) = u.uniform_speed_flow();
    let caps: Vec<f64> = needs
        .iter()
        .map(|ns| match planner {
            SwathPlanner::Uniform => v_u,
            SwathPlanner::Paper => {
                let m = most(ns);
                if m > 0.0 {
                    u.v_spray.min(v_u * u.uniform / m)
                } else {
                    u.v_spray
                }
            }
            SwathPlanner::Proxemap => {
                let m = most(ns);
                if m > 0.0 {
                    u.speed_for(m)
                } else {
                    u.v_drive
                }
            }
        })
        .collect();
    let times = crossing_times(&caps, u);
    let area = u.section_m * u.cell;
    let stations = stretch
        .spots
        .iter()
        .zip(&needs)
        .zip(&times)
        .map(|((spot, ns), &t)| {
            let flows: Vec<f64> = ns
                .iter()
                .map(|&n| match planner {
                    SwathPlanner::Uniform | SwathPlanner::Paper => q_u,
                    // Metered to the need at the speed really made there.
                    SwathPlanner::Proxemap if n > 0.0 => (n * area / t).clamp(u.q_min, u.q_max),
                    SwathPlanner::Proxemap => 0.0,
                })
                .collect();
            for (cells, q) in spot.sections.iter().zip(&flows) {
                for &k in cells {
                    dose[k] += q * t / area;
                }
            }
            Station {
                pos_m: spot.pos_m,
                speed_mps: u.cell / t,
                time_s: t,
                flow_lpm: flows.iter().map(|q| q * 60.0).collect(),
            }
        })
        .collect();
    Pass { lane: stretch.lane, approach: Vec::new(), heading: heading_of(stretch), stations }
}

fn angle_between(a: [f64; 2], b: [f64; 2]) -> f64 {
    let cross = a[0] * b[1] - a[1] * b[0];
    let dot = a[0] * b[0] + a[1] * b[1];
    cross.atan2(dot).abs()
}

fn unit(from: [f64; 2], to: [f64; 2]) -> Option<[f64; 2]> {
    let d = [to[0] - from[0], to[1] - from[1]];
    let l = d[0].hypot(d[1]);
    (l > 1e-9).then(|| [d[0] / l, d[1] / l])
}

/// A routed transit from `from` (heading `h0`, or none at the start) to `to` (heading
/// `h1`).
struct Transit {
    drive_s: f64,
    turn_s: f64,
    metres: f64,
    /// Waypoints after `from`, `to` left out.
    via: Vec<[f64; 2]>,
}

/// The transit from `from` to `to`; `None` when there is no route.
fn transit(
    floor: &Floor,
    u: &Units,
    from: [f64; 2],
    h0: Option<[f64; 2]>,
    to: [f64; 2],
    h1: [f64; 2],
) -> Option<Transit> {
    let (mut drive_s, mut turn_rad, mut dist) = (0.0, 0.0, 0.0);
    let mut heading = h0;
    let mut at = from;
    let mut via = Vec::new();
    if unit(from, to).is_some() {
        let (legs, _) = floor.route(from, to)?;
        via = legs[..legs.len().saturating_sub(1)].to_vec();
        for p in legs {
            let Some(dir) = unit(at, p) else { continue };
            let d = (p[0] - at[0]).hypot(p[1] - at[1]);
            if let Some(h) = heading {
                turn_rad += angle_between(h, dir);
            }
            drive_s += segment_time_s(d, 0.0, 0.0, u.v_drive, u.accel);
            dist += d;
            heading = Some(dir);
            at = p;
        }
    }
    if let Some(h) = heading {
        turn_rad += angle_between(h, h1);
    }
    Some(Transit { drive_s, turn_s: turn_rad / u.turn_rad_s, metres: dist, via })
}

/// The estimated cost of going from the end of one stretch to the start of another
/// (straight line at driving speed, turns in place), for ordering.
fn hop_estimate(u: &Units, from: [f64; 2], h0: Option<[f64; 2]>, to: [f64; 2], h1: [f64; 2]) -> f64 {
    let d = (to[0] - from[0]).hypot(to[1] - from[1]);
    let mut turn = 0.0;
    let mut h = h0;
    if let Some(dir) = unit(from, to) {
        if let Some(h) = h {
            turn += angle_between(h, dir);
        }
        h = Some(dir);
    }
    if let Some(h) = h {
        turn += angle_between(h, h1);
    }
    segment_time_s(d, 0.0, 0.0, u.v_drive, u.accel) + turn / u.turn_rad_s
}

fn heading_of(s: &Stretch) -> [f64; 2] {
    unit(s.first(), s.last()).unwrap_or(s.along)
}

/// A stretch's ends as the tour sees them, driven forwards or backwards.
#[derive(Clone, Copy)]
struct Ends {
    first: [f64; 2],
    last: [f64; 2],
    heading: [f64; 2],
}

fn ends(s: &Stretch, reversed: bool) -> Ends {
    let h = heading_of(s);
    if reversed {
        Ends { first: s.last(), last: s.first(), heading: neg(h) }
    } else {
        Ends { first: s.first(), last: s.last(), heading: h }
    }
}

/// Orders `stretches` from `start` as a tour: nearest neighbour (either end first), then
/// 2-opt over the sequence, a reversed piece driving each of its stretches backwards.
fn tour<'a>(start: [f64; 2], stretches: Vec<Stretch<'a>>, u: &Units) -> Vec<Stretch<'a>> {
    let both: Vec<[Ends; 2]> = stretches.iter().map(|s| [ends(s, false), ends(s, true)]).collect();
    let n = stretches.len();
    let mut used = vec![false; n];
    let mut order: Vec<(usize, bool)> = Vec::with_capacity(n);
    let (mut at, mut h) = (start, None);
    for _ in 0..n {
        let mut best: Option<(f64, usize, bool)> = None;
        for (k, e) in both.iter().enumerate() {
            if used[k] {
                continue;
            }
            for rev in [false, true] {
                let c = hop_estimate(u, at, h, e[usize::from(rev)].first, e[usize::from(rev)].heading);
                if best.is_none_or(|b| c < b.0) {
                    best = Some((c, k, rev));
                }
            }
        }
        let Some((_, k, rev)) = best else { break };
        used[k] = true;
        let e = both[k][usize::from(rev)];
        at = e.last;
        h = Some(e.heading);
        order.push((k, rev));
    }
    two_opt(start, &mut order, &both, u);
    let mut slots: Vec<Option<Stretch>> = stretches.into_iter().map(Some).collect();
    order.into_iter().filter_map(|(k, rev)| slots[k].take().map(|s| if rev { s.reversed() } else { s })).collect()
}

fn neg(a: [f64; 2]) -> [f64; 2] {
    [-a[0], -a[1]]
}

/// 2-opt on the tour `order`: reversing a piece reverses the order of its stretches and
/// drives each backwards, which leaves every hop inside the piece as long and as turned
/// as before, so only the hops into and out of the piece change.
fn two_opt(start: [f64; 2], order: &mut [(usize, bool)], both: &[[Ends; 2]], u: &Units) {
    let n = order.len();
    let e = |o: (usize, bool)| both[o.0][usize::from(o.1)];
    let flip = |o: (usize, bool)| (o.0, !o.1);
    let hop = |from: Option<(usize, bool)>, to: (usize, bool)| match from {
        None => hop_estimate(u, start, None, e(to).first, e(to).heading),
        Some(f) => hop_estimate(u, e(f).last, Some(e(f).heading), e(to).first, e(to).heading),
    };
    for _ in 0..100 {
        let mut improved = false;
        for i in 0..n {
            for j in i + 1..n {
                let prev = i.checked_sub(1).map(|p| order[p]);
                let next = (j + 1 < n).then(|| order[j + 1]);
                let before = hop(prev, order[i]) + next.map_or(0.0, |x| hop(Some(order[j]), x));
                let after = hop(prev, flip(order[j])) + next.map_or(0.0, |x| hop(Some(flip(order[i])), x));
                if after + 1e-9 < before {
                    order[i..=j].reverse();
                    for o in &mut order[i..=j] {
                        *o = flip(*o);
                    }
                    improved = true;
                }
            }
        }
        if !improved {
            break;
        }
    }
}

/// The pieces of `run` around the stations `wanted` holds, cut at gaps over `GAP_SPLIT_M`.
fn pieces<'a>(run: &'a Run, wanted: impl Fn(&Spot) -> bool, u: &Units) -> Vec<Stretch<'a>> {
    let gap = (GAP_SPLIT_M / u.cell).ceil() as usize;
    let hits: Vec<usize> = (0..run.spots.len()).filter(|&i| wanted(&run.spots[i])).collect();
    let mut out = Vec::new();
    let mut from: Option<(usize, usize)> = None;
    for &i in &hits {
        from = match from {
            Some((a, last)) if i - last > gap => {
                out.push(Stretch {
                    lane: run.lane,
                    along: run.along,
                    spots: (a..=last).map(|k| &run.spots[k]).collect(),
                });
                Some((i, i))
            }
            Some((a, _)) => Some((a, i)),
            None => Some((i, i)),
        };
    }
    if let Some((a, b)) = from {
        out.push(Stretch { lane: run.lane, along: run.along, spots: (a..=b).map(|k| &run.spots[k]).collect() });
    }
    out
}

/// The stretches `planner` drives over the lanes `main`, over `shifted` (half a swath
/// over) where those reach cells the main lanes miss, and over `cross` (lanes along the
/// other axis) where those reach cells both families miss, in its order.
fn stretches<'a>(
    main: &'a [Run],
    shifted: &'a [Run],
    cross: &'a [Run],
    need: &[f64],
    planner: SwathPlanner,
    start: [f64; 2],
    u: &Units,
) -> Vec<Stretch<'a>> {
    let needy = |spot: &Spot| spot.sections.iter().flatten().any(|&k| need[k] > 0.0);
    let mut out: Vec<Stretch> = match planner {
        SwathPlanner::Uniform | SwathPlanner::Paper => {
            // The zig-zag: lane by lane, every other lane driven backwards.
            let mut out = Vec::new();
            let mut lanes: Vec<u32> = main.iter().map(|r| r.lane).collect();
            lanes.dedup();
            for (k, lane) in lanes.iter().enumerate() {
                let mut these: Vec<Stretch> = main
                    .iter()
                    .filter(|r| r.lane == *lane)
                    .map(|r| Stretch { lane: r.lane, along: r.along, spots: r.spots.iter().collect() })
                    .collect();
                if k % 2 == 1 {
                    these = these.iter().rev().map(Stretch::reversed).collect();
                }
                out.extend(these);
            }
            out
        }
        SwathPlanner::Proxemap => main.iter().flat_map(|r| pieces(r, needy, u)).collect(),
    };
    // What the main lanes leave: floor cells for the full-coverage planners, needy ones
    // for proxemap.
    let mut covered = vec![false; need.len()];
    for k in out.iter().flat_map(|s| s.spots.iter().flat_map(|p| p.sections.iter().flatten())) {
        covered[*k] = true;
    }
    let full = planner != SwathPlanner::Proxemap;
    let left = |k: usize| !covered[k] && (full || need[k] > 0.0);
    let mut patches: Vec<Stretch> = Vec::new();
    for r in shifted {
        for piece in pieces(r, |spot| spot.sections.iter().flatten().any(|&k| left(k)), u) {
            patches.push(piece);
        }
    }
    // Cells in a nook the lanes along this axis cannot get the bar over (a gap narrower
    // than the base between furniture, running across the lanes) may lie along the other.
    for k in patches.iter().flat_map(|s| s.spots.iter().flat_map(|p| p.sections.iter().flatten())) {
        covered[*k] = true;
    }
    let left = |k: usize| !covered[k] && (full || need[k] > 0.0);
    for r in cross {
        patches.extend(pieces(r, |spot| spot.sections.iter().flatten().any(|&k| left(k)), u));
    }
    match planner {
        SwathPlanner::Uniform | SwathPlanner::Paper => {
            let end = out.last().map_or(start, Stretch::last);
            out.extend(tour(end, patches, u));
            out
        }
        SwathPlanner::Proxemap => {
            out.extend(patches);
            tour(start, out, u)
        }
    }
}

/// Drives `order` from `start` and costs it; stretches no route reaches are left out,
/// and so is every stretch from the first that would take the plan past `max_s` (the
/// first one reached is always kept).
#[allow(clippy::too_many_arguments)]
fn execute(
    floor: &Floor,
    need: &[f64],
    planner: SwathPlanner,
    axis: LaneAxis,
    start: [f64; 2],
    order: &[Stretch],
    u: &Units,
    max_s: f64,
) -> SwathPlan {
    let mut dose = vec![0.0; need.len()];
    let mut cost = SwathCost::default();
    let mut passes = Vec::new();
    let (mut at, mut h): ([f64; 2], Option<[f64; 2]>) = (start, None);
    let mut lane: Option<u32> = None;
    for s in order {
        let hd = heading_of(s);
        let Some(t) = transit(floor, u, at, h, s.first(), hd) else { continue };
        let before = max_s.is_finite().then(|| dose.clone());
        let mut pass = drive(s, need, planner, u, &mut dose);
        let pass_s: f64 = pass.stations.iter().map(|st| st.time_s).sum();
        let so_far = cost.pass_s + cost.transit_s + cost.turn_s;
        if let Some(before) = before.filter(|_| !passes.is_empty() && so_far + t.drive_s + t.turn_s + pass_s > max_s) {
            dose = before;
            break;
        }
        pass.approach = t.via;
        if passes.is_empty() {
            cost.to_work_s = t.drive_s + t.turn_s;
        }
        cost.transit_s += t.drive_s;
        cost.turn_s += t.turn_s;
        cost.travel_m += t.metres + u.cell * (pass.stations.len().saturating_sub(1)) as f64;
        for st in &pass.stations {
            cost.pass_s += st.time_s;
            cost.liquid_l += st.flow_lpm.iter().sum::<f64>() / 60.0 * st.time_s;
        }
        if lane.is_some_and(|l| l != s.lane) {
            cost.lane_changes += 1;
        }
        lane = Some(s.lane);
        at = s.last();
        h = Some(hd);
        passes.push(pass);
    }
    cost.passes = passes.len();
    cost.time_s = cost.pass_s + cost.transit_s + cost.turn_s;
    SwathPlan { planner, axis, phase: 0, start_m: start, passes, cost, dose }
}

/// The plan `planner` makes for `need` (from `swath_need`) with `tool` from `start`: of
/// the lane layouts (both axes, each phase), the one that leaves the fewest needy cells
/// without a dose, and of those the quickest. (The quickest alone would be a layout whose
/// lanes reach none of a lone needy spot: no plan at all.)
pub fn swath_plan(
    floor: &Floor,
    tool: &ToolConfig,
    need: &[f64],
    planner: SwathPlanner,
    start: [f64; 2],
) -> Result<SwathPlan, PlanError> {
    check(tool)?;
    let g = floor.grid();
    if need.len() != g.len() {
        return Err(PlanError::HeatSize { got: need.len(), want: g.len() });
    }
    let start = floor.route_start(start).ok_or(PlanError::StartOffFloor { x: start[0], y: start[1] })?;
    let u = Units::of(tool, g.resolution_m);
    let mut best: Option<(usize, SwathPlan)> = None;
    for (axis, phase) in layouts(tool, g.resolution_m) {
        let (main, shifted) = (runs(floor, tool, axis, phase, false), runs(floor, tool, axis, phase, true));
        let cross = cross_runs(floor, tool, axis);
        let order = stretches(&main, &shifted, &cross, need, planner, start, &u);
        let plan = SwathPlan { phase, ..execute(floor, need, planner, axis, start, &order, &u, f64::INFINITY) };
        let missed = uncovered(&plan, need);
        if best.as_ref().is_none_or(|(m, b)| missed < *m || (missed == *m && plan.cost.time_s < b.cost.time_s)) {
            best = Some((missed, plan));
        }
    }
    best.map(|(_, p)| p).ok_or(PlanError::NoVariant)
}

/// The lane layouts tried: both axes, and lanes moved back by every other cell of the
/// swath (a layout whose lanes miss the furniture breaks into fewer passes).
fn layouts(tool: &ToolConfig, cell: f64) -> Vec<(LaneAxis, usize)> {
    let m = across(tool, cell);
    let phases: Vec<usize> = (0..m).step_by(2).collect();
    [LaneAxis::X, LaneAxis::Y].into_iter().flat_map(|a| phases.iter().map(move |&p| (a, p))).collect()
}

/// The plan for the stretches of `plan` held by `keep` (a share of a split), re-toured from
/// `start`, cut at `max_s`.
#[allow(clippy::too_many_arguments)]
fn replan_share(
    floor: &Floor,
    tool: &ToolConfig,
    need: &[f64],
    axis: LaneAxis,
    start: [f64; 2],
    share: &[usize],
    all: &[Stretch],
    max_s: f64,
) -> SwathPlan {
    let u = Units::of(tool, floor.grid().resolution_m);
    let mine: Vec<Stretch> = share.iter().map(|&k| all[k].clone()).collect();
    let order = tour(start, mine, &u);
    execute(floor, need, SwathPlanner::Proxemap, axis, start, &order, &u, max_s)
}

/// `proxemap` shared among cleaners at `starts`: the stretches of the single plan from the
/// first start cut into contiguous shares of about equal work (driving and the hop into
/// each) along the tour, or west to east, or south to north; each share given to a start
/// (every assignment tried, up to 6 cleaners; beyond, in order) and re-toured from there;
/// the cut and assignment with the shortest makespan kept. Returns each cleaner's plan,
/// in `starts` order.
pub fn swath_split(
    floor: &Floor,
    tool: &ToolConfig,
    need: &[f64],
    starts: &[[f64; 2]],
) -> Result<Vec<SwathPlan>, PlanError> {
    swath_split_within(floor, tool, need, starts, f64::INFINITY)
}

/// [`swath_split`], each cleaner's plan then cut to the stretches that fit in `max_s`
/// (the split is chosen on the whole work, so the shares stay balanced): the hub's live
/// plans, which hold a few minutes of work each so cleaners follow fresh soiling.
pub fn swath_split_within(
    floor: &Floor,
    tool: &ToolConfig,
    need: &[f64],
    starts: &[[f64; 2]],
    max_s: f64,
) -> Result<Vec<SwathPlan>, PlanError> {
    let starts: Vec<[f64; 2]> = starts
        .iter()
        .map(|&s| floor.route_start(s).ok_or(PlanError::StartOffFloor { x: s[0], y: s[1] }))
        .collect::<Result<_, _>>()?;
    let first = *starts.first().ok_or(PlanError::NoVariant)?;
    let one = swath_plan(floor, tool, need, SwathPlanner::Proxemap, first)?;
    let u = Units::of(tool, floor.grid().resolution_m);
    let (main, shifted) = (runs(floor, tool, one.axis, one.phase, false), runs(floor, tool, one.axis, one.phase, true));
    let cross = cross_runs(floor, tool, one.axis);
    let order = stretches(&main, &shifted, &cross, need, SwathPlanner::Proxemap, first, &u);
    let k = starts.len();
    // Work per stretch: its driving time from its planned caps, and the hop into it
    // along the tour (hops are half of a plan's time on a furnished floor).
    let work: Vec<f64> = order
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let mut scratch = vec![0.0; need.len()];
            let drive_s: f64 =
                drive(s, need, SwathPlanner::Proxemap, &u, &mut scratch).stations.iter().map(|st| st.time_s).sum();
            let hop = match i.checked_sub(1) {
                Some(p) => hop_estimate(&u, order[p].last(), Some(heading_of(&order[p])), s.first(), heading_of(s)),
                None => 0.0,
            };
            drive_s + hop
        })
        .collect();
    // Shares are contiguous runs of equal work along one of three orders: the tour, and
    // the stretches' middles west to east and south to north (bands of floor).
    let middle = |s: &Stretch| {
        let (a, b) = (s.first(), s.last());
        [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0]
    };
    let mut orders: Vec<Vec<usize>> = vec![(0..order.len()).collect()];
    for axis in 0..2 {
        let mut o: Vec<usize> = (0..order.len()).collect();
        o.sort_by(|&a, &b| middle(&order[a])[axis].total_cmp(&middle(&order[b])[axis]));
        orders.push(o);
    }
    let total: f64 = work.iter().sum();
    let perms = permutations(k);
    // (makespan, each share's start and its stretches)
    let mut best: Option<(f64, Shares)> = None;
    for o in &orders {
        let mut shares: Vec<Vec<usize>> = vec![Vec::new(); k];
        let mut acc = 0.0;
        for &i in o {
            let share = (((acc + work[i] / 2.0) / total.max(1e-9)) * k as f64).floor() as usize;
            shares[share.min(k - 1)].push(i);
            acc += work[i];
        }
        for p in &perms {
            // Share i goes to start p[i].
            let span = (0..k)
                .map(|i| {
                    let q = replan_share(floor, tool, need, one.axis, starts[p[i]], &shares[i], &order, f64::INFINITY);
                    q.cost.time_s
                })
                .fold(0.0, f64::max);
            if best.as_ref().is_none_or(|b| span < b.0) {
                best = Some((span, (0..k).map(|i| (p[i], shares[i].clone())).collect()));
            }
        }
    }
    let (_, chosen) = best.ok_or(PlanError::NoVariant)?;
    let mut by_start: Vec<Option<SwathPlan>> = vec![None; k];
    for (s, share) in chosen {
        let plan = replan_share(floor, tool, need, one.axis, starts[s], &share, &order, max_s);
        by_start[s] = Some(SwathPlan { phase: one.phase, ..plan });
    }
    Ok(by_start.into_iter().flatten().collect())
}

/// A split: each share's start (an index into the starts) and its stretches.
type Shares = Vec<(usize, Vec<usize>)>;

/// Every order of 0..k (k up to 6; beyond, the identity alone).
fn permutations(k: usize) -> Vec<Vec<usize>> {
    if k > 6 {
        return vec![(0..k).collect()];
    }
    let mut out: Vec<Vec<usize>> = vec![Vec::new()];
    for _ in 0..k {
        let mut next = Vec::new();
        for p in &out {
            for i in (0..k).filter(|i| !p.contains(i)) {
                let mut q = p.clone();
                q.push(i);
                next.push(q);
            }
        }
        out = next;
    }
    out
}

/// The seconds no plan for `tool` and `need` from `start`, with straight passes along
/// either axis, can beat (see the module's note): time at the stations that spray, plus
/// driving between the needy areas, plus turning between lanes. The three are apart in
/// time (a pass is driven straight, a turn is made in place), so they add up.
pub fn lower_bound_s(floor: &Floor, tool: &ToolConfig, need: &[f64], start: [f64; 2]) -> f64 {
    let g = floor.grid();
    let u = Units::of(tool, g.resolution_m);
    let m = across(tool, g.resolution_m);
    let w = g.width as usize;
    let centre = |k: usize| g.centre((k % w) as u32, (k / w) as u32);
    // Every station any plan can drive: both axes, every offset across. Per needy cell,
    // the most needy cells one station covers with it; and how far a station's place is
    // from a cell under its bar at most.
    let mut most = vec![0usize; need.len()];
    let mut reach = 0.0f64;
    for axis in [LaneAxis::X, LaneAxis::Y] {
        for phase in 0..m {
            for spot in runs(floor, tool, axis, phase, false).iter().flat_map(|r| &r.spots) {
                let cells = || spot.sections.iter().flatten().copied();
                let needy = cells().filter(|&k| need[k] > 0.0).count();
                for k in cells() {
                    reach = reach.max(dist(spot.pos_m, centre(k)));
                    if need[k] > 0.0 {
                        most[k] = most[k].max(needy);
                    }
                }
            }
        }
    }
    // The needy cells some station reaches (the others no plan can dose).
    let needy: Vec<usize> = (0..need.len()).filter(|&k| need[k] > 0.0 && most[k] > 0).collect();
    // Spraying. The bar is over cell k for at least t_k (crossing it at the spraying top
    // speed, or putting its need down at full flow); a station covers at most most[k] of
    // the needy cells, so weighing each t_k by 1 / most[k] never counts a second of any
    // station more than once (a dual of the covering program).
    let spray: f64 = needy
        .iter()
        .map(|&k| f64::max(u.cell / u.v_spray, need[k] * u.section_m * u.cell / u.q_max) / most[k] as f64)
        .sum();
    // Turning: each change of lane turns the base by at least 180 degrees in place, with
    // at least as many lanes as the fewest swath-wide strips that hold every needy cell
    // (greedy interval cover, optimal in one dimension).
    let strips = |coords: Vec<usize>| -> usize {
        let mut c = coords;
        c.sort_unstable();
        c.dedup();
        let mut n = 0;
        let mut covered_to: Option<usize> = None;
        for x in c {
            if covered_to.is_none_or(|end| x >= end) {
                n += 1;
                covered_to = Some(x + m);
            }
        }
        n
    };
    let rows = strips(needy.iter().map(|&k| k / w).collect());
    let cols = strips(needy.iter().map(|&k| k % w).collect());
    let turns = rows.min(cols).saturating_sub(1) as f64 * PI / u.turn_rad_s;
    let points: Vec<[f64; 2]> = needy.iter().map(|&k| centre(k)).collect();
    spray + turns + between_areas_m(&points, start, reach, u.cell) / u.v_drive
}

/// Boundary cells above this make the driving term of the bound too dear to compute
/// (pairs of them are compared); it is then left out, and the bound stays a bound.
const MAX_BOUNDARY: usize = 40_000;

/// The least distance driven outside the stations that spray, to reach every needy area
/// from `start` (metres). Needy cells (their centres, `points`) nearer than
/// `2 reach + cell` are one area: a station whose place is within `reach` of a cell covers
/// it, and the base is within `cell / 2` of the place while at the station. Between the
/// stations of two areas the base drives at least their distance less that, so the order
/// the areas are first reached in drives at least the minimum spanning tree of the areas
/// and the start.
fn between_areas_m(points: &[[f64; 2]], start: [f64; 2], reach: f64, cell: f64) -> f64 {
    if points.is_empty() {
        return 0.0;
    }
    let join = 2.0 * reach + cell;
    // Areas: single linkage within `join`, through buckets of that size.
    let key = |p: [f64; 2]| ((p[0] / join).floor() as i64, (p[1] / join).floor() as i64);
    let mut buckets: std::collections::HashMap<(i64, i64), Vec<usize>> = std::collections::HashMap::new();
    for (i, &p) in points.iter().enumerate() {
        buckets.entry(key(p)).or_default().push(i);
    }
    let mut parent: Vec<usize> = (0..points.len()).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    // A cell with a neighbour cell (4-connected) that is not needy: only such cells can be
    // nearest to another area.
    let mut boundary = vec![false; points.len()];
    for (i, &p) in points.iter().enumerate() {
        let (bx, by) = key(p);
        let mut neighbours = 0;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for &j in buckets.get(&(bx + dx, by + dy)).into_iter().flatten() {
                    let d = dist(p, points[j]);
                    if j != i && d <= join {
                        let (a, b) = (root(&mut parent, i), root(&mut parent, j));
                        parent[a] = b;
                    }
                    if j != i && d <= cell * 1.01 {
                        neighbours += 1;
                    }
                }
            }
        }
        boundary[i] = neighbours < 4;
    }
    let mut areas: std::collections::BTreeMap<usize, Vec<[f64; 2]>> = std::collections::BTreeMap::new();
    for i in 0..points.len() {
        let r = root(&mut parent, i);
        let list = areas.entry(r).or_default();
        if boundary[i] || list.is_empty() {
            list.push(points[i]);
        }
    }
    let areas: Vec<Vec<[f64; 2]>> = areas.into_values().collect();
    if areas.iter().map(Vec::len).sum::<usize>() > MAX_BOUNDARY {
        return 0.0;
    }
    let gap = |a: &[[f64; 2]], b: &[[f64; 2]]| {
        a.iter().flat_map(|p| b.iter().map(move |q| dist(*p, *q))).fold(f64::INFINITY, f64::min)
    };
    // Prim's tree over the start (node 0) and the areas (1..).
    let n = areas.len() + 1;
    let mut best: Vec<f64> =
        std::iter::once(0.0).chain(areas.iter().map(|a| (gap(a, &[start]) - reach - cell / 2.0).max(0.0))).collect();
    let mut inside = vec![false; n];
    let mut total = 0.0;
    for _ in 0..n {
        let Some(next) = (0..n).filter(|&i| !inside[i]).min_by(|&a, &b| best[a].total_cmp(&best[b])) else { break };
        inside[next] = true;
        total += best[next];
        if next == 0 {
            continue;
        }
        for i in 1..n {
            if !inside[i] {
                best[i] = best[i].min((gap(&areas[next - 1], &areas[i - 1]) - join).max(0.0));
            }
        }
    }
    total
}

/// Over the cells that need a dose and that `reference` reaches: the smallest ratio of
/// `plan`'s dose to the need (1 when there is none).
pub fn min_dose_ratio(plan: &SwathPlan, need: &[f64]) -> f64 {
    (0..need.len())
        .filter(|&k| need[k] > 0.0 && plan.dose[k] > 0.0)
        .map(|k| plan.dose[k] / need[k])
        .fold(f64::INFINITY, f64::min)
        .min(1e9)
}

/// Needy cells `plan` gives no dose at all.
pub fn uncovered(plan: &SwathPlan, need: &[f64]) -> usize {
    (0..need.len()).filter(|&k| need[k] > 0.0 && plan.dose[k] <= 0.0).count()
}
