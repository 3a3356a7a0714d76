//! The ROS 2 graph on Zenoh: rmw_zenoh's liveliness tokens, so `ros2 node list` and
//! `ros2 topic list` on the robot's network see Proxemap's nodes and publishers.
//!
//! `@ros2_lv/<domain>/<session id>/<node id>/<entity id>/<kind>/<enclave>/<namespace>/<node name>[/<topic>/<DDS type>/<hash>/<qos>]`:
//! kind `NN` for a node, `MP` a publisher, `MS` a subscription; an empty name is `%`
//! and the slashes inside a name become `%` (rmw_zenoh's `docs/design.md`, "Graph cache").

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use zenoh::liveliness::LivelinessToken;

use crate::RosType;

/// The liveliness space rmw_zenoh's graph lives in.
pub const ADMIN_SPACE: &str = "@ros2_lv";

/// A name in a token: `%` for empty, `/` as `%`.
pub fn mangle(name: &str) -> String {
    if name.is_empty() {
        "%".to_string()
    } else {
        name.replace('/', "%")
    }
}

/// A ROS 2 node of ours: its token, and the entity ids of its publishers and
/// subscriptions.
pub struct Node {
    pub domain_id: u32,
    pub namespace: String,
    pub name: String,
    zid: String,
    id: u64,
    entities: Arc<AtomicU64>,
    _token: LivelinessToken,
}

impl Node {
    /// Declares node `name` (namespace `namespace`, empty for none) on `domain_id`.
    pub async fn declare(
        session: &zenoh::Session,
        domain_id: u32,
        namespace: &str,
        name: &str,
    ) -> anyhow::Result<Node> {
        let zid = session.zid().to_string();
        let id = 0;
        let key = format!(
            "{ADMIN_SPACE}/{domain_id}/{zid}/{id}/{id}/NN/%/{}/{}",
            mangle(namespace.trim_end_matches('/')),
            mangle(name)
        );
        let token = session
            .liveliness()
            .declare_token(key.clone())
            .await
            .map_err(|e| anyhow::anyhow!("declaring ROS 2 node token {key}: {e}"))?;
        Ok(Node {
            domain_id,
            namespace: namespace.to_string(),
            name: name.to_string(),
            zid,
            id,
            entities: Arc::new(AtomicU64::new(id + 1)),
            _token: token,
        })
    }

    /// A new entity id in this node's session.
    pub fn next_entity(&self) -> u64 {
        self.entities.fetch_add(1, Ordering::Relaxed)
    }

    /// The token key of an endpoint (`MP` publisher, `MS` subscription) of this node.
    pub fn endpoint_key(&self, entity: u64, kind: &str, topic: &str, ty: &RosType, qos: &str) -> String {
        format!(
            "{ADMIN_SPACE}/{}/{}/{}/{entity}/{kind}/%/{}/{}/{}/{}/{}/{qos}",
            self.domain_id,
            self.zid,
            self.id,
            mangle(self.namespace.trim_end_matches('/')),
            mangle(&self.name),
            mangle(topic.trim_end_matches('/')),
            ty.dds_name(),
            ty.hash,
        )
    }

    /// Declares the graph token of a new endpoint (`MP`, `MS`, `SC`, ...) of this node on
    /// `topic`: its entity id and the token, held as long as the endpoint lives.
    pub async fn declare_endpoint(
        &self,
        session: &zenoh::Session,
        kind: &str,
        topic: &str,
        ty: &RosType,
        qos: &str,
    ) -> anyhow::Result<(u64, LivelinessToken)> {
        let entity = self.next_entity();
        let tk = self.endpoint_key(entity, kind, topic, ty, qos);
        let token = session
            .liveliness()
            .declare_token(tk.clone())
            .await
            .map_err(|e| anyhow::anyhow!("declaring ROS 2 {kind} token {tk}: {e}"))?;
        Ok((entity, token))
    }

    pub fn zid(&self) -> &str {
        &self.zid
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_mangled() {
        assert_eq!(mangle(""), "%");
        assert_eq!(mangle("/proxemap/risk"), "%proxemap%risk");
        assert_eq!(mangle("proxemap_hub"), "proxemap_hub");
    }
}
