//! Splitting the outstanding needy cells among live cleaners so that their makespans
//! (each one's plan time, travel from where it stands included) balance.
//!
//! Simple on purpose: the cells are cut into contiguous bands along the line the
//! cleaners are spread on, in the cleaners' order along it, sized by estimated work;
//! then each band's share is scaled by how far its cleaner's real makespan is from the
//! mean, re-planned, for a few rounds, keeping the best split seen.

use crate::dose::DoseModel;
use crate::floor::{Floor, RouteStats};
use crate::plans::{proxemap_for, Plan};
use crate::sim::{PlanCost, Step};
use crate::PlanError;

/// Rounds of re-balancing at most.
const ROUNDS: u32 = 8;
/// Stop once the longest makespan is within this fraction of the shortest.
const GOOD_ENOUGH: f64 = 0.03;

/// A cleaner taking part in a split.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cleaner {
    pub pos_map_m: [f64; 2],
    pub model: DoseModel,
}

/// One plan per cleaner, in the order the cleaners were given.
#[derive(Debug, Clone, PartialEq)]
pub struct Split {
    pub plans: Vec<Plan>,
    /// Rounds of planning it took to balance.
    pub rounds: u32,
}

impl Split {
    pub fn makespans_s(&self) -> Vec<f64> {
        self.plans.iter().map(|p| p.cost.time_s).collect()
    }

    /// Longest over shortest makespan among cleaners with work; 1 when at most one has.
    pub fn balance(&self) -> f64 {
        let busy: Vec<f64> = self.makespans_s().into_iter().filter(|&t| t > 0.0).collect();
        let max = busy.iter().copied().fold(0.0, f64::max);
        let min = busy.iter().copied().fold(f64::INFINITY, f64::min);
        if busy.len() < 2 {
            1.0
        } else {
            max / min
        }
    }
}

/// Splits the cells of `need` (spray seconds per cell, 0 = nothing) among `cleaners`;
/// no cell goes to two of them and every needy floor cell goes to one.
pub fn split(floor: &Floor, need: &[f64], cleaners: &[Cleaner]) -> Result<Split, PlanError> {
    let g = *floor.grid();
    if need.len() != g.len() {
        return Err(PlanError::HeatSize { got: need.len(), want: g.len() });
    }
    for c in cleaners {
        c.model.check()?;
    }
    let w = g.width as usize;
    let cells: Vec<usize> = (0..need.len()).filter(|&k| floor.mask()[k] && need[k] > 0.0).collect();
    let pos = |k: usize| g.centre((k % w) as u32, (k / w) as u32);
    if cleaners.len() <= 1 || cells.is_empty() {
        let plans =
            cleaners.iter().map(|c| proxemap_for(floor, &c.model, need, c.pos_map_m)).collect::<Result<Vec<_>, _>>()?;
        return Ok(Split { plans, rounds: 1 });
    }
    let pts: Vec<[f64; 2]> = cleaners.iter().map(|c| c.pos_map_m).collect();
    let spread = pts.iter().flat_map(|a| pts.iter().map(move |b| crate::sim::dist(*a, *b))).fold(0.0, f64::max);
    let axis = if spread > 1.0 {
        principal_axis(&pts)
    } else {
        principal_axis(&cells.iter().map(|&k| pos(k)).collect::<Vec<_>>())
    };
    let along = |p: [f64; 2]| p[0] * axis[0] + p[1] * axis[1];
    let mut sorted = cells.clone();
    sorted.sort_by(|&a, &b| along(pos(a)).total_cmp(&along(pos(b))).then(a.cmp(&b)));
    let mut who: Vec<usize> = (0..cleaners.len()).collect();
    who.sort_by(|&a, &b| along(pts[a]).total_cmp(&along(pts[b])).then(a.cmp(&b)));
    // Work estimate per cell: its spray time or the time to cross it, whichever is longer.
    let mean_top = cleaners.iter().map(|c| c.model.top_speed()).sum::<f64>() / cleaners.len() as f64;
    let work: Vec<f64> = sorted.iter().map(|&k| need[k].max(g.resolution_m / mean_top)).collect();
    let total: f64 = work.iter().sum();
    // Shares in band order (the cleaners sorted along the axis); faster bases take more.
    let mut share: Vec<f64> = who.iter().map(|&c| cleaners[c].model.top_speed()).collect();
    let mut best: Option<(f64, Vec<Plan>)> = None;
    let mut rounds = 0;
    for _ in 0..ROUNDS {
        rounds += 1;
        let sum: f64 = share.iter().sum();
        let mut plans: Vec<Option<Plan>> = vec![None; cleaners.len()];
        let (mut acc, mut from) = (0.0, 0);
        let mut cum_share = 0.0;
        for (band, &c) in who.iter().enumerate() {
            cum_share += share[band] / sum;
            let last = band + 1 == who.len();
            let mut to = from;
            while to < sorted.len() && (last || acc + work[to] / 2.0 <= cum_share * total) {
                acc += work[to];
                to += 1;
            }
            let mut part = vec![0.0; need.len()];
            for &k in &sorted[from..to] {
                part[k] = need[k];
            }
            let cl = &cleaners[c];
            plans[c] =
                Some(if to > from { proxemap_for(floor, &cl.model, &part, cl.pos_map_m)? } else { idle(cl.pos_map_m) });
            from = to;
        }
        let plans: Vec<Plan> = plans.into_iter().flatten().collect();
        let times: Vec<f64> = plans.iter().map(|p| p.cost.time_s).collect();
        let max = times.iter().copied().fold(0.0, f64::max);
        let min = times.iter().copied().fold(f64::INFINITY, f64::min);
        if best.as_ref().is_none_or(|b| max < b.0) {
            best = Some((max, plans));
        }
        if max <= min * (1.0 + GOOD_ENOUGH) {
            break;
        }
        let mean = times.iter().sum::<f64>() / times.len() as f64;
        for (band, &c) in who.iter().enumerate() {
            // Scale each band by how far its makespan is from the mean; at most fourfold a
            // round, since an idle cleaner's makespan is 0.
            share[band] *= (mean / times[c].max(mean * 0.1)).min(4.0);
        }
    }
    let plans = best.map(|b| b.1).unwrap_or_default();
    Ok(Split { plans, rounds })
}

/// A plan with nothing to do.
fn idle(start: [f64; 2]) -> Plan {
    Plan {
        label: "idle".to_string(),
        start_m: start,
        steps: Vec::<Step>::new(),
        cost: PlanCost::default(),
        routes: RouteStats::default(),
    }
}

/// The unit direction along which `pts` spread most, pointing east (or north).
fn principal_axis(pts: &[[f64; 2]]) -> [f64; 2] {
    let n = pts.len().max(1) as f64;
    let mx = pts.iter().map(|p| p[0]).sum::<f64>() / n;
    let my = pts.iter().map(|p| p[1]).sum::<f64>() / n;
    let (mut a, mut b, mut c) = (0.0, 0.0, 0.0);
    for p in pts {
        let (dx, dy) = (p[0] - mx, p[1] - my);
        a += dx * dx;
        b += dx * dy;
        c += dy * dy;
    }
    let theta = 0.5 * (2.0 * b).atan2(a - c);
    let u = [theta.cos(), theta.sin()];
    if u[0] < -1e-12 || (u[0].abs() <= 1e-12 && u[1] < 0.0) {
        [-u[0], -u[1]]
    } else {
        u
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_principal_axis_follows_the_spread() {
        // (points, axis)
        let cases: [(&[[f64; 2]], [f64; 2]); 3] = [
            (&[[1.0, 1.0], [15.0, 1.0]], [1.0, 0.0]),
            (&[[1.0, 9.0], [1.0, 2.0]], [0.0, 1.0]),
            (&[[0.0, 0.0], [3.0, 3.0], [6.0, 6.0]], [0.5f64.sqrt(), 0.5f64.sqrt()]),
        ];
        for (pts, want) in cases {
            let got = principal_axis(pts);
            assert!((got[0] - want[0]).abs() < 1e-9 && (got[1] - want[1]).abs() < 1e-9, "{pts:?}: {got:?}");
        }
    }
}
