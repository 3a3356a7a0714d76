//! `proxemap-tools load-bench`: the hub's whole path under N sources, end to end, on real
//! processes: a `proxemap-router`, a `fusion-hub` connected to it, and N simulated cameras,
//! each its own publisher (its own key and sequence) spread over a few client sessions of
//! this process, all through the router. For each N the offered rate is ramped (frames
//! per second per source, `people` observations each) until the hub saturates; each step
//! reports frames/s and observations/s offered and accepted, detection-to-visible latency
//! (a probe camera's fresh person, from its stamp until a client outside the hub sees it
//! in `tracks`) p50 and p99, the hub's CPU (share of one core) and resident memory, and the
//! frames the hub refused, by reason. A table, JSON, and a PNG plot of accepted rate and
//! p99 latency against offered load.
//!
//! A tool, not deployed; the machine it runs on is its result's first line.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use proto::{keys, DetectionFrame, Format, Limits, MaskState, Person, Posture, Source, SourceKind};
use rand::{Rng, SeedableRng};

use crate::soak::{copy_site, percentile, rss_kb, Kids};

#[derive(Debug, Clone, clap::Args)]
pub struct LoadArgs {
    /// Source counts, one hub run each.
    #[arg(long, value_delimiter = ',', default_value = "1,10,100,1000")]
    pub sources: Vec<u32>,
    /// People in every frame (at most `MAX_PEOPLE` / sources: the hub's fusion holds at
    /// most 4,096 tracks, and past it people are capped, not fused).
    #[arg(long, default_value_t = 5)]
    pub people: u32,
    /// Frames per second per source, the ramp's steps (each until the hub saturates).
    #[arg(long, value_delimiter = ',', default_value = "1,2,5,10,20,50,100,200,500,1000,2000")]
    pub fps: Vec<f64>,
    /// Offered frames per second (all sources) beyond which a step is not run.
    #[arg(long, default_value_t = 20_000.0)]
    pub max_offered: f64,
    /// Seconds each step runs (the first second is not measured).
    #[arg(long, default_value_t = 6.0)]
    pub step_s: f64,
    /// Cores the hub may run on (`taskset`, cores 0..N-1); all by default.
    #[arg(long)]
    pub hub_cores: Option<u32>,
    /// Client sessions the sources are spread over.
    #[arg(long, default_value_t = 8)]
    pub sessions: u32,
    /// Where the plot goes.
    #[arg(long, default_value = "target/load-bench.png")]
    pub plot: PathBuf,
    #[arg(long)]
    pub json: bool,
}

/// One step of the ramp.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Step {
    pub sources: u32,
    pub people_per_frame: u32,
    pub fps_per_source: f64,
    pub offered_fps: f64,
    pub offered_obs_per_s: f64,
    pub accepted_fps: f64,
    pub accepted_obs_per_s: f64,
    pub latency_p50_ms: f64,
    pub latency_p99_ms: f64,
    pub latency_samples: usize,
    /// Probes not seen in `tracks` within 2 s.
    pub probes_lost: u64,
    /// The hub's CPU time over the step's wall time (1.0 is one core).
    pub hub_cpu: f64,
    pub hub_rss_mb: f64,
    /// Frames refused in the step, by reason.
    pub refused: std::collections::BTreeMap<String, u64>,
    /// Frames waiting in the hub's intake at the step's end.
    pub intake_queued: u64,
    /// Frames the hub's clock took as late in the step (`late_frames`).
    pub late_frames: u64,
    /// People not given a track in the step (the fusion's caps, `fusion_capped`).
    pub fusion_capped: u64,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct Report {
    pub machine: String,
    /// The splat alone in this process, observations per second on one core (the same
    /// kernel and grid: `hub-bench`'s measure), for the end-to-end rate to be read against.
    pub splat_obs_per_s: f64,
    pub hub_cores: Option<u32>,
    pub steps: Vec<Step>,
}

const PROBE: &str = "probe";

/// People in all frames of one instant at most (under the fusion's 4,096 tracks).
pub const MAX_PEOPLE: u32 = 4000;

/// The site with `n` cameras `load-<k>` (copies of its first camera) and the probe.
fn site_with(site_dir: &Path, dir: &Path, n: u32) -> anyhow::Result<Vec<String>> {
    let mut v = copy_site(site_dir, dir)?;
    let first = v
        .get("cameras")
        .and_then(|c| c.as_array())
        .and_then(|c| c.first())
        .cloned()
        .context("the site has no camera to copy")?;
    let ids: Vec<String> = (0..n).map(|k| format!("load-{k}")).chain([PROBE.to_string()]).collect();
    let cams = ids
        .iter()
        .map(|id| {
            let mut c = first.clone();
            if let Some(t) = c.as_table_mut() {
                t.insert("id".into(), toml::Value::String(id.clone()));
            }
            c
        })
        .collect();
    if let Some(t) = v.as_table_mut() {
        t.insert("cameras".into(), toml::Value::Array(cams));
        // Robots and cleaners would only add their own traffic.
        t.remove("robots");
    }
    std::fs::write(dir.join("site.toml"), toml::to_string(&v)?)?;
    Ok(ids)
}

/// User plus system CPU seconds of `pid` so far.
fn cpu_s(pid: u32) -> Option<f64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name, which is in parentheses and may hold spaces.
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

pub(crate) async fn session(ep: &str) -> anyhow::Result<zenoh::Session> {
    let mut c = zenoh::Config::default();
    let err = |e: Box<dyn std::error::Error + Send + Sync>| anyhow::anyhow!("{e}");
    c.insert_json5("mode", "\"client\"").map_err(err)?;
    c.insert_json5("connect/endpoints", &format!("[\"{ep}\"]")).map_err(err)?;
    c.insert_json5("scouting/multicast/enabled", "false").map_err(err)?;
    zenoh::open(c).await.map_err(|e| anyhow::anyhow!("opening a session to {ep}: {e}"))
}

/// A standing, masked bench person of known size and facing (what `hub-bench` sends too).
pub(crate) fn person(track: u64, x: f32, y: f32) -> Person {
    Person {
        track,
        pos_map_m: [x, y],
        facing_rad: 0.5,
        facing_conf: 0.9,
        height_m: Some(1.7),
        shoulder_m: Some(0.42),
        hip_m: Some(0.33),
        posture: Posture::Standing,
        mask: MaskState::Masked,
        conf: 0.9,
    }
}

/// The hub's health: accepted frames and refusals by reason.
pub(crate) async fn hub_health(s: &zenoh::Session, site: &str) -> Option<proto::Health> {
    let replies = s.get(keys::health(site, keys::HUB_PROCESS)).timeout(Duration::from_secs(5)).await.ok()?;
    while let Ok(r) = replies.recv_async().await {
        if let Ok(sample) = r.result() {
            let fmt = node::format_of(sample.encoding());
            if let Ok(h) = proto::decode_with::<proto::Health>(&sample.payload().to_bytes(), fmt, &Limits::default()) {
                return Some(h);
            }
        }
    }
    None
}

/// The sources' publishing for one step: every source `fps` frames a second, spread
/// evenly over the step, each with `people` near its own spot on the floor.
#[allow(clippy::too_many_arguments)]
pub(crate) async fn publish(
    s: zenoh::Session,
    site: String,
    ids: Vec<String>,
    spots: Vec<[f32; 2]>,
    people: u32,
    fps: f64,
    stop: Arc<AtomicBool>,
    sent: Arc<AtomicU64>,
    seq0: u64,
) {
    let pubs: Vec<_> = {
        let mut v = Vec::new();
        for id in &ids {
            if let Ok(p) = s
                .declare_publisher(keys::detections(&site, SourceKind::Camera, id))
                .encoding(zenoh::bytes::Encoding::from(Format::POSTCARD_MIME))
                .await
            {
                v.push(p);
            }
        }
        v
    };
    let n = pubs.len().max(1);
    let period = Duration::from_secs_f64(1.0 / (fps * n as f64));
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seq0);
    let (mut k, mut seq) = (0usize, seq0);
    while !stop.load(Ordering::Relaxed) {
        tick.tick().await;
        let i = k % n;
        k += 1;
        if i == 0 {
            seq += 1;
        }
        let [x, y] = spots[i];
        let frame = DetectionFrame {
            version: proto::VERSION,
            source: Source { kind: SourceKind::Camera, id: ids[i].clone() },
            seq,
            stamp_ns: node::now_ns(),
            robot_pose: None,
            people: (0..people)
                .map(|p| {
                    let dx = (p % 3) as f32 * 0.8 + rng.gen_range(-0.02..0.02);
                    let dy = (p / 3) as f32 * 0.8 + rng.gen_range(-0.02..0.02);
                    person(u64::from(p) + 1, x + dx, y + dy)
                })
                .collect(),
        };
        if pubs[i].put(proto::encode(&frame, Format::Postcard)).await.is_ok() {
            sent.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// Probes: a fresh person from the probe camera, timed from its stamp until `tracks`
/// (asked by a client outside the hub) holds it. Returns (latencies in ms, probes lost).
async fn probe(s: zenoh::Session, site: String, spot: [f32; 2], stop: Arc<AtomicBool>) -> (Vec<f64>, u64) {
    let key = keys::detections(&site, SourceKind::Camera, PROBE);
    let tracks_key = keys::tracks(&site);
    let (mut out, mut lost, mut seq, mut first) = (Vec::new(), 0u64, node::now_ns() / 1000, true);
    while !stop.load(Ordering::Relaxed) {
        seq += 1;
        // Always the same spot: the frame is visible once the probe's track there was
        // updated by it (`last_seen_ns` at or after its stamp).
        let [x, y] = spot;
        let frame = DetectionFrame {
            version: proto::VERSION,
            source: Source { kind: SourceKind::Camera, id: PROBE.into() },
            seq,
            stamp_ns: node::now_ns(),
            robot_pose: None,
            people: vec![person(1, x, y)],
        };
        let put = s
            .put(&key, proto::encode(&frame, Format::Postcard))
            .encoding(zenoh::bytes::Encoding::from(Format::POSTCARD_MIME))
            .await;
        if put.is_err() {
            continue;
        }
        let mut seen = false;
        while !seen && node::now_ns().saturating_sub(frame.stamp_ns) < 2_000_000_000 {
            let Ok(replies) = s.get(&tracks_key).timeout(Duration::from_secs(2)).await else { break };
            while let Ok(r) = replies.recv_async().await {
                if let Ok(sample) = r.result() {
                    let t: Result<proto::Tracks, _> =
                        proto::decode(&sample.payload().to_bytes(), node::format_of(sample.encoding()));
                    seen |= t.is_ok_and(|t| {
                        t.tracks.iter().any(|tr| {
                            (tr.pos_map_m[0] - x).hypot(tr.pos_map_m[1] - y) < 0.3 && tr.last_seen_ns >= frame.stamp_ns
                        })
                    });
                }
            }
        }
        // The first probe of a step also waits for the query's routes; not counted.
        if first {
            first = false;
        } else if seen {
            out.push(node::now_ns().saturating_sub(frame.stamp_ns) as f64 / 1e6);
        } else {
            lost += 1;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    (out, lost)
}

/// No source's spot is this near the probe's (its people reach 1.6 m right and 0.8 m up).
const PROBE_CLEAR_M: f32 = 4.0;

/// Spots on free floor, one per source and the probe's last, spread over the floor; each
/// with room for its people (three to a row, 0.8 m apart).
fn spots(site: &site::Site, n: usize, people: u32) -> Vec<[f32; 2]> {
    let g = site.grid;
    let free = g.free_cells(&site.map);
    let is_free = |x: f32, y: f32| g.cell_of(f64::from(x), f64::from(y)).is_some_and(|(i, j)| free[g.index(i, j)]);
    let fits = |x: f32, y: f32, probe: bool| {
        let n = if probe { 1 } else { people };
        (0..n).all(|p| is_free(x + (p % 3) as f32 * 0.8, y + (p / 3) as f32 * 0.8))
    };
    let room: Vec<[f32; 2]> = (0..g.len())
        .filter(|&k| free[k])
        .map(|k| {
            let [x, y] = g.centre((k % g.width as usize) as u32, (k / g.width as usize) as u32);
            [x as f32, y as f32]
        })
        .collect();
    let pick = |k: usize, probe: bool, away: Option<[f32; 2]>| {
        (0..room.len())
            .map(|t| room[(k * 7919 + t * 104_729) % room.len()])
            .find(|&[x, y]| fits(x, y, probe) && away.is_none_or(|[ax, ay]| (x - ax).hypot(y - ay) > PROBE_CLEAR_M))
            .unwrap_or([1.0, 1.0])
    };
    // The probe's spot first, and no source's people near it: its person is fused with
    // nobody else's, so its track sits where it stands.
    let probe = pick(n, true, None);
    (0..n).map(|k| pick(k, false, Some(probe))).chain([probe]).collect()
}

/// Runs the ramp for `n` sources on fresh processes.
async fn run_n(site_dir: &Path, args: &LoadArgs, n: u32) -> anyhow::Result<Vec<Step>> {
    let dir = std::env::temp_dir().join(format!("proxemap-load-{}-{n}", std::process::id()));
    let ids = site_with(site_dir, &dir, n)?;
    let site = site::Site::load(&dir)?;
    let site_id = site.id().to_string();
    let exe = std::env::current_exe()?;
    let bin = exe.parent().context("binary directory")?.to_path_buf();
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let log =
        |name: &str| -> anyhow::Result<Stdio> { Ok(std::fs::File::create(dir.join(format!("{name}.log")))?.into()) };
    let mut kids = Kids(Vec::new());
    let router_cfg = PathBuf::from("deploy/zenoh/site-router-plain.json5");
    anyhow::ensure!(router_cfg.exists(), "{} not found: run from the repository's root", router_cfg.display());
    kids.0.push(
        Command::new(bin.join("proxemap-router"))
            .args(["--config", router_cfg.to_str().context("utf-8")?, "--listen", &ep])
            .stdout(Stdio::null())
            .stderr(log("router")?)
            .spawn()
            .context("starting proxemap-router")?,
    );
    tokio::time::sleep(Duration::from_millis(500)).await;
    let dir_s = dir.to_str().context("utf-8")?;
    let mut hub = match args.hub_cores {
        Some(c) => {
            let mut cmd = Command::new("taskset");
            cmd.args(["-c", &format!("0-{}", c.max(1) - 1)]).arg(bin.join("fusion-hub"));
            cmd
        }
        None => Command::new(bin.join("fusion-hub")),
    };
    let hub = hub
        .args(["--site", dir_s, "--connect", &ep])
        .stdout(Stdio::null())
        .stderr(log("fusion-hub")?)
        .spawn()
        .context("starting fusion-hub")?;
    let hub_pid = hub.id();
    kids.0.push(hub);
    let watcher = session(&ep).await?;
    let until = Instant::now() + Duration::from_secs(60);
    while hub_health(&watcher, &site_id).await.is_none() {
        anyhow::ensure!(Instant::now() < until, "the hub did not answer within 60 s (see {})", dir.display());
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
    let k = args.sessions.clamp(1, n.max(1)) as usize;
    let mut sessions = Vec::new();
    for _ in 0..k {
        sessions.push(session(&ep).await?);
    }
    let people = args.people.min(MAX_PEOPLE / n.max(1)).max(1);
    let all_spots = spots(&site, n as usize, people);
    let sources = &ids[..n as usize];
    let mut steps = Vec::new();
    for &fps in &args.fps {
        let offered_target = fps * f64::from(n);
        if offered_target > args.max_offered {
            break;
        }
        let stop = Arc::new(AtomicBool::new(false));
        let sent = Arc::new(AtomicU64::new(0));
        let mut tasks = Vec::new();
        for (si, s) in sessions.iter().enumerate() {
            let mine: Vec<usize> = (0..sources.len()).filter(|i| i % k == si).collect();
            if mine.is_empty() {
                continue;
            }
            tasks.push(tokio::spawn(publish(
                s.clone(),
                site_id.clone(),
                mine.iter().map(|&i| sources[i].clone()).collect(),
                mine.iter().map(|&i| all_spots[i]).collect(),
                people,
                fps,
                stop.clone(),
                sent.clone(),
                node::now_ns() / 1000 + si as u64 * 1_000_000,
            )));
        }
        // The first second settles; then measure.
        tokio::time::sleep(Duration::from_secs(1)).await;
        let h0 = hub_health(&watcher, &site_id).await.context("hub health")?;
        let (cpu0, sent0, t0) = (cpu_s(hub_pid).unwrap_or(0.0), sent.load(Ordering::Relaxed), Instant::now());
        let probe_stop = Arc::new(AtomicBool::new(false));
        let prober = tokio::spawn(probe(watcher.clone(), site_id.clone(), all_spots[n as usize], probe_stop.clone()));
        tokio::time::sleep(Duration::from_secs_f64((args.step_s - 1.0).max(1.0))).await;
        probe_stop.store(true, Ordering::Relaxed);
        let (mut lat, lost) = prober.await.unwrap_or_default();
        let (cpu1, sent1, wall) = (cpu_s(hub_pid).unwrap_or(0.0), sent.load(Ordering::Relaxed), t0.elapsed());
        let h1 = hub_health(&watcher, &site_id).await.context("hub health")?;
        stop.store(true, Ordering::Relaxed);
        for t in tasks {
            let _ = t.await;
        }
        let secs = wall.as_secs_f64();
        let count = |h: &proto::Health, c: &str| h.counters.get(c).copied().unwrap_or(0);
        let accepted = count(&h1, "frames_accepted").saturating_sub(count(&h0, "frames_accepted"));
        // The probe's frames are the hub's too.
        let accepted = accepted.saturating_sub(lat.len() as u64 + lost);
        let refused = h1
            .rejected
            .iter()
            .filter_map(|(r, &v)| {
                let d = v.saturating_sub(h0.rejected.get(r).copied().unwrap_or(0));
                (d > 0).then(|| (r.clone(), d))
            })
            .collect();
        let offered = (sent1 - sent0) as f64 / secs;
        let step = Step {
            sources: n,
            people_per_frame: people,
            fps_per_source: fps,
            offered_fps: offered,
            offered_obs_per_s: offered * f64::from(people),
            accepted_fps: accepted as f64 / secs,
            accepted_obs_per_s: accepted as f64 / secs * f64::from(people),
            latency_p50_ms: percentile(&mut lat, 0.5),
            latency_p99_ms: percentile(&mut lat, 0.99),
            latency_samples: lat.len(),
            probes_lost: lost,
            hub_cpu: (cpu1 - cpu0) / secs,
            hub_rss_mb: rss_kb(hub_pid).unwrap_or(0) as f64 / 1024.0,
            refused,
            intake_queued: count(&h1, "intake_queued"),
            late_frames: count(&h1, "late_frames").saturating_sub(count(&h0, "late_frames")),
            fusion_capped: count(&h1, "fusion_capped").saturating_sub(count(&h0, "fusion_capped")),
        };
        eprintln!("{}", row(&step));
        // Saturated: a tenth of what was offered not taken (and more than counting's edges
        // explain), or the sources could not offer what was asked.
        let short = (step.offered_fps - step.accepted_fps) * secs;
        let saturated =
            (step.accepted_fps < 0.9 * step.offered_fps && short > 20.0) || step.offered_fps < 0.8 * offered_target;
        steps.push(step);
        // Let the hub drain before the next step.
        tokio::time::sleep(Duration::from_secs(2)).await;
        if saturated {
            break;
        }
    }
    for s in sessions {
        let _ = s.close().await;
    }
    let _ = watcher.close().await;
    drop(kids);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(steps)
}

fn row(s: &Step) -> String {
    let mut refused: Vec<String> = s.refused.iter().map(|(r, n)| format!("{r} {n}")).collect();
    for (what, n) in [("queued", s.intake_queued), ("late", s.late_frames), ("capped people", s.fusion_capped)] {
        if n > 0 {
            refused.push(format!("{what} {n}"));
        }
    }
    format!(
        "| {} | {} | {} | {:.0} | {:.0} | {:.0} ({:.0} %) | {:.1} | {:.1} | {} ({} lost) | {:.2} | {:.0} | {} |",
        s.sources,
        s.people_per_frame,
        s.fps_per_source,
        s.offered_fps,
        s.offered_obs_per_s,
        s.accepted_fps,
        100.0 * s.accepted_fps / s.offered_fps.max(1e-9),
        s.latency_p50_ms,
        s.latency_p99_ms,
        s.latency_samples,
        s.probes_lost,
        s.hub_cpu,
        s.hub_rss_mb,
        if refused.is_empty() { "-".to_string() } else { refused.join(", ") },
    )
}

pub fn table(r: &Report) -> String {
    let cores = r.hub_cores.map_or("all cores".to_string(), |c| format!("{c} core(s)"));
    let mut out = format!(
        "{}; the hub on {cores}; the splat alone: {:.0} observations/s on one core\n\n",
        r.machine, r.splat_obs_per_s
    );
    out += "| sources | people | fps each | offered frames/s | offered obs/s | accepted frames/s | p50 ms | p99 ms | probes | hub cores | hub MB | refused |\n";
    out += "|---|---|---|---|---|---|---|---|---|---|---|---|\n";
    for s in &r.steps {
        out += &row(s);
        out.push('\n');
    }
    out
}

pub(crate) fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|c| {
            c.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_default();
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    format!("{cores} cores, {cpu}")
}

pub async fn bench(site_dir: &Path, args: &LoadArgs) -> anyhow::Result<Report> {
    let mut steps = Vec::new();
    for &n in &args.sources {
        steps.extend(run_n(site_dir, args, n.max(1)).await?);
    }
    let site = site::Site::load(site_dir)?;
    let splat_obs_per_s = crate::hub_bench::splat_rate(&site, 20_000).per_s;
    let r = Report { machine: machine(), splat_obs_per_s, hub_cores: args.hub_cores, steps };
    if let Some(parent) = args.plot.parent() {
        std::fs::create_dir_all(parent)?;
    }
    std::fs::write(&args.plot, plot(&r)).with_context(|| format!("writing {}", args.plot.display()))?;
    Ok(r)
}

/// Accepted frames/s (top) and p99 latency (bottom, ms) against offered frames/s, both
/// axes log10, one colour per source count.
pub fn plot(r: &Report) -> Vec<u8> {
    use fusion_hub::render::{draw_text, encode_png, put};
    const W: u32 = 900;
    const PANEL: u32 = 300;
    const H: u32 = 2 * PANEL + 60;
    const LEFT: u32 = 70;
    let mut rgb = vec![255u8; (W * H * 3) as usize];
    let colours = [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189], [140, 86, 75]];
    let (x_lo, x_hi) = (0.0f64, 5.0f64); // 1 .. 100,000 frames/s
    let x_of = |v: f64| LEFT + ((v.max(1.0).log10() - x_lo) / (x_hi - x_lo) * f64::from(W - LEFT - 20)) as u32;
    // Panels: (top y, log10 range).
    let panels = [(20u32, (0.0f64, 5.0f64)), (PANEL + 40, (0.0f64, 4.0f64))];
    for (p, &(top, (lo, hi))) in panels.iter().enumerate() {
        let y_of = |v: f64| {
            top + PANEL - ((v.max(1.0).log10() - lo) / (hi - lo)).clamp(0.0, 1.0).mul_add(f64::from(PANEL), 0.0) as u32
        };
        for x in LEFT..W - 20 {
            put(&mut rgb, W, x, top + PANEL, [0, 0, 0]);
        }
        for y in top..=top + PANEL {
            put(&mut rgb, W, LEFT, y, [0, 0, 0]);
        }
        for d in 0..=(hi as u32) {
            let y = y_of(10f64.powi(d as i32));
            for x in LEFT - 4..W - 20 {
                if x < LEFT || x % 4 == 0 {
                    put(&mut rgb, W, x, y, [160, 160, 160]);
                }
            }
            draw_text(&mut rgb, W, 8, y.saturating_sub(5), &format!("1e{d}"));
        }
        if p == 1 {
            // The 50 ms goal.
            let y = y_of(50.0);
            for x in (LEFT..W - 20).step_by(3) {
                put(&mut rgb, W, x, y, [214, 39, 40]);
            }
        }
        for d in 0..=(x_hi as u32) {
            let x = x_of(10f64.powi(d as i32));
            for y in top + PANEL..top + PANEL + 4 {
                put(&mut rgb, W, x, y, [0, 0, 0]);
            }
            draw_text(&mut rgb, W, x.saturating_sub(8), top + PANEL + 8, &format!("1e{d}"));
        }
        let mut ns: Vec<u32> = r.steps.iter().map(|s| s.sources).collect();
        ns.dedup();
        for (ci, n) in ns.iter().enumerate() {
            let c = colours[ci % colours.len()];
            let pts: Vec<(u32, u32)> = r
                .steps
                .iter()
                .filter(|s| s.sources == *n)
                .map(|s| {
                    let v = if p == 0 { s.accepted_fps } else { s.latency_p99_ms };
                    (x_of(s.offered_fps), y_of(if v.is_finite() { v } else { 1e4 }))
                })
                .collect();
            for w in pts.windows(2) {
                let ((x0, y0), (x1, y1)) = (w[0], w[1]);
                let steps = (x1.abs_diff(x0)).max(y1.abs_diff(y0)).max(1);
                for t in 0..=steps {
                    let f = f64::from(t) / f64::from(steps);
                    let x = (f64::from(x0) + (f64::from(x1) - f64::from(x0)) * f) as u32;
                    let y = (f64::from(y0) + (f64::from(y1) - f64::from(y0)) * f) as u32;
                    put(&mut rgb, W, x, y, c);
                    put(&mut rgb, W, x, y + 1, c);
                }
            }
            for &(x, y) in &pts {
                for dx in 0..5 {
                    for dy in 0..5 {
                        put(&mut rgb, W, (x + dx).saturating_sub(2), (y + dy).saturating_sub(2), c);
                    }
                }
            }
            // The legend: the source count in its colour's box.
            let lx = W - 120;
            let ly = top + 10 + ci as u32 * 16;
            for dx in 0..10 {
                for dy in 0..10 {
                    put(&mut rgb, W, lx + dx, ly + dy, c);
                }
            }
            draw_text(&mut rgb, W, lx + 16, ly, &n.to_string());
        }
    }
    encode_png(W, H, &rgb)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_loaded_site_lists_every_source_and_their_spots_are_free_floor() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt");
        let dir = std::env::temp_dir().join(format!("proxemap-load-test-{}", std::process::id()));
        let ids = site_with(&root, &dir, 40).expect("site written");
        assert_eq!(ids.len(), 41);
        let site = site::Site::load(&dir).expect("the loaded site loads");
        let cams: Vec<&str> = site.config.cameras.iter().map(|c| c.id.as_str()).collect();
        assert_eq!(cams, ids.iter().map(String::as_str).collect::<Vec<_>>());
        assert!(site.config.robots.is_empty());
        let g = site.grid;
        let free = g.free_cells(&site.map);
        let spots = spots(&site, 40, 5);
        assert_eq!(spots.len(), 41);
        let probe = spots[40];
        assert!(spots[..40].iter().all(|s| (s[0] - probe[0]).hypot(s[1] - probe[1]) > PROBE_CLEAR_M));
        for (k, &[x, y]) in spots.iter().enumerate() {
            let n = if k == 40 { 1 } else { 5 };
            for p in 0..n {
                let (px, py) = (x + (p % 3) as f32 * 0.8, y + (p / 3) as f32 * 0.8);
                let (i, j) = g.cell_of(f64::from(px), f64::from(py)).expect("on the map");
                assert!(free[g.index(i, j)], "spot {k} person {p} at ({px}, {py}) is not free floor");
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_plot_is_a_png_of_both_panels() {
        let step = |n: u32, offered: f64, accepted: f64, p99: f64| Step {
            sources: n,
            people_per_frame: 5,
            fps_per_source: offered / f64::from(n),
            offered_fps: offered,
            offered_obs_per_s: offered * 5.0,
            accepted_fps: accepted,
            accepted_obs_per_s: accepted * 5.0,
            latency_p50_ms: p99 / 3.0,
            latency_p99_ms: p99,
            latency_samples: 20,
            probes_lost: 0,
            hub_cpu: 0.5,
            hub_rss_mb: 30.0,
            refused: Default::default(),
            intake_queued: 0,
            late_frames: 0,
            fusion_capped: 0,
        };
        let r = Report {
            machine: "test".into(),
            splat_obs_per_s: 1e5,
            hub_cores: Some(1),
            steps: vec![
                step(10, 100.0, 100.0, 5.0),
                step(10, 1000.0, 990.0, 20.0),
                step(100, 5000.0, 2000.0, f64::NAN),
            ],
        };
        let png = plot(&r);
        let decoder = png::Decoder::new(std::io::Cursor::new(png));
        let reader = decoder.read_info().expect("a PNG");
        assert_eq!((reader.info().width, reader.info().height), (900, 660));
        assert!(table(&r).contains("| 100 | 5 | 50 | 5000 | 25000 | 2000 (40 %)"), "{}", table(&r));
    }
}
