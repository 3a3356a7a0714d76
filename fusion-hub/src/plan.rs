//! Cleaning plans from the soiling map with the `planner` crate: the outstanding needy
//! cells split among the live cleaners so their makespans balance (each one's position
//! and travel counted), each plan a lease on its sprayed cells, revised plans when a
//! cleaner is lost or a new hot spot appears, and progress (deduplicated) closing the loop.
//!
//! Invariant: a cell is in at most one lease. Every split starts from the leases it
//! replaces released, and `planner::split` gives each cell to one cleaner.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;

use planner::{demand, split, Cleaner, DoseModel, Floor, Plan};
use proto::{CleaningPlan, PlanRequest, Progress};
use site::{CleaningConfig, PlannerKind, Site};

use crate::state::HubState;

/// Progress sequence numbers remembered per cleaner for deduplication.
const SEEN_SEQS: usize = 4096;

/// The base assumed for a cleaner that is not in `site.toml`: the robot paper's.
fn unknown_base(cfg: &CleaningConfig) -> DoseModel {
    let d = DoseModel::default();
    DoseModel { turn_s_per_90: cfg.turn_s_per_90, ..DoseModel::new(cfg, d.max_speed_mps, d.accel_mps2) }
}

/// One cleaner's lease: the cells it is to spray, until it stops reporting.
#[derive(Debug, Clone)]
struct Lease {
    plan: CleaningPlan,
    /// Sprayed cells not yet reported done.
    cells: BTreeSet<usize>,
    until_ns: u64,
    /// Whether its cleaner has reported progress on it.
    started: bool,
}

/// What [`Planner::pull`] found: a plan ready to hand out, or planning to do first.
pub enum Pull {
    Ready(CleaningPlan),
    Work(Job),
}

/// A split to plan: the need and the cleaners, copied out of the planner so the
/// seconds of planning need not hold the hub's lock.
pub struct Job {
    who: Vec<String>,
    need: Vec<f64>,
    cleaners: Vec<Cleaner>,
    kind: PlannerKind,
    max_plan_s: f64,
    floor: Arc<Floor>,
    /// [`Planner::splits`] when it was made.
    splits: u64,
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

/// Leases, cleaner positions, deduplicated progress and what cleaning has done.
pub struct Planner {
    cfg: CleaningConfig,
    floor: Arc<Floor>,
    models: BTreeMap<String, DoseModel>,
    positions: BTreeMap<String, [f64; 2]>,
    leases: BTreeMap<String, Lease>,
    next_plan_id: u64,
    /// Splits committed so far: a [`Job`] made before another split was committed is
    /// stale and is made again.
    splits: u64,
    /// Needy cells at the last split: newer ones make a new hot spot.
    known: Vec<bool>,
    seen: BTreeMap<String, BTreeSet<u64>>,
    /// Cleaners reporting work without a lease.
    orphans: BTreeSet<String>,
    /// Latest (litres, seconds, cells) reported per (cleaner, plan).
    reported: BTreeMap<(String, u64), (f64, f64, u32)>,
    /// Times each cell was reported cleaned.
    clean_count: Vec<u32>,
    /// Soiling removed by cleaning, per cell: soil + cleared is all the dwell seen.
    cleared: Vec<f32>,
    /// Revised plans for cleaners that did not ask, to publish on their plan keys.
    pub outbox: Vec<CleaningPlan>,
    pub cells_cleaned: u64,
    pub duplicates: u64,
    /// Positions off the floor and cells off the grid that cleaners reported.
    pub off_floor: u64,
    pub revisions: u64,
    /// Cleanings of a cell that had been cleaned before and was needy again.
    pub recurrences: u64,
}

/// Totals over every cleaner and plan.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CleaningTotals {
    pub cells_cleaned: u64,
    pub cleaning_time_s: f64,
    pub liquid_l: f64,
    pub plans: u64,
    pub revised_plans: u64,
    pub duplicate_progress: u64,
    /// Positions off the floor and cells off the grid in cleaners' reports, not used.
    pub off_floor_reports: u64,
    /// Distinct cells cleaned more than once: heat that keeps coming back.
    pub recurring_cells: u64,
    pub recurrences: u64,
    /// The cells cleaned most often, as (i, j, times), most first, at most five.
    pub most_cleaned: Vec<[u32; 3]>,
}

/// Why the live plans are being revised.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Revision {
    /// A cleaner lost its liveliness or let its lease time out.
    CleanerLost,
    /// New needy cells outside every plan.
    HotSpot,
    /// A cleaner reports cleaning without holding a lease (it resumed a plan after a
    /// restart that its lease did not survive).
    CleanerJoined,
}

impl Planner {
    pub fn new(site: &Site) -> Planner {
        let cfg = site.config.cleaning.clone();
        let models = site.config.cleaners.iter().map(|c| (c.id.clone(), DoseModel::for_cleaner(&cfg, c))).collect();
        let positions = site.config.cleaners.iter().map(|c| (c.id.clone(), c.start)).collect();
        let n = site.grid.len();
        Planner {
            cfg,
            floor: Arc::new(Floor::of_site(site)),
            models,
            positions,
            leases: BTreeMap::new(),
            next_plan_id: 1,
            splits: 0,
            known: vec![false; n],
            seen: BTreeMap::new(),
            orphans: BTreeSet::new(),
            reported: BTreeMap::new(),
            clean_count: vec![0; n],
            cleared: vec![0.0; n],
            outbox: Vec::new(),
            cells_cleaned: 0,
            duplicates: 0,
            off_floor: 0,
            revisions: 0,
            recurrences: 0,
        }
    }

    /// Numbers the plans from `first` on. The live hub starts from the wall clock in
    /// microseconds, so a restarted hub's plans are newer than the ones its predecessor
    /// handed out: a cleaner switches only to a plan numbered above its current one, and
    /// pulls only a plan numbered unlike its last.
    pub fn number_plans_from(&mut self, first: u64) {
        self.next_plan_id = self.next_plan_id.max(first);
    }

    pub fn floor(&self) -> &Floor {
        &self.floor
    }

    /// The dose model of `cleaner`'s base.
    pub fn model(&self, cleaner: &str) -> DoseModel {
        self.models.get(cleaner).copied().unwrap_or_else(|| unknown_base(&self.cfg))
    }

    /// Every bit of dwell the hub has seen: the soiling plus what cleaning removed.
    pub fn total_heat(&self, state: &HubState) -> Vec<f64> {
        state.soil.iter().zip(&self.cleared).map(|(s, c)| f64::from(*s) + f64::from(*c)).collect()
    }

    /// Spray seconds each floor cell needs now by the paper's rule; cells under
    /// `min_soil` need nothing yet.
    fn need(&self, state: &HubState) -> Vec<f64> {
        let heat: Vec<f64> =
            state.soil.iter().map(|&s| if f64::from(s) >= self.cfg.min_soil { f64::from(s) } else { 0.0 }).collect();
        let model = self.models.values().next().copied().unwrap_or_else(|| unknown_base(&self.cfg));
        // Soil is finite and non-negative by construction; an error leaves nothing to do.
        demand(&self.floor, &model, &heat).unwrap_or_else(|_| vec![0.0; heat.len()])
    }

    /// The cleaner holding each leased cell.
    pub fn owners(&self) -> BTreeMap<usize, Vec<String>> {
        let mut out: BTreeMap<usize, Vec<String>> = BTreeMap::new();
        for (c, l) in &self.leases {
            for &k in &l.cells {
                out.entry(k).or_default().push(c.clone());
            }
        }
        out
    }

    /// The plan `cleaner` holds now, if any.
    pub fn lease_of(&self, cleaner: &str) -> Option<&CleaningPlan> {
        self.leases.get(cleaner).map(|l| &l.plan)
    }

    /// Drops the leases of cleaners not in `live` and those timed out; true if any went.
    fn drop_lost(&mut self, now_ns: u64, live: &[String]) -> bool {
        let before = self.leases.len();
        self.leases.retain(|c, l| l.until_ns > now_ns && live.contains(c));
        self.leases.len() != before
    }

    /// Makes `req.cleaner`'s next plan. A plan it was given in someone else's split and
    /// has not started is handed over as it is; otherwise it is idle, its old lease is
    /// released, and the outstanding work, the other live cleaners' unfinished cells
    /// included, is split anew among the live cleaners (the others' changed plans go to
    /// `outbox`).
    pub fn plan(&mut self, state: &HubState, req: &PlanRequest, live: &[String]) -> CleaningPlan {
        loop {
            let job = match self.pull(state, req, live) {
                Pull::Ready(p) => return p,
                Pull::Work(job) => job,
            };
            let made = job.run();
            if let Some(p) = self.pulled(state, req, &job, made) {
                return p;
            }
        }
    }

    /// Where `cleaner` says it is, kept only if it is on (or beside) the floor: a plan
    /// cannot start anywhere else, and one such start would fail the split of every
    /// cleaner. Others are counted in `off_floor`.
    fn place(&mut self, cleaner: &str, p: [f32; 2]) {
        let p = [f64::from(p[0]), f64::from(p[1])];
        if self.floor.snap(p).is_some() {
            self.positions.insert(cleaner.to_string(), p);
        } else {
            self.off_floor += 1;
        }
    }

    /// The cheap first half of [`Planner::plan`], under the hub's lock: the plan itself
    /// when it is ready, or the planning to do, which may run without the lock (it reads
    /// only its own copy of the need). Then [`Planner::pulled`] under the lock again.
    pub fn pull(&mut self, state: &HubState, req: &PlanRequest, live: &[String]) -> Pull {
        let now = state.now_ns;
        if let Some(p) = req.pos_map_m {
            self.place(&req.cleaner, p);
        }
        let mut who: Vec<String> = live.to_vec();
        who.push(req.cleaner.clone());
        who.sort();
        who.dedup();
        self.drop_lost(now, &who);
        let lease_ns = (self.cfg.lease_s * 1e9) as u64;
        if let Some(l) = self.leases.get_mut(&req.cleaner).filter(|l| !l.started) {
            l.until_ns = now + lease_ns;
            return Pull::Ready(l.plan.clone());
        }
        Pull::Work(self.job(state, who))
    }

    /// Takes the plans `job` made for `req`; `None` when another split was committed
    /// since the job was made (the caller makes it again).
    pub fn pulled(&mut self, state: &HubState, req: &PlanRequest, job: &Job, made: Vec<Plan>) -> Option<CleaningPlan> {
        if job.splits != self.splits {
            return None;
        }
        self.leases.remove(&req.cleaner);
        self.orphans.remove(&req.cleaner);
        let mut plans = self.commit(state, &job.who, made);
        let mine = match plans.remove(&req.cleaner) {
            Some(p) => p,
            None => self.empty_plan(&req.cleaner, state.now_ns),
        };
        self.revisions += plans.len() as u64;
        self.outbox.extend(plans.into_values());
        Some(mine)
    }

    /// Revises the live plans when something material changed: a lease holder lost, or
    /// needy cells outside every plan worth `replan_new_work_s`. Changed plans go to
    /// `outbox`.
    pub fn revise(&mut self, state: &HubState, live: &[String]) -> Option<Revision> {
        let (why, job) = self.revising(state, live)?;
        if let Some(job) = job {
            let made = job.run();
            // Nothing ran in between, so the job is current.
            self.revised(state, &job, made);
        }
        Some(why)
    }

    /// The cheap first half of [`Planner::revise`], under the lock: whether to revise,
    /// and the planning to do (none when no cleaner is live); then
    /// [`Planner::revised`].
    pub fn revising(&mut self, state: &HubState, live: &[String]) -> Option<(Revision, Option<Job>)> {
        let lost = self.drop_lost(state.now_ns, live);
        self.orphans.retain(|c| live.contains(c));
        let why = if lost {
            Revision::CleanerLost
        } else if !self.orphans.is_empty() {
            Revision::CleanerJoined
        } else if !self.leases.is_empty() {
            let need = self.need(state);
            let leased = self.owners();
            let fresh: f64 =
                (0..need.len()).filter(|&k| !self.known[k] && !leased.contains_key(&k)).map(|k| need[k]).sum();
            // Material: worth `replan_new_work_s`, and a fifth of the work the plans hold,
            // so a crowd soiling the floor steadily does not revise the plans every tick.
            let held: f64 = leased.keys().map(|&k| need[k]).sum();
            if fresh < self.cfg.replan_new_work_s.max(0.2 * held) {
                return None;
            }
            Revision::HotSpot
        } else {
            return None;
        };
        let mut who = live.to_vec();
        who.sort();
        who.dedup();
        if who.is_empty() {
            self.orphans.clear();
            return Some((why, None));
        }
        Some((why, Some(self.job(state, who))))
    }

    /// Takes the plans a revision's `job` made; false (nothing changed) when another split
    /// was committed since, and the next tick decides again.
    pub fn revised(&mut self, state: &HubState, job: &Job, made: Vec<Plan>) -> bool {
        if job.splits != self.splits {
            return false;
        }
        let orphans = std::mem::take(&mut self.orphans);
        let mut plans = self.commit(state, &job.who, made);
        // A cleaner carrying on with a plan the hub no longer holds, and given nothing
        // now, is told to stop, or it would be revised again at every tick.
        for c in orphans {
            if job.who.contains(&c) && !plans.contains_key(&c) && !self.leases.contains_key(&c) {
                let empty = self.empty_plan(&c, state.now_ns);
                plans.insert(c, empty);
            }
        }
        self.revisions += plans.len() as u64;
        self.outbox.extend(plans.into_values());
        true
    }

    /// The planning for a split among `who`: the work no one outside `who` holds, with
    /// each one's position and base, copied so it can be planned without the lock.
    fn job(&self, state: &HubState, who: Vec<String>) -> Job {
        let mut need = self.need(state);
        // Cells still leased (to cleaners outside `who`) are not anyone else's.
        for (c, l) in &self.leases {
            if !who.contains(c) {
                for &k in &l.cells {
                    need[k] = 0.0;
                }
            }
        }
        let cleaners = who.iter().map(|c| Cleaner { pos_map_m: self.position(c), model: self.model(c) }).collect();
        Job {
            who,
            need,
            cleaners,
            kind: self.cfg.planner,
            max_plan_s: self.cfg.max_plan_s,
            floor: self.floor.clone(),
            splits: self.splits,
        }
    }

    /// Releases the leases of `who` and leases each its part of `made` (the job's plans,
    /// one per cleaner of `who` in order). Cells cleaned since the job was made are
    /// passed, not sprayed. Returns the plans that changed: a cleaner whose cells are the
    /// same keeps its lease and plan.
    fn commit(&mut self, state: &HubState, who: &[String], made: Vec<Plan>) -> BTreeMap<String, CleaningPlan> {
        self.splits += 1;
        let now = state.now_ns;
        let g = state.geom;
        let old: BTreeMap<String, Lease> =
            who.iter().filter_map(|c| self.leases.remove(c).map(|l| (c.clone(), l))).collect();
        let need = self.need(state);
        for (k, n) in need.iter().enumerate() {
            self.known[k] = *n > 0.0;
        }
        // Invariant: a cell is in at most one lease, whatever happened meanwhile.
        let mut taken: BTreeSet<usize> = self.leases.values().flat_map(|l| l.cells.iter().copied()).collect();
        let mut out = BTreeMap::new();
        for (c, mut p) in who.iter().zip(made) {
            let mut cells = BTreeSet::new();
            for st in p.steps.iter_mut().filter(|st| st.spray) {
                let k = g.index(st.cell[0], st.cell[1]);
                let wanted = need[k] > 0.0 || self.cfg.planner != PlannerKind::Proxemap;
                if wanted && !taken.contains(&k) {
                    cells.insert(k);
                } else if !cells.contains(&k) {
                    st.spray = false;
                    st.dwell_s = 0.0;
                }
            }
            taken.extend(cells.iter().copied());
            match old.get(c) {
                Some(l) if l.cells == cells => {
                    self.leases.insert(c.clone(), l.clone());
                    continue;
                }
                Some(_) if cells.is_empty() => {
                    // It had work and has none now: it is told so.
                    let empty = self.empty_plan(c, now);
                    out.insert(c.clone(), empty);
                    continue;
                }
                _ if cells.is_empty() => continue,
                _ => {}
            }
            let plan = CleaningPlan {
                version: proto::VERSION,
                plan_id: self.next_plan_id,
                cleaner: c.clone(),
                stamp_ns: now,
                lease_until_ns: now + (self.cfg.lease_s * 1e9) as u64,
                resolution_m: g.resolution_m,
                steps: p.to_proto_steps(),
            };
            self.next_plan_id += 1;
            self.leases
                .insert(c.clone(), Lease { plan: plan.clone(), cells, until_ns: plan.lease_until_ns, started: false });
            out.insert(c.clone(), plan);
        }
        out
    }

    fn position(&self, c: &str) -> [f64; 2] {
        self.positions.get(c).copied().unwrap_or_else(|| {
            let g = self.floor.grid();
            g.centre(g.width / 2, g.height / 2)
        })
    }

    fn empty_plan(&mut self, cleaner: &str, now: u64) -> CleaningPlan {
        let id = self.next_plan_id;
        self.next_plan_id += 1;
        CleaningPlan {
            version: proto::VERSION,
            plan_id: id,
            cleaner: cleaner.to_string(),
            stamp_ns: now,
            lease_until_ns: now,
            resolution_m: self.floor.grid().resolution_m,
            steps: Vec::new(),
        }
    }

    /// Takes a cleaner's progress once (a re-sent report, same cleaner and `seq`, is
    /// counted and ignored): its finished cells are cleaned and leave its lease, and the
    /// lease is renewed. Returns false for a duplicate.
    pub fn progress(&mut self, state: &mut HubState, p: &Progress) -> bool {
        let seen = self.seen.entry(p.cleaner.clone()).or_default();
        if !seen.insert(p.seq) {
            self.duplicates += 1;
            return false;
        }
        while seen.len() > SEEN_SEQS {
            seen.pop_first();
        }
        self.place(&p.cleaner, p.pos_map_m);
        let g = state.geom;
        let mut cells = Vec::with_capacity(p.cells_done_new.len());
        for &[i, j] in &p.cells_done_new {
            if i >= g.width || j >= g.height {
                self.off_floor += 1;
                continue;
            }
            let k = g.index(i, j);
            if self.clean_count[k] > 0 && f64::from(state.soil[k]) >= self.cfg.min_soil {
                self.recurrences += 1;
            }
            self.clean_count[k] += 1;
            self.cleared[k] += state.soil[k];
            cells.push([i, j]);
        }
        state.cleaned(&cells);
        self.cells_cleaned += cells.len() as u64;
        let lease_s = self.cfg.lease_s;
        match self.leases.get_mut(&p.cleaner) {
            Some(l) => {
                for &[i, j] in &cells {
                    l.cells.remove(&g.index(i, j));
                }
                l.until_ns = state.now_ns + (lease_s * 1e9) as u64;
                l.started |= l.plan.plan_id == p.plan_id;
            }
            None if p.state == proto::CleanerState::Cleaning => {
                self.orphans.insert(p.cleaner.clone());
            }
            None => {}
        }
        let e = self.reported.entry((p.cleaner.clone(), p.plan_id)).or_insert((0.0, 0.0, 0));
        if p.cells_done >= e.2 {
            *e = (f64::from(p.litres_used), f64::from(p.elapsed_s), p.cells_done);
        }
        true
    }

    pub fn totals(&self) -> CleaningTotals {
        let g = self.floor.grid();
        let mut most: Vec<[u32; 3]> = (0..self.clean_count.len())
            .filter(|&k| self.clean_count[k] > 1)
            .map(|k| [(k as u32) % g.width, (k as u32) / g.width, self.clean_count[k]])
            .collect();
        let recurring_cells = most.len() as u64;
        most.sort_by(|a, b| b[2].cmp(&a[2]).then(a.cmp(b)));
        most.truncate(5);
        CleaningTotals {
            cells_cleaned: self.cells_cleaned,
            cleaning_time_s: self.reported.values().map(|r| r.1).sum::<f64>() + 0.0,
            liquid_l: self.reported.values().map(|r| r.0).sum::<f64>() + 0.0,
            plans: self.reported.len() as u64,
            revised_plans: self.revisions,
            duplicate_progress: self.duplicates,
            off_floor_reports: self.off_floor,
            recurring_cells,
            recurrences: self.recurrences,
            most_cleaned: most,
        }
    }
}

#[cfg(test)]
#[path = "plan_tests.rs"]
mod tests;
