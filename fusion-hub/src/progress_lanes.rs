//! How cleaners' progress reaches the hub's lock without one flood starving the rest:
//! one lane per cleaner of the site file plus one shared lane for every other key, each a
//! token bucket charged by the payload's size (`progress_rate_limited`) in front of a
//! bounded queue (`progress_queue_full`). What a lane refuses never takes the hub's lock
//! nor reaches the recording; the hub takes one report from each lane in turn. The number
//! of lanes is bounded by the site file, whatever keys a peer invents.
//!
//! An honest cleaner reports once a second and re-sends its outbox after an outage at
//! most `cleaner_agent`'s 20 a second, well inside a lane's rate.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use node::Health;
use proto::keys;
use zenoh::sample::Sample;

/// Reports a second one lane takes on average.
pub const RATE_HZ: f64 = 50.0;
/// Reports one lane takes in a burst.
pub const BURST: f64 = 500.0;
/// Reports waiting in one lane before more are refused.
pub const QUEUE: usize = 1024;
/// Payload bytes that cost one more token: a report of a second's cells is one token, a
/// payload of megabytes is more than a burst and is refused before it is decoded.
pub const BYTES_PER_TOKEN: usize = 4096;

const OTHER: &str = "*other*";

/// One lane: a token bucket and its queue.
#[derive(Debug)]
pub struct Lane<T> {
    queue: VecDeque<T>,
    tokens: f64,
    refilled: Instant,
}

/// Lanes by name, with the round robin that drains them; pure (time is passed in).
#[derive(Debug)]
pub struct Lanes<T> {
    lanes: BTreeMap<String, Lane<T>>,
    /// The lane served last: the next turn starts after it.
    last: Option<String>,
}

impl<T> Default for Lanes<T> {
    fn default() -> Self {
        Lanes { lanes: BTreeMap::new(), last: None }
    }
}

impl<T> Lanes<T> {
    /// Queues `item` of `bytes` in lane `name` at `now`, or says why not.
    pub fn offer(&mut self, name: &str, bytes: usize, item: T, now: Instant) -> Result<(), &'static str> {
        let lane = self.lanes.entry(name.to_string()).or_insert_with(|| Lane {
            queue: VecDeque::new(),
            tokens: BURST,
            refilled: now,
        });
        let dt = now.saturating_duration_since(lane.refilled).as_secs_f64();
        lane.tokens = (lane.tokens + dt * RATE_HZ).min(BURST);
        lane.refilled = now;
        let cost = 1.0 + (bytes / BYTES_PER_TOKEN) as f64;
        if lane.tokens < cost {
            return Err("progress_rate_limited");
        }
        if lane.queue.len() >= QUEUE {
            return Err("progress_queue_full");
        }
        lane.tokens -= cost;
        lane.queue.push_back(item);
        Ok(())
    }

    /// The next item, taking the lanes in turn.
    pub fn take(&mut self) -> Option<T> {
        let after = self.last.clone();
        let turn = self
            .lanes
            .iter()
            .filter(|(n, l)| !l.queue.is_empty() && after.as_ref().is_none_or(|a| *n > a))
            .map(|(n, _)| n.clone())
            .next()
            .or_else(|| self.lanes.iter().find(|(_, l)| !l.queue.is_empty()).map(|(n, _)| n.clone()))?;
        let item = self.lanes.get_mut(&turn).and_then(|l| l.queue.pop_front());
        self.last = Some(turn);
        item
    }

    pub fn queued(&self) -> usize {
        self.lanes.values().map(|l| l.queue.len()).sum()
    }
}

struct Shared {
    site_id: String,
    cleaners: BTreeSet<String>,
    lanes: Mutex<Lanes<Sample>>,
    ready: tokio::sync::Notify,
    health: Arc<Health>,
}

/// The progress subscriber behind its lanes: `recv_async` gives the reports in turn.
pub struct ProgressLanes {
    shared: Arc<Shared>,
    _sub: zenoh::pubsub::Subscriber<()>,
}

/// The subscriber is gone.
#[derive(Debug)]
pub struct Closed;

impl ProgressLanes {
    /// Subscribes to every cleaner's progress key of `site`.
    pub async fn subscribe(session: &zenoh::Session, site: &site::Site, health: Arc<Health>) -> anyhow::Result<Self> {
        let shared = Arc::new(Shared {
            site_id: site.id().to_string(),
            cleaners: site.config.cleaners.iter().map(|c| c.id.clone()).collect(),
            lanes: Mutex::new(Lanes::default()),
            ready: tokio::sync::Notify::new(),
            health,
        });
        let key = keys::progress_any(site.id());
        let s = shared.clone();
        let sub = session
            .declare_subscriber(&key)
            .callback(move |sample| s.offer(sample))
            .await
            .map_err(|e| anyhow::anyhow!("declaring {key}: {e}"))?;
        Ok(ProgressLanes { shared, _sub: sub })
    }

    /// The next report, from the lanes in turn.
    pub async fn recv_async(&self) -> Result<Sample, Closed> {
        loop {
            let next = node::sync::lock(&self.shared.lanes).take();
            if let Some(s) = next {
                return Ok(s);
            }
            self.shared.ready.notified().await;
        }
    }
}

impl Shared {
    /// Called by the subscriber for every sample: never blocks.
    fn offer(&self, sample: Sample) {
        let lane = match keys::parse_progress(&self.site_id, sample.key_expr().as_str()) {
            Some(c) if self.cleaners.contains(&c) => c,
            _ => OTHER.to_string(),
        };
        let bytes = sample.payload().len();
        let got = node::sync::lock(&self.lanes).offer(&lane, bytes, sample, Instant::now());
        match got {
            Ok(()) => self.ready.notify_one(),
            Err(reason) => self.health.reject(reason),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn a_flooding_lane_is_limited_and_the_others_take_turns() {
        let t0 = Instant::now();
        let mut lanes: Lanes<u32> = Lanes::default();
        // cleaner-1 floods: a burst is taken, the rest refused, until the tokens refill.
        let got: Vec<Result<(), &str>> = (0..2 * BURST as u32).map(|n| lanes.offer("cleaner-1", 100, n, t0)).collect();
        let taken = got.iter().filter(|g| g.is_ok()).count();
        assert_eq!(taken, BURST as usize);
        assert!(got[taken..].iter().all(|g| *g == Err("progress_rate_limited")));
        // cleaner-2 has its own lane; a megabyte payload costs more than a burst.
        assert_eq!(lanes.offer("cleaner-2", 100, 9000, t0), Ok(()));
        assert_eq!(lanes.offer("cleaner-2", 4 << 20, 9001, t0), Err("progress_rate_limited"));
        // A second later RATE_HZ more are taken.
        let t1 = t0 + Duration::from_secs(1);
        let more = (0..BURST as u32).filter(|n| lanes.offer("cleaner-1", 100, 10_000 + n, t1).is_ok()).count();
        assert_eq!(more, RATE_HZ as usize);
        // Turns: cleaner-2's one report comes second, not after cleaner-1's 550.
        let first: Vec<u32> = (0..3).filter_map(|_| lanes.take()).collect();
        assert_eq!(first, vec![0, 9000, 1]);
        assert_eq!(lanes.queued(), BURST as usize + RATE_HZ as usize - 2);
    }
}
