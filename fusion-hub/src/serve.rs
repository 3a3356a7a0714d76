//! The hub's Zenoh side: subscribers feeding `HubState`, queryables reading it.

use std::collections::BTreeMap;
use std::future::Future;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use anyhow::Context;
use node::{Health, Role};
use proto::{keys, Format, Limits};
use site::Site;
use zenoh::bytes::Encoding;
use zenoh::key_expr::KeyExpr;
use zenoh::query::Query;

use crate::clock::HubClock;
use crate::intake::{self, Lanes};
use crate::plan::Planner;
use crate::record::{Event, Recorder};
use crate::shutdown::Stopping;
use crate::snapshot;
use crate::state::{Family, HubState};
use crate::{ClockMode, Config};

pub(crate) struct Hub {
    pub(crate) state: HubState,
    pub(crate) planner: Planner,
    /// Ticker rounds so far (every `TICK`): statistics are computed at most once per round.
    pub(crate) round: u64,
    /// Every window's statistics as of a round.
    stats: Option<(u64, Arc<BTreeMap<String, proto::Stats>>)>,
    /// Every input is recorded while this lock is held, so the file has the state's order.
    pub(crate) rec: Arc<Recorder>,
}

pub(crate) type Shared = Arc<Mutex<Hub>>;

/// How often the ticker moves the wall clock, publishes alerts and sets health.
const TICK: Duration = Duration::from_millis(200);

/// The hub's lock. Events recorded while it is held are handed to the recorder's writer
/// when it is released, so a slow disk never holds the lock (`Recorder::deliver`).
pub(crate) struct HubGuard<'a> {
    guard: Option<MutexGuard<'a, Hub>>,
}

impl std::ops::Deref for HubGuard<'_> {
    type Target = Hub;
    fn deref(&self) -> &Hub {
        self.guard.as_deref().expect("held until dropped")
    }
}

impl std::ops::DerefMut for HubGuard<'_> {
    fn deref_mut(&mut self) -> &mut Hub {
        self.guard.as_deref_mut().expect("held until dropped")
    }
}

impl Drop for HubGuard<'_> {
    fn drop(&mut self) {
        if let Some(g) = self.guard.take() {
            let rec = g.rec.clone();
            drop(g);
            rec.deliver();
        }
    }
}

/// Takes the hub's lock (`node::sync`'s policy: a lock poisoned by a panic ends the
/// process, which restarts from its snapshot).
pub(crate) fn lock(h: &Shared) -> HubGuard<'_> {
    HubGuard { guard: Some(node::sync::lock(h)) }
}

/// Runs the hub until `shutdown` resolves, then writes its outputs.
pub async fn run(config: Config, shutdown: impl Future<Output = ()>) -> anyhow::Result<()> {
    let site = Site::load(&config.site_dir)?;
    let site_id = site.id().to_string();
    let session = config.zenoh.open(Role::Hub).await?;
    let health = Health::new(keys::HUB_PROCESS);
    let rec = match &config.record {
        Some(path) => Recorder::create(path, &site_id, config.clock)?,
        None => Recorder::off(),
    };
    let mut state = HubState::new(&site, config.clock);
    let restored = config.resilience.snapshot.as_ref().is_some_and(|path| restore_snapshot(path, &mut state, &health));
    let mut planner = Planner::new(&site);
    crate::cleaning::start(&mut planner, &config, restored, &rec, &health);
    let hub: Shared = Arc::new(Mutex::new(Hub { state, planner, round: 0, stats: None, rec: rec.clone() }));
    let limits = Limits::default();
    let clock = config.clock;
    // Arrivals and ticks on the monotonic clock anchored once: an NTP step on this
    // machine must not move every source's delay at once.
    let hub_clock = HubClock::start();
    if clock == ClockMode::Wall {
        let now_ns = hub_clock.now_ns();
        let mut h = lock(&hub);
        h.rec.send(Event::Tick { now_ns });
        h.state.tick(now_ns);
    }
    if rec.is_on() {
        crate::record::record_bus(&session, &site_id, rec.clone(), health.clone()).await?;
    }

    // Detections: replay-buffer recovery, per-source lanes (`intake.rs`).
    let lanes = Lanes::new(config.resilience.intake.clone(), &site, health.clone());
    let history = clock == ClockMode::Source || restored;
    let _detections = intake::subscribe(&session, &site_id, lanes.clone(), health.clone(), history).await?;
    let drain = {
        let (hub, health, lanes_c) = (hub.clone(), health.clone(), lanes.clone());
        tokio::spawn(lanes.clone().drain(move |sample| {
            let outcome = take_detection(&hub, &sample, clock, &hub_clock, &limits);
            // Counted once handled, so a reader of health sees its effect too.
            match &outcome {
                Err((error, reason)) => {
                    tracing::debug!(key = %sample.key_expr(), %error, "Rejected detection frame");
                    health.reject(reason);
                }
                // Stamp to arrival means something only when stamps are wall time.
                Ok(stamp_ns) if clock == ClockMode::Wall => {
                    health.latency(Duration::from_nanos(node::now_ns().saturating_sub(*stamp_ns)))
                }
                Ok(_) => {}
            }
            // Sources of the site file have their own counters; every other key shares one,
            // so invented ids cannot grow the health reply.
            let counter = lanes_c.counter_of(sample.key_expr().as_str());
            if outcome.is_ok() {
                health.accepted_from(&counter);
            }
            health.frame_in_from(&counter);
        }))
    };
    let snapshots = config.resilience.snapshot.clone().map(|path| {
        let (hub, health) = (hub.clone(), health.clone());
        let every = Duration::from_millis(config.resilience.snapshot_every_ms.max(50));
        tokio::spawn(async move {
            loop {
                tokio::time::sleep(every).await;
                write_snapshot(&path, &hub, &health).await;
            }
        })
    });

    let progress = crate::progress_lanes::ProgressLanes::subscribe(&session, &site, health.clone()).await?;
    {
        let (hub, health) = (hub.clone(), health.clone());
        tokio::spawn(async move {
            while let Ok(sample) = progress.recv_async().await {
                let key = sample.key_expr().as_str();
                let (payload, format) = (sample.payload().to_bytes(), node::format_of(sample.encoding()));
                let outcome = {
                    let mut h = lock(&hub);
                    let Hub { state, planner, rec, .. } = &mut *h;
                    if rec.is_on() {
                        let arrival_ns = hub_clock.now_ns();
                        rec.send(Event::Progress {
                            key: key.to_string(),
                            format,
                            payload: payload.to_vec(),
                            arrival_ns,
                        });
                    }
                    crate::input::progress(state, planner, key, &payload, format, &limits)
                };
                match outcome {
                    Ok(()) => health.add("progress_in", 1),
                    Err((error, reason)) => {
                        static THROTTLE: node::Throttle = node::Throttle::new();
                        if let Some(held_back) = THROTTLE.allow() {
                            tracing::warn!(%key, %error, held_back, "Rejected progress");
                        }
                        health.reject(reason);
                    }
                }
            }
        });
    }

    for family in [Family::Heat, Family::Risk] {
        let every = match family {
            Family::Heat => keys::heatmap(&site_id, "*"),
            Family::Risk => keys::risk(&site_id, "*"),
        };
        let shed = match family {
            Family::Heat => "queries_shed.heatmap",
            Family::Risk => "queries_shed.risk",
        };
        let q = declare(&session, &every, &health, shed).await?;
        spawn_queries(q, {
            let (hub, site) = (hub.clone(), site.clone());
            move |query: Query| {
                let (hub, site) = (hub.clone(), site.clone());
                async move { answer_map(&query, &hub, &site, family).await }
            }
        });
    }

    let stats_q = declare(&session, &keys::stats(&site_id, "*"), &health, "queries_shed.stats").await?;
    spawn_queries(stats_q, {
        let (hub, site_id) = (hub.clone(), site_id.clone());
        move |query: Query| {
            let (hub, site_id) = (hub.clone(), site_id.clone());
            async move {
                let all = lock(&hub).stats();
                for (name, stats) in all.iter() {
                    let key = keys::stats(&site_id, name);
                    if intersects(&query, &key) {
                        node::reply(&query, &key, stats).await;
                    }
                }
            }
        }
    });

    let tracks_q = declare(&session, &keys::tracks(&site_id), &health, "queries_shed.tracks").await?;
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

    let views = crate::views::serve(&session, &site_id, health.clone()).await?;
    let plan_q = declare(&session, &keys::plan(&site_id, "*"), &health, "queries_shed.plan").await?;
    spawn_queries(plan_q, {
        let (hub, site, health, session, views) =
            (hub.clone(), site.clone(), health.clone(), session.clone(), views.clone());
        move |query: Query| {
            let (hub, site, health, session, views) =
                (hub.clone(), site.clone(), health.clone(), session.clone(), views.clone());
            async move {
                if let Some(plan) = crate::cleaning::answer_plan(&query, &hub, &site, &health, &session, &limits).await
                {
                    views.plan(&plan);
                }
            }
        }
    });
    let revisions = crate::cleaning::spawn_revisions(&session, hub.clone(), site_id.clone(), health.clone()).await?;

    // Health and the liveliness token come last: once they answer, every subscriber and
    // queryable above is declared, so a peer that waits for health loses nothing.
    let _token = node::serve_health(&session, &site_id, health.clone()).await?;
    if let Some(addr) = config.http {
        crate::http::spawn(addr, session.clone(), &site, health.clone(), views.clone()).await?;
    }

    let ros2_out = crate::ros2_out::spawn(&session, site.config.ros2.as_ref(), hub.clone(), health.clone()).await?;

    // The wall clock moves windows even when no frame arrives; a status line every 5 s.
    let ticker = {
        let (hub, health, session_t) = (hub.clone(), health.clone(), session.clone());
        let alert_key = keys::alerts(&site_id);
        tokio::spawn(async move {
            let mut n = 0u64;
            loop {
                tokio::time::sleep(TICK).await;
                let (h, alerts) = {
                    let mut h = lock(&hub);
                    h.round += 1;
                    if clock == ClockMode::Wall {
                        let now_ns = hub_clock.now_ns();
                        h.rec.send(Event::Tick { now_ns });
                        h.state.tick(now_ns);
                    }
                    h.rec.views(&h.state);
                    health.set("fused_tracks_opened", h.state.fusion.opened());
                    health.set("late_frames", h.state.late_frames);
                    health.set("clock_resyncs", h.state.resyncs());
                    health.set("seq_resets", h.state.seq_resets());
                    health.set("sources_forgotten", h.state.sources_forgotten);
                    health.set("sources", h.state.source_count() as u64);
                    health.set("fused_tracks", h.state.fusion.tracks().len() as u64);
                    health.set("fusion_capped", h.state.fusion.capped());
                    health.set_rss();
                    health.set("max_clock_skew_ms", (h.state.max_skew_s() * 1e3) as u64);
                    let totals = h.planner.totals();
                    health.set("people_now", u64::from(h.state.people_now()));
                    health.set("cells_cleaned", totals.cells_cleaned);
                    health.set("cleaning_time_ms", (totals.cleaning_time_s * 1e3) as u64);
                    health.set("frames_accepted", h.state.frames);
                    health.set("intake_queued", lanes.queued());
                    let alerts = std::mem::take(&mut h.state.outbox);
                    for alert in &alerts {
                        h.rec.send(Event::Alert { key: alert_key.clone(), alert: alert.clone() });
                    }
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
    let tasks = [ticker, revisions, drain].into_iter().chain(snapshots).chain(ros2_out).collect();
    let (out, record, snapshot, deadline_s) =
        (config.out, config.record, config.resilience.snapshot, config.resilience.shutdown_s);
    crate::shutdown::stop(Stopping { site, hub, health, rec, session, tasks, snapshot, out, record, deadline_s }).await
}

/// Restores `state` from the snapshot at `path`. Anything wrong with the file is logged
/// and counted, the file is set aside as `<path>.bad`, and the hub starts clean. Returns
/// whether it restored.
fn restore_snapshot(path: &std::path::Path, state: &mut HubState, health: &Health) -> bool {
    let outcome = match snapshot::read(path) {
        Ok(None) => {
            tracing::info!(path = %path.display(), "No snapshot yet: starting clean");
            return false;
        }
        Ok(Some(p)) => state.restore(p).map_err(|why| (why, "snapshot_mismatch")),
        Err(e) => Err((e.to_string(), e.reason())),
    };
    match outcome {
        Ok(()) => {
            health.add("snapshot_restored", 1);
            tracing::info!(path = %path.display(), frames = state.frames, sources = ?state.last_seqs(), "Restored from snapshot");
            true
        }
        Err((why, reason)) => {
            health.reject(reason);
            let aside = path.with_extension("bad");
            let moved = std::fs::rename(path, &aside).is_ok();
            tracing::error!(path = %path.display(), error = %why, set_aside = moved, "Snapshot refused: starting clean");
            false
        }
    }
}

/// Writes one snapshot of the state (cloned under the lock, written off it).
pub(crate) async fn write_snapshot(path: &std::path::Path, hub: &Shared, health: &Arc<Health>) {
    let persisted = lock(hub).state.persisted();
    let path_w = path.to_path_buf();
    match tokio::task::spawn_blocking(move || snapshot::write(&path_w, &persisted)).await {
        Ok(Ok(bytes)) => {
            health.add("snapshots_written", 1);
            health.set("snapshot_bytes", bytes as u64);
        }
        Ok(Err(error)) => {
            health.add("snapshot_write_errors", 1);
            tracing::warn!(path = %path.display(), %error, "Snapshot not written");
        }
        Err(error) => tracing::warn!(%error, "Snapshot task failed"),
    }
}

/// A queryable that sheds (`node::queryable`): a flood of one family's queries is
/// answered empty past its queue, counted as `queries_shed.<family>`, and never holds up
/// Zenoh's reading of the link (health, frames) behind it.
async fn declare(
    session: &zenoh::Session,
    key: &str,
    health: &Arc<Health>,
    shed: &'static str,
) -> anyhow::Result<Queries> {
    node::queryable(session, key, health.clone(), shed).await
}

type Queries = (zenoh::query::Queryable<()>, tokio::sync::mpsc::Receiver<Query>);

/// Queries of one key family answered at once; the rest wait in the queryable's queue,
/// so a flood of queries costs a bounded amount of work and memory.
const QUERIES_IN_FLIGHT: usize = 4;

/// Serves each query of `q` with `f`, at most `QUERIES_IN_FLIGHT` at a time.
fn spawn_queries<F, Fut>((queryable, mut queries): Queries, f: F)
where
    F: Fn(Query) -> Fut + Send + 'static,
    Fut: Future<Output = ()> + Send + 'static,
{
    let permits = Arc::new(tokio::sync::Semaphore::new(QUERIES_IN_FLIGHT));
    tokio::spawn(async move {
        let _queryable = queryable;
        while let Some(query) = queries.recv().await {
            let Ok(permit) = permits.clone().acquire_owned().await else { return };
            let work = f(query);
            tokio::spawn(async move {
                work.await;
                drop(permit);
            });
        }
    });
}

impl Hub {
    /// Every window's statistics, computed at most once per ticker round (DBSCAN and the
    /// zone sums are not rerun per query).
    fn stats(&mut self) -> Arc<BTreeMap<String, proto::Stats>> {
        match &self.stats {
            Some((round, all)) if *round == self.round => all.clone(),
            _ => {
                let all: BTreeMap<String, proto::Stats> = self
                    .state
                    .window_names()
                    .into_iter()
                    .filter_map(|w| self.state.stats(&w).map(|s| (w, s)))
                    .collect();
                let all = Arc::new(all);
                self.stats = Some((self.round, all.clone()));
                all
            }
        }
    }
}

fn intersects(query: &Query, key: &str) -> bool {
    KeyExpr::try_from(key).map(|k| query.key_expr().intersects(&k)).unwrap_or(false)
}

pub(crate) fn write_outputs(out: &std::path::Path, site: &Site, hub: &Hub, health: &Health) -> anyhow::Result<()> {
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

/// Decodes, validates and ingests one detection sample, giving its stamp; the error
/// names the counter. One arrival time serves both the clock and the frame, and it is
/// what gets recorded.
fn take_detection(
    hub: &Shared,
    sample: &zenoh::sample::Sample,
    clock: ClockMode,
    hub_clock: &HubClock,
    limits: &Limits,
) -> Result<u64, crate::input::Refused> {
    let key = sample.key_expr().as_str();
    let (payload, format) = (sample.payload().to_bytes(), node::format_of(sample.encoding()));
    let publisher = sample.source_info().map(|i| format!("{}:{}", i.source_id().zid(), i.source_id().eid()));
    let mut h = lock(hub);
    let arrival_ns = hub_clock.now_ns();
    if h.rec.is_on() {
        h.rec.send(Event::Detection {
            key: key.to_string(),
            format,
            payload: payload.to_vec(),
            arrival_ns,
            publisher: publisher.clone(),
        });
    }
    let a = crate::input::Arrived { key, payload: &payload, format, arrival_ns, publisher: publisher.as_deref() };
    crate::input::detection(&mut h.state, a, clock, limits)
}
