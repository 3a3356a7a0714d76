//! The executor: carries out one plan at a time on the base model (the planner's
//! simulator, time-scaled), takes the plans the puller offers at cell boundaries,
//! reports progress into the outbox, and keeps the state file a restarted cleaner
//! resumes from.
//!
//! Plans are told apart by (hub epoch, id): ids only grow within one hub run, and a hub
//! restarted with its clock behind numbers lower than its predecessor did, so a revision
//! from another epoch is always taken.

use std::sync::Arc;
use std::time::{Duration, Instant};

use node::Health;
use planner::DoseModel;
use proto::CleaningPlan;
use site::Site;
use tokio::sync::{mpsc, watch};

use crate::exec::Run;
use crate::outbox;
use crate::puller::Offer;
use crate::state;
use crate::Config;

/// Wall seconds between progress reports while cleaning.
const REPORT_EVERY: Duration = Duration::from_secs(1);

/// Whether `offered` replaces `current`: it is not the plan last taken (`last`, as (hub
/// epoch, id)), and there is no current plan, or it comes from another hub run (epoch),
/// or it is numbered above the current one in the same run.
pub fn takes(current: Option<&CleaningPlan>, last: Option<(u64, u64)>, offered: &CleaningPlan) -> bool {
    last != Some((offered.hub_epoch, offered.plan_id))
        && current.is_none_or(|c| c.hub_epoch != offered.hub_epoch || offered.plan_id > c.plan_id)
}

pub struct Executor {
    id: String,
    site_id: String,
    model: DoseModel,
    pub(crate) spray_l_per_s: f64,
    /// The base a nozzle-bar plan is simulated on (`[cleaning.tool]`).
    bar_model: DoseModel,
    /// The hub's grid, which plans number their cells in.
    pub(crate) grid: site::GridGeometry,
    time_scale: f64,
    state_path: std::path::PathBuf,
    pub(crate) health: Arc<Health>,
    outbox: Arc<outbox::Shared>,
    pub(crate) run: Option<Run>,
    pub(crate) pos: [f64; 2],
    /// Progress sequence numbers only grow, across restarts too: the hub dedupes by them.
    seq: u64,
    /// (hub epoch, id) of the plan last taken.
    last: Option<(u64, u64)>,
}

/// What one turn of the executor did.
enum Turn {
    /// A step was driven; this many simulated seconds.
    Stepped(f64),
    Finished,
    Idle,
}

impl Executor {
    /// This cleaner's base and start from the site, and what it resumes from its state
    /// file (a file that cannot be used is counted as `state_corrupt`).
    pub fn new(config: &Config, site: &Site, health: Arc<Health>) -> Executor {
        let (id, site_id, cleaning) = (&config.id, site.id(), &site.config.cleaning);
        let (start, model) = match site.config.cleaners.iter().find(|c| c.id == *id) {
            Some(c) => (c.start, DoseModel::for_cleaner(cleaning, c)),
            None => {
                tracing::warn!(%id, "Cleaner not in site.toml; the paper's base at the map centre");
                let (g, d) = (site.grid, DoseModel::default());
                (g.centre(g.width / 2, g.height / 2), DoseModel::new(cleaning, d.max_speed_mps, d.accel_mps2))
            }
        };
        let state_path =
            config.state.clone().unwrap_or_else(|| std::env::temp_dir().join(format!("proxemap-{site_id}-{id}.json")));
        let saved =
            state::load(&state_path, site_id, id, node::now_ns(), config.resume_max_s).unwrap_or_else(|error| {
                tracing::warn!(%error, "State file not used");
                health.add("state_corrupt", 1);
                None
            });
        let now_us = node::now_ns() / 1000;
        let run = saved.as_ref().and_then(|s| s.run.clone());
        if let Some(r) = &run {
            tracing::info!(plan = r.plan.plan_id, next = r.next, steps = r.plan.steps.len(), "Resuming plan");
        }
        Executor {
            id: id.clone(),
            site_id: site_id.to_string(),
            model,
            spray_l_per_s: cleaning.spray_l_per_s,
            bar_model: DoseModel::for_tool(cleaning, &cleaning.tool),
            grid: site.grid,
            time_scale: config.time_scale.max(1e-6),
            state_path,
            health,
            outbox: outbox::Shared::new(saved.as_ref().map(|s| s.outbox.clone()).unwrap_or_default()),
            run,
            pos: saved.as_ref().map_or(start, |s| s.pos_map_m),
            seq: saved.as_ref().map_or(now_us, |s| s.seq.max(now_us)),
            last: None,
        }
    }

    pub fn outbox(&self) -> Arc<outbox::Shared> {
        self.outbox.clone()
    }

    /// Executes plans until the puller is gone: offers are taken at cell boundaries, and
    /// `idle` tells the puller where the executor waits for a plan.
    pub async fn run(&mut self, mut offers: mpsc::Receiver<Offer>, idle: watch::Sender<Option<[f64; 2]>>) {
        let (mut anchor, mut sim_s) = (Instant::now(), 0.0f64);
        let mut last_report = Instant::now();
        loop {
            let mut switched = false;
            while let Ok(o) = offers.try_recv() {
                switched |= self.consider(o);
            }
            let waiting = self.run.is_none().then_some(self.pos);
            idle.send_if_modified(|v| std::mem::replace(v, waiting) != waiting);
            match self.turn() {
                Turn::Idle => match offers.recv().await {
                    Some(o) => switched |= self.consider(o),
                    None => return,
                },
                Turn::Stepped(took_s) => {
                    sim_s += took_s;
                    let target = anchor + Duration::from_secs_f64(sim_s / self.time_scale);
                    if target.saturating_duration_since(Instant::now()) >= Duration::from_millis(20) {
                        tokio::time::sleep_until(target.into()).await;
                    }
                    if last_report.elapsed() >= REPORT_EVERY {
                        self.emit();
                        self.save();
                        last_report = Instant::now();
                    }
                }
                Turn::Finished => {}
            }
            if switched {
                (anchor, sim_s) = (Instant::now(), 0.0);
            }
        }
    }

    /// One step of the current plan, or the end of it (reported and saved).
    fn turn(&mut self) -> Turn {
        let Some(r) = self.run.as_mut() else { return Turn::Idle };
        if let Some(did) = r.step(self.spray_l_per_s, &self.grid) {
            self.pos = did.pos_map_m;
            return Turn::Stepped(did.took_s);
        }
        self.emit();
        if let Some(r) = &self.run {
            tracing::info!(
                plan = r.plan.plan_id,
                cells = r.cells_done,
                litres = r.litres,
                elapsed_s = r.elapsed_s,
                "Plan finished"
            );
        }
        self.run = None;
        self.save();
        Turn::Finished
    }

    /// Takes `o` if it replaces the current plan (see [`takes`]); a pulled plan with no
    /// steps is nothing to do. The current plan's last cells are reported first.
    pub(crate) fn consider(&mut self, o: Offer) -> bool {
        let current = self.run.as_ref().map(|r| &r.plan);
        if !takes(current, self.last, &o.plan) || (!o.revised && o.plan.steps.is_empty()) {
            return false;
        }
        if self.run.is_some() {
            self.emit();
        }
        let p = o.plan;
        if o.revised {
            tracing::info!(plan = p.plan_id, epoch = p.hub_epoch, steps = p.steps.len(), "Switching to a revised plan");
            self.health.add("plans_revised", 1);
        } else {
            tracing::info!(plan = p.plan_id, epoch = p.hub_epoch, steps = p.steps.len(), "Executing plan");
            self.health.add("plans", 1);
        }
        self.last = Some((p.hub_epoch, p.plan_id));
        // A nozzle bar rides the base `[cleaning.tool]` describes; the one-cell nozzle
        // this cleaner's own.
        let model = if p.tool.is_some() { self.bar_model } else { self.model };
        self.run = (!p.steps.is_empty()).then(|| Run::new(p, &model, self.pos));
        self.save();
        true
    }

    /// Queues the report of everything since the last one.
    pub(crate) fn emit(&mut self) {
        let Some(r) = self.run.as_mut() else { return };
        self.seq += 1;
        self.outbox.push(r.report(&self.id, self.seq, node::now_ns(), self.pos));
    }

    /// Ends the current plan where it is (its goal ended): the last report says `Done`
    /// with the cells not reached left out, and the state file is written.
    pub(crate) fn end_run(&mut self) {
        if let Some(r) = self.run.as_mut() {
            r.end();
        }
        self.emit();
        if let Some(r) = &self.run {
            tracing::info!(
                plan = r.plan.plan_id,
                cells = r.cells_done,
                of = r.cells_total(),
                litres = r.litres,
                "Plan ended"
            );
        }
        self.run = None;
        self.save();
    }

    /// Writes the state file; a failure is counted (`state_errors`).
    pub fn save(&self) {
        let s = state::Saved {
            site: self.site_id.clone(),
            cleaner: self.id.clone(),
            saved_ns: node::now_ns(),
            pos_map_m: self.pos,
            seq: self.seq,
            run: self.run.clone(),
            outbox: self.outbox.copy(),
        };
        if let Err(error) = state::save(&self.state_path, &s) {
            tracing::warn!(%error, "State not saved");
            self.health.add("state_errors", 1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn from_hub(hub_epoch: u64, plan_id: u64) -> CleaningPlan {
        CleaningPlan {
            version: proto::VERSION,
            plan_id,
            hub_epoch,
            cleaner: "c".into(),
            stamp_ns: 0,
            lease_until_ns: 0,
            resolution_m: 0.1,
            steps: vec![],
            tool: None,
            targets: vec![],
        }
    }

    #[test]
    fn a_restarted_hubs_revision_is_taken_whatever_its_id() {
        let held = from_hub(7, 1_700_000_000_000_000);
        let last = Some((held.hub_epoch, held.plan_id));
        // (offered, taken): a hub restarted with its clock behind numbers lower.
        let cases = [
            (from_hub(9, 1_699_999_000_000_000), true),
            (from_hub(9, held.plan_id), true),
            (from_hub(7, held.plan_id + 1), true),
            (from_hub(7, held.plan_id - 1), false),
            (from_hub(7, held.plan_id), false),
            // A plan resumed from a state file written before epochs has epoch 0.
            (from_hub(0, held.plan_id - 1), true),
        ];
        for (offered, want) in cases {
            assert_eq!(takes(Some(&held), last, &offered), want, "{offered:?}");
        }
        // Idle: anything but the plan last taken.
        assert!(takes(None, last, &from_hub(7, 1)));
        assert!(!takes(None, last, &held));
    }
}
