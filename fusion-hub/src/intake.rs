//! How detections reach the hub's state without loss and without one source starving
//! the others.
//!
//! - An `AdvancedSubscriber` with history and heartbeat recovery: each source's frames are
//!   delivered in sequence order, and a gap (a dead router or link) or a late start (a
//!   restarted hub) is filled from that source's replay buffer (`node::replay_publisher`).
//!   What cannot be recovered any more is counted as `frames_missed`; what was recovered
//!   as `frames_recovered`: a frame of a known source that reaches the hub more than
//!   `RECOVERED_LAG` later than that source's frames usually do (Zenoh timestamps each
//!   published sample; the usual lag is the source's least recent lag, so clock offsets
//!   between machines do not count). Live frames come in milliseconds; only a replay
//!   buffer's answer (a gap filled, or history fetched at start) comes seconds late.
//! - One lane per source named in the site file, plus one shared lane for every other key:
//!   each lane has a token-bucket rate limit (`rate_limited`) and a bounded queue
//!   (`queue_full`), and the ingest task takes one frame from each lane in turn. A source
//!   flooding its key only fills its own lane. So the number of lanes is bounded by the
//!   site file, whatever keys a peer invents.

use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use node::Health;
use proto::{keys, Source, SourceKind};
use zenoh::sample::Sample;
use zenoh_ext::{AdvancedSubscriberBuilderExt, HistoryConfig, RecoveryConfig};

/// Per-source limits of the intake.
#[derive(Debug, Clone, clap::Args)]
pub struct IntakeArgs {
    /// Frames per second one source may send on average (its own fps is 5-20).
    #[arg(long, default_value_t = 100.0)]
    pub source_rate_hz: f64,
    /// Frames one source may send in a burst: more than a full replay buffer (1200), so a
    /// recovery after a cut is never rate-limited.
    #[arg(long, default_value_t = 3000.0)]
    pub source_burst: f64,
    /// Frames waiting per source before more are refused.
    #[arg(long, default_value_t = 4096)]
    pub source_queue: usize,
    /// Payload bytes waiting per source before more are refused: a count alone lets full
    /// frames (hundreds of people each) hold tens of megabytes per lane.
    #[arg(long, default_value_t = 4 << 20)]
    pub source_queue_bytes: usize,
}

impl Default for IntakeArgs {
    fn default() -> Self {
        IntakeArgs { source_rate_hz: 100.0, source_burst: 3000.0, source_queue: 4096, source_queue_bytes: 4 << 20 }
    }
}

struct Lane {
    queue: VecDeque<Sample>,
    /// Payload bytes in `queue`.
    bytes: usize,
    tokens: f64,
    refilled: Instant,
    lag: Lag,
}

/// A delivery later than the source's usual lag by this much came from a replay buffer.
pub const RECOVERED_LAG: Duration = Duration::from_secs(1);

/// One source's delivery lag (arrival minus the sample's timestamp): its usual value is
/// the least seen, creeping up 1 ms a frame so a drifting clock is followed.
#[derive(Debug, Default, Clone, Copy)]
pub struct Lag {
    usual_ns: Option<i128>,
}

impl Lag {
    /// Takes one frame's lag; true when it came `RECOVERED_LAG` later than usual.
    pub fn late(&mut self, lag_ns: i128) -> bool {
        let usual = self.usual_ns.map_or(lag_ns, |u| lag_ns.min(u + 1_000_000));
        self.usual_ns = Some(usual);
        lag_ns - usual > RECOVERED_LAG.as_nanos() as i128
    }
}

fn lag_ns(sample: &Sample) -> Option<i128> {
    let sent = sample.timestamp()?.get_time().to_system_time();
    let now = std::time::SystemTime::now();
    Some(match now.duration_since(sent) {
        Ok(d) => d.as_nanos() as i128,
        Err(e) => -(e.duration().as_nanos() as i128),
    })
}

/// The lanes between the subscriber callback and the ingest task.
pub struct Lanes {
    args: IntakeArgs,
    site_id: String,
    known: Vec<Source>,
    lanes: Mutex<BTreeMap<String, Lane>>,
    ready: tokio::sync::Notify,
    health: Arc<Health>,
}

const OTHER: &str = "*other*";

impl Lanes {
    pub fn new(args: IntakeArgs, site: &site::Site, health: Arc<Health>) -> Arc<Lanes> {
        let mut known: Vec<Source> =
            site.config.cameras.iter().map(|c| Source { kind: SourceKind::Camera, id: c.id.clone() }).collect();
        known.extend(site.config.robots.iter().map(|r| Source { kind: SourceKind::Robot, id: r.id.clone() }));
        Arc::new(Lanes {
            args,
            site_id: site.id().to_string(),
            known,
            lanes: Mutex::new(BTreeMap::new()),
            ready: tokio::sync::Notify::new(),
            health,
        })
    }

    fn lane_of(&self, key: &str) -> String {
        match keys::parse_detections(&self.site_id, key) {
            Some((kind, id)) if self.known.contains(&Source { kind, id: id.clone() }) => {
                format!("{}/{id}", kind.as_str())
            }
            _ => OTHER.to_string(),
        }
    }

    /// The health counter a sample on `key` counts under: its source's for sources of the
    /// site file, `other` for every other key.
    pub fn counter_of(&self, key: &str) -> String {
        match self.lane_of(key) {
            name if name == OTHER => "other".to_string(),
            name => name,
        }
    }

    /// Called by the subscriber for every sample: never blocks, refuses what is over the
    /// lane's rate or queue (counted).
    pub fn offer(&self, sample: Sample) {
        let name = self.lane_of(sample.key_expr().as_str());
        let known = name != OTHER;
        let now = Instant::now();
        let lag = lag_ns(&sample);
        let mut recovered = false;
        let refused = {
            let mut lanes = node::sync::lock(&self.lanes);
            let lane = lanes.entry(name).or_insert_with(|| Lane {
                queue: VecDeque::new(),
                bytes: 0,
                tokens: self.args.source_burst,
                refilled: now,
                lag: Lag::default(),
            });
            if let (true, Some(l)) = (known, lag) {
                recovered = lane.lag.late(l);
            }
            let dt = now.duration_since(lane.refilled).as_secs_f64();
            lane.tokens = (lane.tokens + dt * self.args.source_rate_hz).min(self.args.source_burst);
            lane.refilled = now;
            if lane.tokens < 1.0 {
                Some("rate_limited")
            } else if lane.queue.len() >= self.args.source_queue
                || lane.bytes + sample.payload().len() > self.args.source_queue_bytes
            {
                Some("queue_full")
            } else {
                lane.tokens -= 1.0;
                lane.bytes += sample.payload().len();
                lane.queue.push_back(sample);
                None
            }
        };
        match refused {
            Some(reason) => {
                self.health.reject(reason);
                self.health.frame_in();
            }
            None => {
                if recovered {
                    self.health.add("frames_recovered", 1);
                }
                self.ready.notify_one()
            }
        }
    }

    /// One frame from each lane that has one, in lane order.
    fn round(&self) -> Vec<Sample> {
        let mut lanes = node::sync::lock(&self.lanes);
        lanes
            .values_mut()
            .filter_map(|l| {
                let s = l.queue.pop_front()?;
                l.bytes -= s.payload().len();
                Some(s)
            })
            .collect()
    }

    /// Feeds `take` every queued frame, one lane after another, until shutdown (the
    /// caller aborts the task).
    pub async fn drain(self: Arc<Self>, mut take: impl FnMut(Sample)) {
        loop {
            let batch = self.round();
            if batch.is_empty() {
                self.ready.notified().await;
                continue;
            }
            for s in batch {
                take(s);
            }
            tokio::task::yield_now().await;
        }
    }

    /// Frames waiting in every lane (a health gauge).
    pub fn queued(&self) -> u64 {
        let lanes = node::sync::lock(&self.lanes);
        lanes.values().map(|l| l.queue.len() as u64).sum()
    }
}

/// The detection subscribers: keep them, dropping them undeclares them.
pub struct Subscriptions {
    _sources: Vec<zenoh_ext::AdvancedSubscriber<()>>,
    _others: zenoh::pubsub::Subscriber<()>,
}

/// Declares the detection subscribers: one `AdvancedSubscriber` per source of the site
/// file (heartbeat recovery of gaps, misses counted, and with `history` also the source's
/// replay buffer at start), and one plain subscriber for every other key.
///
/// One per source, not one for all: an `AdvancedSubscriber` orders what it delivers per
/// sender, and silently drops a sample not newer than the last it delivered from the same
/// sender, by Zenoh timestamp for publishers without sequence numbers (its timestamp id:
/// a session, or the router that stamped it) and by sequence number for the rest (its
/// entity id). Over every key at once, two sources sharing a session, or frames that one
/// router stamped and that came in on different links, drop each other's frames; and a
/// peer on a key of its own could send one sample carrying a camera's timestamp id (or
/// entity id) far in the future and have every later frame of that camera dropped
/// unseen. On a source's own key, which the router's ACL keeps for that source, neither
/// can happen. Keys not in the site file get no recovery: they are refused, or (with
/// `accept_unknown_sources`) taken as they come.
///
/// History needs the hub to know where a source's old frames go in time: on the source
/// clock their stamps say so; on the wall clock only a restored snapshot (which holds
/// each source's clock offset) does. A fresh wall-clock hub would otherwise align a
/// burst of minutes-old frames to the instant they arrived, so it takes no history.
pub async fn subscribe(
    session: &zenoh::Session,
    site_id: &str,
    lanes: Arc<Lanes>,
    health: Arc<Health>,
    history: bool,
) -> anyhow::Result<Subscriptions> {
    let mut sources = Vec::with_capacity(lanes.known.len());
    for source in &lanes.known {
        let key = keys::detections(site_id, source.kind, &source.id);
        let builder = session.declare_subscriber(&key).advanced();
        let builder =
            if history { builder.history(HistoryConfig::default().detect_late_publishers()) } else { builder };
        let l = lanes.clone();
        let sub = builder
            .recovery(RecoveryConfig::default().heartbeat())
            .query_timeout(Duration::from_secs(10))
            .subscriber_detection()
            .callback(move |s| l.offer(s))
            .await
            .map_err(|e| anyhow::anyhow!("declaring advanced subscriber {key}: {e}"))?;
        let health = health.clone();
        sub.sample_miss_listener()
            .callback(move |miss| {
                tracing::warn!(source = ?miss.source(), missed = miss.nb(), "Frames lost for good (not in the replay buffer)");
                health.add("frames_missed", u64::from(miss.nb()));
            })
            .background()
            .await
            .map_err(|e| anyhow::anyhow!("declaring the miss listener: {e}"))?;
        sources.push(sub);
    }
    let key = keys::detections_any(site_id);
    let others = session
        .declare_subscriber(&key)
        .callback(move |s| {
            // A site source's frames come through its own subscriber above.
            if lanes.lane_of(s.key_expr().as_str()) == OTHER {
                lanes.offer(s)
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("declaring subscriber {key}: {e}"))?;
    Ok(Subscriptions { _sources: sources, _others: others })
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i128 = 1_000_000;

    #[test]
    fn only_frames_far_behind_the_usual_lag_count_as_recovered() {
        let mut lag = Lag::default();
        // A source whose clock is 3 s behind the hub's: its usual lag is ~3 s.
        let live = [3000, 3002, 3001, 3004, 3000, 3150, 3003];
        assert!(live.iter().all(|&l| !lag.late(l * MS)), "jitter on a skewed clock is not recovery");
        // A replay buffer's answer after a 5 s cut: the first frames are seconds late.
        let replayed = [8000, 7900, 7000, 5000, 4100, 3900, 3010];
        let late: Vec<bool> = replayed.iter().map(|&l| lag.late(l * MS)).collect();
        assert_eq!(late, [true, true, true, true, true, false, false]);
        // The usual lag follows a clock that drifts slowly, 1 ms a frame at most.
        let mut drift = Lag::default();
        assert!((0..3000).all(|i| !drift.late(i * MS / 2)));
    }
}
