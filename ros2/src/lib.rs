//! The ROS 2 wire on Zenoh, written once for every Proxemap process that talks to ROS 2.
//!
//! - `keys`: a ROS 2 topic as a Zenoh key, both ways robots put topics on Zenoh: ROS 2's
//!   own Zenoh middleware `rmw_zenoh` (`<domain>/<topic>/<DDS type>/<RIHS01 hash>`) and
//!   `zenoh-bridge-ros2dds` for robots still on DDS (`[<namespace>/]<topic>`).
//! - `types`: the message types used here, each with its REP-2016 (RIHS01) hash for ROS 2
//!   Jazzy; a publisher's key must carry the exact hash or ROS 2 subscribers will not match.
//! - `msg` and `cdr`: the messages as serde types, in CDR with its encapsulation header,
//!   little or big endian (`cdr-encoding`, the CDR of the RustDDS project).
//! - `attachment`: what rmw_zenoh attaches to every sample (sequence number, source time,
//!   publisher GID), read where present and written on what we publish.
//! - `graph`: the liveliness tokens that make our nodes and publishers visible to
//!   `ros2 node list` and `ros2 topic list`.
//! - `service` and `action`: a service client (a get with rmw_zenoh's attachment) and an
//!   action client (Nav2's `FollowPath`: send goal, result, cancel, feedback, status).
//! - `tf`: a transform buffer, looked up at a stamp or at the newest.
//! - `publisher`: a ROS 2 publisher on Zenoh, transient-local the way rmw_zenoh does it (a
//!   publication cache that late subscribers query).
//!
//! Formats as read in the sources: see ARCHITECTURE.md, "ROS 2".

pub mod action;
pub mod attachment;
pub mod cdr;
pub mod graph;

/// A Toyota HSR's head RGB-D camera, as its ROS 2 driver names the topics (defaults of
/// `robot-agent --source ros2`).
pub mod hsr {
    pub const COLOR: &str = "/hsrb/head_rgbd_sensor/rgb/image_rect_color";
    pub const DEPTH: &str = "/hsrb/head_rgbd_sensor/depth_registered/image_rect_raw";
    pub const CAMERA_INFO: &str = "/hsrb/head_rgbd_sensor/rgb/camera_info";
}
pub mod keys;
pub mod msg;
pub mod publisher;
pub mod service;
pub mod tf;
pub mod types;

pub use attachment::Attachment;
pub use cdr::{decode, encode, CdrError};
pub use graph::Node;
pub use keys::{KeyError, Mapping, MappingArgs};
pub use publisher::{Durability, Publisher, Qos};
pub use types::RosType;
