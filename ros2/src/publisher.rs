//! A ROS 2 publisher on Zenoh.
//!
//! Samples are CDR with rmw_zenoh's attachment. Transient-local durability is done the way
//! rmw_zenoh does it (Zenoh's `AdvancedPublisher` with a cache of `depth` samples and
//! publisher detection): a subscriber that joins late, rmw_zenoh's transient-local
//! subscription (an `AdvancedSubscriber` with history), gets the last ones.

use std::sync::atomic::{AtomicI64, Ordering};

use zenoh::bytes::Encoding;
use zenoh::liveliness::LivelinessToken;
use zenoh::qos::CongestionControl;
use zenoh_ext::{AdvancedPublisher, AdvancedPublisherBuilderExt, CacheConfig};

use crate::attachment::{Attachment, GID_LEN};
use crate::msg::Message;
use crate::{Mapping, Node, RosType};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Durability {
    Volatile,
    TransientLocal,
}

/// The QoS a publisher offers (history keep-last `depth`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    pub reliable: bool,
    pub durability: Durability,
    pub depth: usize,
}

impl Qos {
    /// Maps, `/tf_static`: reliable, transient-local, the last one kept.
    pub const LATCHED: Qos = Qos { reliable: true, durability: Durability::TransientLocal, depth: 1 };
    /// Streams only the newest of which matters (markers, poses).
    pub const STREAM: Qos = Qos { reliable: true, durability: Durability::Volatile, depth: 10 };

    /// rmw_zenoh's QoS field of a graph token:
    /// `<reliability>:<durability>:<history>,<depth>:<deadline>:<lifespan>:<liveliness>`,
    /// a field left empty where it is the default (reliable, volatile, keep-last 10,
    /// infinite deadline and lifespan, automatic liveliness).
    pub fn token(&self) -> String {
        let reliability = if self.reliable { "" } else { "2" };
        let durability = match self.durability {
            Durability::Volatile => "",
            Durability::TransientLocal => "1",
        };
        let history = if self.depth == 10 { ",10".to_string() } else { format!("1,{}", self.depth) };
        format!("{reliability}:{durability}:{history}:,:,:,,")
    }
}

pub struct Publisher {
    inner: AdvancedPublisher<'static>,
    ty: RosType,
    key: String,
    gid: [u8; GID_LEN],
    seq: AtomicI64,
    _token: Option<LivelinessToken>,
}

impl Publisher {
    /// Declares a publisher of `ty` on `topic` under `mapping`; with a `node` (rmw_zenoh),
    /// its graph token too.
    pub async fn declare(
        session: &zenoh::Session,
        mapping: &Mapping,
        node: Option<&Node>,
        topic: &str,
        ty: RosType,
        qos: Qos,
    ) -> anyhow::Result<Publisher> {
        let key = mapping.publish_key(topic, &ty)?;
        let builder = session
            .declare_publisher(key.clone())
            .encoding(Encoding::APPLICATION_CDR)
            .congestion_control(CongestionControl::Drop)
            .advanced();
        let builder = match qos.durability {
            Durability::TransientLocal => {
                builder.cache(CacheConfig::default().max_samples(qos.depth.max(1))).publisher_detection()
            }
            Durability::Volatile => builder,
        };
        let inner = builder.await.map_err(|e| anyhow::anyhow!("declaring ROS 2 publisher {key}: {e}"))?;
        let (entity, token) = match node {
            Some(n) => {
                let (entity, token) = n.declare_endpoint(session, "MP", topic, &ty, &qos.token()).await?;
                (entity, Some(token))
            }
            None => (0, None),
        };
        let gid = crate::attachment::gid(session, entity);
        Ok(Publisher { inner, ty, key, gid, seq: AtomicI64::new(0), _token: token })
    }

    /// Publishes `msg`, stamped `source_ns` in its attachment.
    pub async fn put<M: Message>(&self, msg: &M, source_ns: u64) -> anyhow::Result<()> {
        anyhow::ensure!(M::TYPE == self.ty, "a {} on a {} publisher", M::TYPE.name, self.ty.name);
        let a = Attachment {
            sequence_number: self.seq.fetch_add(1, Ordering::Relaxed) + 1,
            source_timestamp_ns: source_ns.min(i64::MAX as u64) as i64,
            gid: self.gid,
        };
        self.inner
            .put(crate::encode(msg))
            .attachment(a.to_bytes())
            .await
            .map_err(|e| anyhow::anyhow!("publishing on {}: {e}", self.key))
    }

    pub fn key(&self) -> &str {
        &self.key
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn qos_tokens_leave_defaults_empty() {
        assert_eq!(Qos::STREAM.token(), "::,10:,:,:,,");
        assert_eq!(Qos::LATCHED.token(), ":1:1,1:,:,:,,");
    }
}
