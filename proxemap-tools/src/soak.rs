//! `proxemap-tools hub-soak`: the whole site at `--load` times its nominal load (twice by
//! default: twice the cameras and robots, twice their frame rate, twice the arrivals) for
//! `--minutes`, on real processes. Every `--every-s` it prints one line: the hub's and
//! the sources' resident memory, frames per second, detection latency (capture stamp to
//! delivery, measured by a subscriber beside the hub) and heatmap query round trip. At the
//! end it compares memory after warm-up with memory at the end.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use proto::{keys, DetectionFrame, Limits};

#[derive(Debug, Clone, clap::Args)]
pub struct SoakArgs {
    /// How long to run.
    #[arg(long, default_value_t = 60.0)]
    pub minutes: f64,
    /// Seconds between report lines.
    #[arg(long, default_value_t = 30.0)]
    pub every_s: f64,
    /// Load multiple of the site file's sources, frame rates and arrivals.
    #[arg(long, default_value_t = 2)]
    pub load: u32,
    /// Warm-up excluded from the memory verdict, minutes.
    #[arg(long, default_value_t = 2.0)]
    pub warmup_minutes: f64,
}

/// Copies the files of `site_dir` into `dir` (the map beside `site.toml`) and gives its
/// `site.toml` to be changed and written back.
pub fn copy_site(site_dir: &Path, dir: &Path) -> anyhow::Result<toml::Value> {
    std::fs::create_dir_all(dir)?;
    for e in std::fs::read_dir(site_dir)? {
        let e = e?;
        if e.file_type()?.is_file() {
            std::fs::copy(e.path(), dir.join(e.file_name()))?;
        }
    }
    let text = std::fs::read_to_string(site_dir.join("site.toml"))?;
    toml::from_str(&text).context("site.toml")
}

/// The site scaled by `load`, written beside the original's map files in `dir`.
fn scaled_site(site_dir: &Path, dir: &Path, load: u32) -> anyhow::Result<(Vec<String>, Vec<String>)> {
    let mut v = copy_site(site_dir, dir)?;
    let l = f64::from(load);
    let mut ids = (Vec::new(), Vec::new());
    for (table, out) in [("cameras", &mut ids.0), ("robots", &mut ids.1)] {
        let Some(list) = v.get_mut(table).and_then(|t| t.as_array_mut()) else { continue };
        let mut scaled = Vec::new();
        for k in 0..load {
            for item in list.iter() {
                let mut item = item.clone();
                if let Some(t) = item.as_table_mut() {
                    let id = t.get("id").and_then(|i| i.as_str()).unwrap_or("x").to_string();
                    let id = if k == 0 { id } else { format!("{id}-x{}", k + 1) };
                    let fps = t.get("fps").and_then(|f| f.as_float()).unwrap_or(10.0);
                    t.insert("fps".into(), toml::Value::Float(fps * l));
                    t.insert("id".into(), toml::Value::String(id.clone()));
                    out.push(id);
                }
                scaled.push(item);
            }
        }
        *list = scaled;
    }
    if let Some(sim) = v.get_mut("sim").and_then(|s| s.as_table_mut()) {
        let a = sim.get("arrivals_per_min").and_then(|a| a.as_float()).unwrap_or(9.0);
        sim.insert("arrivals_per_min".into(), toml::Value::Float(a * l));
    }
    std::fs::write(dir.join("site.toml"), toml::to_string(&v)?)?;
    Ok(ids)
}

/// Resident memory of `pid`, kB (Linux `/proc`).
pub fn rss_kb(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines().find(|l| l.starts_with("VmRSS:"))?.split_whitespace().nth(1)?.parse().ok()
}

/// Child processes killed and reaped when dropped.
pub struct Kids(pub Vec<Child>);

impl Drop for Kids {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The `q` quantile of `v` (sorted in place); NaN for none.
pub fn percentile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Runs the soak and prints its table; returns the memory growth after warm-up (hub, %).
///
/// Long by design: the soak's phases in order (start the processes, warm up, sample, report); a
/// tool, not deployed.
pub async fn soak(site_dir: &Path, args: &SoakArgs) -> anyhow::Result<f64> {
    let dir = std::env::temp_dir().join(format!("proxemap-soak-{}", std::process::id()));
    let (cams, robots) = scaled_site(site_dir, &dir, args.load.max(1))?;
    let site = site::Site::load(&dir)?;
    let exe = std::env::current_exe()?;
    let bin_dir: PathBuf = exe.parent().context("binary directory")?.to_path_buf();
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let dir_s = dir.to_str().context("utf-8 temp dir")?;
    let epoch = node::now_ns().to_string();
    let log =
        |name: &str| -> anyhow::Result<Stdio> { Ok(std::fs::File::create(dir.join(format!("{name}.log")))?.into()) };
    let mut kids = Kids(Vec::new());
    kids.0.push(
        Command::new(bin_dir.join("fusion-hub"))
            .args(["--site", dir_s, "--listen", &ep])
            .stdout(Stdio::null())
            .stderr(log("fusion-hub")?)
            .spawn()
            .context("starting the hub")?,
    );
    for (bin, ids) in [("edge-camera", &cams), ("robot-agent", &robots)] {
        for id in ids {
            kids.0.push(
                Command::new(bin_dir.join(bin))
                    .args(["--id", id, "--site", dir_s, "--connect", &ep, "--sim-epoch-ns", &epoch])
                    .stdout(Stdio::null())
                    .stderr(log(&format!("{bin}-{id}"))?)
                    .spawn()
                    .with_context(|| format!("starting {bin} {id}"))?,
            );
        }
    }
    println!(
        "soak: load x{}, {} cameras + {} robots, {:.0} min, logs in {}",
        args.load,
        cams.len(),
        robots.len(),
        args.minutes,
        dir.display()
    );
    let session = node::ZenohArgs { connect: vec![ep.clone()], ..Default::default() }.open(node::Role::Node).await?;
    let lat: Arc<Mutex<(Vec<f64>, u64)>> = Arc::default();
    let _sub = {
        let lat = lat.clone();
        session
            .declare_subscriber(keys::detections_any(site.id()))
            .callback(move |s| {
                if let Ok(f) = node::decode_bytes::<DetectionFrame>(s.payload(), s.encoding(), &Limits::default()) {
                    let ms = (node::now_ns() as f64 - f.stamp_ns as f64) / 1e6;
                    let mut l = node::sync::lock(&lat);
                    l.0.push(ms);
                    l.1 += 1;
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?
    };
    println!(
        "{:>7} {:>9} {:>11} {:>8} {:>8} {:>8} {:>8} {:>9} {:>8}",
        "t_s", "hub_mb", "sources_mb", "fps", "lat_p50", "lat_p99", "lat_max", "query_ms", "rejected"
    );
    let start = Instant::now();
    let end = Duration::from_secs_f64(args.minutes * 60.0);
    let warm = Duration::from_secs_f64(args.warmup_minutes * 60.0);
    let mut memory: Vec<(f64, u64)> = Vec::new();
    // Ctrl-C or SIGTERM ends the soak early; the children are killed either way.
    let stop = node::shutdown_signal();
    tokio::pin!(stop);
    while start.elapsed() < end {
        tokio::select! {
            _ = tokio::time::sleep(Duration::from_secs_f64(args.every_s)) => {}
            _ = &mut stop => {
                println!("stopped early");
                break;
            }
        }
        for (k, c) in kids.0.iter_mut().enumerate() {
            if let Ok(Some(status)) = c.try_wait() {
                anyhow::bail!("process {k} exited during the soak: {status}");
            }
        }
        let (mut l, n) = {
            let mut g = node::sync::lock(&lat);
            (std::mem::take(&mut g.0), std::mem::take(&mut g.1))
        };
        let q0 = Instant::now();
        let replies = session.get(keys::heatmap(site.id(), "all")).timeout(Duration::from_secs(10)).await;
        let mut got = false;
        if let Ok(r) = replies {
            while let Ok(reply) = r.recv_async().await {
                got |= reply.result().is_ok();
            }
        }
        let query_ms = if got { q0.elapsed().as_secs_f64() * 1e3 } else { f64::NAN };
        let rejected =
            crate::fuzz::hub_health(&session, site.id()).await.map(|h| h.rejected.values().sum::<u64>()).unwrap_or(0);
        let hub = rss_kb(kids.0[0].id()).unwrap_or(0);
        let sources: u64 = kids.0[1..].iter().filter_map(|c| rss_kb(c.id())).sum();
        let t = start.elapsed().as_secs_f64();
        memory.push((t, hub));
        println!(
            "{t:>7.0} {:>9.1} {:>11.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {query_ms:>9.1} {rejected:>8}",
            hub as f64 / 1024.0,
            sources as f64 / 1024.0,
            n as f64 / args.every_s,
            percentile(&mut l, 0.5),
            percentile(&mut l, 0.99),
            l.last().copied().unwrap_or(f64::NAN),
        );
    }
    let after_warm: Vec<u64> = memory.iter().filter(|(t, _)| *t >= warm.as_secs_f64()).map(|m| m.1).collect();
    let growth = match (after_warm.first(), after_warm.iter().max(), after_warm.last()) {
        (Some(&first), Some(&max), Some(&last)) => {
            let g = (last as f64 - first as f64) / first.max(1) as f64 * 100.0;
            println!(
                "hub memory after warm-up: first {:.1} MB, max {:.1} MB, last {:.1} MB: {g:+.1} %",
                first as f64 / 1024.0,
                max as f64 / 1024.0,
                last as f64 / 1024.0
            );
            g
        }
        _ => {
            println!("the run ended before warm-up did: no memory verdict");
            f64::NAN
        }
    };
    drop(kids);
    let _ = session.close().await;
    Ok(growth)
}
