"""Reads a robot-agent recording with the official `mcap` reader and decodes its images
with PyPI `rosbags` from the recording's own `ros2msg` schema (not rosbags' built-in
types), as Foxglove or `ros2 bag` would. Prints one JSON object: per topic, the message
count, schema name and encodings, and for image topics every image's (encoding, width,
height, step, data length, frame_id)."""
import json
import sys

from mcap.reader import make_reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

SEP = "=" * 80 + "\n"


def register(ts, name, text):
    """rosbag2's concatenated definition: the message, then `MSG: pkg/Name` sections."""
    parts = text.split(SEP)
    types = dict(get_types_from_msg(parts[0], name))
    for part in parts[1:]:
        head, body = part.split("\n", 1)
        sub = head.removeprefix("MSG: ").strip()
        if "/msg/" not in sub:
            sub = sub.replace("/", "/msg/", 1)
        types.update(get_types_from_msg(body, sub))
    ts.register(types)


def main():
    ts = get_typestore(Stores.EMPTY)
    topics = {}
    with open(sys.argv[1], "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            t = topics.setdefault(channel.topic, {
                "count": 0, "schema": schema.name, "schema_encoding": schema.encoding,
                "message_encoding": channel.message_encoding, "images": []})
            t["count"] += 1
            if channel.message_encoding == "cdr":
                if schema.name not in ts.types:
                    register(ts, schema.name, schema.data.decode())
                m = ts.deserialize_cdr(message.data, schema.name)
                t["images"].append([m.encoding, m.width, m.height, m.step, len(m.data), m.header.frame_id])
    print(json.dumps(topics))


if __name__ == "__main__":
    main()
