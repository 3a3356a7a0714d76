//! The hub's cleaning side on Zenoh: the plan queryable (a cleaner pulls when idle),
//! the live cleaners from their liveliness tokens, revisions published on the cleaners'
//! plan keys, and the `cleaning` object of `report.json`.

use std::collections::BTreeSet;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use node::Health;
use proto::{keys, CleaningPlan, Format, Limits, PlanRequest};
use site::Site;
use zenoh::query::Query;
use zenoh::sample::SampleKind;

use crate::plan::Pull;
use crate::record::Event;
use crate::serve::{lock, Hub, Shared};

/// The cleaners whose liveliness tokens are up, as the liveliness subscriber sees them.
pub(crate) type Live = Arc<Mutex<BTreeSet<String>>>;

/// Answers a cleaner's pull with its plan, and publishes the others' revised plans.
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
                tracing::warn!(%cleaner, %error, "Rejected plan request");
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
    let plan = make_plan(hub, &req, &live, &keys::plan(site_id, &cleaner)).await;
    health.add("plans_out", 1);
    tracing::info!(%cleaner, plan = plan.plan_id, steps = plan.steps.len(), live = live.len(), "Plan handed out");
    node::reply(query, &keys::plan(site_id, &cleaner), &plan).await;
    publish_revisions(session, hub, site_id, health).await;
    Some(plan)
}

/// Tries to plan without the lock this many times before planning under it.
const PLAN_TRIES: usize = 3;

/// `req`'s plan, recorded on `key` under the lock that commits it. The planning (seconds
/// for a whole floor) runs on a blocking thread on a copy of the need, not under the
/// hub's lock, so frames, progress and queries go on meanwhile; if another split was
/// committed in between, it is planned again.
async fn make_plan(hub: &Shared, req: &PlanRequest, live: &[String], key: &str) -> CleaningPlan {
    let taken = |h: &mut Hub, plan: CleaningPlan| {
        h.rec.send(Event::Plan { key: key.to_string(), plan: plan.clone() });
        plan
    };
    for _ in 0..PLAN_TRIES {
        let job = {
            let mut h = lock(hub);
            let Hub { state, planner, .. } = &mut *h;
            match planner.pull(state, req, live) {
                Pull::Ready(p) => return taken(&mut h, p),
                Pull::Work(job) => job,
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
            return taken(&mut h, p);
        }
    }
    let mut h = lock(hub);
    let Hub { state, planner, .. } = &mut *h;
    let p = planner.plan(state, req, live);
    taken(&mut h, p)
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

/// Publishes the plans the planner revised for cleaners that did not ask.
async fn publish_revisions(session: &zenoh::Session, hub: &Shared, site_id: &str, health: &Health) {
    let out = {
        let mut h = lock(hub);
        let out = std::mem::take(&mut h.planner.outbox);
        // Revised plans go on the wire too: recorded like the pulled ones.
        for plan in &out {
            h.rec.send(Event::Plan { key: keys::plan(site_id, &plan.cleaner), plan: plan.clone() });
        }
        out
    };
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
/// lost, one without a lease reports work, or a new hot spot appears.
pub(crate) async fn spawn_revisions(
    session: &zenoh::Session,
    hub: Shared,
    site_id: String,
    health: Arc<Health>,
) -> anyhow::Result<tokio::task::JoinHandle<()>> {
    let live: Live = Arc::default();
    let sub = session
        .liveliness()
        .declare_subscriber(keys::cleaners_alive(&site_id))
        .history(true)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let session = session.clone();
    Ok(tokio::spawn(async move {
        let mut tick = tokio::time::interval(Duration::from_secs(1));
        loop {
            tokio::select! {
                sample = sub.recv_async() => {
                    let Ok(sample) = sample else { break };
                    let Some(id) = keys::parse_cleaner_alive(&site_id, sample.key_expr().as_str()) else { continue };
                    let mut l = live.lock().unwrap_or_else(|p| p.into_inner());
                    match sample.kind() {
                        SampleKind::Put => l.insert(id),
                        SampleKind::Delete => l.remove(&id),
                    };
                }
                _ = tick.tick() => {
                    let now: Vec<String> = live.lock().unwrap_or_else(|p| p.into_inner()).iter().cloned().collect();
                    let (why, job) = {
                        let mut h = lock(&hub);
                        let Hub { state, planner, .. } = &mut *h;
                        let t = planner.totals();
                        health.set("cells_cleaned", t.cells_cleaned);
                        health.set("progress_duplicate", t.duplicate_progress);
                        health.set("progress_off_floor", t.off_floor_reports);
                        health.set("recurring_cells", t.recurring_cells);
                        match planner.revising(state, &now) {
                            Some((why, job)) => (Some(why), job),
                            None => (None, None),
                        }
                    };
                    // The planning runs off the lock, as a pull's does; a split committed
                    // meanwhile makes this one stale, and the next tick decides again.
                    let why = match job {
                        Some(job) => match tokio::task::spawn_blocking(move || { let made = job.run(); (job, made) }).await {
                            Ok((job, made)) => {
                                let mut h = lock(&hub);
                                let Hub { state, planner, .. } = &mut *h;
                                planner.revised(state, &job, made).then_some(why).flatten()
                            }
                            Err(_) => None,
                        },
                        None => why,
                    };
                    if let Some(why) = why {
                        tracing::info!(?why, live = now.len(), "Revising plans");
                        publish_revisions(&session, &hub, &site_id, &health).await;
                    }
                }
            }
        }
    }))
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
    let live = serde_json::json!({
        "cells_cleaned": totals.cells_cleaned,
        "cleaning_time_s": totals.cleaning_time_s,
        "liquid_l": totals.liquid_l,
        "plans": totals.plans,
        "revised_plans": totals.revised_plans,
        "duplicate_progress": totals.duplicate_progress,
        "off_floor_reports": totals.off_floor_reports,
        "recurring_cells": totals.recurring_cells,
        "recurrences": totals.recurrences,
        "most_cleaned": totals.most_cleaned,
    });
    let has_heat = heat.iter().any(|h| *h > 0.0);
    match planner::compare(planner.floor(), &model, &heat, &starts).ok().filter(|_| has_heat) {
        Some(c) => serde_json::json!({
            "heat": "dwell over the whole run",
            "base": { "max_speed_mps": model.max_speed_mps, "accel_mps2": model.accel_mps2 },
            "needy_cells": c.needy_cells,
            "uniform": c.uniform,
            "paper": c.paper,
            "proxemap": c.proxemap,
            "min_dose_ratio": c.min_dose_ratio,
            "makespan_min": { "one_cleaner": c.makespan_one_min, "cleaners": c.makespan_split_min, "n_cleaners": c.cleaners },
            "live": live,
        }),
        None => serde_json::json!({ "heat": "none", "live": live }),
    }
}
