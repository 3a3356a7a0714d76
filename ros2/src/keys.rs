//! A ROS 2 topic as a Zenoh key.
//!
//! - `rmw_zenoh` (ROS 2 Jazzy's Zenoh middleware): `<domain id>/<topic>/<DDS type>/<hash>`,
//!   the topic's leading and trailing slashes stripped, inner ones kept
//!   (`rmw_zenoh_cpp/src/detail/liveliness_utils.cpp`, `topic_keyexpr_`); a subscriber may
//!   put `*` for the hash, a publisher must give the exact one.
//! - `zenoh-bridge-ros2dds` (robots on DDS): `[<namespace>/]<topic>`, no domain, type or
//!   hash (the plugin's README).

use crate::RosType;

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    #[error("ROS 2 topic `{0}` is not a fully qualified name (a `/` and then segments of letters, digits and `_`)")]
    Topic(String),
    #[error("bridge namespace `{0}` is not segments of letters, digits and `_`")]
    Namespace(String),
    #[error("`{0}` is not a key mapping: rmw_zenoh or bridge")]
    Mapping(String),
}

/// How a robot's ROS 2 topics are put on Zenoh.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Mapping {
    /// ROS 2's own `rmw_zenoh`, on this domain.
    RmwZenoh { domain_id: u32 },
    /// `zenoh-bridge-ros2dds`, its keys under this namespace (none by default).
    Bridge { namespace: Option<String> },
}

/// A topic's segments, checked: `/a/b_c` is `["a", "b_c"]`. ROS 2 names are letters,
/// digits, `_` and `/` (no `~` or `{}` substitutions: those are resolved before the wire).
fn segments(topic: &str) -> Result<Vec<&str>, KeyError> {
    let bad = || KeyError::Topic(topic.to_string());
    let inner = topic.strip_prefix('/').ok_or_else(bad)?;
    let inner = inner.strip_suffix('/').unwrap_or(inner);
    let segs: Vec<&str> = inner.split('/').collect();
    let ok = |s: &&str| {
        !s.is_empty() && s.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_') && !s.as_bytes()[0].is_ascii_digit()
    };
    if segs.iter().all(ok) {
        Ok(segs)
    } else {
        Err(bad())
    }
}

/// How a process's ROS 2 topics are put on Zenoh, as command-line flags (every process
/// that speaks ROS 2 takes these three).
#[derive(Debug, Clone, clap::Args)]
pub struct MappingArgs {
    /// The ROS 2 domain (rmw_zenoh keys start with it).
    #[arg(long, env = "ROS_DOMAIN_ID", default_value_t = 0)]
    pub ros_domain_id: u32,
    /// How the topics are put on Zenoh: `rmw_zenoh` (ROS 2 Jazzy's Zenoh middleware) or
    /// `bridge` (zenoh-bridge-ros2dds, for robots on DDS).
    #[arg(long, default_value = "rmw_zenoh")]
    pub ros_keys: String,
    /// `--ros-keys bridge`: the bridge's namespace (its `namespace` option), if any.
    #[arg(long)]
    pub ros_namespace: Option<String>,
}

impl MappingArgs {
    pub fn mapping(&self) -> Result<Mapping, KeyError> {
        Mapping::parse(&self.ros_keys, self.ros_domain_id, self.ros_namespace.as_deref())
    }
}

impl Mapping {
    /// `rmw_zenoh` on `domain_id`, or `bridge` under `namespace`.
    pub fn parse(keys: &str, domain_id: u32, namespace: Option<&str>) -> Result<Mapping, KeyError> {
        match keys {
            "rmw_zenoh" => Ok(Mapping::RmwZenoh { domain_id }),
            "bridge" => {
                let namespace = namespace.map(|n| n.trim_matches('/')).filter(|n| !n.is_empty());
                if let Some(n) = namespace {
                    if segments(&format!("/{n}")).is_err() {
                        return Err(KeyError::Namespace(n.to_string()));
                    }
                }
                Ok(Mapping::Bridge { namespace: namespace.map(str::to_string) })
            }
            other => Err(KeyError::Mapping(other.to_string())),
        }
    }

    /// The key a publisher of `ty` on `topic` puts on.
    pub fn publish_key(&self, topic: &str, ty: &RosType) -> Result<String, KeyError> {
        self.key(topic, ty, ty.hash)
    }

    /// The key a subscriber to `ty` on `topic` listens on: any hash of the type (a robot on
    /// another distribution hashes the same message differently but sends the same CDR).
    pub fn subscribe_key(&self, topic: &str, ty: &RosType) -> Result<String, KeyError> {
        self.key(topic, ty, "*")
    }

    fn key(&self, topic: &str, ty: &RosType, hash: &str) -> Result<String, KeyError> {
        let path = segments(topic)?.join("/");
        Ok(match self {
            Mapping::RmwZenoh { domain_id } => format!("{domain_id}/{path}/{}/{hash}", ty.dds_name()),
            Mapping::Bridge { namespace: Some(n) } => format!("{n}/{path}"),
            Mapping::Bridge { namespace: None } => path,
        })
    }

    /// The domain, for rmw_zenoh (graph tokens carry it).
    pub fn domain_id(&self) -> Option<u32> {
        match self {
            Mapping::RmwZenoh { domain_id } => Some(*domain_id),
            Mapping::Bridge { .. } => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types;

    #[test]
    fn rmw_zenoh_keys_are_domain_topic_type_hash() {
        let m = Mapping::RmwZenoh { domain_id: 0 };
        let k = m.publish_key("/hsrb/head_rgbd_sensor/rgb/image_rect_color", &types::IMAGE).expect("key");
        assert_eq!(
            k,
            "0/hsrb/head_rgbd_sensor/rgb/image_rect_color/sensor_msgs::msg::dds_::Image_/\
             RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"
        );
        let m = Mapping::RmwZenoh { domain_id: 42 };
        assert_eq!(
            m.subscribe_key("/tf/", &types::TF_MESSAGE).expect("key"),
            "42/tf/tf2_msgs::msg::dds_::TFMessage_/*"
        );
    }

    #[test]
    fn bridge_keys_are_the_topic_under_its_namespace() {
        let plain = Mapping::parse("bridge", 0, None).expect("mapping");
        assert_eq!(plain.publish_key("/proxemap/risk", &types::OCCUPANCY_GRID).expect("key"), "proxemap/risk");
        let ns = Mapping::parse("bridge", 0, Some("/hsr1/")).expect("mapping");
        assert_eq!(ns.subscribe_key("/tf_static", &types::TF_MESSAGE).expect("key"), "hsr1/tf_static");
    }

    #[test]
    fn names_that_are_not_ros_names_are_refused() {
        let m = Mapping::RmwZenoh { domain_id: 0 };
        for bad in ["tf", "/", "//tf", "/a//b", "/a b", "/a/*", "/a/**", "/1a", "/a$b"] {
            assert_eq!(m.publish_key(bad, &types::TF_MESSAGE), Err(KeyError::Topic(bad.into())), "{bad}");
        }
        assert!(matches!(Mapping::parse("dds", 0, None), Err(KeyError::Mapping(_))));
        assert!(matches!(Mapping::parse("bridge", 0, Some("a/*")), Err(KeyError::Namespace(_))));
    }
}
