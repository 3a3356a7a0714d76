//! The hub's cleaning side on Zenoh: the plan queryable (a live cleaner pulls when idle),
//! the live cleaners from their liveliness tokens, revisions published on the cleaners'
//! plan keys, the lease table written beside the snapshot and taken up by a restored hub,
//! and the `cleaning` object of `report.json`.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use node::Health;
use proto::{keys, CleaningPlan, Format, Limits, PlanRequest};
use site::Site;
use zenoh::query::Query;
use zenoh::sample::SampleKind;

use crate::hub::{lock, Hub, Shared};
use crate::lease::LeaseBook;
use crate::plan::{Planner, Pull};
use crate::record::{Event, Recorder};

/// Sets up the planner of a starting hub: plans numbered from the wall clock in
/// microseconds in this run's epoch and, when the hub was restored from its snapshot,
/// the leases its predecessor wrote beside it taken up (a restored hub honours the
/// leases its cleaners hold). The leases taken up are recorded as the plans they are.
pub(crate) fn start(planner: &mut Planner, config: &crate::Config, restored: bool, rec: &Recorder, health: &Health) {
    planner.lease_file = config.resilience.snapshot.as_deref().map(lease_file);
    if let (Some(path), true) = (planner.lease_file.clone(), restored) {
        match read_leases(&path) {
            Ok(None) => {}
            Ok(Some(book)) => match planner.resume(book) {
                Ok(n) => {
                    health.add("leases_restored", n as u64);
                    tracing::info!(path = %path.display(), leases = n, "Leases taken up");
                }
                Err(why) => refuse_leases(&path, &why, health),
            },
            Err(why) => refuse_leases(&path, &why, health),
        }
    }
    planner.number_plans_from(node::now_ns() / 1000);
    for plan in planner.held_plans() {
        rec.send(Event::Plan { key: keys::plan(&planner.site_id, &plan.cleaner), plan });
    }
    tracing::info!(epoch = planner.epoch(), "Plans numbered in this hub's epoch");
}

/// Where the lease table of the snapshot at `snapshot` lives.
pub fn lease_file(snapshot: &Path) -> PathBuf {
    let mut name = snapshot.as_os_str().to_os_string();
    name.push(".leases");
    PathBuf::from(name)
}

fn read_leases(path: &Path) -> Result<Option<LeaseBook>, String> {
    match std::fs::read(path) {
        Ok(bytes) => serde_json::from_slice(&bytes).map(Some).map_err(|e| e.to_string()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(e.to_string()),
    }
}

fn refuse_leases(path: &Path, why: &str, health: &Health) {
    health.reject("lease_file_corrupt");
    tracing::error!(path = %path.display(), error = %why, "Lease table refused: leases start empty");
}

/// Writes the lease table to a temporary file renamed over `path`.
fn write_leases(path: &Path, book: &LeaseBook) -> anyhow::Result<()> {
    let tmp = path.with_extension("leases.tmp");
    std::fs::write(&tmp, serde_json::to_vec(book)?)?;
    std::fs::rename(&tmp, path)?;
    Ok(())
}

/// Answers a live cleaner's pull with its plan, and publishes the others' revised plans.
/// A cleaner without a liveliness token gets an error reply and no lease, and nothing
/// moves (`plan_not_live`).
pub(crate) async fn answer_plan(
    query: &Query,
    hub: &Shared,
    site: &Site,
    health: &Health,
    session: &zenoh::Session,
    limits: &Limits,
) -> Option<CleaningPlan> {
    let site_id = site.id();
    let cleaner = keys::last_chunk(query.key_expr().as_str()).to_string();
    if !proto::valid_id(&cleaner) {
        health.reject("bad_key");
        return None;
    }
    let req: PlanRequest = match (query.payload(), query.encoding()) {
        (Some(payload), Some(enc)) if !payload.is_empty() => match node::decode_bytes(payload, enc, limits) {
            Ok(r) => r,
            Err(error) => {
                static THROTTLE: node::Throttle = node::Throttle::new();
                if let Some(held_back) = THROTTLE.allow() {
                    tracing::warn!(%cleaner, %error, held_back, "Rejected plan request");
                }
                health.reject(error.reason());
                return None;
            }
        },
        _ => PlanRequest { version: proto::VERSION, cleaner: cleaner.clone(), pos_map_m: None },
    };
    if req.cleaner != cleaner {
        health.reject("source_mismatch");
        return None;
    }
    let live = live_now(session, site_id).await;
    let Some((plan, revised)) = make_plan(hub, &req, &live, site_id).await else {
        health.reject("plan_not_live");
        static THROTTLE: node::Throttle = node::Throttle::new();
        if let Some(held_back) = THROTTLE.allow() {
            tracing::warn!(%cleaner, live = live.len(), held_back, "Plan asked for a cleaner without a liveliness token");
        }
        if let Err(error) = query.reply_err(format!("{cleaner} has no liveliness token: no plan")).await {
            tracing::debug!(%error, "Reply not sent");
        }
        return None;
    };
    health.add("plans_out", 1);
    tracing::info!(%cleaner, plan = plan.plan_id, steps = plan.steps.len(), live = live.len(), "Plan handed out");
    node::reply(query, &keys::plan(site_id, &cleaner), &plan).await;
    publish_revisions(session, revised, site_id, health).await;
    Some(plan)
}

/// Tries to plan without the lock this many times before planning under it.
const PLAN_TRIES: usize = 3;

/// `req`'s plan and the others' revised ones, recorded under the lock that commits
/// them; `None` when `req`'s cleaner is not live. The planning (seconds for a whole floor)
/// runs on a blocking thread on a copy of the need, not under the hub's lock, so frames,
/// progress and queries go on meanwhile; if another split was committed in between, it
/// is planned again.
async fn make_plan(
    hub: &Shared,
    req: &PlanRequest,
    live: &[String],
    site_id: &str,
) -> Option<(CleaningPlan, Vec<CleaningPlan>)> {
    let taken = |h: &mut Hub, plan: CleaningPlan| {
        h.rec.send(Event::Plan { key: keys::plan(site_id, &plan.cleaner), plan: plan.clone() });
        (plan, take_outbox(h, site_id))
    };
    for _ in 0..PLAN_TRIES {
        let job = {
            let mut h = lock(hub);
            let Hub { state, planner, .. } = &mut *h;
            match planner.pull(state, req, live) {
                Pull::Ready(p) => return Some(taken(&mut h, p)),
                Pull::Work(job) => job,
                Pull::NotLive => return None,
            }
        };
        let Ok((job, made)) = tokio::task::spawn_blocking(move || {
            let made = job.run();
            (job, made)
        })
        .await
        else {
            break;
        };
        let mut h = lock(hub);
        let Hub { state, planner, .. } = &mut *h;
        if let Some(p) = planner.pulled(state, req, &job, made) {
            return Some(taken(&mut h, p));
        }
    }
    let mut h = lock(hub);
    let Hub { state, planner, .. } = &mut *h;
    let p = planner.plan(state, req, live)?;
    Some(taken(&mut h, p))
}

/// The cleaners alive now, asked of the liveliness tokens directly.
async fn live_now(session: &zenoh::Session, site_id: &str) -> Vec<String> {
    let mut live = Vec::new();
    if let Ok(replies) =
        session.liveliness().get(keys::cleaners_alive(site_id)).timeout(Duration::from_millis(300)).await
    {
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                if let Some(id) = keys::parse_cleaner_alive(site_id, sample.key_expr().as_str()) {
                    live.push(id);
                }
            }
        }
    }
    live
}

/// The plans the planner revised for cleaners that did not ask, recorded under the
/// caller's lock (the one that committed them), so a replay holds the leases the live
/// hub held when each later report came.
fn take_outbox(h: &mut Hub, site_id: &str) -> Vec<CleaningPlan> {
    let out = std::mem::take(&mut h.planner.outbox);
    for plan in &out {
        h.rec.send(Event::Plan { key: keys::plan(site_id, &plan.cleaner), plan: plan.clone() });
    }
    out
}

/// Publishes revised plans on their cleaners' plan keys.
async fn publish_revisions(session: &zenoh::Session, out: Vec<CleaningPlan>, site_id: &str, health: &Health) {
    for plan in out {
        let key = keys::plan(site_id, &plan.cleaner);
        match node::publish(session, &key, &plan, Format::Postcard).await {
            Ok(()) => {
                health.add("plans_revised", 1);
                tracing::info!(cleaner = %plan.cleaner, plan = plan.plan_id, steps = plan.steps.len(), "Revised plan published");
            }
            Err(error) => tracing::warn!(%key, %error, "Revised plan not published"),
        }
    }
}

/// Follows the cleaners' liveliness and, once a second, revises the plans when one is
/// lost, one without a lease reports work, or a new hot spot appears, and writes the
/// lease table when it changed.
pub(crate) async fn spawn_revisions(
    session: &zenoh::Session,
    hub: Shared,
    site_id: String,
    health: Arc<Health>,
) -> anyhow::Result<tokio::task::JoinHandle<()>> {
    // Deep, and shed rather than block Zenoh's reading of the link (`node::shed`).
    let (on_token, mut tokens) = node::shedding(8192, health.clone(), "liveliness_shed");
    let sub = session
        .liveliness()
        .declare_subscriber(keys::cleaners_alive(&site_id))
        .history(true)
        .callback(on_token)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let session = session.clone();
    Ok(tokio::spawn(async move {
        let _sub = sub;
        let mut live: BTreeSet<String> = BTreeSet::new();
        let mut tick = tokio::time::interval(Duration::from_secs(1));
        // The first tick is at once: give the liveliness history a second to come, or a
        // restored hub would drop every lease it took up.
        tick.tick().await;
        loop {
            tokio::select! {
                sample = tokens.recv() => {
                    let Some(sample) = sample else { break };
                    let Some(id) = keys::parse_cleaner_alive(&site_id, sample.key_expr().as_str()) else { continue };
                    match sample.kind() {
                        SampleKind::Put => live.insert(id),
                        SampleKind::Delete => live.remove(&id),
                    };
                    let now: Vec<String> = live.iter().cloned().collect();
                    lock(&hub).planner.set_live(&now);
                }
                _ = tick.tick() => {
                    let now: Vec<String> = live.iter().cloned().collect();
                    revise(&session, &hub, &site_id, &health, &now).await;
                    write_lease_table(&hub, &health).await;
                }
            }
        }
    }))
}

/// One tick's revision: decided under the lock, planned off it, committed (and recorded)
/// under it again unless a split was committed meanwhile, then published.
async fn revise(session: &zenoh::Session, hub: &Shared, site_id: &str, health: &Health, live: &[String]) {
    let (why, job) = {
        let mut h = lock(hub);
        let Hub { state, planner, .. } = &mut *h;
        set_gauges(health, planner);
        match planner.revising(state, live) {
            Some((why, job)) => (why, job),
            None => return,
        }
    };
    let out = match job {
        Some(job) => match tokio::task::spawn_blocking(move || (job.run(), job)).await {
            Ok((made, job)) => {
                let mut h = lock(hub);
                let Hub { state, planner, .. } = &mut *h;
                if !planner.revised(state, &job, made) {
                    return;
                }
                take_outbox(&mut h, site_id)
            }
            Err(_) => return,
        },
        None => take_outbox(&mut lock(hub), site_id),
    };
    tracing::info!(?why, live = live.len(), "Revising plans");
    publish_revisions(session, out, site_id, health).await;
}

fn set_gauges(health: &Health, planner: &Planner) {
    let t = planner.totals();
    health.set("cells_cleaned", t.cells_cleaned);
    health.set("progress_duplicate", t.duplicate_progress);
    health.set("progress_off_floor", t.off_floor_reports);
    health.set("progress_refused_cells", t.refused_cells);
    health.set("recurring_cells", t.recurring_cells);
    health.set("cleaners_over_limit", planner.ledger.counts.over_limit);
}

/// Writes the lease table beside the snapshot when it changed (taken under the lock,
/// written off it); a failed write is counted and tried again at the next tick.
async fn write_lease_table(hub: &Shared, health: &Arc<Health>) {
    let (path, book) = {
        let mut h = lock(hub);
        let Some(path) = h.planner.lease_file.clone() else { return };
        let Some(book) = h.planner.lease_book() else { return };
        (path, book)
    };
    let p = path.clone();
    let written = tokio::task::spawn_blocking(move || write_leases(&p, &book)).await;
    if let Ok(Err(error)) | Err(error) = written.map_err(anyhow::Error::from) {
        health.add("lease_file_errors", 1);
        tracing::warn!(path = %path.display(), %error, "Lease table not written");
        lock(hub).planner.leases.unwritten();
    }
}

/// The `cleaning` object of `report.json`: the planners on the heat of the whole run
/// (the soiling plus what cleaning removed), with the first cleaner's base, one cleaner
/// against the site's cleaners, and what the live cleaners did.
pub(crate) fn report(site: &Site, hub: &Hub) -> serde_json::Value {
    let planner = &hub.planner;
    // As live plans see it: soiling under `min_soil` is not worth a visit.
    let min_soil = site.config.cleaning.min_soil;
    let heat: Vec<f64> =
        planner.total_heat(&hub.state).into_iter().map(|h| if h >= min_soil { h } else { 0.0 }).collect();
    let first = site.config.cleaners.first().map(|c| c.id.clone()).unwrap_or_default();
    let model = planner.model(&first);
    let mut starts: Vec<[f64; 2]> = site.config.cleaners.iter().map(|c| c.start).collect();
    if starts.is_empty() {
        let g = site.grid;
        starts.push(g.centre(g.width / 2, g.height / 2));
    }
    let totals = planner.totals();
    // What the live plans were made for: the site's nozzle bar, or the one-cell nozzle.
    let live_tool = match planner.tool() {
        Some(t) => serde_json::json!(t),
        None => serde_json::json!("paper-table1"),
    };
    let live = serde_json::json!({
        "tool": live_tool,
        "cells_cleaned": totals.cells_cleaned,
        "cleaning_time_s": totals.cleaning_time_s,
        "liquid_l": totals.liquid_l,
        "plans": totals.plans,
        "revised_plans": totals.revised_plans,
        "duplicate_progress": totals.duplicate_progress,
        "off_floor_reports": totals.off_floor_reports,
        "refused_cells": totals.refused_cells,
        "unknown_cleaner_reports": totals.unknown_cleaner_reports,
        "returned_cells": totals.returned_cells,
        "recurring_cells": totals.recurring_cells,
        "recurrences": totals.recurrences,
        "most_cleaned": totals.most_cleaned,
    });
    let has_heat = heat.iter().any(|h| *h > 0.0);
    match planner::compare(planner.floor(), &model, &heat, &starts).ok().filter(|_| has_heat) {
        Some(c) => serde_json::json!({
            "heat": "dwell over the whole run",
            "tool": "paper-table1",
            "base": { "max_speed_mps": model.max_speed_mps, "accel_mps2": model.accel_mps2 },
            "needy_cells": c.needy_cells,
            "uniform": c.uniform,
            "paper": c.paper,
            "proxemap": c.proxemap,
            "min_dose_ratio": c.min_dose_ratio,
            "makespan_min": { "one_cleaner": c.makespan_one_min, "cleaners": c.makespan_split_min, "n_cleaners": c.cleaners },
            "sprayer": sprayer_report(site, planner.floor(), &heat, &starts),
            "live": live,
        }),
        None => serde_json::json!({ "heat": "none", "live": live }),
    }
}

/// The same heat planned for the site's nozzle bar (`[cleaning.tool]`, the default
/// sprayer when the site plans for `paper-table1`): each planner's time, liquid, time over
/// the lower bound and smallest dose over the need, and `proxemap` shared among the
/// site's cleaners.
fn sprayer_report(site: &Site, floor: &planner::Floor, heat: &[f64], starts: &[[f64; 2]]) -> serde_json::Value {
    let tool = site.config.cleaning.tool.bar();
    let shares: Vec<usize> = if starts.len() > 1 { vec![starts.len()] } else { Vec::new() };
    match planner::swath_compare(floor, &tool, site.config.cleaning.min_heat_fraction, heat, starts, &shares) {
        Ok(c) => serde_json::json!({
            "tool": tool,
            "uniform": c.uniform,
            "paper": c.paper,
            "proxemap": c.proxemap,
            "bound_min": c.bound_min,
            "needy_cells": c.needy_cells,
            "uncovered_cells": c.uncovered_cells,
            "shares": c.shares,
        }),
        Err(e) => serde_json::json!({ "tool": tool, "error": e.to_string() }),
    }
}
