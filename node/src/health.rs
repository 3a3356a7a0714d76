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
    /// Per source: frames in and frames accepted (shown as `frames_in.<source>` and
    /// `frames_accepted.<source>` counters), kept apart so a frame costs no key string.
    sources: Mutex<BTreeMap<String, [u64; 2]>>,
}

/// Adds `n` to `m[name]`, allocating the key only the first time.
fn bump(m: &mut BTreeMap<String, u64>, name: &str, n: u64) {
    match m.get_mut(name) {
        Some(v) => *v += n,
        None => {
            m.insert(name.to_string(), n);
        }
    }
}

/// The latency histogram's counter names, made once.
fn bucket_names() -> &'static [String; LATENCY_BUCKETS_MS.len()] {
    static NAMES: std::sync::OnceLock<[String; LATENCY_BUCKETS_MS.len()]> = std::sync::OnceLock::new();
    NAMES.get_or_init(|| LATENCY_BUCKETS_MS.map(|b| format!("{LATENCY_BUCKET_PREFIX}{b}")))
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
            sources: Mutex::new(BTreeMap::new()),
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
        self.source(source, 0);
    }

    /// Counts one frame accepted from `source` (`camera/cam-1`) in
    /// `frames_accepted.<source>`.
    pub fn accepted_from(&self, source: &str) {
        self.source(source, 1);
    }

    fn source(&self, source: &str, k: usize) {
        let mut m = crate::sync::lock(&self.sources);
        match m.get_mut(source) {
            Some(c) => c[k] += 1,
            None => {
                let mut c = [0; 2];
                c[k] = 1;
                m.insert(source.to_string(), c);
            }
        }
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
        for (b, name) in LATENCY_BUCKETS_MS.iter().zip(bucket_names()) {
            if ms <= *b as f64 {
                bump(&mut m, name, 1);
            }
        }
        bump(&mut m, LATENCY_COUNT, 1);
        bump(&mut m, LATENCY_SUM_US, d.as_micros() as u64);
    }

    pub fn frame_out(&self) {
        self.frames_out.fetch_add(1, Ordering::Relaxed);
    }

    pub fn dropped(&self, n: u64) {
        self.drops.fetch_add(n, Ordering::Relaxed);
    }

    /// Counts one rejected input under `reason`.
    pub fn reject(&self, reason: &str) {
        bump(&mut crate::sync::lock(&self.rejected), reason, 1);
    }

    /// Adds `n` to the process-specific counter `name`.
    pub fn add(&self, name: &str, n: u64) {
        bump(&mut crate::sync::lock(&self.counters), name, n);
    }

    /// Sets the process-specific gauge `name`.
    pub fn set(&self, name: &str, v: u64) {
        let mut m = crate::sync::lock(&self.counters);
        m.insert(name.to_string(), v);
    }

    /// Raises the gauge `name` to `v` if `v` is more: the largest seen.
    pub fn raise(&self, name: &str, v: u64) {
        let mut m = crate::sync::lock(&self.counters);
        let e = m.entry(name.to_string()).or_insert(0);
        *e = (*e).max(v);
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
            counters: {
                let mut c = crate::sync::lock(&self.counters).clone();
                for (source, [frames_in, accepted]) in crate::sync::lock(&self.sources).iter() {
                    if *frames_in > 0 {
                        c.insert(format!("{FRAMES_IN_PREFIX}{source}"), *frames_in);
                    }
                    if *accepted > 0 {
                        c.insert(format!("{FRAMES_ACCEPTED_PREFIX}{source}"), *accepted);
                    }
                }
                c
            },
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
