//! Cleaning plans from the soiling map with the `planner` crate: the outstanding needy
//! cells split among the live cleaners so their makespans balance (each one's position
//! and travel counted), each plan a lease on its sprayed cells (`lease.rs`), revised plans
//! when a cleaner is lost or a new hot spot appears, and progress, checked against its
//! sender's lease and accounted once (`plan_progress.rs`, books in `ledger.rs`), closing
//! the loop.
//!
//! Invariant: a cell is in at most one lease. Every split starts from the leases it
//! replaces released, and `planner::split` gives each cell to one cleaner. Only live
//! cleaners (a liveliness token) are planned for.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;

use planner::{demand, swath_need, Cleaner, DoseModel, Floor};
use proto::{CleaningPlan, PlanRequest};
use site::{CleaningConfig, PlannerKind, Site, ToolConfig, ToolProfile};

pub use crate::job::{Job, Made};
use crate::lease::{LeaseBook, Leases};
use crate::ledger::Ledger;
use crate::state::HubState;
pub use progress::{CleaningTotals, ProgressRefused};

#[path = "plan_progress.rs"]
mod progress;

/// The base assumed for a cleaner that is not in `site.toml`: the robot paper's.
fn unknown_base(cfg: &CleaningConfig) -> DoseModel {
    let d = DoseModel::default();
    DoseModel { turn_s_per_90: cfg.turn_s_per_90, ..DoseModel::new(cfg, d.max_speed_mps, d.accel_mps2) }
}

/// What [`Planner::pull`] found: a plan ready to hand out, planning to do first, or a
/// cleaner that is not live (it gets nothing, and nothing moves).
pub enum Pull {
    Ready(CleaningPlan),
    Work(Job),
    NotLive,
}

/// Splits, leases and what cleaning has done.
pub struct Planner {
    pub(crate) site_id: String,
    cfg: CleaningConfig,
    /// The nozzle bar live plans are made for; `None` for the paper's one-cell nozzle.
    tool: Option<ToolConfig>,
    floor: Arc<Floor>,
    models: BTreeMap<String, DoseModel>,
    pub(crate) leases: Leases,
    pub(crate) ledger: Ledger,
    /// Splits committed so far: a [`Job`] made before another split was committed is
    /// stale and is made again.
    splits: u64,
    /// Needy cells at the last split: newer ones make a new hot spot.
    known: Vec<bool>,
    /// Cleaners reporting work on a plan the hub does not hold for them.
    orphans: BTreeSet<String>,
    /// Revised plans for cleaners that did not ask, to publish on their plan keys.
    pub outbox: Vec<CleaningPlan>,
    pub revisions: u64,
    /// Plan queries from cleaners without a liveliness token.
    pub not_live: u64,
    /// Where the lease table is written (beside the snapshot), if anywhere.
    pub(crate) lease_file: Option<std::path::PathBuf>,
}

/// Why the live plans are being revised.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Revision {
    /// A cleaner lost its liveliness or let its lease time out.
    CleanerLost,
    /// New needy cells outside every plan.
    HotSpot,
    /// A cleaner reports cleaning on a plan the hub does not hold for it (it resumed a
    /// plan after a restart that its lease did not survive).
    CleanerJoined,
}

impl Planner {
    pub fn new(site: &Site) -> Planner {
        let cfg = site.config.cleaning.clone();
        let models = site.config.cleaners.iter().map(|c| (c.id.clone(), DoseModel::for_cleaner(&cfg, c))).collect();
        let tool = (cfg.tool.profile == ToolProfile::Sprayer).then(|| cfg.tool.clone());
        Planner {
            site_id: site.id().to_string(),
            tool,
            cfg,
            floor: Arc::new(Floor::of_site(site)),
            models,
            leases: Leases::new(),
            ledger: Ledger::new(site),
            splits: 0,
            known: vec![false; site.grid.len()],
            orphans: BTreeSet::new(),
            outbox: Vec::new(),
            revisions: 0,
            not_live: 0,
            lease_file: None,
        }
    }

    /// Numbers this hub's plans from `first` on (the live hub starts from the wall clock
    /// in microseconds). A cleaner tells plans apart by (epoch, id): ids only grow within
    /// this hub's epoch, whatever a predecessor's clock said.
    pub fn number_plans_from(&mut self, first: u64) {
        self.leases.number_from(first);
    }

    /// This hub run's epoch, in every plan it makes.
    pub fn epoch(&self) -> u64 {
        self.leases.epoch()
    }

    pub fn floor(&self) -> &Floor {
        &self.floor
    }

    /// The nozzle bar live plans are made for; `None` for the paper's one-cell nozzle.
    pub fn tool(&self) -> Option<&ToolConfig> {
        self.tool.as_ref()
    }

    fn lease_ns(&self) -> u64 {
        (self.cfg.lease_s * 1e9) as u64
    }

    /// The dose model of `cleaner`'s base.
    pub fn model(&self, cleaner: &str) -> DoseModel {
        self.models.get(cleaner).copied().unwrap_or_else(|| unknown_base(&self.cfg))
    }

    /// Every bit of dwell the hub has seen: the soiling plus what cleaning removed.
    pub fn total_heat(&self, state: &HubState) -> Vec<f64> {
        self.ledger.total_heat(state)
    }

    /// Spray seconds each floor cell needs now by the paper's rule; cells under
    /// `min_soil` need nothing yet.
    fn need(&self, state: &HubState) -> Vec<f64> {
        let heat = self.heat(state);
        let model = self.models.values().next().copied().unwrap_or_else(|| unknown_base(&self.cfg));
        // Soil is finite and non-negative by construction; an error leaves nothing to do.
        demand(&self.floor, &model, &heat).unwrap_or_else(|_| vec![0.0; heat.len()])
    }

    /// The soiling worth a visit: cells under `min_soil` hold none yet.
    fn heat(&self, state: &HubState) -> Vec<f64> {
        state.soil.iter().map(|&s| if f64::from(s) >= self.cfg.min_soil { f64::from(s) } else { 0.0 }).collect()
    }

    /// What the job plans against: for the nozzle bar the litres per square metre each
    /// cell needs, else [`Planner::need`]'s spray seconds.
    fn job_need(&self, state: &HubState) -> Vec<f64> {
        match &self.tool {
            Some(tool) => swath_need(&self.floor, tool, self.cfg.min_heat_fraction, &self.heat(state))
                .unwrap_or_else(|_| vec![0.0; self.floor.grid().len()]),
            None => self.need(state),
        }
    }

    /// The cleaner holding each leased cell.
    pub fn owners(&self) -> BTreeMap<usize, Vec<String>> {
        self.leases.owners()
    }

    /// The plan `cleaner` holds now, if any.
    pub fn lease_of(&self, cleaner: &str) -> Option<&CleaningPlan> {
        self.leases.get(cleaner).map(|l| &l.plan)
    }

    /// Takes the live cleaners (their liveliness tokens); returns the ones planned for:
    /// site.toml's and a bounded number of others (`ledger::MAX_OTHER_CLEANERS`).
    pub fn set_live(&mut self, live: &[String]) -> Vec<String> {
        let leases = &self.leases;
        self.ledger.set_live(live, |c| leases.holds(c))
    }

    /// Makes `req.cleaner`'s next plan; `None` when it is not live. A plan it was given
    /// in someone else's split and has not started is handed over as it is; otherwise it
    /// is idle, its old lease is released, and the outstanding work, the other live
    /// cleaners' unfinished cells included, is split anew among the live cleaners (the
    /// others' changed plans go to `outbox`).
    pub fn plan(&mut self, state: &HubState, req: &PlanRequest, live: &[String]) -> Option<CleaningPlan> {
        loop {
            let job = match self.pull(state, req, live) {
                Pull::Ready(p) => return Some(p),
                Pull::Work(job) => job,
                Pull::NotLive => return None,
            };
            let made = job.run();
            if let Some(p) = self.pulled(state, req, &job, made) {
                return Some(p);
            }
        }
    }

    /// The cheap first half of [`Planner::plan`], under the hub's lock: the plan itself
    /// when it is ready, or the planning to do, which may run without the lock (it reads
    /// only its own copy of the need). Then [`Planner::pulled`] under the lock again. A
    /// cleaner that is not live (or one over `ledger::MAX_OTHER_CLEANERS` not in the site)
    /// gets [`Pull::NotLive`] and changes nothing but a count.
    pub fn pull(&mut self, state: &HubState, req: &PlanRequest, live: &[String]) -> Pull {
        // `live` is this query's look at the tokens: it may take the asker in, but only the
        // liveliness subscriber's view ([`Planner::set_live`]) lets cleaners go.
        if !live.contains(&req.cleaner) || !self.ledger.admit_live(&req.cleaner) {
            self.not_live += 1;
            return Pull::NotLive;
        }
        let who = self.ledger.plannable(live);
        if let Some(p) = req.pos_map_m {
            self.ledger.place(&req.cleaner, p, &self.floor);
        }
        self.leases.drop_lost(state.now_ns, &who);
        if let Some(p) = self.leases.ready(&req.cleaner, state.now_ns.saturating_add(self.lease_ns())) {
            return Pull::Ready(p);
        }
        Pull::Work(self.job(state, who))
    }

    /// Takes the plans `job` made for `req`; `None` when another split was committed
    /// since the job was made (the caller makes it again).
    pub fn pulled(&mut self, state: &HubState, req: &PlanRequest, job: &Job, made: Vec<Made>) -> Option<CleaningPlan> {
        if job.splits != self.splits {
            return None;
        }
        self.leases.release(&req.cleaner);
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
        let who = self.set_live(live);
        let lost = self.leases.drop_lost(state.now_ns, &who);
        self.orphans.retain(|c| who.contains(c));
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
        if who.is_empty() {
            self.orphans.clear();
            return Some((why, None));
        }
        Some((why, Some(self.job(state, who))))
    }

    /// Takes the plans a revision's `job` made; false (nothing changed) when another split
    /// was committed since, and the next tick decides again.
    pub fn revised(&mut self, state: &HubState, job: &Job, made: Vec<Made>) -> bool {
        if job.splits != self.splits {
            return false;
        }
        let orphans = std::mem::take(&mut self.orphans);
        let mut plans = self.commit(state, &job.who, made);
        // A cleaner carrying on with a plan the hub does not hold for it is sent the
        // plan it does hold, or told to stop, or it would be revised again at every tick.
        for c in orphans.iter().filter(|c| job.who.contains(c)) {
            if plans.contains_key(c) {
                continue;
            }
            let plan = match self.leases.get(c) {
                Some(l) => l.plan.clone(),
                None => self.empty_plan(c, state.now_ns),
            };
            plans.insert(c.clone(), plan);
        }
        self.revisions += plans.len() as u64;
        self.outbox.extend(plans.into_values());
        true
    }

    /// The planning for a split among `who`: the work no one outside `who` holds, with
    /// each one's position and base, copied so it can be planned without the lock.
    fn job(&self, state: &HubState, who: Vec<String>) -> Job {
        let mut need = self.job_need(state);
        // Cells still leased (to cleaners outside `who`) are not anyone else's.
        for k in self.leases.held_outside(&who) {
            need[k] = 0.0;
        }
        let cleaners = who
            .iter()
            .map(|c| Cleaner { pos_map_m: self.ledger.position(c, &self.floor), model: self.model(c) })
            .collect();
        Job {
            who,
            need,
            cleaners,
            kind: self.cfg.planner,
            tool: self.tool.clone(),
            max_plan_s: self.cfg.max_plan_s,
            floor: self.floor.clone(),
            splits: self.splits,
        }
    }

    /// Releases the leases of `who` and leases each its part of `made` (the job's plans,
    /// one per cleaner of `who` in order). Cells cleaned since the job was made are
    /// passed, not sprayed. Returns the plans that changed: a cleaner whose cells are the
    /// same keeps its lease and plan.
    fn commit(&mut self, state: &HubState, who: &[String], made: Vec<Made>) -> BTreeMap<String, CleaningPlan> {
        self.splits += 1;
        let now = state.now_ns;
        let g = state.geom;
        let old: BTreeMap<String, crate::lease::Lease> =
            who.iter().filter_map(|c| self.leases.take(c).map(|l| (c.clone(), l))).collect();
        let need = self.need(state);
        for (k, n) in need.iter().enumerate() {
            self.known[k] = *n > 0.0;
        }
        // Invariant: a cell is in at most one lease, whatever happened meanwhile.
        let mut taken = self.leases.taken();
        let mut out = BTreeMap::new();
        let mut made = made.into_iter();
        for c in who {
            let mut cells = BTreeSet::new();
            // The plan on the wire's terms, the cells no one else holds.
            let p = made.next().map(|m| match m {
                Made::Cell(mut p) => {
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
                    (p.to_proto_steps(), None, Vec::new())
                }
                Made::Bar(mut p) => {
                    // The bar still passes over a cell someone else holds: it is not
                    // this plan's to clean, only its to spray.
                    p.targets.retain(|&(k, _)| need[k] > 0.0 && !taken.contains(&k) && cells.insert(k));
                    let targets = p.proto_targets(&self.floor);
                    (p.steps, Some(p.tool), targets)
                }
            });
            taken.extend(cells.iter().copied());
            match (old.get(c), p) {
                (Some(l), _) if l.cells == cells => self.leases.restore_lease(c, l.clone()),
                (Some(l), _) if cells.is_empty() => {
                    // It had work and has none now: it is told so.
                    self.leases.retire(c, l);
                    let empty = self.empty_plan(c, now);
                    out.insert(c.clone(), empty);
                }
                (_, None) => {}
                (_, Some(_)) if cells.is_empty() => {}
                (l, Some(p)) => {
                    if let Some(l) = l {
                        self.leases.retire(c, l);
                    }
                    let (hub_epoch, plan_id) = self.leases.next_plan();
                    let (steps, tool, targets) = p;
                    let plan = CleaningPlan {
                        version: proto::VERSION,
                        plan_id,
                        hub_epoch,
                        cleaner: c.clone(),
                        stamp_ns: now,
                        lease_until_ns: now.saturating_add(self.lease_ns()),
                        resolution_m: g.resolution_m,
                        steps,
                        tool,
                        targets,
                    };
                    self.leases.grant(plan.clone(), cells, plan.lease_until_ns);
                    out.insert(c.clone(), plan);
                }
            }
        }
        out
    }

    fn empty_plan(&mut self, cleaner: &str, now: u64) -> CleaningPlan {
        let (hub_epoch, plan_id) = self.leases.next_plan();
        CleaningPlan {
            version: proto::VERSION,
            plan_id,
            hub_epoch,
            cleaner: cleaner.to_string(),
            stamp_ns: now,
            lease_until_ns: now,
            resolution_m: self.floor.grid().resolution_m,
            steps: Vec::new(),
            tool: None,
            targets: Vec::new(),
        }
    }

    /// The lease table to write, when it changed since last taken.
    pub fn lease_book(&mut self) -> Option<LeaseBook> {
        self.leases.book(&self.site_id, self.floor.grid().len())
    }

    /// Takes up a predecessor's lease table (see `lease.rs`); returns the leases.
    pub fn resume(&mut self, book: LeaseBook) -> Result<usize, String> {
        let g = *self.floor.grid();
        self.leases.resume(book, &self.site_id, &g)
    }

    /// The plans of every lease held.
    pub fn held_plans(&self) -> Vec<CleaningPlan> {
        self.leases.plans().cloned().collect()
    }

    /// Holds `plan` as the live hub did when it handed it out (a replay of a recording).
    pub fn adopt(&mut self, state: &HubState, plan: CleaningPlan) {
        let lease_ns = self.lease_ns();
        self.leases.adopt(plan, &state.geom, state.now_ns, lease_ns);
    }
}

#[cfg(test)]
#[path = "plan_tests.rs"]
mod tests;
