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
    /// Payload bytes waiting in all lanes together: past it a frame is refused
    /// (`queue_full`) from a source holding more than its fair share (the total over the
    /// lanes holding any), so a thousand lanes cannot add up to gigabytes.
    #[arg(long, default_value_t = 256 << 20)]
    pub intake_bytes: usize,
    /// A live frame that has waited this long in its lane, in a backlog at least the
    /// lanes' mean, from a source offering at least half the active sources' mean rate, is
    /// shed unread (`overload`):
    /// past saturation the hub serves the freshest frames of every source, and what it
    /// shows is this far behind at most. The lanes are served in turn, so each source
    /// keeps the same share of the hub (the slowest sources lose nothing). Frames from a
    /// replay buffer (a gap filled, a late start) are not shed for their wait.
    #[arg(long, default_value_t = 200)]
    pub max_queue_delay_ms: u64,
    /// Frames are shed for their wait only once the intake has not been empty for this
    /// long: the hub is saturated, not catching up on one burst.
    #[arg(long, default_value_t = 2000)]
    pub overload_after_ms: u64,
}

impl Default for IntakeArgs {
    fn default() -> Self {
        IntakeArgs {
            source_rate_hz: 100.0,
            source_burst: 3000.0,
            source_queue: 4096,
            source_queue_bytes: 4 << 20,
            intake_bytes: 256 << 20,
            max_queue_delay_ms: 200,
            overload_after_ms: 2000,
        }
    }
}

struct Lane {
    /// Frames waiting, each with when it was queued and whether it came from a replay
    /// buffer (those are never shed for their wait: they are what no-loss recovery is).
    queue: VecDeque<(Instant, bool, Sample)>,
    /// Payload bytes in `queue`.
    bytes: usize,
    tokens: f64,
    refilled: Instant,
    lag: Lag,
    /// Live frames offered per second (refused ones too), over about `RATE_WINDOW`.
    offered: Rate,
}

/// A lane offering more than this (or holding a frame) is an active source.
const ACTIVE_HZ: f64 = 0.1;

/// The time constant of a lane's offered rate.
const RATE_WINDOW: Duration = Duration::from_secs(2);

/// An event rate, exponentially weighted over `RATE_WINDOW`.
#[derive(Debug, Clone, Copy)]
struct Rate {
    per_s: f64,
    at: Instant,
}

impl Rate {
    fn new(now: Instant) -> Rate {
        Rate { per_s: 0.0, at: now }
    }

    /// The rate at `now`, decayed since the last event.
    fn at(&self, now: Instant) -> f64 {
        let dt = now.saturating_duration_since(self.at).as_secs_f64();
        self.per_s * (-dt / RATE_WINDOW.as_secs_f64()).exp()
    }

    fn event(&mut self, now: Instant) {
        self.per_s = self.at(now) + 1.0 / RATE_WINDOW.as_secs_f64();
        self.at = self.at.max(now);
    }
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
    known: std::collections::BTreeSet<Source>,
    lanes: Mutex<LaneSet>,
    ready: tokio::sync::Notify,
    health: Arc<Health>,
}

const OTHER: &str = "*other*";
/// Frames behind a live one in its lane before it may be shed for its wait.
const SHED_BACKLOG: usize = 4;

/// The lanes by name, and the payload bytes waiting in all of them.
#[derive(Default)]
struct LaneSet {
    by_name: BTreeMap<String, Lane>,
    bytes: usize,
    /// Lanes holding at least one frame, and the frames in all.
    busy: usize,
    frames: usize,
    /// Since when some lane has held a frame without a break.
    busy_since: Option<Instant>,
}

impl Lanes {
    pub fn new(args: IntakeArgs, site: &site::Site, health: Arc<Health>) -> Arc<Lanes> {
        let mut known: std::collections::BTreeSet<Source> =
            site.config.cameras.iter().map(|c| Source { kind: SourceKind::Camera, id: c.id.clone() }).collect();
        known.extend(site.config.robots.iter().map(|r| Source { kind: SourceKind::Robot, id: r.id.clone() }));
        Arc::new(Lanes {
            args,
            site_id: site.id().to_string(),
            known,
            lanes: Mutex::new(LaneSet::default()),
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
        self.counter_of_lane(&self.lane_of(key))
    }

    /// Called by the subscriber for every sample: never blocks, refuses what is over the
    /// lane's rate or queue, or over the intake's bytes (counted).
    pub fn offer(&self, sample: Sample) {
        let lag = lag_ns(&sample);
        let (refused, recovered) = self.offer_at(sample, Instant::now(), lag);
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

    /// `offer` at `now`: the reason a frame was refused, if it was, and whether it came
    /// from a replay buffer.
    fn offer_at(&self, sample: Sample, now: Instant, lag: Option<i128>) -> (Option<&'static str>, bool) {
        let name = self.lane_of(sample.key_expr().as_str());
        let known = name != OTHER;
        let mut recovered = false;
        let mut set = node::sync::lock(&self.lanes);
        let LaneSet { by_name, bytes: total, busy, frames, busy_since } = &mut *set;
        let lane = by_name.entry(name).or_insert_with(|| Lane {
            queue: VecDeque::new(),
            bytes: 0,
            tokens: self.args.source_burst,
            refilled: now,
            lag: Lag::default(),
            offered: Rate::new(now),
        });
        if let (true, Some(l)) = (known, lag) {
            recovered = lane.lag.late(l);
        }
        // A replay buffer's answer is not the source's rate.
        if !recovered {
            lane.offered.event(now);
        }
        let dt = now.saturating_duration_since(lane.refilled).as_secs_f64();
        lane.tokens = (lane.tokens + dt * self.args.source_rate_hz).min(self.args.source_burst);
        lane.refilled = now;
        let len = sample.payload().len();
        // Over the intake's bytes, a lane at or past its share of them is refused.
        let over_share = *total + len > self.args.intake_bytes && lane.bytes * (*busy).max(1) >= *total;
        let refused = if lane.tokens < 1.0 {
            Some("rate_limited")
        } else if lane.queue.len() >= self.args.source_queue
            || lane.bytes + len > self.args.source_queue_bytes
            || over_share
        {
            Some("queue_full")
        } else {
            lane.tokens -= 1.0;
            if lane.queue.is_empty() {
                *busy += 1;
            }
            busy_since.get_or_insert(now);
            *frames += 1;
            lane.bytes += len;
            *total += len;
            lane.queue.push_back((now, recovered, sample));
            None
        };
        (refused, recovered)
    }

    /// One frame from each lane that has one, in lane order; frames that waited longer
    /// than `max_queue_delay_ms` are shed (`overload`, counted under their source).
    fn round(&self) -> Vec<Sample> {
        let (batch, shed) = self.round_at(Instant::now());
        for name in shed {
            self.health.reject("overload");
            self.health.frame_in_from(&self.counter_of_lane(&name));
        }
        batch
    }

    fn round_at(&self, now: Instant) -> (Vec<Sample>, Vec<String>) {
        let max_wait = Duration::from_millis(self.args.max_queue_delay_ms);
        let overload_after = Duration::from_millis(self.args.overload_after_ms);
        let mut set = node::sync::lock(&self.lanes);
        let LaneSet { by_name, bytes: total, busy, frames, busy_since } = &mut *set;
        let saturated = busy_since.is_some_and(|t| now.saturating_duration_since(t) > overload_after);
        // Only a lane offering at least half the active lanes' mean rate sheds: a source
        // slower than its share (an honest camera beside a flood) waits out a stall of
        // the hub and loses nothing; sources alike all shed alike. Active, not busy: a
        // flood the intake refuses leaves its lane empty, and still is one.
        let offered_mean = if saturated {
            let (n, sum) = by_name
                .values()
                .map(|l| (l.offered.at(now), l.queue.is_empty()))
                .filter(|&(rate, empty)| rate > ACTIVE_HZ || !empty)
                .fold((0usize, 0.0), |(n, sum), (rate, _)| (n + 1, sum + rate));
            sum / n.max(1) as f64
        } else {
            0.0
        };
        let mut batch = Vec::new();
        let mut shed = Vec::new();
        for (name, l) in by_name.iter_mut() {
            let fast = saturated && l.offered.at(now) >= 0.5 * offered_mean;
            while let Some((at, recovered, s)) = l.queue.pop_front() {
                // Only from a backlog at least the lanes' mean: a lane with a few frames
                // waits for the others' (or a slow frame, a held lock), and shedding them
                // would make nobody's wait shorter; the longest backlogs are the ones
                // over their share.
                let backlog = l.queue.len();
                let over_share = backlog >= SHED_BACKLOG && (backlog + 1) * (*busy).max(1) >= *frames;
                l.bytes -= s.payload().len();
                *total -= s.payload().len();
                *frames -= 1;
                if l.queue.is_empty() {
                    *busy -= 1;
                }
                if fast && !recovered && over_share && now.saturating_duration_since(at) > max_wait {
                    shed.push(name.clone());
                    continue;
                }
                batch.push(s);
                break;
            }
        }
        if *busy == 0 {
            *busy_since = None;
        }
        (batch, shed)
    }

    /// The health counter of lane `name`.
    fn counter_of_lane(&self, name: &str) -> String {
        if name == OTHER {
            "other".to_string()
        } else {
            name.to_string()
        }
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
        lanes.by_name.values().map(|l| l.queue.len() as u64).sum()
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

    fn lanes(args: IntakeArgs) -> Arc<Lanes> {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt");
        let site = site::Site::load(dir).expect("the food court loads");
        Lanes::new(args, &site, Health::new("test"))
    }

    fn frame(source: &str, bytes: usize, at_ms: u64) -> Sample {
        let key = zenoh::key_expr::KeyExpr::try_from(keys::detections("foodcourt", SourceKind::Camera, source))
            .expect("a valid key");
        let mut payload = at_ms.to_le_bytes().to_vec();
        payload.resize(bytes.max(8), 0);
        zenoh::sample::SampleBuilder::put(key, payload).into()
    }

    fn sent_ms(s: &Sample) -> u64 {
        let b = s.payload().to_bytes();
        u64::from_le_bytes(b[..8].try_into().expect("8 bytes"))
    }

    /// Past saturation: the hub takes one frame per lane per round, at three rounds' worth
    /// of one lane per millisecond, while cam-1 offers ten frames a millisecond and cam-2
    /// one every 10 ms. cam-2 loses nothing; cam-1 keeps its share and sheds the rest,
    /// counted; nothing taken waited longer than the bound, and the queue stays bounded.
    #[test]
    fn past_saturation_every_source_keeps_its_share_and_waits_are_bounded() {
        let args = IntakeArgs { source_rate_hz: 1e9, source_burst: 1e9, overload_after_ms: 100, ..Default::default() };
        let max_wait = args.max_queue_delay_ms;
        let l = lanes(args);
        let t0 = Instant::now();
        let (mut taken, mut shed, mut refused, mut most_queued) = (BTreeMap::new(), BTreeMap::new(), 0, 0);
        for ms in 0..2000u64 {
            let now = t0 + Duration::from_millis(ms);
            for _ in 0..10 {
                refused += u64::from(l.offer_at(frame("cam-1", 200, ms), now, None).0.is_some());
            }
            if ms % 10 == 0 {
                assert_eq!(l.offer_at(frame("cam-2", 200, ms), now, None).0, None);
            }
            let (batch, gone) = l.round_at(now);
            for s in &batch {
                assert!(ms - sent_ms(s) <= max_wait, "a frame taken {} ms after it came", ms - sent_ms(s));
                *taken.entry(s.key_expr().as_str().rsplit('/').next().unwrap_or("").to_string()).or_insert(0) += 1;
            }
            for name in gone {
                *shed.entry(name).or_insert(0) += 1;
            }
            most_queued = most_queued.max(l.queued());
        }
        assert_eq!(taken.get("cam-2"), Some(&200), "{taken:?}");
        assert!(!shed.contains_key("camera/cam-2"), "{shed:?}");
        // cam-1: one frame a round, every round; 20,000 offered, the rest shed or refused.
        assert_eq!(taken.get("cam-1"), Some(&2000), "{taken:?}");
        let cam1_shed = shed.get("camera/cam-1").copied().unwrap_or(0);
        assert!(cam1_shed > 15_000, "{shed:?}");
        assert_eq!(2000 + cam1_shed + refused + l.queued(), 20_000);
        // At most the frames of the wait bound wait: 10 a millisecond for 200 ms.
        assert!(most_queued <= 10 * (max_wait + 1) + 1, "{most_queued}");
    }

    /// A burst (a replay buffer's answer, and the live frames around it) waits its turn
    /// and is not shed while the hub catches up; once the intake has been busy past
    /// `overload_after_ms` a live frame that waited too long in a long backlog
    /// is, the replayed never, nor a lane's last few.
    #[test]
    fn a_burst_is_not_shed_and_a_replay_buffers_frames_never_are() {
        for (overload_after_ms, want_shed) in [(2000, 0), (100, 1)] {
            let args = IntakeArgs { source_rate_hz: 1e9, source_burst: 1e9, overload_after_ms, ..Default::default() };
            let l = lanes(args);
            let t0 = Instant::now();
            let ms = 1_000_000i128;
            // The usual lag first (a live frame), then 300 frames 30 s late, all at once.
            assert_eq!(l.offer_at(frame("cam-1", 100, 0), t0, Some(2 * ms)), (None, false));
            for k in 1..=300 {
                assert_eq!(l.offer_at(frame("cam-1", 100, k), t0, Some(30_000 * ms)), (None, true));
            }
            // A live one behind them.
            assert_eq!(l.offer_at(frame("cam-1", 100, 301), t0, Some(2 * ms)), (None, false));
            // Taken a second later.
            let (mut taken, mut shed) = (Vec::new(), 0);
            loop {
                let (batch, gone) = l.round_at(t0 + Duration::from_secs(1));
                shed += gone.len();
                if batch.is_empty() {
                    break;
                }
                taken.extend(batch.iter().map(sent_ms));
            }
            let want: Vec<u64> = if want_shed == 0 { (0..=301).collect() } else { (1..=301).collect() };
            assert_eq!((taken, shed), (want, want_shed), "overload after {overload_after_ms} ms");
        }
    }

    /// Two honest cameras at 10 Hz beside a flood from invented ids at 1 kHz that the
    /// intake refuses (each frame over its lane's bytes, so the flood's lane is never busy
    /// and the backlogs are the cameras' alone), and a hub that stalls for 5 s (a held
    /// lock, a starved core): the cameras' backlogs grow past `SHED_BACKLOG`, the intake
    /// counts as saturated and their frames wait past the bound, yet none is shed, for
    /// they offer less than half the active sources' mean rate.
    #[test]
    fn a_source_slower_than_its_share_loses_nothing_to_a_stall() {
        let args =
            IntakeArgs { source_rate_hz: 1e9, source_burst: 1e9, source_queue_bytes: 100_000, ..Default::default() };
        let l = lanes(args);
        let t0 = Instant::now();
        let (mut taken, mut shed, mut most_waited) = (BTreeMap::new(), BTreeMap::new(), 0);
        let tally = |m: &mut BTreeMap<String, u64>, s: &Sample| {
            *m.entry(s.key_expr().as_str().rsplit('/').next().unwrap_or("").to_string()).or_insert(0) += 1;
        };
        for ms in 0..12_000u64 {
            let now = t0 + Duration::from_millis(ms);
            assert_eq!(l.offer_at(frame("x9", 200_000, ms), now, None).0, Some("queue_full"));
            if ms % 100 == 0 {
                for cam in ["cam-1", "cam-2"] {
                    assert_eq!(l.offer_at(frame(cam, 200, ms), now, None).0, None);
                }
            }
            // A round every 2 ms, and none during the stall.
            if (3000..8000).contains(&ms) || ms % 2 == 1 {
                continue;
            }
            let (batch, gone) = l.round_at(now);
            for s in &batch {
                if !s.key_expr().as_str().ends_with("x9") {
                    most_waited = most_waited.max(ms - sent_ms(s));
                }
                tally(&mut taken, s);
            }
            for name in gone {
                *shed.entry(name).or_insert(0) += 1;
            }
        }
        // The backlog drains.
        for ms in 12_000..12_200u64 {
            let (batch, _) = l.round_at(t0 + Duration::from_millis(ms));
            batch.iter().for_each(|s| tally(&mut taken, s));
        }
        assert_eq!((taken.get("cam-1"), taken.get("cam-2")), (Some(&120), Some(&120)), "{taken:?} {shed:?}");
        assert!(most_waited >= 4900, "the stall made the cameras wait: {most_waited} ms");
        assert!(!shed.keys().any(|k| k.starts_with("camera/")), "{shed:?}");
    }

    /// Over the intake's bytes a source at its share is refused, one below it is not.
    #[test]
    fn over_the_intake_bytes_the_source_over_its_share_is_refused() {
        let args = IntakeArgs { source_rate_hz: 1e9, source_burst: 1e9, intake_bytes: 100_000, ..Default::default() };
        let l = lanes(args);
        let now = Instant::now();
        let mut first_refused = None;
        for k in 0..200 {
            if l.offer_at(frame("cam-1", 1000, 0), now, None).0.is_some() {
                first_refused.get_or_insert(k);
            }
        }
        assert_eq!(first_refused, Some(100), "cam-1 fills the intake to its bytes and no further");
        for _ in 0..40 {
            assert_eq!(l.offer_at(frame("cam-2", 1000, 0), now, None).0, None, "cam-2 holds under its share");
        }
        assert_eq!(l.offer_at(frame("cam-1", 1000, 0), now, None).0, Some("queue_full"));
    }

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
