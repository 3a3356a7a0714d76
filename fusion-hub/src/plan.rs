//! Cleaning plans: dwell in proportion to soiling (the hottest cell gets the uniform
//! per-cell time), zig-zag over the needy free cells, the work split among live cleaners,
//! each plan a lease on its cells.

use std::collections::{BTreeMap, HashMap};

use proto::{CleaningPlan, PlanRequest, PlanStep, Progress};
use site::CleaningConfig;

use crate::state::HubState;

#[derive(Debug, Clone)]
struct Lease {
    cleaner: String,
    until_ns: u64,
}

/// Leases, and what the cleaners have reported doing.
#[derive(Debug, Default)]
pub struct Planner {
    cfg: CleaningConfig,
    leases: HashMap<usize, Lease>,
    next_plan_id: u64,
    /// Latest (litres, seconds, cells) reported per (cleaner, plan).
    reported: BTreeMap<(String, u64), (f64, f64, u64)>,
    pub cells_cleaned: u64,
}

/// Totals over every cleaner and plan.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct CleaningTotals {
    pub cells_cleaned: u64,
    pub cleaning_time_s: f64,
    pub liquid_l: f64,
    pub plans: u64,
}

impl Planner {
    pub fn new(cfg: CleaningConfig) -> Planner {
        Planner { cfg, next_plan_id: 1, ..Default::default() }
    }

    /// Drops expired leases and the previous leases of `cleaner`, which is asking again.
    fn release(&mut self, now_ns: u64, cleaner: &str) {
        self.leases.retain(|_, l| l.until_ns > now_ns && l.cleaner != cleaner);
    }

    /// The cleaners that hold a live lease.
    fn busy(&self) -> Vec<&str> {
        let mut v: Vec<&str> = self.leases.values().map(|l| l.cleaner.as_str()).collect();
        v.sort_unstable();
        v.dedup();
        v
    }

    /// Makes `req.cleaner`'s next plan. `live` lists the cleaners whose liveliness token
    /// is up; the unleased work is split evenly among the idle ones and the requester
    /// gets the band nearest to it.
    pub fn plan(&mut self, state: &HubState, req: &PlanRequest, live: &[String], speed_mps: f64) -> CleaningPlan {
        let now = state.now_ns;
        self.release(now, &req.cleaner);
        let g = state.geom;
        let max_soil = state.soil.iter().zip(&state.free).filter(|(_, f)| **f).map(|(s, _)| *s).fold(0.0f32, f32::max);
        let dwell = |k: usize| -> Option<f32> {
            let s = state.soil[k];
            let needy = state.free[k]
                && max_soil > 0.0
                && f64::from(s) >= self.cfg.min_soil
                && f64::from(s / max_soil) >= self.cfg.min_heat_fraction;
            needy.then(|| (self.cfg.uniform_cell_s as f32) * s / max_soil)
        };
        // Work per row: spray time plus the time to cross the cell.
        let cross_s = (g.resolution_m / speed_mps.max(1e-3)) as f32;
        let rows: Vec<f32> = (0..g.height)
            .map(|j| {
                (0..g.width)
                    .map(|i| g.index(i, j))
                    .filter(|k| !self.leases.contains_key(k))
                    .filter_map(|k| dwell(k).map(|d| d + cross_s))
                    .sum()
            })
            .collect();
        let busy = self.busy();
        let mut idle: Vec<&str> = live.iter().map(String::as_str).filter(|c| !busy.contains(c)).collect();
        if !idle.contains(&req.cleaner.as_str()) {
            idle.push(&req.cleaner);
        }
        let bands = split_rows(&rows, idle.len());
        let pos = req.pos_map_m.map(|p| [f64::from(p[0]), f64::from(p[1])]).unwrap_or(g.centre(0, 0));
        let row_y = |j: u32| g.centre(0, j)[1];
        let band = bands
            .iter()
            .filter(|(a, b)| a < b)
            .min_by(|x, y| {
                let d = |&(a, b): &(u32, u32)| (pos[1] - (row_y(a) + row_y(b - 1)) / 2.0).abs();
                d(x).total_cmp(&d(y))
            })
            .copied()
            .unwrap_or((0, 0));
        // Zig-zag from the band's end nearest to the cleaner.
        let mut order: Vec<u32> = (band.0..band.1).collect();
        if (pos[1] - row_y(band.1.saturating_sub(1))).abs() < (pos[1] - row_y(band.0)).abs() {
            order.reverse();
        }
        let mut left_to_right = (pos[0] - g.centre(0, 0)[0]).abs() <= (pos[0] - g.centre(g.width - 1, 0)[0]).abs();
        let until_ns = now + (self.cfg.lease_s * 1e9) as u64;
        let mut steps: Vec<PlanStep> = Vec::new();
        // Plans are kept short so that the next pull follows the soiling as it is then.
        let (mut plan_s, mut at) = (0.0f64, pos);
        'rows: for j in order {
            let cols: Vec<u32> = if left_to_right { (0..g.width).collect() } else { (0..g.width).rev().collect() };
            let before = steps.len();
            for i in cols {
                let k = g.index(i, j);
                if self.leases.contains_key(&k) {
                    continue;
                }
                if let Some(d) = dwell(k) {
                    let [x, y] = g.centre(i, j);
                    plan_s += (x - at[0]).hypot(y - at[1]) / speed_mps.max(1e-3) + f64::from(d);
                    at = [x, y];
                    if plan_s > self.cfg.max_plan_s && !steps.is_empty() {
                        break 'rows;
                    }
                    steps.push(PlanStep {
                        cell: [i, j],
                        pos_map_m: [x as f32, y as f32],
                        dwell_s: d,
                        speed_mps: speed_mps as f32,
                    });
                    self.leases.insert(k, Lease { cleaner: req.cleaner.clone(), until_ns });
                }
            }
            if steps.len() > before {
                left_to_right = !left_to_right;
            }
        }
        let plan_id = self.next_plan_id;
        self.next_plan_id += 1;
        CleaningPlan {
            version: proto::VERSION,
            plan_id,
            cleaner: req.cleaner.clone(),
            stamp_ns: now,
            lease_until_ns: until_ns,
            resolution_m: g.resolution_m,
            steps,
        }
    }

    /// Takes a cleaner's progress: its finished cells are cleaned and leave the lease.
    pub fn progress(&mut self, state: &mut HubState, p: &Progress) {
        state.cleaned(&p.cells_done_new);
        for &[i, j] in &p.cells_done_new {
            if i < state.geom.width && j < state.geom.height {
                let k = state.geom.index(i, j);
                if self.leases.get(&k).is_some_and(|l| l.cleaner == p.cleaner) {
                    self.leases.remove(&k);
                }
            }
        }
        self.cells_cleaned += p.cells_done_new.len() as u64;
        self.reported.insert(
            (p.cleaner.clone(), p.plan_id),
            (f64::from(p.litres_used), f64::from(p.elapsed_s), u64::from(p.cells_done)),
        );
    }

    pub fn totals(&self) -> CleaningTotals {
        CleaningTotals {
            cells_cleaned: self.cells_cleaned,
            cleaning_time_s: self.reported.values().map(|r| r.1).sum::<f64>() + 0.0,
            liquid_l: self.reported.values().map(|r| r.0).sum::<f64>() + 0.0,
            plans: self.reported.len() as u64,
        }
    }
}

/// Splits rows into `n` contiguous bands [a, b) of about equal total work.
fn split_rows(work: &[f32], n: usize) -> Vec<(u32, u32)> {
    let n = n.max(1);
    let total: f32 = work.iter().sum();
    let mut bands = Vec::with_capacity(n);
    let mut start = 0u32;
    let mut acc = 0.0f32;
    for (j, w) in work.iter().enumerate() {
        acc += w;
        let target = total * (bands.len() + 1) as f32 / n as f32;
        if acc >= target && bands.len() + 1 < n {
            bands.push((start, j as u32 + 1));
            start = j as u32 + 1;
        }
    }
    bands.push((start, work.len() as u32));
    bands
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_split_into_balanced_contiguous_bands() {
        type Case<'a> = (&'a [f32], usize, Vec<(u32, u32)>);
        let cases: [Case; 3] = [
            (&[1.0, 1.0, 1.0, 1.0], 2, vec![(0, 2), (2, 4)]),
            (&[0.0, 4.0, 0.0, 1.0, 1.0, 1.0, 1.0], 2, vec![(0, 2), (2, 7)]),
            (&[1.0, 1.0, 1.0], 1, vec![(0, 3)]),
        ];
        for (work, n, want) in cases {
            assert_eq!(split_rows(work, n), want, "{work:?} / {n}");
        }
    }
}
