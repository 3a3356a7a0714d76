#!/usr/bin/env python3
"""ROS 2 Jazzy messages serialised by PyPI `rosbags` (an independent CDR implementation),
for the Rust side to decode and re-encode byte for byte (`tests/tests/ros2_wire.rs`).

Prints one JSON object: `samples`, per type name, rosbags' RIHS01 hash and the CDR of one
message with every field set, little endian (what ROS 2 writes) and big endian; `hashes`,
rosbags' RIHS01 of every type named on the command line; `services`, the hash of
example_interfaces/srv/AddTwoInts derived the way `nav2_types.py` derives every service's
(checked against the value rmw_zenoh's design document gives).

The store is `nav2_types`' (Jazzy's, with Nav2's FollowPath and SpeedLimit and the
service types rosidl derives registered).
"""
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import nav2_types  # noqa: E402

TS = nav2_types.typestore()
T = TS.types


def time(s=1_700_000_000, ns=123_456_789):
    return T["builtin_interfaces/msg/Time"](sec=s, nanosec=ns)


def header(frame="head_rgbd_sensor_rgb_frame"):
    return T["std_msgs/msg/Header"](stamp=time(), frame_id=frame)


def vec3(x, y, z):
    return T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def quat(x=0.0, y=0.0, z=0.3826834, w=0.9238795):
    return T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)


def pose(x=1.5, y=-2.25, z=0.5):
    return T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x, y=y, z=z), orientation=quat())


def tfs(parent, child, x):
    return T["geometry_msgs/msg/TransformStamped"](
        header=header(parent), child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](translation=vec3(x, 0.1, 1.2), rotation=quat()))


def main():
    import numpy as np
    cov = np.arange(36, dtype=np.float64) / 10.0
    msgs = {
        "sensor_msgs/msg/Image": T["sensor_msgs/msg/Image"](
            header=header(), height=2, width=3, encoding="16UC1", is_bigendian=0, step=6,
            data=np.arange(12, dtype=np.uint8)),
        "sensor_msgs/msg/CompressedImage": T["sensor_msgs/msg/CompressedImage"](
            header=header(), format="jpeg", data=np.array([0xff, 0xd8, 0xff, 0xd9], dtype=np.uint8)),
        "sensor_msgs/msg/CameraInfo": T["sensor_msgs/msg/CameraInfo"](
            header=header(), height=480, width=640, distortion_model="plumb_bob",
            d=np.array([0.1, -0.2, 0.0, 0.0, 0.05]),
            k=np.array([525.0, 0, 319.5, 0, 525.0, 239.5, 0, 0, 1]),
            r=np.eye(3).flatten(), p=np.array([525.0, 0, 319.5, 0, 0, 525.0, 239.5, 0, 0, 0, 1, 0]),
            binning_x=0, binning_y=0,
            roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=1, y_offset=2, height=3, width=4, do_rectify=True)),
        "tf2_msgs/msg/TFMessage": T["tf2_msgs/msg/TFMessage"](
            transforms=[tfs("map", "odom", 0.5), tfs("odom", "base_footprint", 2.0)]),
        "geometry_msgs/msg/PoseStamped": T["geometry_msgs/msg/PoseStamped"](header=header("map"), pose=pose()),
        "geometry_msgs/msg/PoseWithCovarianceStamped": T["geometry_msgs/msg/PoseWithCovarianceStamped"](
            header=header("map"), pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose(), covariance=cov)),
        "nav_msgs/msg/Odometry": T["nav_msgs/msg/Odometry"](
            header=header("odom"), child_frame_id="base_footprint",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose(), covariance=cov),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=vec3(0.3, 0, 0), angular=vec3(0, 0, 0.1)), covariance=cov)),
        "nav_msgs/msg/Path": T["nav_msgs/msg/Path"](
            header=header("map"),
            poses=[T["geometry_msgs/msg/PoseStamped"](header=header("map"), pose=pose(x=k)) for k in range(3)]),
        "nav_msgs/msg/OccupancyGrid": T["nav_msgs/msg/OccupancyGrid"](
            header=header("map"),
            info=T["nav_msgs/msg/MapMetaData"](map_load_time=time(), resolution=0.1, width=3, height=2, origin=pose()),
            data=np.array([0, 25, 50, 75, 100, -1], dtype=np.int8)),
    }
    uuid = T["unique_identifier_msgs/msg/UUID"](uuid=np.arange(16, dtype=np.uint8))
    info = T["action_msgs/msg/GoalInfo"](goal_id=uuid, stamp=time())
    result = T["nav2_msgs/action/FollowPath_Result"](
        result=T["std_msgs/msg/Empty"](structure_needs_at_least_one_member=0), error_code=105, error_msg="stuck")
    msgs.update({
        "std_msgs/msg/Float32MultiArray": T["std_msgs/msg/Float32MultiArray"](
            layout=T["std_msgs/msg/MultiArrayLayout"](
                dim=[T["std_msgs/msg/MultiArrayDimension"](label="section", size=3, stride=3)], data_offset=0),
            data=np.array([0.25, 0.0, 0.125], dtype=np.float32)),
        "nav2_msgs/msg/SpeedLimit": T["nav2_msgs/msg/SpeedLimit"](header=header("base_link"), percentage=False,
                                                                 speed_limit=0.35),
        "action_msgs/msg/GoalStatusArray": T["action_msgs/msg/GoalStatusArray"](
            status_list=[T["action_msgs/msg/GoalStatus"](goal_info=info, status=6)]),
        "nav2_msgs/action/FollowPath_FeedbackMessage": T["nav2_msgs/action/FollowPath_FeedbackMessage"](
            goal_id=uuid, feedback=T["nav2_msgs/action/FollowPath_Feedback"](distance_to_goal=2.5, speed=0.35)),
        "nav2_msgs/action/FollowPath_SendGoal_Request": T["nav2_msgs/action/FollowPath_SendGoal_Request"](
            goal_id=uuid, goal=T["nav2_msgs/action/FollowPath_Goal"](
                path=T["nav_msgs/msg/Path"](header=header("map"), poses=[
                    T["geometry_msgs/msg/PoseStamped"](header=header("map"), pose=pose(x=k)) for k in range(2)]),
                controller_id="FollowPath", goal_checker_id="", progress_checker_id="progress")),
        "nav2_msgs/action/FollowPath_SendGoal_Response": T["nav2_msgs/action/FollowPath_SendGoal_Response"](
            accepted=True, stamp=time()),
        "nav2_msgs/action/FollowPath_GetResult_Request": T["nav2_msgs/action/FollowPath_GetResult_Request"](
            goal_id=uuid),
        "nav2_msgs/action/FollowPath_GetResult_Response": T["nav2_msgs/action/FollowPath_GetResult_Response"](
            status=6, result=result),
        "action_msgs/srv/CancelGoal_Request": T["action_msgs/srv/CancelGoal_Request"](goal_info=info),
        "action_msgs/srv/CancelGoal_Response": T["action_msgs/srv/CancelGoal_Response"](
            return_code=0, goals_canceling=[info]),
    })
    out = {}
    for name, msg in msgs.items():
        out[name] = {
            "hash": TS.hash_rihs01(name),
            "le": TS.serialize_cdr(msg, name).tobytes().hex(),
            "be": TS.serialize_cdr(msg, name, little_endian=False).tobytes().hex(),
        }
    hashes = {name: TS.hash_rihs01(name) for name in sys.argv[1:]}
    # The message definition an MCAP's `ros2msg` schema holds, as rosbag2 writes it.
    definitions = {name: TS.generate_msgdef(name, ros_version=2)[0] for name in sys.argv[1:] if "/msg/" in name}
    d = {}
    nav2_types.service(d, "example_interfaces/srv/AddTwoInts", "int64 a\nint64 b\n", "int64 sum\n")
    nav2_types.register(TS, d)
    services = {"example_interfaces/srv/AddTwoInts": TS.hash_rihs01("example_interfaces/srv/AddTwoInts")}
    print(json.dumps({"samples": out, "hashes": hashes, "definitions": definitions, "services": services}))


if __name__ == "__main__":
    main()
