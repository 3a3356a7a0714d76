//! The ROS 2 message types Proxemap reads or writes, with their type hashes.
//!
//! Hashes are REP-2016's RIHS01 for ROS 2 Jazzy, as the interface definitions give them
//! (checked against PyPI `rosbags`' `hash_rihs01` by `tests/tests/ros2_wire.rs`).

/// A ROS 2 message type: its name (`pkg/msg/Name`) and RIHS01 hash.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RosType {
    pub name: &'static str,
    pub hash: &'static str,
}

impl RosType {
    /// The DDS type name rmw_zenoh puts in keys: `pkg/msg/Name` is `pkg::msg::dds_::Name_`.
    pub fn dds_name(&self) -> String {
        dds_name(self.name)
    }
}

/// `pkg/msg/Name` as a DDS type name, `pkg::msg::dds_::Name_`.
pub fn dds_name(name: &str) -> String {
    match name.rsplit_once('/') {
        Some((pkg_msg, last)) => format!("{}::dds_::{last}_", pkg_msg.replace('/', "::")),
        None => format!("{name}_"),
    }
}

macro_rules! ros_types {
    ($($id:ident = $name:literal, $hash:literal;)*) => {
        $(pub const $id: RosType = RosType { name: $name, hash: $hash };)*
        /// Every type above.
        pub const ALL: &[RosType] = &[$($id),*];
    };
}

ros_types! {
    TIME = "builtin_interfaces/msg/Time", "RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197";
    HEADER = "std_msgs/msg/Header", "RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01";
    IMAGE = "sensor_msgs/msg/Image", "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47";
    COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage", "RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a";
    CAMERA_INFO = "sensor_msgs/msg/CameraInfo", "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275";
    TF_MESSAGE = "tf2_msgs/msg/TFMessage", "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087";
    TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped", "RIHS01_0a241f87d04668d94099cbb5ba11691d5ad32c2f29682e4eb5653424bd275206";
    POSE_STAMPED = "geometry_msgs/msg/PoseStamped", "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8";
    POSE_WITH_COVARIANCE_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped", "RIHS01_26432f9803e43727d3c8f668d1fdb3c630f548af631e2f4e31382371bfea3b6e";
    OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid", "RIHS01_8d348150c12913a31ee0ec170fbf25089e4745d17035792a1ba94d6f0bc0cfc7";
    ODOMETRY = "nav_msgs/msg/Odometry", "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0";
    PATH = "nav_msgs/msg/Path", "RIHS01_1957a5bb3cee5da65c4e52e52b65a93df227efce4c20f8458b36e73066ca334b";
    MARKER_ARRAY = "visualization_msgs/msg/MarkerArray", "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf";
    FLOAT32_MULTI_ARRAY = "std_msgs/msg/Float32MultiArray", "RIHS01_0599f6f85b4bfca379873a0b4375a0aca022156bd2d7021275d116ed1fa8bfe0";
    SPEED_LIMIT = "nav2_msgs/msg/SpeedLimit", "RIHS01_83d8e4e842559f4d9a988b19d31b162216ec738536389f98438d1a166f91845a";
    GOAL_STATUS_ARRAY = "action_msgs/msg/GoalStatusArray", "RIHS01_6c1684b00f177d37438febe6e709fc4e2b0d4248dca4854946f9ed8b30cda83e";
    FOLLOW_PATH_FEEDBACK_MESSAGE = "nav2_msgs/action/FollowPath_FeedbackMessage", "RIHS01_3f4008700ba56ac4c82b01ef2b7fdd3fc18dc194399c48e5c43ebf8008b891d5";
}

/// Service types: the hash is of the service ({request, response, event} as REP-2016
/// describes a service), and rmw_zenoh keys a service by it, not by its request's.
/// An action is three services and two topics under `<action>/_action/`.
pub mod srv {
    use super::RosType;

    ros_types! {
        FOLLOW_PATH_SEND_GOAL = "nav2_msgs/action/FollowPath_SendGoal", "RIHS01_5b662aee1159e1d7e7b5f8fef21f556b8bc67c818c730a68e18bb29b85f66946";
        FOLLOW_PATH_GET_RESULT = "nav2_msgs/action/FollowPath_GetResult", "RIHS01_8ab4c588c878f0e997316ec559f172bb56fc210b484c2f6b280d391d3bd6890f";
        CANCEL_GOAL = "action_msgs/srv/CancelGoal", "RIHS01_573d8b0a534451d7bc2ac8c5ffde8ac14b8593b7001175d0cd6516dcbeb8689a";
    }
}

/// `sensor_msgs/msg/Image`'s definition as an MCAP `ros2msg` schema holds it (rosbag2's
/// layout: the message, then each type it uses after a separator line), so Foxglove and
/// `ros2 bag` decode the CDR images of robot-agent's recordings. Checked against PyPI
/// `rosbags`' `generate_msgdef` by `tests/tests/ros2_wire.rs`.
pub const IMAGE_DEFINITION: &str = "std_msgs/Header header
uint32 height
uint32 width
string encoding
uint8 is_bigendian
uint32 step
uint8[] data
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dds_names_are_rmw_zenohs() {
        assert_eq!(IMAGE.dds_name(), "sensor_msgs::msg::dds_::Image_");
        assert_eq!(OCCUPANCY_GRID.dds_name(), "nav_msgs::msg::dds_::OccupancyGrid_");
    }

    #[test]
    fn every_hash_is_rihs01_with_64_hex_digits() {
        for t in ALL {
            let hex = t.hash.strip_prefix("RIHS01_").expect(t.name);
            assert!(hex.len() == 64 && hex.bytes().all(|b| b.is_ascii_hexdigit()), "{}", t.name);
        }
    }
}
