//! cleaner-agent: one cleaning robot. When idle it pulls `proxemap/<site>/plan/<id>`,
//! drives the plan on a simulated base (time-scaled), sprays each cell for its dwell time,
//! and reports progress, including the cells just finished, so the hub can clear them.

pub mod base;

use std::future::Future;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use base::BaseLimits;
use node::{Health, Role};
use proto::{keys, CleanerState, CleaningPlan, Format, Limits, PlanRequest, Progress};
use site::Site;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;

#[derive(Debug, Clone)]
pub struct Config {
    pub site_dir: PathBuf,
    pub id: String,
    pub zenoh: node::ZenohArgs,
    /// Simulated seconds per wall second.
    pub time_scale: f64,
    /// Wall seconds between plan requests while there is nothing to do.
    pub poll_s: f64,
}

/// Where the robot is and what it has done, across plans.
struct Robot {
    pos: [f64; 2],
    limits: BaseLimits,
    spray_l_per_s: f64,
    seq: u64,
}

pub async fn run(config: Config, shutdown: impl Future<Output = ()>) -> anyhow::Result<()> {
    let site = Site::load(&config.site_dir)?;
    let site_id = site.id().to_string();
    anyhow::ensure!(proto::valid_id(&config.id), "bad cleaner id `{}`", config.id);
    let cfg = site.config.cleaners.iter().find(|c| c.id == config.id);
    let (start, limits) = match cfg {
        Some(c) => (c.start, BaseLimits { max_speed_mps: c.max_speed_mps, accel_mps2: c.accel_mps2 }),
        None => {
            tracing::warn!(id = %config.id, "Cleaner not in site.toml; using default limits at the map centre");
            let g = site.grid;
            (g.centre(g.width / 2, g.height / 2), BaseLimits { max_speed_mps: 0.5, accel_mps2: 0.5 })
        }
    };
    let session = config.zenoh.open(Role::Node).await?;
    let health = Health::new(keys::cleaner_process(&config.id));
    let _token = node::serve_health(&session, &site_id, health.clone()).await?;
    let mut robot = Robot { pos: start, limits, spray_l_per_s: site.config.cleaning.spray_l_per_s, seq: 0 };
    let work = async {
        loop {
            // Latency here is the plan's round trip to the hub.
            let asked = Instant::now();
            let fetched = fetch_plan(&session, &site_id, &config.id, robot.pos).await;
            if let Ok(Some(_)) = &fetched {
                health.latency(asked.elapsed());
            }
            match fetched {
                Ok(Some(plan)) if !plan.steps.is_empty() => {
                    health.add("plans", 1);
                    tracing::info!(plan = plan.plan_id, cells = plan.steps.len(), "Executing plan");
                    execute(&session, &site_id, &config, &mut robot, &plan, &health).await;
                }
                Ok(_) => tokio::time::sleep(Duration::from_secs_f64(config.poll_s)).await,
                Err(error) => {
                    health.reject(error_reason(&error));
                    tracing::warn!(%error, "No plan");
                    tokio::time::sleep(Duration::from_secs_f64(config.poll_s)).await;
                }
            }
        }
    };
    tokio::select! {
        _ = shutdown => {}
        _ = work => {}
    }
    session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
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
        .timeout(Duration::from_secs(5))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
        .context("querying the plan")?;
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            let plan: CleaningPlan = node::decode_bytes(sample.payload(), sample.encoding(), &Limits::default())?;
            anyhow::ensure!(plan.cleaner == id, "plan for `{}` sent to `{id}`", plan.cleaner);
            return Ok(Some(plan));
        }
    }
    Ok(None)
}

/// Drives a plan to its end, publishing progress about once a wall second.
async fn execute(
    session: &zenoh::Session,
    site: &str,
    config: &Config,
    robot: &mut Robot,
    plan: &CleaningPlan,
    health: &Health,
) {
    let key = keys::progress(site, &config.id);
    let total = plan.steps.len() as u32;
    let (mut done, mut litres, mut elapsed_s) = (0u32, 0.0f64, 0.0f64);
    let mut fresh: Vec<[u32; 2]> = Vec::new();
    let mut last_report = Instant::now();
    let mut owed_s = 0.0f64;
    let started = Instant::now();
    for step in &plan.steps {
        let target = [f64::from(step.pos_map_m[0]), f64::from(step.pos_map_m[1])];
        let dist = ((target[0] - robot.pos[0]).powi(2) + (target[1] - robot.pos[1]).powi(2)).sqrt();
        let t = robot.limits.move_time_s(dist, f64::from(step.speed_mps)) + f64::from(step.dwell_s);
        elapsed_s += t;
        litres += robot.spray_l_per_s * f64::from(step.dwell_s);
        robot.pos = target;
        done += 1;
        fresh.push(step.cell);
        // Sleep the simulated time, scaled, in chunks of at least 20 ms of wall time.
        owed_s += t / config.time_scale.max(1e-6);
        let wall_target = Duration::from_secs_f64(elapsed_s / config.time_scale.max(1e-6));
        if owed_s >= 0.02 {
            if let Some(rest) = wall_target.checked_sub(started.elapsed()) {
                tokio::time::sleep(rest).await;
            }
            owed_s = 0.0;
        }
        if last_report.elapsed() >= Duration::from_secs(1) || done == total {
            let state = if done == total { CleanerState::Done } else { CleanerState::Cleaning };
            robot.seq += 1;
            let p = Progress {
                version: proto::VERSION,
                cleaner: config.id.clone(),
                plan_id: plan.plan_id,
                seq: robot.seq,
                stamp_ns: node::now_ns(),
                state,
                pos_map_m: [robot.pos[0] as f32, robot.pos[1] as f32],
                cells_done: done,
                cells_total: total,
                litres_used: litres as f32,
                elapsed_s: elapsed_s as f32,
                cells_done_new: std::mem::take(&mut fresh),
            };
            let sent = session
                .put(&key, proto::encode(&p, Format::Postcard))
                .encoding(Encoding::from(Format::POSTCARD_MIME))
                .congestion_control(CongestionControl::Block)
                .await;
            match sent {
                Ok(()) => health.frame_out(),
                Err(error) => {
                    health.dropped(1);
                    tracing::warn!(%error, "Progress not sent");
                }
            }
            last_report = Instant::now();
        }
    }
    tracing::info!(plan = plan.plan_id, cells = done, litres, elapsed_s, "Plan finished");
}
