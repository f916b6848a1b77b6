#!/usr/bin/env python3
"""A beamflow node written in Python: a drop-in replacement of `target-motion` (circle mode).

It needs nothing of beamflow but its environment contract and plain CBOR
(`pip install eclipse-zenoh cbor2`). Put it in a dataflow in place of the built-in node:

    - id: target
      command: [python3, "{dataflow_dir}/../examples/python/target_circle.py"]
      outputs: { truth: beamflow/Target/v1 }
      params: { rate_hz: 50, center_m: [0.5, 0.0, 0.5], radius_m: 0.1, period_s: 5.0 }

Every other node keeps working unchanged: same key, same schema, same fields.
"""
import json
import math
import os
import signal
import time

import cbor2
import zenoh

ENCODING = "application/cbor;beamflow/Target/v1"


def session_config():
    # A closed scope (the default): a Zenoh config file with this node's credentials.
    path = os.environ.get("BEAMFLOW_ZENOH_CONFIG")
    if path:
        return zenoh.Config.from_file(path)
    config = zenoh.Config()
    connect = os.environ.get("BEAMFLOW_ZENOH_CONNECT")
    if connect:
        config.insert_json5("mode", '"peer"')
        config.insert_json5("connect/endpoints", json.dumps(connect.split(",")))
        config.insert_json5("scouting/multicast/enabled", "false")
    return config


def main():
    params = json.loads(os.environ.get("BEAMFLOW_PARAMS", "{}") or "{}")
    rate_hz = float(params.get("rate_hz", 50.0))
    cx, cy, cz = params.get("center_m", [0.5, 0.0, 0.5])
    r = float(params.get("radius_m", 0.1))
    period_s = float(params.get("period_s", 5.0))
    key = os.environ["BEAMFLOW_OUTPUT_TRUTH"]

    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))

    w = 2 * math.pi / period_s
    with zenoh.open(session_config()) as session:
        publisher = session.declare_publisher(key, encoding=zenoh.Encoding(ENCODING))
        print(f"target_circle.py: publishing on {key} at {rate_hz} Hz", flush=True)
        start = time.monotonic()
        k = 0
        while not stop:
            t = k / rate_hz
            th = math.pi / 2 + w * t  # the report's circle starts at the top
            sample = {
                "header": {"seq": k, "stamp_ns": round(t * 1e9), "frame": "world"},
                "position": [cx + r * math.cos(th), cy, cz + r * math.sin(th)],
                "velocity": [-r * w * math.sin(th), 0.0, r * w * math.cos(th)],
            }
            publisher.put(cbor2.dumps(sample))
            k += 1
            delay = start + k / rate_hz - time.monotonic()
            if delay > 0:
                time.sleep(delay)


if __name__ == "__main__":
    main()
