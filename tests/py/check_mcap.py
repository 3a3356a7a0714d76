"""Reads a fusion-hub recording with the official `mcap` package (PyPI) and prints one
JSON object: per channel (topic, encoding) its schema name, schema encoding and message
count read linearly; whether the file ends with its summary; the summary's chunk count
and per-channel counts; and the checks below, so the Rust test can assert on them.

Checks on every message: JSON channels parse; a foxglove.Grid's base64 data holds whole
rows of `column_count` cells of `cell_stride` bytes; a foxglove.Log has a level of 2
(INFO) or 3 (WARNING); every foxglove.SceneUpdate entity has the primitive lists.

Usage: check_mcap.py FILE.mcap
"""

import base64
import json
import sys

from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader, make_reader

ENTITY_LISTS = ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models")


def check(schema_name, data, problems):
    v = json.loads(data)
    if schema_name == "foxglove.Grid":
        raw = base64.b64decode(v["data"], validate=True)
        row = v["column_count"] * v["cell_stride"]
        if row == 0 or v["row_stride"] != row or len(raw) % row != 0:
            problems.append(f"grid of {len(raw)} bytes, row {row}, stride {v['row_stride']}")
        if v["fields"] != [{"name": "value", "offset": 0, "type": 7}]:
            problems.append(f"grid fields {v['fields']}")
    elif schema_name == "foxglove.Log":
        if v["level"] not in (2, 3) or not v["message"]:
            problems.append(f"log {v}")
    elif schema_name == "foxglove.SceneUpdate":
        for e in v["entities"]:
            missing = [k for k in ENTITY_LISTS if k not in e]
            if missing or e["frame_id"] != "map":
                problems.append(f"entity {e.get('id')} lacks {missing}")
    elif schema_name == "foxglove.FrameTransform":
        if v["parent_frame_id"] != "map" or set(v["rotation"]) != {"x", "y", "z", "w"}:
            problems.append(f"transform {v}")


def main(path):
    out = {"channels": {}, "summary": None, "ended": "clean", "problems": [], "messages": 0}
    with open(path, "rb") as f:
        try:
            summary = make_reader(f).get_summary()
        except Exception as e:  # noqa: BLE001 - any failure means no usable summary
            summary = None
            out["summary_error"] = str(e)
        if summary is not None:
            counts = summary.statistics.channel_message_counts
            out["summary"] = {
                "chunks": len(summary.chunk_indexes),
                "messages": summary.statistics.message_count,
                "per_topic": {},
            }
            for cid, ch in summary.channels.items():
                t = out["summary"]["per_topic"]
                t[ch.topic] = t.get(ch.topic, 0) + counts.get(cid, 0)
    # In file order: sorting by log time would wait for the whole file, and a killed
    # recorder's file ends in a cut.
    with open(path, "rb") as f:
        try:
            for schema, channel, message in NonSeekingReader(f, validate_crcs=True).iter_messages(log_time_order=False):
                key = f"{channel.topic} {channel.message_encoding}"
                c = out["channels"].setdefault(
                    key,
                    {
                        "topic": channel.topic,
                        "encoding": channel.message_encoding,
                        "schema": schema.name if schema else "",
                        "schema_encoding": schema.encoding if schema else "",
                        "type": channel.metadata.get("proxemap.type", ""),
                        "count": 0,
                    },
                )
                c["count"] += 1
                out["messages"] += 1
                if channel.message_encoding == "json":
                    try:
                        check(c["schema"], message.data, out["problems"])
                    except (ValueError, KeyError, TypeError) as e:
                        out["problems"].append(f"{key}: {e!r}")
        except EndOfFile:
            # What a killed recorder leaves: the records up to the last flush, then a cut.
            out["ended"] = "truncated"
    # Indexed reading by topic, as Foxglove does on a finished file.
    if summary is not None:
        with open(path, "rb") as f:
            out["indexed_alerts"] = sum(1 for _ in make_reader(f).iter_messages(topics=["/alerts"]))
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1])
