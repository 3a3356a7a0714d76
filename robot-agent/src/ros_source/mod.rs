//! A real robot's ROS 2 sensors in: `--source ros2` live on Zenoh (rmw_zenoh or
//! zenoh-bridge-ros2dds keys), and `--source mcap` on what `ros2 bag record -s mcap`
//! writes. Both go through the same three steps, so they give the same people:
//!
//! 1. [`decode`]: one message of a topic's [`Role`] (CDR) to an [`Input`], or a reason it
//!    was refused (bad CDR, an unknown encoding, sizes that do not add up).
//! 2. [`Pairer`]: colour and depth paired by header stamp within a tolerance; the camera
//!    info's intrinsics kept. Images left unpaired are bounded and counted.
//! 3. [`Pair::frame`]: the pose model on the pair's colour, then the usual RGB-D frame for
//!    [`crate::rgbd::Perceiver`], placed through whatever tf chain the robot publishes from
//!    the image's `frame_id` to the map.
//!
//! Live ([`run`]), the pose model runs on the newest pair only: a pair that a newer one
//! replaces before the model got to it is dropped and counted (`stale_pairs`), so nothing
//! queues while the model is busy.

mod decode;
mod live;
mod pair;

use std::time::Duration;

use ros2::msg::{CameraInfo, CompressedImage, Image, Message, TfMessage};
use ros2::{types, Mapping};

pub use decode::{decode, ColourData, Input, Stamped, Transform};
pub use live::run;
pub use pair::{Pair, Pairer, Pose, KEEP};

/// An HSR's head RGB-D camera, as its ROS 2 driver names the topics.
pub use ros2::hsr::{CAMERA_INFO as HSR_CAMERA_INFO, COLOR as HSR_COLOR, DEPTH as HSR_DEPTH};

/// The topics a robot's RGB-D camera and transforms come on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topics {
    pub color: String,
    pub depth: String,
    pub camera_info: String,
    pub tf: String,
    pub tf_static: String,
}

impl Default for Topics {
    fn default() -> Topics {
        Topics {
            color: HSR_COLOR.into(),
            depth: HSR_DEPTH.into(),
            camera_info: HSR_CAMERA_INFO.into(),
            tf: "/tf".into(),
            tf_static: "/tf_static".into(),
        }
    }
}

/// What a topic carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// `sensor_msgs/Image`, colour.
    Color,
    /// `sensor_msgs/CompressedImage` (JPEG or PNG), colour.
    CompressedColor,
    /// `sensor_msgs/Image`, depth registered to the colour camera.
    Depth,
    CameraInfo,
    Tf,
    TfStatic,
}

impl Role {
    pub fn ros_type(self) -> ros2::RosType {
        match self {
            Role::Color | Role::Depth => Image::TYPE,
            Role::CompressedColor => CompressedImage::TYPE,
            Role::CameraInfo => CameraInfo::TYPE,
            Role::Tf | Role::TfStatic => TfMessage::TYPE,
        }
    }
}

impl Topics {
    /// The role of a message on `topic` whose type is `type_name` (`pkg/msg/Name`, from a
    /// recording's schema or an rmw_zenoh key; None when the key does not say, as the
    /// bridge's do: then a colour topic ending `/compressed` is compressed, as
    /// image_transport names them).
    pub fn role(&self, topic: &str, type_name: Option<&str>) -> Option<Role> {
        let t = topic.trim_end_matches('/');
        let same = |want: &str| want.trim_end_matches('/') == t;
        if same(&self.color) {
            let compressed = match type_name {
                Some(n) => n == types::COMPRESSED_IMAGE.name,
                None => t.ends_with("/compressed"),
            };
            Some(if compressed { Role::CompressedColor } else { Role::Color })
        } else if same(&self.depth) {
            Some(Role::Depth)
        } else if same(&self.camera_info) {
            Some(Role::CameraInfo)
        } else if same(&self.tf) {
            Some(Role::Tf)
        } else if same(&self.tf_static) {
            Some(Role::TfStatic)
        } else {
            None
        }
    }

    /// Every (topic, role) to subscribe to: the colour topic as both raw and compressed
    /// when the keys carry the type, as the one its name says when not.
    pub fn subscriptions(&self, keys_carry_type: bool) -> Vec<(String, Role)> {
        let colour = if keys_carry_type {
            vec![(self.color.clone(), Role::Color), (self.color.clone(), Role::CompressedColor)]
        } else {
            vec![(self.color.clone(), self.role(&self.color, None).unwrap_or(Role::Color))]
        };
        colour
            .into_iter()
            .chain([
                (self.depth.clone(), Role::Depth),
                (self.camera_info.clone(), Role::CameraInfo),
                (self.tf.clone(), Role::Tf),
                (self.tf_static.clone(), Role::TfStatic),
            ])
            .collect()
    }
}

/// The flags of `--source ros2` (and of a ROS 2 recording's topics and frames).
#[derive(Debug, Clone)]
pub struct Ros2Args {
    pub mapping: Mapping,
    pub topics: Topics,
    pub map_frame: String,
    pub base_frame: String,
    pub pair_tolerance: Duration,
}

impl Default for Ros2Args {
    /// An HSR on rmw_zenoh, domain 0.
    fn default() -> Ros2Args {
        Ros2Args {
            mapping: Mapping::RmwZenoh { domain_id: 0 },
            topics: Topics::default(),
            map_frame: "map".into(),
            base_frame: "base_footprint".into(),
            pair_tolerance: Duration::from_millis(PAIR_TOLERANCE_MS),
        }
    }
}

/// Colour and depth this close in stamp are one instant: under half a frame at 15 Hz.
pub const PAIR_TOLERANCE_MS: u64 = 30;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roles_follow_topics_and_types() {
        let t = Topics::default();
        assert_eq!(t.role(HSR_COLOR, Some("sensor_msgs/msg/Image")), Some(Role::Color));
        assert_eq!(t.role(HSR_COLOR, Some("sensor_msgs/msg/CompressedImage")), Some(Role::CompressedColor));
        let c = Topics { color: "/cam/image/compressed".into(), ..Topics::default() };
        assert_eq!(c.role("/cam/image/compressed", None), Some(Role::CompressedColor));
        assert_eq!(c.subscriptions(false)[0].1, Role::CompressedColor);
        assert_eq!(t.subscriptions(true).len(), 6);
        assert_eq!(t.role("/other", None), None);
    }
}
