//! cleaner-agent: one cleaning robot. When idle it pulls `proxemap/<site>/plan/<id>`;
//! it also follows that key, where the hub publishes revised plans, and switches to a
//! revised plan at the next cell boundary. It drives the plan on its base model (the
//! planner's simulator, time-scaled), sprays the cells whose step says so, and reports
//! progress (cells, litres, time, position) through an outbox that survives the hub
//! being away. A state file lets it resume its plan after a restart. `table1` builds the
//! robot paper's Table 1 on the site.

pub mod exec;
pub mod outbox;
pub mod state;
pub mod table1;

use std::future::Future;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use exec::Run;
use node::{Health, Role};
use outbox::Outbox;
use planner::DoseModel;
use proto::{keys, CleaningPlan, Format, Limits, PlanRequest};
use site::Site;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

#[derive(Debug, Clone)]
pub struct Config {
    pub site_dir: PathBuf,
    pub id: String,
    pub zenoh: node::ZenohArgs,
    /// Simulated seconds per wall second.
    pub time_scale: f64,
    /// Wall seconds between plan requests while there is nothing to do.
    pub poll_s: f64,
    /// The state file; default `<temp dir>/proxemap-<site>-<id>.json`.
    pub state: Option<PathBuf>,
    /// A state file older than this (wall seconds) is not resumed.
    pub resume_max_s: f64,
}

/// Wall seconds between progress reports while cleaning.
const REPORT_EVERY: Duration = Duration::from_secs(1);

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

pub async fn run(config: Config, shutdown: impl Future<Output = ()>) -> anyhow::Result<()> {
    let site = Site::load(&config.site_dir)?;
    let site_id = site.id().to_string();
    let id = config.id.clone();
    anyhow::ensure!(proto::valid_id(&id), "bad cleaner id `{id}`");
    let cleaning = &site.config.cleaning;
    let (start, model) = match site.config.cleaners.iter().find(|c| c.id == id) {
        Some(c) => (c.start, DoseModel::for_cleaner(cleaning, c)),
        None => {
            tracing::warn!(%id, "Cleaner not in site.toml; the paper's base at the map centre");
            let (g, d) = (site.grid, DoseModel::default());
            (g.centre(g.width / 2, g.height / 2), DoseModel::new(cleaning, d.max_speed_mps, d.accel_mps2))
        }
    };
    let state_path =
        config.state.clone().unwrap_or_else(|| std::env::temp_dir().join(format!("proxemap-{site_id}-{id}.json")));
    let health = Health::new(keys::cleaner_process(&id));
    let saved = match state::load(&state_path, &site_id, &id, node::now_ns(), config.resume_max_s) {
        Ok(s) => s,
        Err(error) => {
            tracing::warn!(%error, "State file not used");
            health.add("state_corrupt", 1);
            None
        }
    };
    let session = config.zenoh.open(Role::Node).await?;
    let _token = node::serve_health(&session, &site_id, health.clone()).await?;

    // The hub's presence, from its liveliness token.
    let (hub_tx, hub_rx) = tokio::sync::watch::channel(false);
    let hub_sub = session
        .liveliness()
        .declare_subscriber(keys::health(&site_id, keys::HUB_PROCESS))
        .history(true)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    tokio::spawn(async move {
        while let Ok(s) = hub_sub.recv_async().await {
            hub_tx.send_replace(s.kind() == SampleKind::Put);
        }
    });
    // Revised plans published on this cleaner's plan key: only the newest matters.
    let (push_tx, mut push_rx) = tokio::sync::watch::channel::<Option<CleaningPlan>>(None);
    let plan_sub = session.declare_subscriber(keys::plan(&site_id, &id)).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    {
        let (health, id) = (health.clone(), id.clone());
        tokio::spawn(async move {
            while let Ok(s) = plan_sub.recv_async().await {
                match node::decode_bytes::<CleaningPlan>(s.payload(), s.encoding(), &Limits::default()) {
                    Ok(p) if p.cleaner == id => {
                        push_tx.send_replace(Some(p));
                    }
                    Ok(_) => health.reject("source_mismatch"),
                    Err(error) => {
                        tracing::warn!(%error, "Rejected revised plan");
                        health.reject(error.reason());
                    }
                }
            }
        });
    }

    let outbox = Arc::new(Mutex::new(saved.as_ref().map(|s| s.outbox.clone()).unwrap_or_default()));
    let notify = Arc::new(tokio::sync::Notify::new());
    let sender = tokio::spawn(send_progress(
        session.clone(),
        keys::progress(&site_id, &id),
        outbox.clone(),
        notify.clone(),
        hub_rx,
        health.clone(),
    ));

    // Sequence numbers only grow, across restarts too: the hub dedupes by them.
    let now_us = node::now_ns() / 1000;
    let mut seq = saved.as_ref().map_or(now_us, |s| s.seq.max(now_us));
    let mut pos = saved.as_ref().map_or(start, |s| s.pos_map_m);
    let mut run: Option<Run> = saved.and_then(|s| s.run);
    if let Some(r) = &run {
        tracing::info!(plan = r.plan.plan_id, next = r.next, steps = r.plan.steps.len(), "Resuming plan");
    }
    let spray = cleaning.spray_l_per_s;
    let scale = config.time_scale.max(1e-6);
    let mut last_plan_id = 0u64;
    let save = |run: &Option<Run>, pos: [f64; 2], seq: u64| {
        let s = state::Saved {
            site: site_id.clone(),
            cleaner: id.clone(),
            saved_ns: node::now_ns(),
            pos_map_m: pos,
            seq,
            run: run.clone(),
            outbox: lock(&outbox).clone(),
        };
        if let Err(error) = state::save(&state_path, &s) {
            tracing::warn!(%error, "State not saved");
            health.add("state_errors", 1);
        }
    };
    let emit = |r: &mut Run, seq: &mut u64, pos: [f64; 2]| {
        *seq += 1;
        let p = r.report(&id, *seq, node::now_ns(), pos);
        lock(&outbox).push(p);
        notify.notify_one();
    };

    let work = async {
        let (mut anchor, mut sim_s) = (Instant::now(), 0.0f64);
        let mut last_report = Instant::now();
        loop {
            // A revised plan replaces the current one at this cell boundary.
            if push_rx.has_changed().unwrap_or(false) {
                let pushed = push_rx.borrow_and_update().clone();
                if let Some(p) = pushed {
                    let current = run.as_ref().map(|r| r.plan.plan_id);
                    if p.plan_id != last_plan_id && current.is_none_or(|c| p.plan_id > c) {
                        if let Some(r) = run.as_mut() {
                            emit(r, &mut seq, pos);
                        }
                        tracing::info!(plan = p.plan_id, steps = p.steps.len(), "Switching to a revised plan");
                        health.add("plans_revised", 1);
                        last_plan_id = p.plan_id;
                        run = (!p.steps.is_empty()).then(|| Run::new(p, &model, pos));
                        (anchor, sim_s) = (Instant::now(), 0.0);
                        save(&run, pos, seq);
                    }
                }
            }
            let Some(r) = run.as_mut() else {
                // Latency here is the plan's round trip to the hub.
                let asked = Instant::now();
                let fetched = fetch_plan(&session, &site_id, &id, pos, &health).await;
                if let Ok(Some(_)) = &fetched {
                    health.latency(asked.elapsed());
                }
                match fetched {
                    Ok(Some(p)) if !p.steps.is_empty() && p.plan_id != last_plan_id => {
                        health.add("plans", 1);
                        tracing::info!(plan = p.plan_id, steps = p.steps.len(), "Executing plan");
                        last_plan_id = p.plan_id;
                        run = Some(Run::new(p, &model, pos));
                        (anchor, sim_s) = (Instant::now(), 0.0);
                        save(&run, pos, seq);
                    }
                    Ok(_) => idle(&mut push_rx, config.poll_s).await,
                    Err(error) => {
                        health.reject(error_reason(&error));
                        tracing::warn!(%error, "No plan");
                        idle(&mut push_rx, config.poll_s).await;
                    }
                }
                continue;
            };
            match r.step(spray) {
                Some(did) => {
                    pos = did.pos_map_m;
                    sim_s += did.took_s;
                    let target = anchor + Duration::from_secs_f64(sim_s / scale);
                    if target.saturating_duration_since(Instant::now()) >= Duration::from_millis(20) {
                        tokio::time::sleep_until(target.into()).await;
                    }
                }
                None => {
                    emit(r, &mut seq, pos);
                    tracing::info!(
                        plan = r.plan.plan_id,
                        cells = r.cells_done,
                        litres = r.litres,
                        elapsed_s = r.elapsed_s,
                        "Plan finished"
                    );
                    run = None;
                    save(&run, pos, seq);
                    continue;
                }
            }
            if last_report.elapsed() >= REPORT_EVERY {
                emit(r, &mut seq, pos);
                save(&run, pos, seq);
                last_report = Instant::now();
            }
        }
    };
    tokio::select! {
        _ = shutdown => {}
        _ = work => {}
    }
    // Give the outbox a moment to drain; what is left is in the state file.
    for _ in 0..20 {
        if lock(&outbox).next().is_none() {
            break;
        }
        notify.notify_one();
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    sender.abort();
    save(&run, pos, seq);
    session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}

/// Waits `poll_s`, or less if a revised plan arrives.
async fn idle(push_rx: &mut tokio::sync::watch::Receiver<Option<CleaningPlan>>, poll_s: f64) {
    let _ = tokio::time::timeout(Duration::from_secs_f64(poll_s.max(0.05)), push_rx.changed()).await;
}

/// Sends the outbox in order while the hub is there; when it goes away, the reports it
/// may have missed are queued again.
async fn send_progress(
    session: zenoh::Session,
    key: String,
    outbox: Arc<Mutex<Outbox>>,
    notify: Arc<tokio::sync::Notify>,
    mut hub: tokio::sync::watch::Receiver<bool>,
    health: Arc<Health>,
) {
    let mut was_up = false;
    loop {
        tokio::select! {
            _ = notify.notified() => {}
            _ = hub.changed() => {}
            _ = tokio::time::sleep(Duration::from_millis(500)) => {}
        }
        let up = *hub.borrow();
        if up != was_up {
            lock(&outbox).hub_lost();
            tracing::info!(hub = up, pending = lock(&outbox).pending.len(), "Hub presence changed");
            was_up = up;
        }
        if !up {
            continue;
        }
        loop {
            let Some(p) = lock(&outbox).next().cloned() else { break };
            let sent = session
                .put(&key, proto::encode(&p, Format::Postcard))
                .encoding(Encoding::from(Format::POSTCARD_MIME))
                .congestion_control(CongestionControl::Block)
                .await;
            match sent {
                Ok(()) => {
                    lock(&outbox).sent(node::now_ns());
                    health.frame_out();
                }
                Err(error) => {
                    tracing::warn!(%error, "Progress not sent");
                    break;
                }
            }
        }
        health.set("progress_dropped", lock(&outbox).dropped);
    }
}

fn error_reason(e: &anyhow::Error) -> &'static str {
    match e.downcast_ref::<proto::DecodeError>() {
        Some(d) => d.reason(),
        None => "no_reply",
    }
}

/// Asks the hub for this cleaner's plan. `Ok(None)`: nobody answered.
async fn fetch_plan(
    session: &zenoh::Session,
    site: &str,
    id: &str,
    pos: [f64; 2],
    health: &node::Health,
) -> anyhow::Result<Option<CleaningPlan>> {
    let req = PlanRequest {
        version: proto::VERSION,
        cleaner: id.to_string(),
        pos_map_m: Some([pos[0] as f32, pos[1] as f32]),
    };
    let replies = session
        .get(keys::plan(site, id))
        .payload(proto::encode(&req, Format::Postcard))
        .encoding(Encoding::from(Format::POSTCARD_MIME))
        // The hub splits the whole floor among the cleaners: seconds on a loaded machine.
        .timeout(Duration::from_secs(30))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
        .context("querying the plan")?;
    // The first good plan; a bad reply (another queryable on the key, say) is counted and
    // the others are still read.
    while let Ok(reply) = replies.recv_async().await {
        let Ok(sample) = reply.result() else { continue };
        match node::decode_bytes::<CleaningPlan>(sample.payload(), sample.encoding(), &Limits::default()) {
            Ok(plan) if plan.cleaner == id => return Ok(Some(plan)),
            Ok(plan) => {
                health.reject("plan_for_another_cleaner");
                tracing::warn!(for_cleaner = %plan.cleaner, "A plan for another cleaner; ignored");
            }
            Err(e) => {
                health.reject(e.reason());
                tracing::warn!(error = %e, "A plan reply that does not decode; ignored");
            }
        }
    }
    Ok(None)
}
