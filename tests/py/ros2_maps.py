#!/usr/bin/env python3
"""A ROS 2 subscriber of the hub's maps, written with PyPI `rosbags` (its CDR and its ROS 2
Jazzy message definitions) and `eclipse-zenoh`: what RViz2 or Nav2 on rmw_zenoh receive.

Usage: ros2_maps.py <endpoint> <site> <window> <risk ceiling> <heat ceiling>

Joins late (the hub has been publishing for a while), subscribes the way rmw_zenoh's
transient-local subscriptions do (an AdvancedSubscriber with history, any type hash) to the
rmw_zenoh keys of /proxemap/risk and /proxemap/heatmap, decodes each grid with rosbags and
compares it cell for cell with the hub's own risk/<window> and heatmap/<window> after
scaling; checks the keys carry rosbags' own type hash, the attachment's layout, and the
MarkerArray on /proxemap/people. Prints a JSON summary; exits non-zero on any mismatch.
"""
import json
import struct
import sys
import time

import zenoh
import zenoh.ext
from rosbags.typesys import Stores, get_typestore

from proxemap_zenoh import client, get_json

ENDPOINT, SITE, WINDOW = sys.argv[1], sys.argv[2], sys.argv[3]
RISK_CEILING, HEAT_CEILING = float(sys.argv[4]), float(sys.argv[5])
TS = get_typestore(Stores.ROS2_JAZZY)
GRID = "nav_msgs/msg/OccupancyGrid"
MARKERS = "visualization_msgs/msg/MarkerArray"


def dds(name):
    pkg, kind, last = name.split("/")
    return f"{pkg}::{kind}::dds_::{last}_"


def key(topic, typename, hash_="*"):
    return f"0/{topic.strip('/')}/{dds(typename)}/{hash_}"


def fail(msg):
    print(f"FAIL: {msg}", file=sys.stderr)
    sys.exit(1)


def latest(session, topic, typename, within_s=10.0):
    """The newest sample on the topic, as a late transient-local subscriber gets it."""
    got = []
    sub = zenoh.ext.declare_advanced_subscriber(
        session, key(topic, typename), lambda s: got.append(s),
        history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1))
    until = time.time() + within_s
    while not got and time.time() < until:
        time.sleep(0.05)
    first_s = within_s - (until - time.time())
    sub.undeclare()
    if not got:
        fail(f"no sample on {key(topic, typename)} within {within_s} s")
    return got[-1], first_s


def hub_map(session, family):
    return get_json(session, f"proxemap/{SITE}/{family}/{WINDOW}?format=json")


def scaled(v, ceiling):
    return max(0, min(100, round(v / ceiling * 100)))


def check_grid(session, topic, family, ceiling):
    sample, first_s = latest(session, topic, GRID)
    want_hash = TS.hash_rihs01(GRID)
    got_hash = str(sample.key_expr).rsplit("/", 1)[1]
    if got_hash != want_hash:
        fail(f"{topic} is keyed with {got_hash}, rosbags says {want_hash}")
    att = sample.attachment
    if att is None:
        fail(f"{topic} has no rmw_zenoh attachment")
    raw = att.to_bytes()
    if len(raw) != 33 or raw[16] != 16:
        fail(f"{topic}: attachment of {len(raw)} bytes is not seq, stamp, gid: {raw.hex()}")
    seq, stamp = struct.unpack_from("<qq", raw)
    grid = TS.deserialize_cdr(sample.payload.to_bytes(), GRID)
    hub = hub_map(session, family)
    if (grid.info.width, grid.info.height) != (hub["width"], hub["height"]):
        fail(f"{topic}: {grid.info.width}x{grid.info.height}, the hub's map is {hub['width']}x{hub['height']}")
    if abs(grid.info.resolution - hub["resolution_m"]) > 1e-6:
        fail(f"{topic}: resolution {grid.info.resolution} != {hub['resolution_m']}")
    if (grid.info.origin.position.x, grid.info.origin.position.y) != tuple(hub["origin_m"]):
        fail(f"{topic}: origin {grid.info.origin.position} != {hub['origin_m']}")
    if grid.header.frame_id != "map":
        fail(f"{topic}: frame {grid.header.frame_id}")
    want = [scaled(v, ceiling) for v in hub["cells"]]
    got = [int(v) for v in grid.data]
    diff = [i for i, (a, b) in enumerate(zip(got, want)) if a != b]
    if diff:
        i = diff[0]
        fail(f"{topic}: {len(diff)} cells differ from the hub's {family}/{WINDOW}; first at {i}: {got[i]} != {want[i]} "
             f"(hub {hub['cells'][i]})")
    return {"topic": topic, "cells": len(got), "nonzero": sum(1 for v in got if v > 0), "max": max(got),
            "seq": seq, "stamp_ns": stamp, "first_sample_s": round(first_s, 3)}


def main():
    with client(ENDPOINT) as session:
        risk = check_grid(session, "/proxemap/risk", "risk", RISK_CEILING)
        heat = check_grid(session, "/proxemap/heatmap", "heatmap", HEAT_CEILING)
        if risk["nonzero"] == 0:
            fail("the risk grid is all zero: nothing to compare")
        sample, _ = latest(session, "/proxemap/people", MARKERS, within_s=5.0)
        markers = TS.deserialize_cdr(sample.payload.to_bytes(), MARKERS).markers
        people = [m for m in markers if m.ns == "people" and m.type == 3]
        if not markers or markers[0].action != 3:
            fail("the marker array does not start with DELETEALL")
        graph = [str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/0/**", timeout=3.0) if r.ok is not None]
        topics = sorted({k.split("/")[9] for k in graph if "/MP/" in k})
        print(json.dumps({"risk": risk, "heatmap": heat, "people_markers": len(people),
                          "people_at": [[round(m.pose.position.x, 2), round(m.pose.position.y, 2)] for m in people],
                          "graph_publishers": topics}))


if __name__ == "__main__":
    main()
