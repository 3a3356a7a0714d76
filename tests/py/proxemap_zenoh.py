"""What the Python clients in tests/py share: a client session on one endpoint, and a
JSON query of a hub key retried until it answers."""
import json
import time

import zenoh


def client(endpoint, timestamping=False):
    """A client-mode session connected to `endpoint`, multicast scouting off (with
    `timestamping`, as rmw_zenoh's sessions run: transient-local publishers need it)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if timestamping:
        conf.insert_json5("timestamping/enabled", "true")
    return zenoh.open(conf)


def get_json(session, selector, tries=50):
    """The first JSON reply to `selector` (asked with `?format=json` by the caller), retried
    every 0.2 s; raises SystemExit when none came."""
    for _ in range(tries):
        for r in session.get(selector, timeout=3.0):
            if r.ok is not None:
                assert str(r.ok.encoding).startswith("application/json"), r.ok.encoding
                return json.loads(r.ok.payload.to_bytes())
        time.sleep(0.2)
    raise SystemExit(f"no reply to {selector}")
