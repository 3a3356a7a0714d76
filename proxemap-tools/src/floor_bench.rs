//! `proxemap-tools floor-bench`: what a bigger floor costs the hub (issue 18, big floors).
//! The site's map is tiled k x k (the food court's 200 m^2 at k = 1, 1,800 m^2 at 3, 20,000
//! m^2 at 10, all at the site's 0.1 m grid), and each size is served by an in-process hub
//! in a process of its own (so one size's memory is not another's): the process's peak
//! resident memory, the splat's rate per observation on that grid, detection-to-`tracks`
//! latency, and the full-grid heat map query as JSON and as PNG once people all over the
//! floor have heated it. The per-second tick is not timed: the hub does not report it yet.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use proto::keys;

/// One floor size's figures.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct FloorRow {
    pub tiles: u32,
    pub area_m2: f64,
    pub cells: usize,
    /// Peak resident memory of the process holding the hub (`VmHWM`), MB.
    pub peak_rss_mb: f64,
    pub observations_per_s: f64,
    pub us_per_observation: f64,
    /// Cells a splat wrote on average (its kernel clipped to the grid; 0 in figures from
    /// before), and the splat's time per cell written, ns.
    #[serde(default)]
    pub cells_per_observation: f64,
    #[serde(default)]
    pub ns_per_cell: f64,
    pub latency_p50_ms: f64,
    pub latency_p99_ms: f64,
    /// Cells the people put across the floor left with heat when the map was queried.
    pub heated_cells: usize,
    /// `heatmap/all?format=json`: round trip and size; and `format=png`.
    pub json_query_ms: f64,
    pub json_mb: f64,
    pub png_query_ms: f64,
    /// The longest per-second tick of the hub (windows, dwell, risk, statistics) while
    /// the people were spread and the maps queried, ms (0 in figures from before).
    #[serde(default)]
    pub second_tick_ms: f64,
    /// The hub's snapshot (written every second): its size, the longest it held the
    /// hub's lock to take it, and the last one's take-and-write time (0 in figures from
    /// before).
    #[serde(default)]
    pub snapshot_mb: f64,
    #[serde(default)]
    pub snapshot_lock_ms: f64,
    #[serde(default)]
    pub snapshot_write_ms: f64,
}

/// A PGM's width, height and pixels (binary `P5`, maxval 255).
fn read_pgm(bytes: &[u8]) -> anyhow::Result<(usize, usize, &[u8])> {
    let mut pos = 0;
    let mut fields = Vec::new();
    while fields.len() < 4 {
        while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        if bytes.get(pos) == Some(&b'#') {
            while pos < bytes.len() && bytes[pos] != b'\n' {
                pos += 1;
            }
            continue;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        anyhow::ensure!(start < pos, "the PGM header ends early");
        fields.push(String::from_utf8_lossy(&bytes[start..pos]).into_owned());
    }
    anyhow::ensure!(fields[0] == "P5" && fields[3] == "255", "not a binary 8-bit PGM: {fields:?}");
    let (w, h): (usize, usize) = (fields[1].parse()?, fields[2].parse()?);
    let data = bytes.get(pos + 1..pos + 1 + w * h).context("the PGM's pixels are short")?;
    Ok((w, h, data))
}

/// The site at `site_dir` with its map image tiled `k` x `k`, written to `dir`.
pub fn tiled_site(site_dir: &Path, dir: &Path, k: usize) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)?;
    for e in std::fs::read_dir(site_dir)? {
        let e = e?;
        if e.file_type()?.is_file() {
            std::fs::copy(e.path(), dir.join(e.file_name()))?;
        }
    }
    let yaml = std::fs::read_to_string(site_dir.join("map.yaml")).context("map.yaml")?;
    let image = yaml
        .lines()
        .find_map(|l| l.strip_prefix("image:"))
        .map(|s| s.trim().to_string())
        .context("map.yaml names no image")?;
    let bytes = std::fs::read(site_dir.join(&image)).with_context(|| image.clone())?;
    let (w, h, px) = read_pgm(&bytes)?;
    let mut out = format!("P5\n# {k}x{k} tiles of {image}\n{} {}\n255\n", w * k, h * k).into_bytes();
    for _ in 0..k {
        for row in px.chunks_exact(w) {
            for _ in 0..k {
                out.extend_from_slice(row);
            }
        }
    }
    std::fs::write(dir.join(&image), out)?;
    Ok(())
}

fn peak_rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.split_whitespace().next()?.parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// The median round trip of `selector` over `n` queries, ms, and the last reply's size.
async fn query_ms(s: &zenoh::Session, selector: &str, n: usize) -> anyhow::Result<(f64, usize)> {
    let mut times = Vec::new();
    let mut size = 0;
    for _ in 0..n {
        let t = Instant::now();
        let replies =
            s.get(selector).timeout(Duration::from_secs(30)).await.map_err(|e| anyhow::anyhow!("{selector}: {e}"))?;
        while let Ok(r) = replies.recv_async().await {
            if let Ok(sample) = r.result() {
                size = sample.payload().len();
            }
        }
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    anyhow::ensure!(size > 0, "no reply to {selector}");
    Ok((times[times.len() / 2], size))
}

/// Frames from the site's first camera with people all over the floor (on free cells, a
/// new place each frame), until the hub's `all` heat map holds heat; the cells it heats.
async fn spread_people(s: &zenoh::Session, site: &site::Site) -> anyhow::Result<usize> {
    use proto::{DetectionFrame, Format, MaskState, Person, Source, SourceKind};
    use rand::{Rng, SeedableRng};
    let cam = site.config.cameras.first().map(|c| c.id.clone()).context("the site has no camera")?;
    let key = keys::detections(site.id(), SourceKind::Camera, &cam);
    let free = site.grid.free_cells(&site.map);
    let cells: Vec<usize> = (0..free.len()).filter(|&k| free[k]).collect();
    anyhow::ensure!(!cells.is_empty(), "the floor has no free cell");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let g = site.grid;
    for seq in 1..=200u64 {
        let people = (0..20)
            .map(|n| {
                let k = cells[rng.gen_range(0..cells.len())];
                let c = g.centre((k % g.width as usize) as u32, (k / g.width as usize) as u32);
                Person::standing(seq * 100 + n, [c[0] as f32, c[1] as f32], MaskState::Masked, 0.9)
            })
            .collect();
        let frame = DetectionFrame {
            version: proto::VERSION,
            source: Source { kind: SourceKind::Camera, id: cam.clone() },
            seq,
            stamp_ns: node::now_ns(),
            robot_pose: None,
            people,
        };
        s.put(&key, proto::encode(&frame, Format::Postcard))
            .encoding(zenoh::bytes::Encoding::from(Format::POSTCARD_MIME))
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    // The `all` window takes what came in at its next second.
    let heat_key = keys::heatmap(site.id(), "all");
    let until = Instant::now() + Duration::from_secs(10);
    loop {
        tokio::time::sleep(Duration::from_millis(500)).await;
        let replies = s.get(&heat_key).await.map_err(|e| anyhow::anyhow!("{e}"))?;
        let mut heated = 0;
        while let Ok(r) = replies.recv_async().await {
            if let Ok(sample) = r.result() {
                let map: proto::Heatmap =
                    proto::decode(&sample.payload().to_bytes(), node::format_of(sample.encoding()))?;
                heated = map.cells.iter().filter(|c| **c > 0.0).count();
            }
        }
        if heated > 0 || Instant::now() > until {
            return Ok(heated);
        }
    }
}

/// One size, in this process: the site tiled `k` x `k`.
pub async fn one(site_dir: &Path, k: u32, observations: usize, samples: usize) -> anyhow::Result<FloorRow> {
    let dir = std::env::temp_dir().join(format!("proxemap-floor-{}-{k}", std::process::id()));
    tiled_site(site_dir, &dir, k as usize)?;
    let site = site::Site::load(&dir)?;
    let splat = crate::hub_bench::splat_rate(&site, observations);
    let rate = splat.per_s;
    let mut lat = crate::hub_bench::latency(&dir, samples).await?;
    lat.sort_by(f64::total_cmp);
    let q = |p: f64| if lat.is_empty() { f64::NAN } else { lat[((lat.len() - 1) as f64 * p).round() as usize] };
    let resilience = fusion_hub::ResilienceArgs {
        snapshot: Some(dir.join("hub.snap")),
        snapshot_every_ms: 1000,
        ..Default::default()
    };
    let hub = fusion_hub::in_process::start_with(
        &dir,
        fusion_hub::ClockMode::Wall,
        None,
        resilience,
        Duration::from_secs(60),
    )
    .await?;
    let heated = spread_people(&hub.session, &site).await?;
    let key = keys::heatmap(site.id(), "all");
    let (json_ms, json_bytes) = query_ms(&hub.session, &format!("{key}?format=json"), 5).await?;
    let (png_ms, _) = query_ms(&hub.session, &format!("{key}?format=png"), 3).await?;
    // The ticker sets health every 200 ms; a snapshot is written every second.
    tokio::time::sleep(Duration::from_millis(2500)).await;
    let health = crate::load_bench::hub_health(&hub.session, site.id()).await.context("the hub's health")?;
    let counter = |k: &str| health.counters.get(k).copied().unwrap_or(0) as f64;
    let second_tick_ms = counter("second_tick_us_max") / 1e3;
    let _ = tokio::time::timeout(Duration::from_secs(20), hub.stop()).await;
    let row = FloorRow {
        tiles: k,
        area_m2: site.map.width_m() * site.map.height_m(),
        cells: site.grid.len(),
        peak_rss_mb: peak_rss_mb(),
        observations_per_s: rate,
        us_per_observation: 1e6 / rate,
        cells_per_observation: splat.written_cells,
        ns_per_cell: 1e9 / (rate * splat.written_cells),
        latency_p50_ms: q(0.5),
        latency_p99_ms: q(0.99),
        heated_cells: heated,
        json_query_ms: json_ms,
        json_mb: json_bytes as f64 / 1e6,
        png_query_ms: png_ms,
        second_tick_ms,
        snapshot_mb: counter("snapshot_bytes") / 1e6,
        snapshot_lock_ms: counter("snapshot_lock_us_max") / 1e3,
        snapshot_write_ms: counter("snapshot_write_us") / 1e3,
    };
    std::fs::remove_dir_all(&dir).ok();
    Ok(row)
}

/// Every size in `tiles`, each in a process of its own (this binary, `floor-bench --one`),
/// but for the splat: every size's is timed here, their passes in turn, so that the
/// sizes' per-observation ratio is measured side by side and not minutes apart.
pub fn all(site_dir: &Path, tiles: &[u32], observations: usize, samples: usize) -> anyhow::Result<Vec<FloorRow>> {
    let exe: PathBuf = std::env::current_exe()?;
    let mut rows = tiles
        .iter()
        .map(|k| {
            let out = std::process::Command::new(&exe)
                .args(["floor-bench", "--one", &k.to_string(), "--observations", &observations.to_string()])
                .args(["--samples", &samples.to_string(), "--site", &site_dir.to_string_lossy()])
                .output()?;
            anyhow::ensure!(
                out.status.success(),
                "floor-bench for {k}x{k} tiles failed: {}",
                String::from_utf8_lossy(&out.stderr).lines().last().unwrap_or("")
            );
            let text = String::from_utf8_lossy(&out.stdout);
            let line = text.lines().last().context("floor-bench printed nothing")?;
            Ok(serde_json::from_str(line)?)
        })
        .collect::<anyhow::Result<Vec<FloorRow>>>()?;
    let dir = std::env::temp_dir().join(format!("proxemap-floor-splat-{}", std::process::id()));
    let sites = tiles
        .iter()
        .map(|&k| {
            let d = dir.join(k.to_string());
            tiled_site(site_dir, &d, k as usize)?;
            Ok(site::Site::load(&d)?)
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let splats = crate::hub_bench::splat_rates(&sites, observations, SPLAT_PASSES);
    std::fs::remove_dir_all(&dir).ok();
    for (row, splat) in rows.iter_mut().zip(splats) {
        row.observations_per_s = splat.per_s;
        row.us_per_observation = 1e6 / splat.per_s;
        row.cells_per_observation = splat.written_cells;
        row.ns_per_cell = 1e9 / (splat.per_s * splat.written_cells);
    }
    Ok(rows)
}

/// Passes of every size's splat in `all`, the fastest of each kept.
const SPLAT_PASSES: usize = 15;

/// The rows as a table, with the goals where one applies.
pub fn table(rows: &[FloorRow]) -> String {
    let mut s = format!(
        "{:>6} {:>9} {:>9} | {:>8} | {:>9} {:>7} {:>7} {:>7} | {:>7} {:>7} | {:>8} {:>9} {:>7} | {:>8} | {:>7} | {:>7} {:>7} {:>8}\n",
        "tiles",
        "m2",
        "cells",
        "peak MB",
        "obs/s",
        "us/obs",
        "cells",
        "ns/cell",
        "p50 ms",
        "p99 ms",
        "heated",
        "json ms",
        "json MB",
        "png ms",
        "tick ms",
        "snap MB",
        "lock ms",
        "write ms"
    );
    for r in rows {
        s.push_str(&format!(
            "{:>6} {:>9.0} {:>9} | {:>8.0} | {:>9.0} {:>7.2} {:>7.0} {:>7.3} | {:>7.2} {:>7.2} | {:>8} {:>9.1} {:>7.1} | {:>8.1} | {:>7.1} | {:>7.2} {:>7.1} {:>8.1}\n",
            format!("{0}x{0}", r.tiles),
            r.area_m2,
            r.cells,
            r.peak_rss_mb,
            r.observations_per_s,
            r.us_per_observation,
            r.cells_per_observation,
            r.ns_per_cell,
            r.latency_p50_ms,
            r.latency_p99_ms,
            r.heated_cells,
            r.json_query_ms,
            r.json_mb,
            r.png_query_ms,
            r.second_tick_ms,
            r.snapshot_mb,
            r.snapshot_lock_ms,
            r.snapshot_write_ms
        ));
    }
    if let (Some(a), Some(b)) = (rows.first(), rows.last()) {
        s.push_str(&format!(
            "largest over smallest, per observation: {:.2}x (goal <= 1.5x at 20,000 m^2), of which {:.2}x is \
             more of each kernel on the floor (fewer clipped by walls), {:.2}x per cell written; peak memory goal \
             < 2048 MB; full-grid JSON goal < 1000 ms\n",
            b.us_per_observation / a.us_per_observation,
            b.cells_per_observation / a.cells_per_observation,
            b.ns_per_cell / a.ns_per_cell
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tiled_site_loads_with_k_squared_the_cells_and_the_same_floor_share() {
        let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt");
        let dir = std::env::temp_dir().join(format!("proxemap-tiled-test-{}", std::process::id()));
        tiled_site(&src, &dir, 3).expect("tiles");
        let (one, three) = (site::Site::load(&src).expect("site"), site::Site::load(&dir).expect("tiled site"));
        assert_eq!(three.grid.len(), 9 * one.grid.len());
        let free = |s: &site::Site| s.grid.free_cells(&s.map).iter().filter(|f| **f).count();
        assert_eq!(free(&three), 9 * free(&one));
        // A truncated image is refused, not read past its end.
        let bytes = std::fs::read(src.join("map.pgm")).expect("pgm");
        assert!(read_pgm(&bytes[..bytes.len() - 10]).is_err());
        std::fs::remove_dir_all(&dir).ok();
    }
}
