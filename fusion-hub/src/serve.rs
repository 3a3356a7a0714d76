//! The hub's process: `run` wires its parts, each a type of its own (`hub.rs` the shared
//! state, `tasks.rs` the long-running tasks, `queries.rs` the queryables), and the
//! snapshot and output files.

use std::future::Future;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context;
use node::{Health, Role};
use proto::{keys, Format};
use site::Site;

use crate::clock::HubClock;
use crate::history::store::Store as HistoryStore;
use crate::history::task::Writer as HistoryWriter;
use crate::hub::{lock, Hub, Shared};
use crate::intake::{self, Lanes};
use crate::plan::Planner;
use crate::queries::Queries;
use crate::record::Recorder;
use crate::shutdown::Stopping;
use crate::snapshot;
use crate::state::{Family, HubState};
use crate::tasks::{Detections, Progress, Snapshots, Ticker};
use crate::{ClockMode, Config};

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
    let hub: Shared = Arc::new(Mutex::new(Hub::new(state, planner, rec.clone())));
    let clock = config.clock;
    // Arrivals and ticks on the monotonic clock anchored once: an NTP step on this
    // machine must not move every source's delay at once.
    let hub_clock = HubClock::start();
    if clock == ClockMode::Wall {
        lock(&hub).tick(hub_clock.now_ns());
    }
    if rec.is_on() {
        crate::record::record_bus(&session, &site_id, rec.clone(), health.clone()).await?;
    }

    // Detections: replay-buffer recovery, per-source lanes (`intake.rs`).
    let lanes = Lanes::new(config.resilience.intake.clone(), &site, health.clone());
    let history = clock == ClockMode::Source || restored;
    let _detections = intake::subscribe(&session, &site_id, lanes.clone(), health.clone(), history).await?;
    let (h, hp) = (hub.clone(), health.clone());
    let drain = Detections { hub: h, health: hp, lanes: lanes.clone(), clock, hub_clock }.spawn();
    let snapshots = config.resilience.snapshot.clone().map(|path| {
        let every = Duration::from_millis(config.resilience.snapshot_every_ms.max(50));
        Snapshots { hub: hub.clone(), health: health.clone(), path, every }.spawn()
    });
    let progress = crate::progress_lanes::ProgressLanes::subscribe(&session, &site, health.clone()).await?;
    Progress { hub: hub.clone(), health: health.clone(), hub_clock, lanes: progress }.spawn();

    let store = Arc::new(open_history(config.resilience.history.as_deref(), &health)?);
    let retention_s = u64::from(site.config.history.retention_days) * 86_400;
    let width = site.grid.width as usize;
    let records = Some(Arc::new(crate::history::task::Records::declare(&session, &site_id, site.grid).await?));
    let (hu, st, he) = (hub.clone(), store.clone(), health.clone());
    let writer = HistoryWriter { hub: hu, store: st, health: he, retention_s, width, records: records.clone() }.spawn();
    let views = crate::views::serve(&session, &site_id, health.clone()).await?;
    let (s, h, hp, v) = (session.clone(), hub.clone(), health.clone(), views.clone());
    Queries { session: s, hub: h, site: site.clone(), health: hp, views: v, history: store.clone() }.serve().await?;
    let revisions = crate::cleaning::spawn_revisions(&session, hub.clone(), site_id.clone(), health.clone()).await?;

    // Health and the liveliness token come last: once they answer, every subscriber and
    // queryable above is declared, so a peer that waits for health loses nothing.
    let _token = node::serve_health(&session, &site_id, health.clone()).await?;
    if let Some(addr) = config.http {
        crate::http::spawn(addr, session.clone(), &[(&site, views.clone())], health.clone()).await?;
    }
    let ros2_out = crate::ros2_out::spawn(&session, site.config.ros2.as_ref(), hub.clone(), health.clone()).await?;
    let (h, hp, s) = (hub.clone(), health.clone(), session.clone());
    let ticker = Ticker { hub: h, health: hp, session: s, alert_key: keys::alerts(&site_id), clock, hub_clock, lanes };

    let ticker = ticker.spawn();
    shutdown.await;
    let tasks = [ticker, revisions, drain, writer].into_iter().chain(snapshots).chain(ros2_out).collect();
    let (out, record, snapshot, deadline_s) =
        (config.out, config.record, config.resilience.snapshot, config.resilience.shutdown_s);
    let history = Some((store, retention_s, records));
    let stopping = Stopping { site, hub, health, rec, session, tasks, snapshot, history, out, record, deadline_s };
    crate::shutdown::stop(stopping).await
}

/// Opens the history store at `path` (in memory without one). A file that is not a store
/// is reported, counted (`history_store_reset`) and set aside as `<path>.bad`, and a new
/// store is started: the hub never stops for its history, and the old file is kept.
fn open_history(path: Option<&std::path::Path>, health: &Health) -> anyhow::Result<HistoryStore> {
    let Some(path) = path else { return HistoryStore::in_memory() };
    match HistoryStore::open(path) {
        Ok(s) => {
            tracing::info!(path = %path.display(), "History store open");
            Ok(s)
        }
        Err(error) if path.is_file() => {
            let bad = path.with_extension("redb.bad");
            tracing::error!(path = %path.display(), error = %format!("{error:#}"), aside = %bad.display(), "History store unreadable: set aside, starting a new one");
            health.add("history_store_reset", 1);
            std::fs::rename(path, &bad).with_context(|| format!("setting {} aside", path.display()))?;
            HistoryStore::open(path)
        }
        Err(error) => Err(error),
    }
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
    // Taken under the hub's lock: what it costs is what frames wait for.
    let started = std::time::Instant::now();
    let taken = lock(hub).state.take_snapshot();
    let locked_us = started.elapsed().as_micros() as u64;
    let path_w = path.to_path_buf();
    match tokio::task::spawn_blocking(move || snapshot::write(&path_w, &taken.finish())).await {
        Ok(Ok(bytes)) => {
            health.add("snapshots_written", 1);
            health.set("snapshot_bytes", bytes as u64);
            health.raise("snapshot_lock_us_max", locked_us);
            health.set("snapshot_write_us", started.elapsed().as_micros() as u64);
        }
        Ok(Err(error)) => {
            health.add("snapshot_write_errors", 1);
            tracing::warn!(path = %path.display(), %error, "Snapshot not written");
        }
        Err(error) => tracing::warn!(%error, "Snapshot task failed"),
    }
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
