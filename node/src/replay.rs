//! Replay buffers: every detection source publishes through a Zenoh `AdvancedPublisher`
//! that keeps its most recent frames in a bounded cache, sends a heartbeat with its last
//! sequence number, and announces itself with a liveliness token. The hub's
//! `AdvancedSubscriber` (see `fusion-hub/src/intake.rs`) uses these to fetch every frame
//! it missed while a router, a link or the hub itself was down.

use std::time::Duration;

use proto::Format;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh_ext::{AdvancedPublisher, AdvancedPublisherBuilderExt, CacheConfig, MissDetectionConfig};

/// How often a source tells subscribers its last sequence number, so a gap at the end
/// of a stream (the last frames before a cut) is noticed too.
pub const HEARTBEAT: Duration = Duration::from_millis(500);

/// Flags of a process that publishes detections.
#[derive(Debug, Clone, clap::Args)]
pub struct ReplayArgs {
    /// Frames kept for subscribers that missed them (120 s at 10 fps): a router restart,
    /// a cut link or a hub restart shorter than this loses nothing.
    #[arg(long, default_value_t = 1200)]
    pub replay_frames: usize,
    /// Publish this many frames, then stay up (serving the replay buffer) until stopped.
    /// For tests and replays that need a known, finite input.
    #[arg(long)]
    pub max_frames: Option<u64>,
}

impl Default for ReplayArgs {
    fn default() -> Self {
        ReplayArgs { replay_frames: 1200, max_frames: None }
    }
}

/// Declares a postcard publisher on `key` that keeps the last `depth` samples for
/// recovery. `congestion` as for [`crate::publisher`]: `Block` for detections (never
/// dropped on the sending side), `Drop` for poses; the cache holds both either way.
pub async fn replay_publisher(
    session: &zenoh::Session,
    key: &str,
    congestion: CongestionControl,
    depth: usize,
) -> anyhow::Result<AdvancedPublisher<'static>> {
    session
        .declare_publisher(key.to_string())
        .encoding(Encoding::from(Format::POSTCARD_MIME))
        .congestion_control(congestion)
        .advanced()
        .cache(CacheConfig::default().max_samples(depth.max(1)))
        .sample_miss_detection(MissDetectionConfig::default().heartbeat(HEARTBEAT))
        .publisher_detection()
        .await
        .map_err(|e| anyhow::anyhow!("declaring replay publisher {key}: {e}"))
}
