//! The one way a camera publishes its frames, whatever their origin (the simulator or real
//! video): a replay publisher (a cache of the last frames, a heartbeat, and a liveliness
//! token, so subscribers recover what a router, a link or a hub restart lost), sequence
//! numbers one after another from `node::seq_base`, `frames_out` and the latency in health,
//! and the `--max-frames` budget.

use std::sync::Arc;
use std::time::Instant;

use node::{Health, ReplayArgs};
use proto::{keys, DetectionFrame, Format, Person, Source, SourceKind};
use zenoh::qos::CongestionControl;
use zenoh_ext::AdvancedPublisher;

/// Publishes one camera's `DetectionFrame`s.
pub struct FramePublisher {
    publisher: AdvancedPublisher<'static>,
    key: String,
    health: Arc<Health>,
    source: Source,
    /// The first frame is numbered `base + 1`.
    base: u64,
    sent: u64,
    /// `--max-frames`: publish this many, then only serve the replay buffer.
    budget: Option<u64>,
}

impl FramePublisher {
    /// Declares camera `id`'s publisher on site `site_id`, keeping `replay.replay_frames`
    /// frames for recovery and publishing at most `replay.max_frames`.
    pub async fn declare(
        session: &zenoh::Session,
        site_id: &str,
        id: &str,
        health: Arc<Health>,
        replay: &ReplayArgs,
    ) -> anyhow::Result<FramePublisher> {
        let key = keys::detections(site_id, SourceKind::Camera, id);
        // Block: a detection is never dropped on the sending side; the replay buffer covers
        // what a dead link or router loses after it left.
        let publisher = node::replay_publisher(session, &key, CongestionControl::Block, replay.replay_frames).await?;
        Ok(FramePublisher {
            publisher,
            key,
            health,
            source: Source { kind: SourceKind::Camera, id: id.to_string() },
            base: node::seq_base(),
            sent: 0,
            budget: replay.max_frames,
        })
    }

    /// The key frames go out on.
    pub fn key(&self) -> &str {
        &self.key
    }

    /// Whether the frame budget is spent: nothing more is published.
    pub fn spent(&self) -> bool {
        self.budget.is_some_and(|m| self.sent >= m)
    }

    /// Publishes `people` as the next frame, stamped `stamp_ns`, whose work began at
    /// `started` (the latency in health). Returns false, publishing nothing, once the
    /// budget is spent. A frame the session refuses is counted as dropped.
    pub async fn publish(&mut self, stamp_ns: u64, people: Vec<Person>, started: Instant) -> bool {
        if self.spent() {
            return false;
        }
        self.sent += 1;
        let frame = DetectionFrame {
            version: proto::VERSION,
            source: self.source.clone(),
            seq: self.base + self.sent,
            stamp_ns,
            robot_pose: None,
            people,
        };
        match self.publisher.put(proto::encode(&frame, Format::Postcard)).await {
            Ok(()) => {
                self.health.frame_out();
                self.health.latency(started.elapsed());
            }
            Err(error) => {
                self.health.dropped(1);
                tracing::warn!(key = %self.key, seq = frame.seq, %error, "Frame not published");
            }
        }
        true
    }

    /// Keeps the publisher (and so its replay buffer) up for subscribers that still miss
    /// frames; never returns, so it is raced against the shutdown.
    pub async fn serve_replay(&self) {
        tracing::info!(frames = self.sent, "Frame budget spent; serving the replay buffer until stopped");
        std::future::pending::<()>().await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;
    use zenoh_ext::{AdvancedSubscriberBuilderExt, HistoryConfig};

    async fn session() -> zenoh::Session {
        let mut c = zenoh::Config::default();
        for (k, v) in [
            ("mode", "\"peer\""),
            ("scouting/multicast/enabled", "false"),
            ("listen/endpoints", "[\"tcp/127.0.0.1:0\"]"),
        ] {
            c.insert_json5(k, v).expect("config");
        }
        zenoh::open(c).await.expect("session")
    }

    /// Frames are numbered one after another, counted with their latency, and stop at the
    /// budget; the replay buffer answers a late subscriber with all of them.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn frames_are_numbered_counted_and_kept_up_to_the_budget() {
        let s = session().await;
        let health = Health::new("camera/cam-t");
        let replay = ReplayArgs { replay_frames: 10, max_frames: Some(3) };
        let mut out = FramePublisher::declare(&s, "t", "cam-t", health.clone(), &replay).await.expect("declare");
        let published: Vec<bool> = {
            let mut v = Vec::new();
            for n in 0..5u64 {
                v.push(out.publish(1_000 + n, Vec::new(), Instant::now()).await);
            }
            v
        };
        assert_eq!(published, [true, true, true, false, false]);
        assert!(out.spent());
        let h = health.snapshot();
        assert_eq!((h.frames_out, h.drops, h.counters.get("latency_ms_count").copied()), (3, 0, Some(3)));

        // A subscriber that came after every frame gets them from the replay buffer.
        let late = s
            .declare_subscriber(out.key().to_string())
            .advanced()
            .history(HistoryConfig::default().detect_late_publishers())
            .await
            .expect("subscriber");
        let mut seqs = Vec::new();
        while seqs.len() < 3 {
            let sample = tokio::time::timeout(Duration::from_secs(10), late.recv_async())
                .await
                .expect("replayed in time")
                .expect("sample");
            let f: DetectionFrame = proto::decode(&sample.payload().to_bytes(), Format::Postcard).expect("frame");
            assert_eq!((f.source.id.as_str(), f.stamp_ns), ("cam-t", 1_000 + seqs.len() as u64));
            seqs.push(f.seq);
        }
        assert_eq!(seqs, [out.base + 1, out.base + 2, out.base + 3]);
    }
}
