#!/usr/bin/env python3
"""A beamflow node written in Python that consumes `Target` samples and prints them.

Reads its input key from `BEAMFLOW_INPUT_TARGET`, checks the schema in the encoding, and
decodes the payload with plain `cbor2` (`pip install eclipse-zenoh cbor2`).
"""
import json
import os
import signal
import threading

import cbor2
import zenoh

SCHEMA = "beamflow/Target/v1"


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
    key = os.environ["BEAMFLOW_INPUT_TARGET"]
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    signal.signal(signal.SIGINT, lambda *_: done.set())
    rejected = 0

    def on_sample(sample):
        nonlocal rejected
        if str(sample.encoding).split(";", 1)[-1] != SCHEMA:
            rejected += 1
            return
        try:
            t = cbor2.loads(sample.payload.to_bytes())
        except Exception:  # a bad sample is an event, not a crash
            rejected += 1
            return
        h = t["header"]
        x, y, z = t["position"]
        if h["seq"] % 10 == 0:
            print(f"seq {h['seq']:5d}  t {h['stamp_ns'] / 1e9:7.3f} s  "
                  f"x {x:+.4f}  y {y:+.4f}  z {z:+.4f} m", flush=True)

    with zenoh.open(session_config()) as session:
        session.declare_subscriber(key, on_sample)
        done.wait()
    print(f"print_targets.py: stopped ({rejected} rejected)", flush=True)


if __name__ == "__main__":
    main()
