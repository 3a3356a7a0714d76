#!/usr/bin/env python3
"""A third-party producer and operator, written with the `eclipse-zenoh` package.

Connects to a running fusion-hub at tcp/127.0.0.1:7447 (or argv[1]), puts the README's JSON
detection frame on proxemap/<site>/detections/camera/cam-2, and checks through the hub's
JSON queryables that the heat and the counters change; then puts a malformed frame and
checks that only the rejected-input counter changes. Exits non-zero on any failure.
"""
import json
import sys
import time

import zenoh

from proxemap_zenoh import client, get_json

ENDPOINT = sys.argv[1] if len(sys.argv) > 1 else "tcp/127.0.0.1:7447"
SITE = "foodcourt"
DET = f"proxemap/{SITE}/detections/camera/cam-2"


def frame(seq):
    return {"version": 1, "source": {"kind": "camera", "id": "cam-2"}, "seq": seq,
            "stamp_ns": 1765600000000000000 + seq * 100_000_000,
            "people": [{"track": 7, "pos_map_m": [3.2, 4.1], "facing_rad": 1.57, "facing_conf": 0.9,
                        "height_m": 1.5, "shoulder_m": 0.4, "hip_m": 0.3, "posture": "standing",
                        "mask": "unknown", "conf": 0.8}]}


def heat_at(hm, x, y):
    i = int((x - hm["origin_m"][0]) / hm["resolution_m"])
    j = int((y - hm["origin_m"][1]) / hm["resolution_m"])
    return hm["cells"][j * hm["width"] + i]


def main():
    with client(ENDPOINT) as s:
        hm0 = get_json(s, f"proxemap/{SITE}/heatmap/all?format=json")
        h0 = get_json(s, f"proxemap/{SITE}/health/fusion-hub?format=json")
        for key in ("origin_m", "resolution_m", "width", "height", "cells"):
            assert key in hm0, key
        assert len(hm0["cells"]) == hm0["width"] * hm0["height"]
        base = heat_at(hm0, 3.2, 4.1)

        s.put(DET, json.dumps(frame(42)).encode(), encoding=zenoh.Encoding.APPLICATION_JSON)
        for _ in range(50):
            hm1 = get_json(s, f"proxemap/{SITE}/heatmap/all?format=json")
            if heat_at(hm1, 3.2, 4.1) > base:
                break
            time.sleep(0.1)
        else:
            raise SystemExit("heat did not change at (3.2, 4.1)")
        h1 = get_json(s, f"proxemap/{SITE}/health/fusion-hub?format=json")
        assert h1["frames_in"] == h0["frames_in"] + 1, (h0, h1)
        assert sum(h1["rejected"].values()) == sum(h0["rejected"].values()), (h0, h1)
        far = heat_at(hm1, 12.0, 10.0)
        assert far == heat_at(hm0, 12.0, 10.0), "heat appeared far from the person"

        bad = frame(43)
        bad["people"][0]["conf"] = 7.5  # outside 0..1
        s.put(DET, json.dumps(bad).encode(), encoding=zenoh.Encoding.APPLICATION_JSON)
        s.put(DET, b'{"version":1,"source":', encoding=zenoh.Encoding.APPLICATION_JSON)
        for _ in range(50):
            h2 = get_json(s, f"proxemap/{SITE}/health/fusion-hub?format=json")
            if sum(h2["rejected"].values()) >= sum(h1["rejected"].values()) + 2:
                break
            time.sleep(0.1)
        else:
            raise SystemExit(f"rejected counter did not rise: {h1['rejected']} -> {h2['rejected']}")
        hm2 = get_json(s, f"proxemap/{SITE}/heatmap/all?format=json")
        assert hm2["cells"] == hm1["cells"], "a malformed frame changed the heatmap"
        assert h2["rejected"].get("out_of_range", 0) >= 1 and h2["rejected"].get("malformed_json", 0) >= 1, h2
        print(json.dumps({"ok": True, "heat_before": base, "heat_after": heat_at(hm1, 3.2, 4.1),
                          "rejected": h2["rejected"], "frames_in": h2["frames_in"]}))


if __name__ == "__main__":
    main()
