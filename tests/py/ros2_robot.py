#!/usr/bin/env python3
"""A ROS 2 robot played with PyPI `rosbags` (its CDR serialiser and ROS 2 Jazzy message
definitions) and `eclipse-zenoh`: an RGB-D head camera, its camera info, `/tf` and a
transient-local `/tf_static`, as a robot on rmw_zenoh (or behind zenoh-bridge-ros2dds)
puts them on Zenoh; or the same messages written as a ROS 2 MCAP with rosbags' writer.

Usage:
  ros2_robot.py live <endpoint> <rmw_zenoh|bridge> <spec.json>
  ros2_robot.py mcap <out dir> <spec.json>

The spec (written by the Rust test) gives the colour image (raw RGB file), its size, the
intrinsics, the depth rows, the frame stamps and the transform chain
map -> odom -> base_footprint -> head_rgbd_sensor_link -> head_rgbd_sensor_rgb_frame (an
optical frame). `live` publishes /tf_static first and waits `static_lead_s` before the
stream, so a robot started in between gets the static transforms only from the
publisher's cache; `bad` in the spec adds malformed and wrong messages between the good
frames. Prints one JSON line of what it sent.
"""
import json
import math
import os
import struct
import sys
import threading
import time
import zlib

from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
Time = T["builtin_interfaces/msg/Time"]
Header = T["std_msgs/msg/Header"]
Image = T["sensor_msgs/msg/Image"]
CompressedImage = T["sensor_msgs/msg/CompressedImage"]
CameraInfo = T["sensor_msgs/msg/CameraInfo"]
RegionOfInterest = T["sensor_msgs/msg/RegionOfInterest"]
TFMessage = T["tf2_msgs/msg/TFMessage"]
TransformStamped = T["geometry_msgs/msg/TransformStamped"]
Transform = T["geometry_msgs/msg/Transform"]
Vector3 = T["geometry_msgs/msg/Vector3"]
Quaternion = T["geometry_msgs/msg/Quaternion"]

import numpy as np  # noqa: E402  (rosbags needs it; its messages hold numpy arrays)


def stamp(ns):
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def header(ns, frame):
    return Header(stamp=stamp(ns), frame_id=frame)


def yaw_q(yaw):
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def tf(ns, parent, child, xyz, q):
    return TransformStamped(
        header=header(ns, parent), child_frame_id=child,
        transform=Transform(translation=Vector3(x=xyz[0], y=xyz[1], z=xyz[2]), rotation=q))


def png(width, height, rgb):
    """A plain RGB PNG, written by hand (no imaging library needed)."""
    rows = b"".join(b"\x00" + rgb[r * width * 3:(r + 1) * width * 3] for r in range(height))

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(rows, 6)) + chunk(b"IEND", b"")


class Robot:
    def __init__(self, spec):
        self.s = spec
        self.w, self.h = spec["width"], spec["height"]
        self.rgb = open(spec["rgb"], "rb").read()
        assert len(self.rgb) == self.w * self.h * 3
        self.color_topic = spec["color_topic"]
        self.compressed = self.color_topic.endswith("/compressed")
        self.base = 1_700_000_000_000_000_000

    def static(self):
        c = self.s["chain"]
        q = c["optical_q"]
        return TFMessage(transforms=[
            tf(0, "base_footprint", "head_rgbd_sensor_link", c["head_xyz"], yaw_q(0.0)),
            tf(0, "head_rgbd_sensor_link", "head_rgbd_sensor_rgb_frame", [0.0, 0.0, 0.0],
               Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])),
        ])

    def dynamic(self, ns):
        c = self.s["chain"]
        mo, ob = c["map_odom"], c["odom_base"]
        return TFMessage(transforms=[
            tf(ns, "/map", "odom", [mo[0], mo[1], 0.0], yaw_q(mo[2])),
            tf(ns, "odom", "base_footprint", [ob[0], ob[1], 0.0], yaw_q(ob[2])),
        ])

    def info(self, ns):
        k = self.s["k"]
        return CameraInfo(
            header=header(ns, "head_rgbd_sensor_rgb_frame"), height=self.h, width=self.w,
            distortion_model="plumb_bob", d=np.zeros(5),
            k=np.array([k[0], 0, k[2], 0, k[1], k[3], 0, 0, 1], dtype=np.float64),
            r=np.eye(3).flatten(),
            p=np.array([k[0], 0, k[2], 0, 0, k[1], k[3], 0, 0, 0, 1, 0], dtype=np.float64),
            binning_x=0, binning_y=0,
            roi=RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))

    def colour(self, ns, frame="head_rgbd_sensor_rgb_frame"):
        if self.compressed:
            data = np.frombuffer(png(self.w, self.h, self.rgb), dtype=np.uint8)
            return "sensor_msgs/msg/CompressedImage", CompressedImage(
                header=header(ns, frame), format="rgb8; png compressed rgb8", data=data)
        # bgr8, rows padded to a step longer than the row.
        a = np.frombuffer(self.rgb, dtype=np.uint8).reshape(self.h, self.w, 3)[:, :, ::-1]
        pad = np.zeros((self.h, 8), dtype=np.uint8)
        rows = np.concatenate([a.reshape(self.h, self.w * 3), pad], axis=1)
        return "sensor_msgs/msg/Image", Image(
            header=header(ns, frame), height=self.h, width=self.w, encoding="bgr8", is_bigendian=0,
            step=self.w * 3 + 8, data=rows.flatten())

    def depth(self, ns, frame="head_rgbd_sensor_rgb_frame", rows=None):
        h = rows or self.h
        mm = np.array([[2000 + (self.h - v) * 12] * self.w for v in range(h)], dtype=np.uint16)
        if self.s["depth_encoding"] == "32FC1":
            data = (mm.astype(np.float32) / 1000.0).tobytes()
            step, enc = self.w * 4, "32FC1"
        else:
            data, step, enc = mm.astype("<u2").tobytes(), self.w * 2, "16UC1"
        if rows:  # A size mismatch: the header says the full height.
            h = self.h
        return Image(header=header(ns, frame), height=h, width=self.w, encoding=enc, is_bigendian=0,
                     step=step, data=np.frombuffer(data, dtype=np.uint8))

    def stream(self):
        """(ns, topic, type, message) of the whole run in send order; bad ones as raw bytes."""
        s = self.s
        out = []
        for k, offset in enumerate(s["stamps_ns"]):
            ns = self.base + offset
            # Transforms bracket the frame: one just before and one just after its stamp.
            out.append((ns - 20_000_000, "/tf", "tf2_msgs/msg/TFMessage", self.dynamic(ns - 20_000_000)))
            out.append((ns + 20_000_000, "/tf", "tf2_msgs/msg/TFMessage", self.dynamic(ns + 20_000_000)))
            out.append((ns, s["info_topic"], "sensor_msgs/msg/CameraInfo", self.info(ns)))
            ty, c = self.colour(ns)
            # The depth first on even frames, the colour first on odd ones; the depth
            # stamped 3 ms after the colour (within the pairing tolerance).
            d = (ns + 3_000_000, s["depth_topic"], "sensor_msgs/msg/Image", self.depth(ns + 3_000_000))
            cc = (ns, self.color_topic, ty, c)
            out.extend([d, cc] if k % 2 == 0 else [cc, d])
            if s.get("bad") and k == 1:
                # Malformed CDR, an encoding no camera image has, a depth shorter than its
                # header says, and a pair in a frame no transform leads to.
                out.append((ns + 100_000_000, self.color_topic, ty, b"\x00\x01\x00\x00\xff\xff\xff\x7f"))
                bad = Image(header=header(ns + 110_000_000, "head_rgbd_sensor_rgb_frame"), height=self.h,
                            width=self.w, encoding="yuv422", is_bigendian=0, step=self.w * 2,
                            data=np.zeros(self.w * self.h * 2, dtype=np.uint8))
                if not self.compressed:
                    out.append((ns + 110_000_000, self.color_topic, "sensor_msgs/msg/Image", bad))
                else:
                    out.append((ns + 110_000_000, s["depth_topic"], "sensor_msgs/msg/Image", bad))
                out.append((ns + 120_000_000, s["depth_topic"], "sensor_msgs/msg/Image",
                            self.depth(ns + 120_000_000, rows=self.h // 2)))
                nowhere = ns + 200_000_000
                ty2, c2 = self.colour(nowhere, frame="nowhere")
                out.append((nowhere, s["depth_topic"], "sensor_msgs/msg/Image", self.depth(nowhere, frame="nowhere")))
                out.append((nowhere, self.color_topic, ty2, c2))
        return out


def serialize(ty, msg):
    return msg if isinstance(msg, bytes) else bytes(TS.serialize_cdr(msg, ty))


def dds(name):
    pkg, kind, last = name.split("/")
    return f"{pkg}::{kind}::dds_::{last}_"


def live(endpoint, keys, spec):
    import zenoh.ext
    robot = Robot(spec)
    domain = spec.get("domain_id", 0)

    def key(topic, ty):
        t = topic.strip("/")
        if keys == "bridge":
            return t
        return f"{domain}/{t}/{dds(ty)}/{TS.hash_rihs01(ty)}"

    from proxemap_zenoh import client
    s = client(endpoint, timestamping=True)
    pubs = {}

    def put(topic, ty, msg):
        k = key(topic, ty)
        if k not in pubs:
            pubs[k] = s.declare_publisher(k)
        pubs[k].put(serialize(ty, msg))

    # /tf_static transient local, as rmw_zenoh does it: a cache a late subscriber queries.
    static_pub = zenoh.ext.declare_advanced_publisher(
        s, key("/tf_static", "tf2_msgs/msg/TFMessage"),
        cache=zenoh.ext.CacheConfig(max_samples=1), publisher_detection=True)
    static_pub.put(serialize("tf2_msgs/msg/TFMessage", robot.static()))
    # The robot starts after this, and says when it is subscribed.
    until = time.time() + 90
    while not os.path.exists(spec["go_file"]):
        if time.time() > until:
            sys.exit("no go from the test within 90 s")
        time.sleep(0.05)
    # The robot's frames, counted: a pair is sent only once the robot has put out every
    # good pair before it, so that however slow the pose model runs on this machine no
    # pair is ever replaced unprocessed (the robot's live slot keeps only the newest, and
    # counts a replaced one as `stale_pairs`, which the test wants at 0).
    acks = [0]
    ack_lock = threading.Condition()

    def acked(_sample):
        with ack_lock:
            acks[0] += 1
            ack_lock.notify_all()

    ack_sub = s.declare_subscriber(spec["ack_key"], acked)
    # Each good pair's colour and depth stamps (offsets); once both are sent it is owed.
    good = {}
    for k, offset in enumerate(spec["stamps_ns"]):
        good[offset] = k
        good[offset + 3_000_000] = k
    halves = [0] * len(spec["stamps_ns"])
    owed = 0
    sent = 0
    # Stamps are offsets from now: the robot's clock is the wall clock.
    base = time.time_ns()
    robot.base = base
    start = time.time()
    for ns, topic, ty, msg in robot.stream():
        ns -= base
        with ack_lock:
            if not ack_lock.wait_for(lambda: acks[0] >= owed, timeout=60):
                sys.exit(f"the robot put out {acks[0]} frames of {owed} sent in 60 s")
        # Paced by stamp (the spec spaces frames wider than one pose-model run).
        due = start + max(ns, 0) / 1e9 * spec["pace"]
        while time.time() < due:
            time.sleep(0.002)
        put(topic, ty, msg)
        sent += 1
        k = good.get(ns) if topic in (robot.color_topic, spec["depth_topic"]) else None
        if k is not None:
            halves[k] += 1
            if halves[k] == 2:
                owed = k + 1
    time.sleep(spec.get("tail_s", 1.0))
    print(json.dumps({"sent": sent, "base_ns": base, "keys": sorted(pubs)}))
    ack_sub.undeclare()
    static_pub.undeclare()
    s.close()


def mcap(out_dir, spec):
    from rosbags.rosbag2 import StoragePlugin, Writer
    robot = Robot(spec)
    conns = {}
    n = 0
    with Writer(out_dir, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        def write(ns, topic, ty, msg):
            nonlocal n
            if topic not in conns:
                conns[topic] = w.add_connection(topic, ty, typestore=TS)
            w.write(conns[topic], ns, serialize(ty, msg))
            n += 1
        write(robot.base - 1_000_000_000, "/tf_static", "tf2_msgs/msg/TFMessage", robot.static())
        for ns, topic, ty, msg in robot.stream():
            if not isinstance(msg, bytes):
                write(max(ns, 0), topic, ty, msg)
    print(json.dumps({"written": n, "topics": sorted(conns)}))


def main():
    mode = sys.argv[1]
    if mode == "live":
        live(sys.argv[2], sys.argv[3], json.load(open(sys.argv[4])))
    elif mode == "mcap":
        mcap(sys.argv[2], json.load(open(sys.argv[3])))
    else:
        sys.exit(f"unknown mode {mode}")


if __name__ == "__main__":
    main()
