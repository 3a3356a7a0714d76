//! The one simulator every plan is costed by: it drives the steps under the dose model
//! and measures time, liquid, distance, turns and the dose each step's cell received.
//!
//! The robot moves in straight lines from step to step. It stops at every change of
//! direction and turns in place there, and it stops at the start and the end. Between
//! stops it runs the fastest profile the acceleration allows under each stretch's speed
//! cap: within half a cell of a step the step's cap (its `speed_mps`, and for a sprayed
//! step the speed that keeps it over the cell for `dwell_s`), elsewhere the top speed.
//! A sprayed step's valve opens as the robot enters the half cell around it and closes
//! once `dwell_s` is delivered, so its dose, and the liquid, is exactly `dwell_s` (as
//! the cleaner-agent counts it). Where the time spent there falls short of `dwell_s`,
//! which only happens at stops, the robot stands and sprays the rest, and that costs
//! time.

use crate::dose::{segment_time_s, DoseModel, MIN_RATE};

/// Relative slack for lengths and doses, so steps whose positions went through `f32` on
/// the wire cost what they cost before.
const SLACK: f64 = 1e-4;

/// Direction changes below this are straight on: no stop, no turn.
const STRAIGHT_RAD: f64 = 1e-3;

/// One point of a plan, in execution order.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Step {
    /// Grid cell (i, j) holding `pos_map_m`.
    pub cell: [u32; 2],
    pub pos_map_m: [f64; 2],
    /// For a sprayed step, the seconds its cell is to be sprayed; 0 otherwise.
    pub dwell_s: f64,
    /// Speed to cross this step's cell at.
    pub speed_mps: f64,
    /// Whether the valve is open over this cell. Steps that are not sprayed are cells
    /// passed over on a lane or waypoints of a transit.
    pub spray: bool,
}

/// What executing a plan costs, as measured by [`simulate`].
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct PlanCost {
    /// Moving, turning, and standing to spray.
    pub time_s: f64,
    pub liquid_l: f64,
    pub travel_m: f64,
    /// Changes of direction.
    pub turns: u32,
    /// Distinct cells sprayed.
    pub cells_sprayed: u32,
    /// Seconds the valve is open.
    pub spray_s: f64,
    /// Seconds spent turning in place.
    pub turn_s: f64,
}

/// The cost of a plan and the dose each of its steps delivered.
#[derive(Debug, Clone, PartialEq)]
pub struct Simulation {
    pub cost: PlanCost,
    /// Seconds of open valve over each step's cell (0 for steps not sprayed): the
    /// step's `dwell_s`, delivered by crossing it slowly enough or by standing.
    pub dose_s: Vec<f64>,
    /// Seconds from the start until the robot is done with each step (arrived, stood
    /// to finish its dose, turned for the next move): the cell boundaries in time.
    pub done_s: Vec<f64>,
}

/// Costs `steps` executed from `start` (at rest) on a grid of `cell_m` cells.
///
/// Long by design: the base's motion per step (accelerate, cruise, brake, turn, spray) in one loop:
/// the arithmetic every plan is costed by, kept where it can be read against the dose model.
pub fn simulate(model: &DoseModel, cell_m: f64, start: [f64; 2], steps: &[Step]) -> Simulation {
    let n = steps.len();
    let top = model.top_speed();
    let a = model.accel();
    let half = cell_m / 2.0;
    // Vertex 0 is the start, vertex k + 1 is step k; piece m runs from vertex m to m + 1.
    let pos = |v: usize| if v == 0 { start } else { steps[v - 1].pos_map_m };
    let cap = |v: usize| -> f64 {
        if v == 0 {
            return top;
        }
        let s = &steps[v - 1];
        let mut c = s.speed_mps.max(MIN_RATE).min(top);
        if s.spray && s.dwell_s > 0.0 {
            c = c.min(cell_m / s.dwell_s);
        }
        c
    };
    let lens: Vec<f64> = (0..n).map(|m| dist(pos(m), pos(m + 1))).collect();
    // Turns: the angle between the last heading and the next non-zero piece.
    let mut turn_rad = vec![0.0; n + 1];
    let mut heading: Option<[f64; 2]> = None;
    for m in 0..n {
        if lens[m] <= 1e-12 {
            continue;
        }
        let (p, q) = (pos(m), pos(m + 1));
        let d = [(q[0] - p[0]) / lens[m], (q[1] - p[1]) / lens[m]];
        if let Some(h) = heading {
            turn_rad[m] = (h[0] * d[0] + h[1] * d[1]).clamp(-1.0, 1.0).acos();
        }
        heading = Some(d);
    }
    let covered = |v: usize| -> f64 {
        let before = if v > 0 { (lens[v - 1] / 2.0).min(half) } else { 0.0 };
        let after = if v < n { (lens[v] / 2.0).min(half) } else { 0.0 };
        before + after
    };
    let stop: Vec<bool> = (0..=n)
        .map(|v| {
            v == 0
                || v == n
                || turn_rad[v] > STRAIGHT_RAD
                || (steps[v - 1].spray && covered(v) < cell_m * (1.0 - SLACK))
        })
        .collect();
    // Three stretches per piece: the start vertex's half cell, the open middle, and the
    // end vertex's half cell. `limit[b]` bounds the speed at boundary b.
    let mut seg_len = Vec::with_capacity(3 * n);
    let mut seg_cap = Vec::with_capacity(3 * n);
    let mut limit = Vec::with_capacity(3 * n + 1);
    limit.push(0.0);
    for m in 0..n {
        let h = (lens[m] / 2.0).min(half);
        let (c0, c1) = (cap(m), cap(m + 1));
        seg_len.extend([h, lens[m] - 2.0 * h, h]);
        seg_cap.extend([c0, top, c1]);
        limit.extend([c0.min(top), c1.min(top)]);
        limit.push(if stop[m + 1] { 0.0 } else { c1 });
    }
    let mut v = limit.clone();
    for b in 0..seg_len.len() {
        v[b + 1] = v[b + 1].min((v[b] * v[b] + 2.0 * a * seg_len[b]).sqrt());
    }
    for b in (0..seg_len.len()).rev() {
        v[b] = v[b].min((v[b + 1] * v[b + 1] + 2.0 * a * seg_len[b]).sqrt());
    }
    let seg_t: Vec<f64> =
        (0..seg_len.len()).map(|b| segment_time_s(seg_len[b], v[b], v[b + 1], seg_cap[b], a)).collect();
    let mut cost = PlanCost { travel_m: lens.iter().sum(), ..PlanCost::default() };
    let mut moving_s: f64 = seg_t.iter().sum();
    let mut dose_s = vec![0.0; n];
    let mut done_s = vec![0.0; n];
    let mut clock = 0.0;
    for k in 0..n {
        let s = &steps[k];
        let vtx = k + 1;
        clock += seg_t[3 * k] + seg_t[3 * k + 1] + seg_t[3 * k + 2];
        if turn_rad[vtx] > STRAIGHT_RAD {
            cost.turns += 1;
            cost.turn_s += model.turn_time_s(turn_rad[vtx]);
            clock += model.turn_time_s(turn_rad[vtx]);
        }
        done_s[k] = clock;
        if !s.spray {
            continue;
        }
        let mut d = seg_t[3 * k + 2];
        if vtx < n {
            d += seg_t[3 * vtx];
        }
        // Standing to spray the rest; the stop rule above means the robot is at rest here.
        let rest = (s.dwell_s - d).max(0.0);
        let rest = if stop[vtx] || rest > SLACK * s.dwell_s { rest } else { 0.0 };
        debug_assert!(rest == 0.0 || stop[vtx], "short dose at a moving step {k}");
        moving_s += rest;
        clock += rest;
        done_s[k] = clock;
        dose_s[k] = s.dwell_s.max(0.0);
    }
    cost.spray_s = dose_s.iter().sum();
    cost.liquid_l = model.spray_l_per_s * cost.spray_s;
    cost.time_s = moving_s + cost.turn_s;
    let mut cells: Vec<[u32; 2]> = steps.iter().filter(|s| s.spray).map(|s| s.cell).collect();
    cells.sort_unstable();
    cells.dedup();
    cost.cells_sprayed = cells.len() as u32;
    Simulation { cost, dose_s, done_s }
}

pub(crate) fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Round numbers for hand-worked cases: 0.5 m/s, 0.5 m/s^2, 1 s per 90 degrees,
    /// 1 mL per second of spray.
    fn model() -> DoseModel {
        DoseModel {
            uniform_cell_s: 0.2,
            spray_l_per_s: 0.001,
            min_heat_fraction: 0.0,
            max_speed_mps: 0.5,
            accel_mps2: 0.5,
            turn_s_per_90: 1.0,
        }
    }

    fn spray(i: u32, j: u32, dwell_s: f64) -> Step {
        Step {
            cell: [i, j],
            pos_map_m: [0.05 + 0.1 * f64::from(i), 0.05 + 0.1 * f64::from(j)],
            dwell_s,
            speed_mps: 0.1 / dwell_s,
            spray: true,
        }
    }

    fn pass(i: u32, j: u32) -> Step {
        Step { dwell_s: 0.0, speed_mps: 0.5, spray: false, ..spray(i, j, 1.0) }
    }

    struct Case {
        name: &'static str,
        start: [f64; 2],
        steps: Vec<Step>,
        time_s: f64,
        spray_s: f64,
        travel_m: f64,
        turns: u32,
        dose_s: Vec<f64>,
    }

    // Long by design: a table of plans with their costs worked out by hand, one row each.
    #[test]
    fn costs_worked_by_hand() {
        // t(x): seconds to cover x from rest at 0.5 m/s^2, below the top speed.
        let t = |x: f64| (2.0 * x / 0.5).sqrt();
        let cases = [
            Case {
                // Three cells in a row from rest to rest: a 0.2 m triangle peaking at
                // 0.316 m/s, under every cap. The end cells' ramps take 0.447 s and the
                // middle 0.370 s, all over the 0.2 s each needs, so no standing.
                name: "straight lane",
                start: [0.05, 0.05],
                steps: vec![spray(0, 0, 0.2), spray(1, 0, 0.2), spray(2, 0, 0.2)],
                time_s: 2.0 * t(0.1),
                spray_s: 0.6,
                travel_m: 0.2,
                turns: 0,
                dose_s: vec![0.2, 0.2, 0.2],
            },
            Case {
                // An L: two 0.1 m triangles, a stop at the corner and a 90 degree turn.
                name: "corner",
                start: [0.05, 0.05],
                steps: vec![spray(0, 0, 0.2), spray(1, 0, 0.2), spray(1, 1, 0.2)],
                time_s: 2.0 * 2.0 * t(0.05) + 1.0,
                spray_s: 0.6,
                travel_m: 0.2,
                turns: 1,
                dose_s: vec![0.2, 0.2, 0.2],
            },
            Case {
                // Standing on a cell that needs a second: all of it is spent standing.
                name: "stand and spray",
                start: [0.05, 0.05],
                steps: vec![spray(0, 0, 1.0)],
                time_s: 1.0,
                spray_s: 1.0,
                travel_m: 0.0,
                turns: 0,
                dose_s: vec![1.0],
            },
            Case {
                // A 2 m transit: 4 s cruise plus 1 s lost to the ramps, valve closed.
                name: "transit",
                start: [0.05, 0.05],
                steps: vec![pass(20, 0)],
                time_s: 5.0,
                spray_s: 0.0,
                travel_m: 2.0,
                turns: 0,
                dose_s: vec![0.0],
            },
            Case {
                // Two cells needing 0.5 s, capped at 0.2 m/s: 0.4 s ramps over 0.04 m
                // and 0.05 s of cruise put 0.45 s over each, so 0.05 s of standing at
                // each end.
                name: "short lane tops up at its ends",
                start: [0.05, 0.05],
                steps: vec![spray(0, 0, 0.5), spray(1, 0, 0.5)],
                time_s: 0.9 + 0.1,
                spray_s: 1.0,
                travel_m: 0.1,
                turns: 0,
                dose_s: vec![0.5, 0.5],
            },
            Case {
                // A 1 m approach to a cell needing 1 s, whose cap is 0.1 m/s: 1 s up to
                // 0.5 m/s (0.25 m), 0.46 m cruise, 0.8 s down to 0.1 m/s (0.24 m) at
                // the cell's edge, then 0.04 m at 0.1 m/s and 0.2 s to rest: 0.6 s over
                // the cell, and 0.4 s standing to make up the second.
                name: "arrive and top up",
                start: [0.05, 0.05],
                steps: vec![spray(10, 0, 1.0)],
                time_s: 1.0 + 0.46 / 0.5 + 0.8 + 0.6 + 0.4,
                spray_s: 1.0,
                travel_m: 1.0,
                turns: 0,
                dose_s: vec![1.0],
            },
        ];
        for c in cases {
            let sim = simulate(&model(), 0.1, c.start, &c.steps);
            let got = sim.cost;
            let close = |a: f64, b: f64| (a - b).abs() < 1e-9;
            assert!(close(got.time_s, c.time_s), "{}: time {} != {}", c.name, got.time_s, c.time_s);
            assert!(close(got.spray_s, c.spray_s), "{}: spray {} != {}", c.name, got.spray_s, c.spray_s);
            assert!(close(got.liquid_l, 0.001 * c.spray_s), "{}: liquid", c.name);
            assert!(close(got.travel_m, c.travel_m), "{}: travel", c.name);
            assert_eq!(got.turns, c.turns, "{}: turns", c.name);
            // The last step is done when the whole plan is.
            assert!(close(sim.done_s.last().copied().unwrap_or(0.0), c.time_s), "{}: done_s", c.name);
            assert!(sim.done_s.windows(2).all(|w| w[0] <= w[1]), "{}: done_s goes back", c.name);
            for (k, (d, want)) in sim.dose_s.iter().zip(&c.dose_s).enumerate() {
                assert!(close(*d, *want), "{}: dose {k}: {d} != {want}", c.name);
            }
        }
    }
}
