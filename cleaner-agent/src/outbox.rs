//! Progress that must reach the hub: buffered while the hub is away, re-sent when it
//! comes back (with the reports sent just before it left, which it may have missed),
//! bounded. The hub drops the copies it already has by (cleaner, seq). The [`Sender`]
//! sends it while the hub's liveliness token is up, at most `SEND_RATE_HZ` reports a
//! second (well inside the hub's per-cleaner lane), so a backlog after an outage is
//! never refused as a flood.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use node::Health;
use proto::{keys, Format, Progress};
use tokio::sync::{watch, Notify};
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

/// At most this many reports wait; beyond it the oldest are dropped and counted.
pub const MAX_PENDING: usize = 20_000;
/// Reports sent less than this long before the hub went away are sent again.
pub const RESEND_WINDOW_NS: u64 = 5_000_000_000;
/// Reports sent a second at most (the hub's lane takes 50).
pub const SEND_RATE_HZ: f64 = 20.0;

#[derive(Debug, Default, Clone, serde::Serialize, serde::Deserialize)]
pub struct Outbox {
    /// Not yet sent, oldest first.
    pub pending: VecDeque<Progress>,
    /// Sent recently, with the time they were sent.
    recent: VecDeque<(u64, Progress)>,
    pub dropped: u64,
}

impl Outbox {
    pub fn push(&mut self, p: Progress) {
        self.pending.push_back(p);
        while self.pending.len() > MAX_PENDING {
            self.pending.pop_front();
            self.dropped += 1;
        }
    }

    /// The hub went away: what it may not have received is pending again, in order.
    pub fn hub_lost(&mut self) {
        while let Some((_, p)) = self.recent.pop_back() {
            self.pending.push_front(p);
        }
    }

    /// The next report to send, if any.
    pub fn next(&self) -> Option<&Progress> {
        self.pending.front()
    }

    /// The front report was sent at `now_ns`.
    pub fn sent(&mut self, now_ns: u64) {
        if let Some(p) = self.pending.pop_front() {
            self.recent.push_back((now_ns, p));
        }
        while self.recent.front().is_some_and(|(t, _)| now_ns.saturating_sub(*t) > RESEND_WINDOW_NS) {
            self.recent.pop_front();
        }
    }
}

/// The outbox shared by the executor, which fills it, and the [`Sender`].
#[derive(Debug, Default)]
pub struct Shared {
    outbox: Mutex<Outbox>,
    notify: Notify,
}

impl Shared {
    pub fn new(o: Outbox) -> Arc<Shared> {
        Arc::new(Shared { outbox: Mutex::new(o), notify: Notify::new() })
    }

    fn lock(&self) -> MutexGuard<'_, Outbox> {
        node::sync::lock(&self.outbox)
    }

    pub fn push(&self, p: Progress) {
        self.lock().push(p);
        self.notify.notify_one();
    }

    /// A copy for the state file.
    pub fn copy(&self) -> Outbox {
        self.lock().clone()
    }

    /// Waits up to `max` for the sender to empty it (at shutdown).
    pub async fn drain(&self, max: Duration) {
        let until = tokio::time::Instant::now() + max;
        while self.lock().next().is_some() && tokio::time::Instant::now() < until {
            self.notify.notify_one();
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
}

/// Sends the outbox in order while the hub is there; when it goes away, the reports it
/// may have missed are queued again.
pub struct Sender {
    session: zenoh::Session,
    key: String,
    shared: Arc<Shared>,
    hub: watch::Receiver<bool>,
    health: Arc<Health>,
}

impl Sender {
    /// Follows the hub's presence (its liveliness token) for `id`'s progress key.
    pub async fn new(
        session: &zenoh::Session,
        site_id: &str,
        id: &str,
        shared: Arc<Shared>,
        health: Arc<Health>,
    ) -> anyhow::Result<Sender> {
        let (tx, hub) = watch::channel(false);
        let sub = session
            .liveliness()
            .declare_subscriber(keys::health(site_id, keys::HUB_PROCESS))
            .history(true)
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        tokio::spawn(async move {
            while let Ok(s) = sub.recv_async().await {
                tx.send_replace(s.kind() == SampleKind::Put);
            }
        });
        Ok(Sender { session: session.clone(), key: keys::progress(site_id, id), shared, hub, health })
    }

    pub async fn run(mut self) {
        let mut was_up = false;
        let pace = Duration::from_secs_f64(1.0 / SEND_RATE_HZ);
        loop {
            tokio::select! {
                _ = self.shared.notify.notified() => {}
                _ = self.hub.changed() => {}
                _ = tokio::time::sleep(Duration::from_millis(500)) => {}
            }
            let up = *self.hub.borrow();
            if up != was_up {
                let pending = {
                    let mut o = self.shared.lock();
                    o.hub_lost();
                    o.pending.len()
                };
                tracing::info!(hub = up, pending, "Hub presence changed");
                was_up = up;
            }
            if !up {
                continue;
            }
            loop {
                let Some(p) = self.shared.lock().next().cloned() else { break };
                let sent = self
                    .session
                    .put(&self.key, proto::encode(&p, Format::Postcard))
                    .encoding(Encoding::from(Format::POSTCARD_MIME))
                    .congestion_control(CongestionControl::Block)
                    .await;
                if let Err(error) = sent {
                    tracing::warn!(%error, "Progress not sent");
                    break;
                }
                let more = {
                    let mut o = self.shared.lock();
                    o.sent(node::now_ns());
                    o.next().is_some()
                };
                self.health.frame_out();
                if more {
                    tokio::time::sleep(pace).await;
                }
            }
            self.health.set("progress_dropped", self.shared.lock().dropped);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(seq: u64) -> Progress {
        Progress {
            version: proto::VERSION,
            cleaner: "c".into(),
            plan_id: 1,
            seq,
            stamp_ns: 0,
            state: proto::CleanerState::Cleaning,
            pos_map_m: [0.0; 2],
            cells_done: 0,
            cells_total: 0,
            litres_used: 0.0,
            elapsed_s: 0.0,
            cells_done_new: vec![],
        }
    }

    #[test]
    fn reports_around_an_outage_are_sent_again_in_order() {
        let s = 1_000_000_000;
        let mut o = Outbox::default();
        for seq in 1..=3 {
            o.push(p(seq));
        }
        // 1 was sent long ago, 2 and 3 just before the hub left.
        o.sent(0);
        o.sent(10 * s);
        o.sent(11 * s);
        o.push(p(4));
        o.hub_lost();
        let seqs: Vec<u64> = o.pending.iter().map(|p| p.seq).collect();
        assert_eq!(seqs, vec![2, 3, 4]);
        // A flood while away keeps the newest MAX_PENDING and counts the rest.
        for seq in 5..(5 + MAX_PENDING as u64) {
            o.push(p(seq));
        }
        assert_eq!((o.pending.len(), o.dropped), (MAX_PENDING, 3));
        assert_eq!(o.next().map(|p| p.seq), Some(5));
    }
}
