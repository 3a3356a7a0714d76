//! Health counters every process keeps, served on `proxemap/<site>/health/<process>`
//! together with a liveliness token on the same key.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use proto::keys;

/// Upper bounds (milliseconds) of the latency histogram's buckets, as Prometheus `le`.
pub const LATENCY_BUCKETS_MS: [u64; 12] = [1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000];
/// Counter-name prefix of the per-source frame counts.
pub const FRAMES_IN_PREFIX: &str = "frames_in.";
/// Counter-name prefix of the per-source accepted-frame counts (the hub's sources of
/// the site file).
pub const FRAMES_ACCEPTED_PREFIX: &str = "frames_accepted.";
/// Counter-name prefix of the latency histogram's cumulative buckets.
pub const LATENCY_BUCKET_PREFIX: &str = "latency_ms_le.";
pub const LATENCY_COUNT: &str = "latency_ms_count";
pub const LATENCY_SUM_US: &str = "latency_us_sum";

/// Shared, cheap-to-update counters of one process.
#[derive(Debug)]
pub struct Health {
    process: String,
    started: Instant,
    frames_in: AtomicU64,
    frames_out: AtomicU64,
    drops: AtomicU64,
    rejected: Mutex<BTreeMap<String, u64>>,
    counters: Mutex<BTreeMap<String, u64>>,
}

impl Health {
    pub fn new(process: impl Into<String>) -> Arc<Health> {
        Arc::new(Health {
            process: process.into(),
            started: Instant::now(),
            frames_in: AtomicU64::new(0),
            frames_out: AtomicU64::new(0),
            drops: AtomicU64::new(0),
            rejected: Mutex::new(BTreeMap::new()),
            counters: Mutex::new(BTreeMap::new()),
        })
    }

    pub fn process(&self) -> &str {
        &self.process
    }

    pub fn frame_in(&self) {
        self.frames_in.fetch_add(1, Ordering::Relaxed);
    }

    /// Counts one frame received from `source` (`camera/cam-1`): in `frames_in` and in
    /// the per-source counter `frames_in.<source>`.
    pub fn frame_in_from(&self, source: &str) {
        self.frame_in();
        self.add(&format!("{FRAMES_IN_PREFIX}{source}"), 1);
    }

    /// Counts one frame accepted from `source` (`camera/cam-1`) in
    /// `frames_accepted.<source>`.
    pub fn accepted_from(&self, source: &str) {
        self.add(&format!("{FRAMES_ACCEPTED_PREFIX}{source}"), 1);
    }

    /// Sets `rss_kb` to this process's resident memory (Linux; elsewhere nothing).
    pub fn set_rss(&self) {
        if let Some(kb) = rss_kb() {
            self.set("rss_kb", kb);
        }
    }

    /// Adds one latency observation to the histogram kept in the counters
    /// (`latency_ms_le.<bound>` cumulative buckets, `latency_ms_count`, `latency_us_sum`).
    pub fn latency(&self, d: Duration) {
        let ms = d.as_secs_f64() * 1e3;
        let mut m = crate::sync::lock(&self.counters);
        for b in LATENCY_BUCKETS_MS.iter().filter(|&&b| ms <= b as f64) {
            *m.entry(format!("{LATENCY_BUCKET_PREFIX}{b}")).or_default() += 1;
        }
        *m.entry(LATENCY_COUNT.to_string()).or_default() += 1;
        *m.entry(LATENCY_SUM_US.to_string()).or_default() += d.as_micros() as u64;
    }

    pub fn frame_out(&self) {
        self.frames_out.fetch_add(1, Ordering::Relaxed);
    }

    pub fn dropped(&self, n: u64) {
        self.drops.fetch_add(n, Ordering::Relaxed);
    }

    /// Counts one rejected input under `reason`.
    pub fn reject(&self, reason: &str) {
        let mut m = crate::sync::lock(&self.rejected);
        *m.entry(reason.to_string()).or_default() += 1;
    }

    /// Adds `n` to the process-specific counter `name`.
    pub fn add(&self, name: &str, n: u64) {
        let mut m = crate::sync::lock(&self.counters);
        *m.entry(name.to_string()).or_default() += n;
    }

    /// Sets the process-specific gauge `name`.
    pub fn set(&self, name: &str, v: u64) {
        let mut m = crate::sync::lock(&self.counters);
        m.insert(name.to_string(), v);
    }

    pub fn rejected_total(&self) -> u64 {
        let m = crate::sync::lock(&self.rejected);
        m.values().sum()
    }

    pub fn snapshot(&self) -> proto::Health {
        proto::Health {
            version: proto::VERSION,
            process: self.process.clone(),
            stamp_ns: crate::now_ns(),
            uptime_s: self.started.elapsed().as_secs_f64(),
            frames_in: self.frames_in.load(Ordering::Relaxed),
            frames_out: self.frames_out.load(Ordering::Relaxed),
            drops: self.drops.load(Ordering::Relaxed),
            rejected: crate::sync::lock(&self.rejected).clone(),
            counters: crate::sync::lock(&self.counters).clone(),
        }
    }
}

/// Declares the health queryable and the liveliness token of `health`'s process and
/// answers queries until the session closes. Keep the returned token alive.
pub async fn serve_health(
    session: &zenoh::Session,
    site: &str,
    health: Arc<Health>,
) -> anyhow::Result<zenoh::liveliness::LivelinessToken> {
    let key = keys::health(site, health.process());
    let token = session
        .liveliness()
        .declare_token(&key)
        .await
        .map_err(|e| anyhow::anyhow!("declaring liveliness token {key}: {e}"))?;
    let (queryable, mut queries) = crate::queryable(session, &key, health.clone(), "queries_shed.health").await?;
    tokio::spawn(async move {
        let _queryable = queryable;
        while let Some(query) = queries.recv().await {
            crate::reply(&query, &key, &health.snapshot()).await;
        }
    });
    Ok(token)
}

/// This process's resident set size in KiB, from `/proc/self/statm`.
pub fn rss_kb() -> Option<u64> {
    let statm = std::fs::read_to_string("/proc/self/statm").ok()?;
    let pages: u64 = statm.split_whitespace().nth(1)?.parse().ok()?;
    Some(pages * 4)
}
