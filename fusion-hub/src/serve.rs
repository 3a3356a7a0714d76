//! The hub's Zenoh side: subscribers feeding `HubState`, queryables reading it.

use std::future::Future;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use anyhow::Context;
use node::{Health, Role};
use proto::{keys, DetectionFrame, Format, Limits, Progress, Source};
use site::Site;
use zenoh::bytes::Encoding;
use zenoh::key_expr::KeyExpr;
use zenoh::query::Query;

use crate::plan::Planner;
use crate::state::{Family, HubState};
use crate::{ClockMode, Config};

pub(crate) struct Hub {
    pub(crate) state: HubState,
    pub(crate) planner: Planner,
}

pub(crate) type Shared = Arc<Mutex<Hub>>;

pub(crate) fn lock(h: &Shared) -> MutexGuard<'_, Hub> {
    h.lock().unwrap_or_else(|p| p.into_inner())
}

/// Runs the hub until `shutdown` resolves, then writes its outputs.
pub async fn run(config: Config, shutdown: impl Future<Output = ()>) -> anyhow::Result<()> {
    let site = Site::load(&config.site_dir)?;
    let site_id = site.id().to_string();
    let session = config.zenoh.open(Role::Hub).await?;
    let health = Health::new(keys::HUB_PROCESS);
    let hub: Shared =
        Arc::new(Mutex::new(Hub { state: HubState::new(&site, config.clock), planner: Planner::new(&site) }));
    let limits = Limits::default();
    let clock = config.clock;
    if clock == ClockMode::Wall {
        lock(&hub).state.tick(node::now_ns());
    }

    let detections =
        session.declare_subscriber(keys::detections_any(&site_id)).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    {
        let (hub, health, site_id) = (hub.clone(), health.clone(), site_id.clone());
        tokio::spawn(async move {
            while let Ok(sample) = detections.recv_async().await {
                let outcome = take_detection(&hub, &site_id, &sample, clock, &limits);
                // Counted once handled, so a reader of health sees its effect too.
                if let Err((error, reason)) = outcome {
                    tracing::warn!(key = %sample.key_expr(), %error, "Rejected detection frame");
                    health.reject(reason);
                }
                health.frame_in();
            }
        });
    }

    let progress =
        session.declare_subscriber(keys::progress_any(&site_id)).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    {
        let (hub, health, site_id) = (hub.clone(), health.clone(), site_id.clone());
        tokio::spawn(async move {
            while let Ok(sample) = progress.recv_async().await {
                let key = sample.key_expr().as_str();
                let p: Progress = match node::decode_bytes(sample.payload(), sample.encoding(), &limits) {
                    Ok(p) => p,
                    Err(error) => {
                        tracing::warn!(%key, %error, "Rejected progress");
                        health.reject(error.reason());
                        continue;
                    }
                };
                if keys::parse_progress(&site_id, key).as_deref() != Some(p.cleaner.as_str()) {
                    health.reject("source_mismatch");
                    continue;
                }
                let fresh = {
                    let mut h = lock(&hub);
                    let Hub { state, planner } = &mut *h;
                    planner.progress(state, &p)
                };
                health.add("progress_in", 1);
                if !fresh {
                    tracing::debug!(%key, seq = p.seq, "Duplicate progress ignored");
                }
            }
        });
    }

    for family in [Family::Heat, Family::Risk] {
        let q = declare(&session, &format!("proxemap/{site_id}/{}/*", family.name())).await?;
        spawn_queries(q, {
            let (hub, site) = (hub.clone(), site.clone());
            move |query: Query| {
                let (hub, site) = (hub.clone(), site.clone());
                async move { answer_map(&query, &hub, &site, family).await }
            }
        });
    }

    let stats_q = declare(&session, &format!("proxemap/{site_id}/stats/*")).await?;
    spawn_queries(stats_q, {
        let (hub, site_id) = (hub.clone(), site_id.clone());
        move |query: Query| {
            let (hub, site_id) = (hub.clone(), site_id.clone());
            async move {
                let names = lock(&hub).state.window_names();
                for name in names {
                    let key = keys::stats(&site_id, &name);
                    if intersects(&query, &key) {
                        let stats = lock(&hub).state.stats(&name);
                        if let Some(stats) = stats {
                            node::reply(&query, &key, &stats).await;
                        }
                    }
                }
            }
        }
    });

    let tracks_q = declare(&session, &keys::tracks(&site_id)).await?;
    spawn_queries(tracks_q, {
        let (hub, site_id) = (hub.clone(), site_id.clone());
        move |query: Query| {
            let (hub, site_id) = (hub.clone(), site_id.clone());
            async move {
                let tracks = lock(&hub).state.tracks();
                node::reply(&query, &keys::tracks(&site_id), &tracks).await;
            }
        }
    });

    let plan_q = declare(&session, &keys::plan(&site_id, "*")).await?;
    spawn_queries(plan_q, {
        let (hub, site, health, session) = (hub.clone(), site.clone(), health.clone(), session.clone());
        move |query: Query| {
            let (hub, site, health, session) = (hub.clone(), site.clone(), health.clone(), session.clone());
            async move { crate::cleaning::answer_plan(&query, &hub, &site, &health, &session, &limits).await }
        }
    });
    let revisions = crate::cleaning::spawn_revisions(&session, hub.clone(), site_id.clone(), health.clone()).await?;

    // Health and the liveliness token come last: once they answer, every subscriber and
    // queryable above is declared, so a peer that waits for health loses nothing.
    let _token = node::serve_health(&session, &site_id, health.clone()).await?;

    // The wall clock moves windows even when no frame arrives; a status line every 5 s.
    let ticker = {
        let (hub, health, session_t) = (hub.clone(), health.clone(), session.clone());
        let alert_key = keys::alerts(&site_id);
        tokio::spawn(async move {
            let mut n = 0u64;
            loop {
                tokio::time::sleep(Duration::from_millis(200)).await;
                let (h, alerts) = {
                    let mut h = lock(&hub);
                    if clock == ClockMode::Wall {
                        h.state.tick(node::now_ns());
                    }
                    health.set("fused_tracks_opened", h.state.fusion.opened());
                    health.set("late_frames", h.state.late_frames);
                    health.set("max_clock_skew_ms", (h.state.max_skew_s() * 1e3) as u64);
                    let alerts = std::mem::take(&mut h.state.outbox);
                    ((h.state.frames, h.state.people_now(), h.planner.totals()), alerts)
                };
                for alert in alerts {
                    tracing::info!(alert = alert.id, state = ?alert.state, zone = ?alert.zone, level = alert.level, "{}", alert.message);
                    match node::publish(&session_t, &alert_key, &alert, Format::Postcard).await {
                        Ok(()) => health.add("alerts_out", 1),
                        Err(error) => tracing::warn!(%error, "Alert not published"),
                    }
                }
                n += 1;
                if n.is_multiple_of(25) {
                    tracing::info!(
                        frames = h.0,
                        people_now = h.1,
                        rejected = health.rejected_total(),
                        cells_cleaned = h.2.cells_cleaned,
                        "status"
                    );
                }
            }
        })
    };

    shutdown.await;
    ticker.abort();
    revisions.abort();
    if let Some(out) = &config.out {
        write_outputs(out, &site, &lock(&hub), &health)
            .with_context(|| format!("writing outputs to {}", out.display()))?;
    }
    session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}

async fn declare(
    session: &zenoh::Session,
    key: &str,
) -> anyhow::Result<zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<Query>>> {
    session.declare_queryable(key).await.map_err(|e| anyhow::anyhow!("declaring queryable {key}: {e}"))
}

/// Serves each query of `q` with `f`, one task per query.
fn spawn_queries<F, Fut>(q: zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<Query>>, f: F)
where
    F: Fn(Query) -> Fut + Send + 'static,
    Fut: Future<Output = ()> + Send + 'static,
{
    tokio::spawn(async move {
        while let Ok(query) = q.recv_async().await {
            tokio::spawn(f(query));
        }
    });
}

fn intersects(query: &Query, key: &str) -> bool {
    KeyExpr::try_from(key).map(|k| query.key_expr().intersects(&k)).unwrap_or(false)
}

fn write_outputs(out: &std::path::Path, site: &Site, hub: &Hub, health: &Health) -> anyhow::Result<()> {
    std::fs::create_dir_all(out)?;
    let map = hub.state.heatmap("all").context("no `all` window")?;
    let png = |cells: &[f32]| crate::render::render_png(&site.map, &site.grid, cells, Default::default());
    std::fs::write(out.join("heatmap_all.png"), png(&map.cells))?;
    if let Some(risk) = hub.state.map(Family::Risk, "all") {
        std::fs::write(out.join("risk_all.png"), png(&risk.cells))?;
    }
    std::fs::write(out.join("heatmap_all.json"), proto::encode(&map, Format::Json))?;
    let all = hub.state.stats("all").context("no `all` stats")?;
    let totals = hub.planner.totals();
    let h = health.snapshot();
    let report = serde_json::json!({
        "site": site.id(),
        "frames_in": h.frames_in,
        "frames_accepted": hub.state.frames,
        "rejected": h.rejected,
        "people_seen": {
            "fused_tracks": hub.state.fusion.opened(),
            "peak_concurrent": all.people_peak,
            "mean_concurrent": all.people_mean,
        },
        "groups_mean": all.groups_mean,
        "violations_mean": all.violations_mean,
        "posture_share": all.posture_share,
        "cells_cleaned": totals.cells_cleaned,
        "cleaning_time_s": totals.cleaning_time_s,
        "liquid_l": totals.liquid_l,
        "plans": totals.plans,
        "cleaning": crate::cleaning::report(site, hub),
    });
    std::fs::write(out.join("report.json"), serde_json::to_vec_pretty(&report)?)?;
    Ok(())
}

/// Answers a map family's query: every window whose key the selector matches, as the
/// wire format asked for, or as a PNG for `format=png` (scale `min`/`max` parameters
/// fix the colour scale; the default is the map's own min-to-max).
async fn answer_map(query: &Query, hub: &Shared, site: &Site, family: Family) {
    let names = lock(hub).state.window_names();
    for name in names {
        let key = match family {
            Family::Heat => keys::heatmap(site.id(), &name),
            Family::Risk => keys::risk(site.id(), &name),
        };
        if !intersects(query, &key) {
            continue;
        }
        let Some(map) = lock(hub).state.map(family, &name) else { continue };
        if query.parameters().get("format") == Some("png") {
            let num = |k: &str| query.parameters().get(k).and_then(|v| v.parse::<f32>().ok()).filter(|v| v.is_finite());
            let scale = crate::render::Scale { min: num("min"), max: num("max") };
            let png = crate::render::render_png(&site.map, &site.grid, &map.cells, scale);
            if let Err(error) = query.reply(&key, png).encoding(Encoding::IMAGE_PNG).await {
                tracing::debug!(%key, %error, "Reply not sent");
            }
        } else {
            node::reply(query, &key, &map).await;
        }
    }
}

/// Decodes, validates and ingests one detection sample; the error names the counter.
fn take_detection(
    hub: &Shared,
    site_id: &str,
    sample: &zenoh::sample::Sample,
    clock: ClockMode,
    limits: &Limits,
) -> Result<(), (String, &'static str)> {
    let key = sample.key_expr().as_str();
    let (kind, id) = keys::parse_detections(site_id, key).ok_or_else(|| (format!("bad key {key}"), "bad_key"))?;
    let frame: DetectionFrame =
        node::decode_bytes(sample.payload(), sample.encoding(), limits).map_err(|e| (e.to_string(), e.reason()))?;
    let mut h = lock(hub);
    if clock == ClockMode::Wall {
        h.state.tick(node::now_ns());
    }
    h.state.ingest(&frame, &Source { kind, id }, node::now_ns()).map_err(|e| (e.to_string(), e.reason()))
}
