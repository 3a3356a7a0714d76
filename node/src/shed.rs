//! Queues that shed instead of blocking Zenoh.
//!
//! Zenoh hands each sample and query to its handler on the thread that reads the link it
//! came in on. Its default handler, a bounded FIFO, blocks that thread while the FIFO is
//! full, and with it everything else the link carries: a peer flooding one queryable
//! (statistics, say) stalls the health queries, the honest frames and the liveliness
//! changes that share the router's link with it. The handlers here hand over with
//! `try_send` and drop what does not fit, counting it under a name of the code's own
//! (never one from the peer, so a flood cannot grow the health reply). A query so dropped
//! is answered with no reply at once (its final message goes when it is dropped), which
//! a querier sees as "nothing there", not as a wait.

use std::sync::Arc;

use tokio::sync::mpsc;
use zenoh::query::{Query, Queryable};

use crate::Health;

/// Room in a query queue: the FIFO's own default.
pub const QUERY_QUEUE: usize = 256;

/// A callback for Zenoh that queues into a bounded channel of `capacity` and counts each
/// item that did not fit under `shed` in `health`; and the channel's receiving end.
pub fn shedding<T: Send + 'static>(
    capacity: usize,
    health: Arc<Health>,
    shed: &'static str,
) -> (impl Fn(T) + Send + Sync + 'static, mpsc::Receiver<T>) {
    let (tx, rx) = mpsc::channel(capacity.max(1));
    let callback = move |item: T| match tx.try_send(item) {
        Ok(()) => {}
        Err(mpsc::error::TrySendError::Full(_)) => health.add(shed, 1),
        // The receiving task is gone (the process is stopping): nothing to count.
        Err(mpsc::error::TrySendError::Closed(_)) => {}
    };
    (callback, rx)
}

/// A queryable on `key` whose queries queue up to `QUERY_QUEUE` deep; the rest are
/// answered empty and counted as `shed`. Keep the queryable: dropping it undeclares it.
pub async fn queryable(
    session: &zenoh::Session,
    key: &str,
    health: Arc<Health>,
    shed: &'static str,
) -> anyhow::Result<(Queryable<()>, mpsc::Receiver<Query>)> {
    let (callback, rx) = shedding(QUERY_QUEUE, health, shed);
    let q = session
        .declare_queryable(key.to_string())
        .callback(callback)
        .await
        .map_err(|e| anyhow::anyhow!("declaring queryable {key}: {e}"))?;
    Ok((q, rx))
}

/// A subscriber on `key` whose samples queue up to `capacity` deep; the rest are dropped
/// and counted as `shed`. For what a process can lose a little of under a flood (views,
/// recordings of poses), never for what must not be lost (detections and progress have
/// lanes of their own). Keep the subscriber: dropping it undeclares it.
pub async fn subscriber(
    session: &zenoh::Session,
    key: &str,
    capacity: usize,
    health: Arc<Health>,
    shed: &'static str,
) -> anyhow::Result<(zenoh::pubsub::Subscriber<()>, mpsc::Receiver<zenoh::sample::Sample>)> {
    let (callback, rx) = shedding(capacity, health, shed);
    let s = session
        .declare_subscriber(key.to_string())
        .callback(callback)
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?;
    Ok((s, rx))
}

/// Lets a log line through at most once a second, so a peer's flood of bad input (each
/// one counted in health anyway) cannot become a flood of the log. `allow` says how many
/// were held back since the last one let through.
#[derive(Debug, Default)]
pub struct Throttle {
    next_s: std::sync::atomic::AtomicU64,
    held: std::sync::atomic::AtomicU64,
}

impl Throttle {
    pub const fn new() -> Throttle {
        Throttle { next_s: std::sync::atomic::AtomicU64::new(0), held: std::sync::atomic::AtomicU64::new(0) }
    }

    /// `Some(held back since the last)` when a line may be logged now.
    pub fn allow(&self) -> Option<u64> {
        self.allow_at(crate::now_ns() / 1_000_000_000)
    }

    fn allow_at(&self, now_s: u64) -> Option<u64> {
        use std::sync::atomic::Ordering::Relaxed;
        let next = self.next_s.load(Relaxed);
        if now_s >= next && self.next_s.compare_exchange(next, now_s + 1, Relaxed, Relaxed).is_ok() {
            Some(self.held.swap(0, Relaxed))
        } else {
            self.held.fetch_add(1, Relaxed);
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_full_queue_sheds_and_counts_and_never_blocks() {
        let health = Health::new("test");
        let (push, mut rx) = shedding::<u32>(4, health.clone(), "queries_shed.test");
        // From a thread that is not the runtime's, as Zenoh's are.
        std::thread::spawn(move || (0..10).for_each(&push)).join().expect("no panic");
        let mut got = Vec::new();
        while let Ok(v) = rx.try_recv() {
            got.push(v);
        }
        assert_eq!(got, [0, 1, 2, 3]);
        assert_eq!(health.snapshot().counters.get("queries_shed.test").copied(), Some(6));
    }

    #[test]
    fn a_throttle_lets_one_line_a_second_through_and_counts_the_rest() {
        let t = Throttle::new();
        assert_eq!(t.allow_at(100), Some(0));
        assert_eq!((0..5).filter_map(|_| t.allow_at(100)).count(), 0);
        assert_eq!(t.allow_at(101), Some(5));
        assert_eq!(t.allow_at(101), None);
    }
}
