//! `proxemap-tools head-office-bench`: a chain's head office on real processes, on this
//! machine. N sites, each a copy of the site under its own id with its own
//! `proxemap-router` (bridged to one head-office router) and its own `fusion-hub`, and
//! one simulated camera per site sending a few people; at head office, `fusion-hub
//! dashboard --sites ...` (no hub of its own) as an operator opens it. Measured: how long
//! the dashboard's overview (`GET /api/overview`: every site's `stats/10s`, asked at once
//! over the bridge) takes end to end, how many sites answered each time, and the memory
//! of all the processes.
//!
//! The routers are plain TCP (`site-router-plain.json5`, no TLS or ACL): a bench of the
//! path, not of the handshake. A tool, not deployed; the machine is its result's first line.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use serde::Serialize;

use crate::load_bench::{hub_health, publish, session};
use crate::soak::{copy_site, percentile, rss_kb, Kids};

#[derive(Debug, Clone, clap::Args)]
pub struct HeadOfficeArgs {
    /// Sites, each with its router and hub.
    #[arg(long, default_value_t = 20)]
    pub sites: u32,
    /// People each site's camera sends, 5 times a second.
    #[arg(long, default_value_t = 5)]
    pub people: u32,
    /// Overview requests measured (one every 250 ms).
    #[arg(long, default_value_t = 40)]
    pub requests: usize,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Serialize)]
pub struct Report {
    pub machine: String,
    pub sites: u32,
    pub processes: usize,
    pub people_per_site: u32,
    pub requests: usize,
    /// `GET /api/overview`, end to end (HTTP to the dashboard, Zenoh to every hub).
    pub overview_p50_ms: f64,
    pub overview_p99_ms: f64,
    pub overview_max_ms: f64,
    /// Sites that answered, the least over the requests.
    pub answered_min: usize,
    /// People the overview counted over all sites, the least over the requests.
    pub people_min: u64,
    /// Resident memory of every process started (routers, hubs, the dashboard).
    pub rss_total_mb: f64,
    pub rss_hub_mean_mb: f64,
}

fn log(dir: &Path, name: &str) -> anyhow::Result<Stdio> {
    Ok(std::fs::File::create(dir.join(format!("{name}.log")))?.into())
}

fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

/// Writes site `k`: the site's files under the id `site-<k>`; its first camera's id.
fn site_copy(site_dir: &Path, dir: &Path, id: &str) -> anyhow::Result<String> {
    let mut v = copy_site(site_dir, dir)?;
    let cam = v
        .get("cameras")
        .and_then(|c| c.as_array())
        .and_then(|c| c.first())
        .and_then(|c| c.get("id"))
        .and_then(|i| i.as_str())
        .context("the site has no camera")?
        .to_string();
    let t = v.as_table_mut().context("site.toml is not a table")?;
    t.insert("id".into(), toml::Value::String(id.to_string()));
    std::fs::write(dir.join("site.toml"), toml::to_string(&v)?)?;
    Ok(cam)
}

pub async fn bench(site_dir: &Path, args: &HeadOfficeArgs) -> anyhow::Result<Report> {
    let n = args.sites.max(1);
    let root = std::env::temp_dir().join(format!("proxemap-head-office-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root)?;
    let exe = std::env::current_exe()?;
    let bin = exe.parent().context("binary directory")?.to_path_buf();
    let router_cfg = PathBuf::from("deploy/zenoh/site-router-plain.json5");
    anyhow::ensure!(router_cfg.exists(), "{} not found: run from the repository's root", router_cfg.display());
    let cfg = router_cfg.to_str().context("utf-8")?;
    let mut kids = Kids(Vec::new());
    let ho_ep = format!("tcp/127.0.0.1:{}", free_port()?);
    let router = |listen: &str, connect: Option<&str>, name: &str| -> anyhow::Result<std::process::Child> {
        let mut c = Command::new(bin.join("proxemap-router"));
        c.args(["--config", cfg, "--listen", listen]);
        if let Some(to) = connect {
            c.args(["--connect", to]);
        }
        c.stdout(Stdio::null()).stderr(log(&root, name)?).spawn().context("starting proxemap-router")
    };
    kids.0.push(router(&ho_ep, None, "head-office-router")?);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (mut dirs, mut ids, mut cams, mut eps, mut hubs) = (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for k in 1..=n {
        let id = format!("site-{k:02}");
        let dir = root.join(&id);
        cams.push(site_copy(site_dir, &dir, &id)?);
        let ep = format!("tcp/127.0.0.1:{}", free_port()?);
        kids.0.push(router(&ep, Some(&ho_ep), &format!("router-{id}"))?);
        let hub = Command::new(bin.join("fusion-hub"))
            .args(["--site", dir.to_str().context("utf-8")?, "--mode", "client", "--connect", &ep])
            .args(["--listen", "tcp/127.0.0.1:0"])
            .stdout(Stdio::null())
            .stderr(log(&root, &format!("hub-{id}"))?)
            .spawn()
            .context("starting fusion-hub")?;
        hubs.push(hub.id());
        kids.0.push(hub);
        dirs.push(dir);
        ids.push(id);
        eps.push(ep);
    }
    // Every hub answering through head office.
    let ho = session(&ho_ep).await?;
    let until = Instant::now() + Duration::from_secs(120);
    for id in &ids {
        while hub_health(&ho, id).await.is_none() {
            anyhow::ensure!(Instant::now() < until, "hub {id} did not answer within 120 s (see {})", root.display());
            tokio::time::sleep(Duration::from_millis(300)).await;
        }
    }
    // One camera per site, on the site's own router.
    let stop = Arc::new(AtomicBool::new(false));
    let sent = Arc::new(AtomicU64::new(0));
    let mut tasks = Vec::new();
    for (k, ((id, cam), ep)) in ids.iter().zip(&cams).zip(&eps).enumerate() {
        let s = session(ep).await?;
        let spot = [5.0 + (k % 4) as f32, 4.0 + (k % 3) as f32];
        tasks.push(tokio::spawn(publish(
            s,
            id.clone(),
            vec![cam.clone()],
            vec![spot],
            args.people,
            5.0,
            stop.clone(),
            sent.clone(),
            node::now_ns() / 1000 + k as u64 * 1_000_000,
        )));
    }
    // The head-office dashboard.
    let hport = free_port()?;
    let sites_arg = dirs.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(",");
    let dash = Command::new(bin.join("fusion-hub"))
        .args(["--mode", "client", "--connect", &ho_ep, "dashboard", "--sites", &sites_arg])
        .args(["--http", &format!("127.0.0.1:{hport}")])
        .stdout(Stdio::null())
        .stderr(log(&root, "dashboard")?)
        .spawn()
        .context("starting the dashboard")?;
    kids.0.push(dash);
    let overview = || async {
        let t = Instant::now();
        let (status, body) = node::http_get(hport, "/api/overview").await?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        if !status.contains(" 200") {
            return None;
        }
        let v: serde_json::Value = serde_json::from_str(&body).ok()?;
        let sites = v["sites"].as_array()?;
        let answered = sites.iter().filter(|s| s["answered"] == true).count();
        let people: u64 = sites.iter().filter_map(|s| s["people_now"].as_u64()).sum();
        Some((ms, answered, people))
    };
    // Until every site shows its people.
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        if let Some((_, a, p)) = overview().await {
            if a == n as usize && p >= u64::from(n * args.people) {
                break;
            }
        }
        anyhow::ensure!(Instant::now() < until, "the overview never showed every site (see {})", root.display());
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    let (mut ms, mut answered_min, mut people_min) = (Vec::new(), usize::MAX, u64::MAX);
    for _ in 0..args.requests.max(1) {
        let (t, a, p) = overview().await.context("the dashboard stopped answering")?;
        ms.push(t);
        answered_min = answered_min.min(a);
        people_min = people_min.min(p);
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
    let pids: Vec<u32> = kids.0.iter().map(|c| c.id()).collect();
    let rss_total_mb = pids.iter().filter_map(|&p| rss_kb(p)).sum::<u64>() as f64 / 1024.0;
    let rss_hub_mean_mb = hubs.iter().filter_map(|&p| rss_kb(p)).sum::<u64>() as f64 / 1024.0 / f64::from(n);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    for t in tasks {
        let _ = t.await;
    }
    let max = ms.iter().copied().fold(0.0, f64::max);
    let report = Report {
        machine: crate::load_bench::machine(),
        sites: n,
        processes: pids.len(),
        people_per_site: args.people,
        requests: ms.len(),
        overview_p50_ms: percentile(&mut ms, 0.5),
        overview_p99_ms: percentile(&mut ms, 0.99),
        overview_max_ms: max,
        answered_min,
        people_min,
        rss_total_mb,
        rss_hub_mean_mb,
    };
    drop(kids);
    let _ = std::fs::remove_dir_all(&root);
    Ok(report)
}

pub fn table(r: &Report) -> String {
    format!(
        "{}; {} sites, {} processes (a router and a hub per site, a head-office router, the dashboard)\n\n\
         | sites | people per site | overview p50 ms | p99 ms | max ms | sites answered (least) | people seen (least) | RSS all MB | RSS per hub MB |\n\
         |---|---|---|---|---|---|---|---|---|\n\
         | {} | {} | {:.1} | {:.1} | {:.1} | {} of {} | {} | {:.0} | {:.1} |\n",
        r.machine,
        r.sites,
        r.processes,
        r.sites,
        r.people_per_site,
        r.overview_p50_ms,
        r.overview_p99_ms,
        r.overview_max_ms,
        r.answered_min,
        r.sites,
        r.people_min,
        r.rss_total_mb,
        r.rss_hub_mean_mb,
    )
}
