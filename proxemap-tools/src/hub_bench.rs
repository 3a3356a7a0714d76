//! `proxemap-tools hub-bench`: splat throughput with the full personal-space kernel at the site's
//! resolution, the memory-bound ceiling of the same work measured in the same run, and
//! detection-to-queryable latency through an in-process hub on loopback.

use std::time::{Duration, Instant};

use proto::{keys, DetectionFrame, Format, Source, SourceKind};
use rand::{Rng, SeedableRng};
use site::Site;

use fusion_hub::kernel::{size_factor, Sigmas, StencilCache};

#[derive(Debug, Clone, serde::Serialize)]
pub struct BenchReport {
    pub site: String,
    pub cells: usize,
    pub mean_stencil_cells: f64,
    pub observations_per_s: f64,
    pub bound_observations_per_s: f64,
    pub memory_gb_per_s: f64,
    pub latency_p50_ms: f64,
    pub latency_p99_ms: f64,
    pub latency_samples: usize,
}

/// What `splat_rate` measured.
pub(crate) struct Splat {
    /// Observations splatted per second (best of five passes).
    pub(crate) per_s: f64,
    /// Cells of a stencil, on average.
    pub(crate) stencil_cells: f64,
    /// Cells a splat wrote, on average: its stencil clipped to the grid. Near a wall a
    /// kernel writes less, so a small floor costs less per observation than a big one.
    pub(crate) written_cells: f64,
}

/// Splats `n` random people (facings, sizes, positions on the floor) into one slab.
pub(crate) fn splat_rate(site: &Site, n: usize) -> Splat {
    let mut run = SplatRun::new(site, n, &mut stencil_cache(site), Where::Grid);
    // Best of five, as the bandwidth ceiling is: on a shared machine the fastest pass is
    // the one least disturbed by other work.
    for _ in 0..5 {
        run.pass();
    }
    run.result()
}

/// Where `SplatRun` puts its people.
#[derive(Clone, Copy)]
enum Where {
    /// Anywhere on the grid (walls and the map's margin too).
    Grid,
    /// On free cells only, as people stand.
    Floor,
}

/// `splat_rate` of every site, with its people on the floor (free cells), their passes
/// taken in turn (A B C A B C ...), so that what disturbs one size's passes disturbs the
/// others' too and their ratios hold. The sites
/// share the first one's kernels (one set of stencils in memory, as they are the same site
/// tiled): what differs between them is the grid alone.
pub(crate) fn splat_rates(sites: &[Site], n: usize, passes: usize) -> Vec<Splat> {
    let Some(first) = sites.first() else { return Vec::new() };
    let mut cache = stencil_cache(first);
    let mut runs: Vec<SplatRun> = sites.iter().map(|s| SplatRun::new(s, n, &mut cache, Where::Floor)).collect();
    for _ in 0..passes.max(1) {
        for run in &mut runs {
            run.pass();
        }
    }
    runs.iter().map(SplatRun::result).collect()
}

/// One site's splat work, made once and timed pass by pass.
struct SplatRun {
    g: site::GridGeometry,
    people: Vec<(u32, u32)>,
    stencils: Vec<std::sync::Arc<fusion_hub::kernel::Stencil>>,
    slab: Vec<f32>,
    best_s: f64,
}

/// The hub's kernels for `site`.
fn stencil_cache(site: &Site) -> StencilCache {
    let hub = &site.config.hub;
    StencilCache::new(
        site.grid.resolution_m,
        Sigmas { head_m: hub.sigma_head_m, side_m: hub.sigma_side_m, rear_m: hub.sigma_rear_m },
        hub.size_factor_min,
        hub.size_factor_max,
    )
}

impl SplatRun {
    fn new(site: &Site, n: usize, cache: &mut StencilCache, at: Where) -> SplatRun {
        let g = site.grid;
        let free = site.grid.free_cells(&site.map);
        let floor: Vec<usize> = (0..free.len()).filter(|&k| free[k]).collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut people = Vec::with_capacity(n);
        // Warm the cache: stencils are made once per (facing, size) and then reused.
        let mut stencils = Vec::with_capacity(n);
        for _ in 0..n {
            let (i, j) = match at {
                Where::Floor if !floor.is_empty() => {
                    let k = floor[rng.gen_range(0..floor.len())];
                    ((k % g.width as usize) as u32, (k / g.width as usize) as u32)
                }
                _ => (rng.gen_range(0..g.width), rng.gen_range(0..g.height)),
            };
            let f = size_factor(
                Some(rng.gen_range(1.5..1.9)),
                Some(rng.gen_range(0.36..0.48)),
                Some(rng.gen_range(0.28..0.38)),
                0.5,
                2.0,
            );
            people.push((i, j));
            stencils.push(cache.get(rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI), f, false));
        }
        SplatRun { g, people, stencils, slab: vec![0.0f32; g.len()], best_s: f64::INFINITY }
    }

    /// Splats everyone once; keeps the fastest pass.
    fn pass(&mut self) {
        let t = Instant::now();
        for (p, st) in self.people.iter().zip(&self.stencils) {
            st.add_to(&self.g, p.0, p.1, 1.0, &mut self.slab);
        }
        self.best_s = self.best_s.min(t.elapsed().as_secs_f64());
        std::hint::black_box(&self.slab);
    }

    fn result(&self) -> Splat {
        let n = self.people.len().max(1) as f64;
        let stencil_cells = self.stencils.iter().map(|s| s.len()).sum::<usize>() as f64 / n;
        let written =
            self.people.iter().zip(&self.stencils).map(|(p, st)| st.cells_on(&self.g, p.0, p.1)).sum::<usize>();
        Splat { per_s: n / self.best_s, stencil_cells, written_cells: written as f64 / n }
    }
}

/// Streaming `dst += k * src` over arrays far larger than the caches: what one core's
/// memory moves for exactly the splat's access pattern (read stencil, read and write grid).
fn memory_gb_per_s() -> f64 {
    let n = 16 << 20;
    let src = vec![1.0f32; n];
    let mut dst = vec![0.0f32; n];
    let mut best = 0.0f64;
    for _ in 0..5 {
        let t = Instant::now();
        for (d, s) in dst.iter_mut().zip(&src) {
            *d += s * 1.0001;
        }
        let secs = t.elapsed().as_secs_f64();
        best = best.max((n * 12) as f64 / secs / 1e9);
    }
    std::hint::black_box(&dst);
    best
}

/// Puts frames with a fresh person into an in-process hub and times until `tracks` shows them.
pub(crate) async fn latency(site_dir: &std::path::Path, samples: usize) -> anyhow::Result<Vec<f64>> {
    let hub =
        fusion_hub::in_process::start(site_dir, fusion_hub::ClockMode::Wall, None, Duration::from_secs(30)).await?;
    let s = hub.session.clone();
    // One of the site's own cameras: the hub takes only sources its site names.
    let site = Site::load(site_dir)?;
    let cam =
        site.config.cameras.first().map(|c| c.id.clone()).ok_or_else(|| anyhow::anyhow!("the site has no camera"))?;
    let key = keys::detections(site.id(), SourceKind::Camera, &cam);
    let tracks_key = keys::tracks(site.id());
    let mut out = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut seq = 0u64;
    let bar = progress_bar::bar(Some(samples as u64), "bench");
    while out.len() < samples && Instant::now() < deadline {
        bar.set_position(out.len() as u64);
        seq += 1;
        // A new person somewhere new each time, so the hub must make a new fused track.
        let x = 1.0 + (seq % 140) as f32 * 0.1;
        let frame = DetectionFrame {
            version: 1,
            source: Source { kind: SourceKind::Camera, id: cam.clone() },
            seq,
            stamp_ns: node::now_ns(),
            robot_pose: None,
            people: vec![crate::load_bench::person(seq, x, 6.0 + (seq % 3) as f32)],
        };
        let t = Instant::now();
        s.put(&key, proto::encode(&frame, Format::Postcard))
            .encoding(zenoh::bytes::Encoding::from(Format::POSTCARD_MIME))
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        loop {
            let replies = s.get(&tracks_key).await.map_err(|e| anyhow::anyhow!("{e}"))?;
            let mut seen = false;
            while let Ok(r) = replies.recv_async().await {
                if let Ok(sample) = r.result() {
                    let tracks: proto::Tracks =
                        proto::decode(&sample.payload().to_bytes(), node::format_of(sample.encoding()))?;
                    seen = tracks
                        .tracks
                        .iter()
                        .any(|tr| (tr.pos_map_m[0] - x).abs() < 0.05 && tr.last_seen_ns >= frame.stamp_ns);
                }
            }
            if seen {
                // The first query after start-up waits for routes; skip the warm-up.
                if seq > 5 {
                    out.push(t.elapsed().as_secs_f64() * 1e3);
                }
                break;
            }
            if t.elapsed() > Duration::from_secs(5) {
                break;
            }
        }
    }
    bar.finish_and_clear();
    let _ = tokio::time::timeout(Duration::from_secs(10), hub.stop()).await;
    Ok(out)
}

impl BenchReport {
    /// The report as a table, with the goals beside the figures.
    pub fn table(&self) -> String {
        let ratio = self.bound_observations_per_s / self.observations_per_s.max(1e-9);
        let rows = [
            ("site", self.site.clone(), String::new()),
            ("grid cells (0.1 m)", self.cells.to_string(), String::new()),
            ("cells per kernel (mean)", format!("{:.0}", self.mean_stencil_cells), String::new()),
            ("observations_per_s (1 core)", format!("{:.0}", self.observations_per_s), ">= 20000".into()),
            ("bound_observations_per_s", format!("{:.0}", self.bound_observations_per_s), String::new()),
            ("  bound / measured", format!("{ratio:.2}x"), "<= 3x".into()),
            ("memory_gb_per_s", format!("{:.1}", self.memory_gb_per_s), String::new()),
            ("latency_p50_ms", format!("{:.2}", self.latency_p50_ms), String::new()),
            ("latency_p99_ms", format!("{:.2}", self.latency_p99_ms), "< 20".into()),
            ("latency_samples", self.latency_samples.to_string(), String::new()),
        ];
        let mut out = format!("{:<30} {:>12}  {}\n", "figure", "value", "goal");
        for (k, v, goal) in rows {
            out.push_str(&format!("{k:<30} {v:>12}  {goal}\n"));
        }
        out
    }
}

pub async fn bench(site_dir: &std::path::Path, observations: usize, samples: usize) -> anyhow::Result<BenchReport> {
    let site = Site::load(site_dir)?;
    let splat = splat_rate(&site, observations);
    let (rate, cells) = (splat.per_s, splat.stencil_cells);
    let gbps = memory_gb_per_s();
    let bound = gbps * 1e9 / (cells * 12.0);
    let mut lat = latency(site_dir, samples).await?;
    lat.sort_by(f64::total_cmp);
    let q = |p: f64| if lat.is_empty() { f64::NAN } else { lat[((lat.len() - 1) as f64 * p).round() as usize] };
    Ok(BenchReport {
        site: site.id().to_string(),
        cells: site.grid.len(),
        mean_stencil_cells: cells,
        observations_per_s: rate,
        bound_observations_per_s: bound,
        memory_gb_per_s: gbps,
        latency_p50_ms: q(0.5),
        latency_p99_ms: q(0.99),
        latency_samples: lat.len(),
    })
}
