//! The ROS 2 wire against an independent implementation (issue 15, item 1): PyPI `rosbags`
//! serialises one message of every type the `ros2` crate knows, little and big endian;
//! each decodes to the same message here, re-encodes to rosbags' bytes exactly, and its
//! type hash is rosbags' RIHS01 (and the Image definition an MCAP schema holds, rosbags').
//! The same for the action and its services a `--base ros2` cleaner speaks (Nav2's
//! FollowPath, CancelGoal, SpeedLimit, the spray command), their hashes derived from the
//! definitions as rosidl derives a service's, the derivation checked on the one service
//! hash rmw_zenoh's design document gives.

use std::collections::BTreeMap;
use std::process::Command;

use ros2::msg::{
    CameraInfo, CancelGoalRequest, CancelGoalResponse, CompressedImage, FeedbackMessage, Float32MultiArray,
    FollowPathFeedback, FollowPathGoal, FollowPathResult, GetResultRequest, GetResultResponse, GoalStatusArray, Image,
    Message, OccupancyGrid, Odometry, Path, PoseStamped, PoseWithCovarianceStamped, SendGoalRequest, SendGoalResponse,
    SpeedLimit, TfMessage,
};
use tests::root;

#[derive(serde::Deserialize)]
struct Rosbags {
    samples: BTreeMap<String, Sample>,
    hashes: BTreeMap<String, String>,
    definitions: BTreeMap<String, String>,
    services: BTreeMap<String, String>,
}

#[derive(serde::Deserialize)]
struct Sample {
    hash: String,
    le: String,
    be: String,
}

fn hex(s: &str) -> Vec<u8> {
    (0..s.len()).step_by(2).map(|i| u8::from_str_radix(&s[i..i + 2], 16).expect("hex")).collect()
}

/// Decodes rosbags' bytes of `M` both ways, re-encodes, and returns the message.
fn round_trip<M: Message + PartialEq + std::fmt::Debug>(samples: &BTreeMap<String, Sample>) -> M {
    let s = samples.get(M::TYPE.name).unwrap_or_else(|| panic!("rosbags wrote no {}", M::TYPE.name));
    assert_eq!(M::TYPE.hash, s.hash, "{}: our type hash is not rosbags'", M::TYPE.name);
    let le: M = ros2::decode(&hex(&s.le)).unwrap_or_else(|e| panic!("{}: {e}", M::TYPE.name));
    let be: M = ros2::decode(&hex(&s.be)).unwrap_or_else(|e| panic!("{} (big endian): {e}", M::TYPE.name));
    assert_eq!(le, be, "{}: the two byte orders decode differently", M::TYPE.name);
    assert_eq!(ros2::encode(&le), hex(&s.le), "{}: our CDR is not rosbags'", M::TYPE.name);
    le
}

/// The same for a part of a service or action, which has no topic type of its own.
fn round_trip_as<T>(samples: &BTreeMap<String, Sample>, name: &str) -> T
where
    T: serde::Serialize + serde::de::DeserializeOwned + PartialEq + std::fmt::Debug,
{
    let s = samples.get(name).unwrap_or_else(|| panic!("rosbags wrote no {name}"));
    let le: T = ros2::decode(&hex(&s.le)).unwrap_or_else(|e| panic!("{name}: {e}"));
    let be: T = ros2::decode(&hex(&s.be)).unwrap_or_else(|e| panic!("{name} (big endian): {e}"));
    assert_eq!(le, be, "{name}: the two byte orders decode differently");
    assert_eq!(ros2::encode(&le), hex(&s.le), "{name}: our CDR is not rosbags'");
    le
}

#[test]
fn every_message_type_matches_rosbags_byte_for_byte() {
    let out = Command::new("python3")
        .arg(root().join("tests/py/ros2_samples.py"))
        .args(ros2::types::ALL.iter().chain(ros2::types::srv::ALL).map(|t| t.name))
        .output()
        .expect("python3 runs (deploy/setup-python installs rosbags)");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let Rosbags { samples, hashes, definitions, services } = serde_json::from_slice(&out.stdout).expect("JSON");
    for t in ros2::types::ALL.iter().chain(ros2::types::srv::ALL) {
        assert_eq!(Some(t.hash), hashes.get(t.name).map(String::as_str), "{}: our type hash is not rosbags'", t.name);
    }
    // The service derivation, on the service rmw_zenoh's docs/design.md keys as an example.
    assert_eq!(
        services.get("example_interfaces/srv/AddTwoInts").map(String::as_str),
        Some("RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a")
    );
    // The schema robot-agent's recordings give their images.
    assert_eq!(
        Some(ros2::types::IMAGE_DEFINITION),
        definitions.get(ros2::types::IMAGE.name).map(String::as_str),
        "our sensor_msgs/msg/Image definition is not rosbags'"
    );

    let img: Image = round_trip(&samples);
    assert_eq!((img.width, img.height, img.encoding.as_str(), img.step), (3, 2, "16UC1", 6));
    assert_eq!(img.data, (0..12).collect::<Vec<u8>>());
    assert_eq!(img.header.frame_id, "head_rgbd_sensor_rgb_frame");
    assert_eq!(img.header.stamp.to_ns(), Some(1_700_000_000_123_456_789));
    let jpg: CompressedImage = round_trip(&samples);
    assert_eq!((jpg.format.as_str(), jpg.data.as_slice()), ("jpeg", &[0xff, 0xd8, 0xff, 0xd9][..]));
    let info: CameraInfo = round_trip(&samples);
    assert_eq!((info.k[0], info.k[2], info.k[5], info.d.len()), (525.0, 319.5, 239.5, 5));
    assert!(info.roi.do_rectify && info.roi.width == 4);
    let tf: TfMessage = round_trip(&samples);
    let chain: Vec<(&str, &str)> =
        tf.transforms.iter().map(|t| (t.header.frame_id.as_str(), t.child_frame_id.as_str())).collect();
    assert_eq!(chain, [("map", "odom"), ("odom", "base_footprint")]);
    assert_eq!(tf.transforms[1].transform.translation.x, 2.0);
    let p: PoseStamped = round_trip(&samples);
    assert_eq!((p.pose.position.x, p.pose.position.y), (1.5, -2.25));
    let pc: PoseWithCovarianceStamped = round_trip(&samples);
    assert_eq!(pc.pose.covariance.0[35], 3.5);
    let odom: Odometry = round_trip(&samples);
    assert_eq!((odom.child_frame_id.as_str(), odom.twist.twist.angular.z), ("base_footprint", 0.1));
    let path: Path = round_trip(&samples);
    assert_eq!(path.poses.iter().map(|p| p.pose.position.x).collect::<Vec<_>>(), [0.0, 1.0, 2.0]);
    let grid: OccupancyGrid = round_trip(&samples);
    assert_eq!(grid.data, [0, 25, 50, 75, 100, -1]);
    assert_eq!((grid.info.width, grid.info.height, grid.info.resolution), (3, 2, 0.1));

    // What a `--base ros2` cleaner sends and reads.
    let spray: Float32MultiArray = round_trip(&samples);
    assert_eq!((spray.data.as_slice(), spray.layout.dim[0].label.as_str()), (&[0.25, 0.0, 0.125][..], "section"));
    let limit: SpeedLimit = round_trip(&samples);
    assert_eq!((limit.percentage, limit.speed_limit), (false, 0.35));
    let status: GoalStatusArray = round_trip(&samples);
    assert_eq!((status.status_list[0].status, status.status_list[0].goal_info.goal_id.uuid[15]), (6, 15));
    let fb: FeedbackMessage<FollowPathFeedback> =
        round_trip_as(&samples, "nav2_msgs/action/FollowPath_FeedbackMessage");
    assert_eq!(fb.feedback.distance_to_goal, 2.5);
    let goal: SendGoalRequest<FollowPathGoal> = round_trip_as(&samples, "nav2_msgs/action/FollowPath_SendGoal_Request");
    assert_eq!((goal.goal.path.poses.len(), goal.goal.progress_checker_id.as_str()), (2, "progress"));
    let sent: SendGoalResponse = round_trip_as(&samples, "nav2_msgs/action/FollowPath_SendGoal_Response");
    assert!(sent.accepted);
    let _: GetResultRequest = round_trip_as(&samples, "nav2_msgs/action/FollowPath_GetResult_Request");
    let res: GetResultResponse<FollowPathResult> =
        round_trip_as(&samples, "nav2_msgs/action/FollowPath_GetResult_Response");
    assert_eq!((res.status, res.result.error_code, res.result.error_msg.as_str()), (6, 105, "stuck"));
    let _: CancelGoalRequest = round_trip_as(&samples, "action_msgs/srv/CancelGoal_Request");
    let c: CancelGoalResponse = round_trip_as(&samples, "action_msgs/srv/CancelGoal_Response");
    assert_eq!(c.goals_canceling.len(), 1);
}
