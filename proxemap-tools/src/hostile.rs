//! `proxemap-tools hub-fuzz --valid-hostile`: well-formed but hostile peers against a live hub.
//! While the site's own cameras send honest frames at their rate, it sends valid frames
//! from thousands of invented camera ids (stamps far off, people at the map's edges, full
//! frames), progress for cells never leased from invented and real cleaner ids, and floods
//! of statistics, tracks and plan queries; then checks the invariants through the hub's
//! own keys: every honest frame kept, queries still answered (the slowest heatmap answer
//! measured), the hub's memory and its health reply bounded, and no invented cleaner
//! holding a plan.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use proto::{keys, CleanerState, DetectionFrame, Format, Health, Limits, PlanRequest, Progress, Source, SourceKind};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use zenoh::qos::CongestionControl;

use crate::fuzz::hub_health;

/// What to send.
#[derive(Debug, Clone, clap::Args)]
pub struct HostileArgs {
    /// Hostile frames in all.
    #[arg(long, default_value_t = 1_000_000)]
    pub count: u64,
    /// Distinct invented camera ids they come from.
    #[arg(long, default_value_t = 10_000)]
    pub invented_ids: u64,
    /// Honest frames per second from each of the site's cameras.
    #[arg(long, default_value_t = 10.0)]
    pub honest_hz: f64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// What a run did and saw.
#[derive(Debug, Clone, serde::Serialize)]
pub struct HostileReport {
    pub hostile_frames: u64,
    pub invented_ids: u64,
    pub progress_sent: u64,
    pub queries_sent: u64,
    pub queries_answered: u64,
    /// Per honest camera: frames sent and frames the hub accepted from it.
    pub honest: Vec<(String, u64, u64)>,
    /// Per honest camera: frames that reached the hub's intake (accepted or refused).
    pub honest_arrived: Vec<(String, u64)>,
    pub heatmap_queries: u64,
    pub heatmap_unanswered: u64,
    pub heatmap_slowest_ms: f64,
    pub rss_before_mb: f64,
    pub rss_after_mb: f64,
    pub health_bytes_before: usize,
    pub health_bytes_after: usize,
    /// Cleaners holding a plan that the site does not name.
    pub invented_cleaners_with_plans: Vec<String>,
    pub rejected_by_reason: std::collections::BTreeMap<String, u64>,
    pub seconds: f64,
}

impl HostileReport {
    /// The invariants: every honest frame kept, heatmap queries answered (within 2 s),
    /// memory within 64 MB of before, the health reply of the same order of size (under
    /// ten times and 16 KB: its names come from the code, not from peers; it had grown
    /// 200-fold with invented ids), no invented cleaner with a plan.
    pub fn violations(&self) -> Vec<String> {
        let mut v = Vec::new();
        for (id, sent, kept) in &self.honest {
            if kept != sent {
                v.push(format!("honest camera {id}: {kept} of {sent} frames kept"));
            }
        }
        if self.heatmap_unanswered > 0 || self.heatmap_slowest_ms > 2000.0 {
            v.push(format!(
                "heatmap queries: {} unanswered, slowest {:.0} ms",
                self.heatmap_unanswered, self.heatmap_slowest_ms
            ));
        }
        if self.rss_after_mb - self.rss_before_mb > 64.0 {
            v.push(format!("hub memory grew from {:.0} MB to {:.0} MB", self.rss_before_mb, self.rss_after_mb));
        }
        if self.health_bytes_after > (10 * self.health_bytes_before).min(16 * 1024) {
            v.push(format!("health reply grew from {} to {} bytes", self.health_bytes_before, self.health_bytes_after));
        }
        if !self.invented_cleaners_with_plans.is_empty() {
            v.push(format!("invented cleaners hold plans: {:?}", self.invented_cleaners_with_plans));
        }
        v
    }
}

fn accepted_from(h: &Health, source: &str) -> u64 {
    h.counters.get(&format!("{}{source}", node::FRAMES_ACCEPTED_PREFIX)).copied().unwrap_or(0)
}

fn arrived_from(h: &Health, source: &str) -> u64 {
    h.counters.get(&format!("frames_in.{source}")).copied().unwrap_or(0)
}

fn rss_mb(h: &Health) -> f64 {
    h.counters.get("rss_kb").copied().unwrap_or(0) as f64 / 1024.0
}

/// One hostile frame from an invented id: valid in every field, wrong in what it says.
fn hostile_frame(rng: &mut ChaCha8Rng, site: &site::Site, id: String) -> DetectionFrame {
    let g = site.grid;
    let (w, h) = (g.width as f64 * g.resolution_m, g.height as f64 * g.resolution_m);
    let edge = |rng: &mut ChaCha8Rng| {
        // On the map's edges and corners, just inside.
        let x = if rng.gen_bool(0.5) { g.origin_m[0] + 1e-3 } else { g.origin_m[0] + w - 1e-3 };
        let y = g.origin_m[1] + rng.gen_range(0.0..h);
        if rng.gen_bool(0.5) {
            [x as f32, y as f32]
        } else {
            [y.clamp(g.origin_m[0] + 1e-3, g.origin_m[0] + w - 1e-3) as f32, (g.origin_m[1] + h - 1e-3) as f32]
        }
    };
    let now = node::now_ns();
    let stamp_ns = match rng.gen_range(0..5) {
        0 => now,
        1 => now.saturating_add(86_400_000_000_000),
        2 => now.saturating_sub(86_400_000_000_000),
        3 => u64::MAX - rng.gen_range(0..1000),
        _ => rng.gen_range(0..1_000_000_000),
    };
    let n = if rng.gen_bool(0.1) { Limits::default().max_people } else { rng.gen_range(1..8) };
    let people = (0..n)
        .map(|k| proto::Person {
            facing_conf: 0.5,
            ..proto::Person::standing(k as u64, edge(rng), proto::MaskState::Unmasked, 0.9)
        })
        .collect();
    DetectionFrame {
        version: proto::VERSION,
        source: Source { kind: SourceKind::Camera, id },
        seq: rng.gen(),
        stamp_ns,
        robot_pose: None,
        people,
    }
}

/// The site's cameras sending honest frames at `hz` until `stop`; gives each one's count.
fn honest_cameras(
    session: &zenoh::Session,
    site: &site::Site,
    hz: f64,
    stop: Arc<AtomicBool>,
) -> Vec<tokio::task::JoinHandle<anyhow::Result<(String, u64)>>> {
    site.config
        .cameras
        .iter()
        .take(2)
        .enumerate()
        .map(|(n, c)| {
            let (session, stop, id, site_id) = (session.clone(), stop.clone(), c.id.clone(), site.id().to_string());
            let at = [site.grid.origin_m[0] as f32 + 3.0 + 2.0 * n as f32, site.grid.origin_m[1] as f32 + 4.0];
            tokio::spawn(async move {
                let p = session
                    .declare_publisher(keys::detections(&site_id, SourceKind::Camera, &id))
                    .congestion_control(CongestionControl::Block)
                    .await
                    .map_err(|e| anyhow::anyhow!("{e}"))?;
                let seq0 = node::now_ns() / 1000;
                let mut sent = 0u64;
                let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / hz.max(0.1)));
                while !stop.load(Ordering::Relaxed) {
                    tick.tick().await;
                    let person = proto::Person::standing(1, at, proto::MaskState::Masked, 0.9);
                    let f = DetectionFrame {
                        version: proto::VERSION,
                        source: Source { kind: SourceKind::Camera, id: id.clone() },
                        seq: seq0 + sent + 1,
                        stamp_ns: node::now_ns(),
                        robot_pose: None,
                        people: vec![person],
                    };
                    p.put(proto::encode(&f, Format::Postcard)).await.map_err(|e| anyhow::anyhow!("{e}"))?;
                    sent += 1;
                }
                Ok((format!("camera/{id}"), sent))
            })
        })
        .collect()
}

/// Floods statistics, tracks and plan queries (plans for invented cleaners) until `stop`.
fn query_flood(
    session: &zenoh::Session,
    site_id: &str,
    stop: Arc<AtomicBool>,
    sent: Arc<AtomicU64>,
    answered: Arc<AtomicU64>,
) -> tokio::task::JoinHandle<()> {
    let (session, site_id) = (session.clone(), site_id.to_string());
    tokio::spawn(async move {
        let mut k = 0u64;
        while !stop.load(Ordering::Relaxed) {
            k += 1;
            let (key, payload) = match k % 3 {
                0 => (format!("{}?format=json", keys::stats(&site_id, "*")), None),
                1 => (keys::tracks(&site_id), None),
                _ => {
                    let cleaner = format!("ghost-{k}");
                    let req = PlanRequest { version: proto::VERSION, cleaner: cleaner.clone(), pos_map_m: None };
                    (keys::plan(&site_id, &cleaner), Some(proto::encode(&req, Format::Postcard)))
                }
            };
            let get = session.get(&key).timeout(Duration::from_secs(5));
            let get = match payload {
                Some(p) => get.payload(p),
                None => get,
            };
            sent.fetch_add(1, Ordering::Relaxed);
            let answered = answered.clone();
            if let Ok(replies) = get.await {
                tokio::spawn(async move {
                    if replies.recv_async().await.is_ok() {
                        answered.fetch_add(1, Ordering::Relaxed);
                    }
                });
            }
            if k.is_multiple_of(32) {
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }
    })
}

/// Progress for cells never leased, from invented cleaners and the site's own, until `stop`.
fn progress_flood(
    session: &zenoh::Session,
    site: &site::Site,
    seed: u64,
    stop: Arc<AtomicBool>,
) -> tokio::task::JoinHandle<anyhow::Result<u64>> {
    let (session, site_id, g) = (session.clone(), site.id().to_string(), site.grid);
    let mut ids: Vec<String> = site.config.cleaners.iter().map(|c| c.id.clone()).collect();
    ids.extend((0..50).map(|k| format!("ghost-cleaner-{k}")));
    tokio::spawn(async move {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9e37);
        let mut sent = 0u64;
        while !stop.load(Ordering::Relaxed) {
            let id = &ids[rng.gen_range(0..ids.len())];
            let n = rng.gen_range(1..500);
            let cells: Vec<[u32; 2]> =
                (0..n).map(|_| [rng.gen_range(0..g.width), rng.gen_range(0..g.height)]).collect();
            let p = Progress {
                version: proto::VERSION,
                cleaner: id.clone(),
                plan_id: rng.gen(),
                seq: rng.gen(),
                stamp_ns: node::now_ns(),
                state: CleanerState::Cleaning,
                pos_map_m: [g.origin_m[0] as f32 + 1.0, g.origin_m[1] as f32 + 1.0],
                cells_done: u32::MAX,
                cells_total: u32::MAX,
                litres_used: 1e6,
                elapsed_s: 1e6,
                cells_done_new: cells,
            };
            session
                .put(keys::progress(&site_id, id), proto::encode(&p, Format::Postcard))
                .await
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            sent += 1;
            if sent.is_multiple_of(16) {
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        }
        Ok(sent)
    })
}

/// Heatmap queries every 250 ms until `stop`: how many went unanswered, the slowest.
fn heatmap_watch(
    session: &zenoh::Session,
    site_id: &str,
    stop: Arc<AtomicBool>,
) -> tokio::task::JoinHandle<(u64, u64, f64)> {
    let (session, key) = (session.clone(), keys::heatmap(site_id, "10s"));
    tokio::spawn(async move {
        let (mut n, mut missed, mut slowest) = (0u64, 0u64, 0.0f64);
        while !stop.load(Ordering::Relaxed) {
            n += 1;
            let t = Instant::now();
            let answered = match session.get(&key).timeout(Duration::from_secs(10)).await {
                Ok(r) => r.recv_async().await.is_ok_and(|r| r.result().is_ok()),
                Err(_) => false,
            };
            if answered {
                slowest = slowest.max(t.elapsed().as_secs_f64() * 1e3);
            } else {
                missed += 1;
            }
            tokio::time::sleep(Duration::from_millis(250)).await;
        }
        (n, missed, slowest)
    })
}

/// Runs the hostile peers against the hub and reports. `session` carries the honest
/// cameras and the observer's queries; `attacker`, a session of its own as a hostile peer
/// is, the invented frames, progress and query floods (one session for both would make
/// the honest frames wait behind the flood in the sender's own queue).
pub async fn valid_hostile(
    session: &zenoh::Session,
    attacker: &zenoh::Session,
    site: &site::Site,
    a: &HostileArgs,
) -> anyhow::Result<HostileReport> {
    let site_id = site.id();
    let before = hub_health(session, site_id).await?;
    let health_bytes_before = proto::encode(&before, Format::Postcard).len();
    let stop = Arc::new(AtomicBool::new(false));
    let (q_sent, q_answered) = (Arc::new(AtomicU64::new(0)), Arc::new(AtomicU64::new(0)));
    let start = Instant::now();
    let honest = honest_cameras(session, site, a.honest_hz, stop.clone());
    let queries = query_flood(attacker, site_id, stop.clone(), q_sent.clone(), q_answered.clone());
    let progress = progress_flood(attacker, site, a.seed, stop.clone());
    let watch = heatmap_watch(session, site_id, stop.clone());
    let mut rng = ChaCha8Rng::seed_from_u64(a.seed);
    for n in 0..a.count {
        let id = format!("x{}", n % a.invented_ids.max(1));
        let f = hostile_frame(&mut rng, site, id.clone());
        attacker
            .put(keys::detections(site_id, SourceKind::Camera, &id), proto::encode(&f, Format::Postcard))
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        if n % 100_000 == 99_999 {
            tracing::info!(sent = n + 1, "Hostile frames");
        }
    }
    // Honest cameras go on a little after the flood, so the hub is judged at its end too.
    tokio::time::sleep(Duration::from_secs(2)).await;
    stop.store(true, Ordering::Relaxed);
    let mut honest_sent = Vec::new();
    for h in honest {
        honest_sent.push(h.await.context("honest camera")??);
    }
    let progress_sent = progress.await.context("progress flood")??;
    queries.await.context("query flood")?;
    let (heatmap_queries, heatmap_unanswered, heatmap_slowest_ms) = watch.await.context("heatmap watch")?;
    let after = settle(session, site_id, &before, &honest_sent).await?;
    let plans = current_plans(session, site_id).await?;
    let named: Vec<&str> = site.config.cleaners.iter().map(|c| c.id.as_str()).collect();
    let mut rejected_by_reason = std::collections::BTreeMap::new();
    for (reason, n) in &after.rejected {
        let d = n - before.rejected.get(reason).copied().unwrap_or(0);
        if d > 0 {
            rejected_by_reason.insert(reason.clone(), d);
        }
    }
    Ok(HostileReport {
        hostile_frames: a.count,
        invented_ids: a.invented_ids,
        progress_sent,
        queries_sent: q_sent.load(Ordering::Relaxed),
        queries_answered: q_answered.load(Ordering::Relaxed),
        honest: honest_sent
            .iter()
            .map(|(s, n)| (s.clone(), *n, accepted_from(&after, s) - accepted_from(&before, s)))
            .collect(),
        honest_arrived: honest_sent
            .iter()
            .map(|(s, _)| (s.clone(), arrived_from(&after, s) - arrived_from(&before, s)))
            .collect(),
        heatmap_queries,
        heatmap_unanswered,
        heatmap_slowest_ms,
        rss_before_mb: rss_mb(&before),
        rss_after_mb: rss_mb(&after),
        health_bytes_before,
        health_bytes_after: proto::encode(&after, Format::Postcard).len(),
        invented_cleaners_with_plans: plans.into_iter().filter(|c| !named.contains(&c.as_str())).collect(),
        rejected_by_reason,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// Waits until the hub has taken every honest frame (or stopped making progress for 20 s).
async fn settle(
    session: &zenoh::Session,
    site_id: &str,
    before: &Health,
    honest: &[(String, u64)],
) -> anyhow::Result<Health> {
    let mut last = (0u64, Instant::now());
    loop {
        let h = hub_health(session, site_id).await?;
        let kept: u64 = honest.iter().map(|(s, _)| accepted_from(&h, s) - accepted_from(before, s)).sum();
        if kept >= honest.iter().map(|(_, n)| n).sum::<u64>() {
            return Ok(h);
        }
        if h.frames_in != last.0 {
            last = (h.frames_in, Instant::now());
        } else if last.1.elapsed() > Duration::from_secs(20) {
            return Ok(h);
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// The cleaners the hub says hold a plan (`plan/*/current`).
async fn current_plans(session: &zenoh::Session, site_id: &str) -> anyhow::Result<Vec<String>> {
    let replies = session
        .get(keys::plan_current(site_id, "*"))
        .timeout(Duration::from_secs(5))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut out = Vec::new();
    while let Ok(r) = replies.recv_async().await {
        if let Ok(s) = r.result() {
            let p: proto::CleaningPlan = node::decode_bytes(s.payload(), s.encoding(), &Limits::default())?;
            out.push(p.cleaner);
        }
    }
    Ok(out)
}
