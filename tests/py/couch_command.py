"""A `command:` node that commands the couch (a fault injection for the tests): after
DELAY_S seconds of wall time it publishes a `beamflow/JointSetpoint/v1` with the six couch
joints Q on its `command` output, five times 0.2 s apart (a late subscriber still gets one),
then waits to be stopped.

usage: python couch_command.py DELAY_S Q1,Q2,Q3,Q4,Q5,Q6
"""

import json
import os
import signal
import sys
import threading
import time

import cbor2
import zenoh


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
    delay, q = float(sys.argv[1]), [float(v) for v in sys.argv[2].split(",")]
    key = os.environ["BEAMFLOW_OUTPUT_COMMAND"]
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    signal.signal(signal.SIGINT, lambda *_: done.set())
    with zenoh.open(session_config()) as session:
        pub = session.declare_publisher(
            key, encoding=zenoh.Encoding("application/cbor;beamflow/JointSetpoint/v1")
        )
        if done.wait(delay):
            return
        for seq in range(5):
            msg = {
                "header": {"seq": seq, "stamp_ns": 0, "frame": "couch"},
                "position": q,
                "velocity": [0.0] * len(q),
            }
            pub.put(cbor2.dumps(msg))
            print(f"couch_command.py: couch commanded to {q}", flush=True)
            if done.wait(0.2):
                return
        done.wait()


if __name__ == "__main__":
    main()
