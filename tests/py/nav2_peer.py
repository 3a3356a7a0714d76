#!/usr/bin/env python3
"""A diff-drive cleaning base on the far side of the wire, standing in for Nav2 (no ROS 2
runtime installs here): it speaks exactly the ROS 2 interfaces `cleaner-agent --base ros2`
uses, as rmw_zenoh keys them, with every message written and read by PyPI `rosbags`
(ROS 2 Jazzy CDR, Nav2's definitions in `nav2_types.py`, type hashes):

- the `nav2_msgs/action/FollowPath` server: send_goal, get_result (answered when the goal
  ends), cancel_goal queryables at their exact service hashes, the feedback and status
  topics;
- subscriptions to `nav2_msgs/msg/SpeedLimit` and the spray command
  (`std_msgs/msg/Float32MultiArray`, L/min per section) at their exact hashes, so a
  publisher hashing them wrongly is not heard, as by a real ROS 2 subscriber;
- `/tf`: map -> odom (fixed, 10 Hz) and odom -> base_link (the true pose, 50 Hz).

It follows the path at the speed limit times `slow` (a base slower than asked), turning
in place at corners, and keeps its own record of the dose that landed on every cell: the
spray command it last received, over the time each section was over a cell of the true
pose. Modes: `follow`, `abort` (aborts once `abort_after_m` has been driven), `reject`.

Usage: nav2_peer.py <endpoint> <spec.json>. Writes `spec["out"]` (JSON) twice a second.
"""
import json
import math
import os
import struct
import sys
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import numpy as np  # noqa: E402  (rosbags holds arrays as numpy)
import nav2_types  # noqa: E402
from proxemap_zenoh import client  # noqa: E402

TS = nav2_types.typestore()
T = TS.types
TICK_S = 0.02


def dds(name):
    pkg, kind, last = name.split("/")
    return f"{pkg}::{kind}::dds_::{last}_"


def stamp(ns):
    return T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def header(ns, frame):
    return T["std_msgs/msg/Header"](stamp=stamp(ns), frame_id=frame)


def cdr(msg, ty):
    return bytes(TS.serialize_cdr(msg, ty))


def attachment(seq, gid):
    """rmw_zenoh's attachment: i64 sequence, i64 source time, the GID with its length."""
    return struct.pack("<qqB", seq, time.time_ns(), len(gid)) + gid


def parse_attachment(b):
    if b is None or len(b) != 33 or b[16] != 16:
        return None
    seq, _ = struct.unpack("<qq", b[:16])
    return seq, b[17:]


class Base:
    def __init__(self, spec):
        self.s = spec
        self.lock = threading.Lock()
        self.pose = list(spec["start"])  # x, y, yaw in the map
        self.limit = 0.0
        self.flows = []  # L/min per section, as last commanded
        self.changes = []  # (time, flows) of the commands heard since the last step
        self.goal = None  # dict: id, poses, idx, driven, status, result query
        self.results = {}  # goal id -> (status, error_code) of ended goals
        self.waiting = {}  # goal id -> [queries] for get_result
        self.record = {
            "goals": [], "speed_limits": [], "spray_msgs": 0, "spray_lens": [], "doses": {},
            "errors": [], "attachments_ok": 0, "attachments_bad": 0, "cancels": 0, "rejected": 0,
            "spray_while_stopped_l": 0.0,
        }
        self.seq = 0

    # --- services --------------------------------------------------------------------
    def reply(self, query, ty, msg):
        a = parse_attachment(bytes(query.attachment.to_bytes()) if query.attachment is not None else None)
        if a is None:
            self.record["attachments_bad"] += 1
            seq, gid = 0, bytes(16)
        else:
            self.record["attachments_ok"] += 1
            seq, gid = a
        query.reply(query.key_expr, cdr(msg, ty), attachment=attachment(seq, gid))

    def request(self, query, ty):
        try:
            return TS.deserialize_cdr(bytes(query.payload.to_bytes()), ty)
        except Exception as e:  # a request rosbags cannot read is the test's failure
            self.record["errors"].append(f"{ty}: {e}")
            return None

    def on_send_goal(self, query):
        req = self.request(query, "nav2_msgs/action/FollowPath_SendGoal_Request")
        if req is None:
            return
        gid = bytes(req.goal_id.uuid)
        poses = [(p.pose.position.x, p.pose.position.y) for p in req.goal.path.poses]
        entry = {"poses": len(poses), "first": poses[0] if poses else None, "frame": req.goal.path.header.frame_id,
                 "controller_id": req.goal.controller_id, "status": 1}
        accepted = self.s["mode"] != "reject" and len(poses) > 0
        with self.lock:
            self.record["goals"].append(entry)
            if accepted:
                if self.goal is not None:  # preempted, as Nav2's controller server does
                    self.end(6, 0)
                self.goal = {"id": gid, "poses": poses, "idx": 0, "driven": 0.0, "entry": entry}
            else:
                self.record["rejected"] += 1
                entry["status"] = 0
        resp = T["nav2_msgs/action/FollowPath_SendGoal_Response"](accepted=accepted, stamp=stamp(time.time_ns()))
        self.reply(query, "nav2_msgs/action/FollowPath_SendGoal_Response", resp)
        query.drop()

    def on_get_result(self, query):
        req = self.request(query, "nav2_msgs/action/FollowPath_GetResult_Request")
        if req is None:
            return
        gid = bytes(req.goal_id.uuid)
        with self.lock:
            if gid in self.results:
                self.answer(query, *self.results[gid])
            else:
                self.waiting.setdefault(gid, []).append(query)

    def answer(self, query, status, code):
        result = T["nav2_msgs/action/FollowPath_Result"](
            result=T["std_msgs/msg/Empty"](structure_needs_at_least_one_member=0), error_code=code,
            error_msg="" if code == 0 else "stand-in: stopped")
        msg = T["nav2_msgs/action/FollowPath_GetResult_Response"](status=status, result=result)
        self.reply(query, "nav2_msgs/action/FollowPath_GetResult_Response", msg)
        query.drop()

    def on_cancel(self, query):
        req = self.request(query, "action_msgs/srv/CancelGoal_Request")
        if req is None:
            return
        self.record["cancels"] += 1
        gid = bytes(req.goal_info.goal_id.uuid)
        canceling = []
        with self.lock:
            if self.goal is not None and (gid == self.goal["id"] or gid == bytes(16)):
                canceling.append(T["action_msgs/msg/GoalInfo"](goal_id=req.goal_info.goal_id, stamp=stamp(time.time_ns())))
                self.end(5, 0)
        msg = T["action_msgs/srv/CancelGoal_Response"](return_code=0 if canceling else 2, goals_canceling=canceling)
        self.reply(query, "action_msgs/srv/CancelGoal_Response", msg)
        query.drop()

    def end(self, status, code):
        """Ends the current goal (lock held): its result to every waiting get_result."""
        g = self.goal
        self.goal = None
        g["entry"]["status"] = status
        g["entry"]["driven_m"] = round(g["driven"], 3)
        self.results[g["id"]] = (status, code)
        for q in self.waiting.pop(g["id"], []):
            self.answer(q, status, code)
        self.status_dirty = True

    # --- topics ------------------------------------------------------------------------
    def on_speed_limit(self, sample):
        try:
            m = TS.deserialize_cdr(bytes(sample.payload.to_bytes()), "nav2_msgs/msg/SpeedLimit")
        except Exception as e:
            self.record["errors"].append(f"SpeedLimit: {e}")
            return
        if m.percentage:
            self.record["errors"].append("SpeedLimit in percent")
        with self.lock:
            self.limit = m.speed_limit
            sl = self.record["speed_limits"]
            if not sl or abs(sl[-1] - m.speed_limit) > 1e-6:
                sl.append(round(m.speed_limit, 4))

    def on_spray(self, sample):
        try:
            m = TS.deserialize_cdr(bytes(sample.payload.to_bytes()), "std_msgs/msg/Float32MultiArray")
        except Exception as e:
            self.record["errors"].append(f"Float32MultiArray: {e}")
            return
        data = [float(x) for x in m.data]
        with self.lock:
            self.changes.append((time.time(), data))
            self.record["spray_msgs"] += 1
            if len(data) not in self.record["spray_lens"]:
                self.record["spray_lens"].append(len(data))
            dim = m.layout.dim
            if len(dim) != 1 or dim[0].size != len(data) or dim[0].label != "section":
                self.record["errors"].append(f"spray layout {dim}")

    # --- motion --------------------------------------------------------------------------
    def step(self, t0, t1):
        s = self.s
        dt = t1 - t0
        with self.lock:
            before = list(self.pose)
            g = self.goal
            v = w = 0.0
            if g is not None:
                x, y, yaw = self.pose
                poses = g["poses"]
                while g["idx"] < len(poses) - 1 and math.hypot(poses[g["idx"]][0] - x, poses[g["idx"]][1] - y) < 0.05:
                    g["idx"] += 1
                tx, ty = poses[g["idx"]]
                d = math.hypot(tx - x, ty - y)
                if g["idx"] == len(poses) - 1 and d < 0.03:
                    self.end(4, 0)
                else:
                    top = s["max_speed"] if self.limit <= 0 else min(s["max_speed"], self.limit)
                    err = math.atan2(ty - y, tx - x) - yaw
                    err = math.atan2(math.sin(err), math.cos(err))
                    if abs(err) > 0.5:
                        w = math.copysign(min(s["turn_rate"], abs(err) / dt), err)
                    else:
                        v = min(top * s["slow"], d / dt)
                        w = max(-s["turn_rate"], min(s["turn_rate"], 3.0 * err))
                    yaw += w * dt
                    x += v * dt * math.cos(yaw)
                    y += v * dt * math.sin(yaw)
                    self.pose = [x, y, yaw]
                    g["driven"] += v * dt
                    if s["mode"] == "abort" and g["driven"] >= s["abort_after_m"]:
                        self.end(6, 105)
            self.dose(t0, t1, before, self.pose)
            if self.s.get("trace"):
                self.record.setdefault("trace", []).append([round(time.time(), 3), round(self.pose[0], 4), round(self.pose[1], 4), self.flows[:]])

    def dose(self, t0, t1, p0, p1):
        """What the spray commands lay down from `t0` to `t1` while the base went from `p0`
        to `p1`: each command from the moment it arrived, each stretch of it where the
        base was then (linear in between)."""
        marks = [(t0, self.flows)] + [(max(t0, t), f) for t, f in self.changes] + [(t1, None)]
        self.changes = []
        for (ta, flows), (tb, _) in zip(marks, marks[1:]):
            self.flows = flows
            if tb <= ta or not flows:
                continue
            f = ((ta + tb) / 2 - t0) / (t1 - t0) if t1 > t0 else 1.0
            pose = [p0[k] + (p1[k] - p0[k]) * f for k in range(3)]
            self.lay(flows, pose, tb - ta)
        self.flows = marks[-2][1]

    def lay(self, flows, pose, dt):
        """A section's liquid lands evenly across its width: a section wider than a cell
        is sampled at two points per cell it spans, each taking an equal share."""
        s = self.s
        n = len(flows)
        x, y, yaw = pose
        width = s["swath_m"] / max(n, 1)
        points = 1 if width <= s["resolution"] * 1.001 else 2 * math.ceil(width / s["resolution"] - 1e-9)
        for k, lpm in enumerate(flows):
            if lpm <= 0:
                continue
            litres = lpm / 60.0 * dt
            if self.goal is None:
                self.record["spray_while_stopped_l"] += litres
            for m in range(points):
                across = k * width + (m + 0.5) / points * width - s["swath_m"] / 2
                px, py = x - math.sin(yaw) * across, y + math.cos(yaw) * across
                i = math.floor((px - s["origin"][0]) / s["resolution"])
                j = math.floor((py - s["origin"][1]) / s["resolution"])
                key = f"{i},{j}"
                self.record["doses"][key] = self.record["doses"].get(key, 0.0) + litres / points


def main():
    endpoint, spec_path = sys.argv[1], sys.argv[2]
    spec = json.load(open(spec_path))
    base = Base(spec)
    base.status_dirty = True
    session = client(endpoint, timestamping=True)
    dom = spec.get("domain_id", 0)
    action = spec["action"].strip("/")

    def key(name, ty):
        return f"{dom}/{name.strip('/')}/{dds(ty)}/{TS.hash_rihs01(ty)}"

    keep = [
        session.declare_queryable(key(f"{action}/_action/send_goal", "nav2_msgs/action/FollowPath_SendGoal"),
                                  base.on_send_goal, complete=True),
        session.declare_queryable(key(f"{action}/_action/get_result", "nav2_msgs/action/FollowPath_GetResult"),
                                  base.on_get_result, complete=True),
        session.declare_queryable(key(f"{action}/_action/cancel_goal", "action_msgs/srv/CancelGoal"),
                                  base.on_cancel, complete=True),
        session.declare_subscriber(key(spec["speed_limit"], "nav2_msgs/msg/SpeedLimit"), base.on_speed_limit),
        session.declare_subscriber(key(spec["spray"], "std_msgs/msg/Float32MultiArray"), base.on_spray),
    ]
    tf_pub = session.declare_publisher(key("/tf", "tf2_msgs/msg/TFMessage"))
    fb_pub = session.declare_publisher(
        key(f"{action}/_action/feedback", "nav2_msgs/action/FollowPath_FeedbackMessage"))
    st_pub = session.declare_publisher(key(f"{action}/_action/status", "action_msgs/msg/GoalStatusArray"))
    mo = spec["map_odom"]

    def transform(ns, parent, child, x, y, yaw):
        V, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
        return T["geometry_msgs/msg/TransformStamped"](
            header=header(ns, parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=V(x=x, y=y, z=0.0), rotation=Q(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))))

    statuses = {}
    n, last_out = 0, 0.0
    end_at = time.time() + spec.get("run_s", 120)
    last = time.time()
    while time.time() < end_at:
        time.sleep(TICK_S)
        now = time.time()
        base.step(last, now)
        last = now
        ns = time.time_ns()
        with base.lock:
            x, y, yaw = base.pose
            g = base.goal
        # odom -> base_link is the true pose seen from the odom frame.
        c, s_ = math.cos(-mo[2]), math.sin(-mo[2])
        ox, oy = c * (x - mo[0]) - s_ * (y - mo[1]), s_ * (x - mo[0]) + c * (y - mo[1])
        tfs = [transform(ns, "odom", spec.get("base_frame", "base_link"), ox, oy, yaw - mo[2])]
        if n % 5 == 0:
            tfs.append(transform(ns, "map", "odom", mo[0], mo[1], mo[2]))
        tf_pub.put(cdr(T["tf2_msgs/msg/TFMessage"](transforms=tfs), "tf2_msgs/msg/TFMessage"))
        if g is not None and n % 10 == 0:
            p = g["poses"][-1]
            fb = T["nav2_msgs/action/FollowPath_FeedbackMessage"](
                goal_id=T["unique_identifier_msgs/msg/UUID"](uuid=np.frombuffer(g["id"], dtype=np.uint8)),
                feedback=T["nav2_msgs/action/FollowPath_Feedback"](
                    distance_to_goal=math.hypot(p[0] - x, p[1] - y), speed=0.0))
            fb_pub.put(cdr(fb, "nav2_msgs/action/FollowPath_FeedbackMessage"))
        with base.lock:
            if g is not None:
                statuses[g["id"]] = 2
            for gid, (st, _) in base.results.items():
                statuses[gid] = st
        if n % 25 == 0 or base.status_dirty:
            base.status_dirty = False
            arr = T["action_msgs/msg/GoalStatusArray"](status_list=[
                T["action_msgs/msg/GoalStatus"](
                    goal_info=T["action_msgs/msg/GoalInfo"](
                        goal_id=T["unique_identifier_msgs/msg/UUID"](uuid=np.frombuffer(gid, dtype=np.uint8)), stamp=stamp(ns)),
                    status=st) for gid, st in statuses.items()])
            st_pub.put(cdr(arr, "action_msgs/msg/GoalStatusArray"))
        n += 1
        if now - last_out > 0.5:
            last_out = now
            with base.lock:
                out = dict(base.record, pose=base.pose, active=base.goal is not None)
                tmp = spec["out"] + ".tmp"
                with open(tmp, "w") as f:
                    json.dump(out, f)
                os.replace(tmp, spec["out"])
    del keep
    session.close()


if __name__ == "__main__":
    main()
