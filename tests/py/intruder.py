"""An intruder on another host of a closed scope (tests/multihost.rs): what can it join, read
and put? Prints one JSON object.

- "stranger": a Zenoh client with no credentials; "wrong_key": the daemon's user name with a
  password derived from a key that is not the machine's. Each is `true` if its session opened.
- "daemon": the machine daemon's own credentials (derived from KEY as `launcher/keys.rs` does:
  HMAC-SHA256 of "beamflow daemon <machine>", first 128 bits as hex): how many samples of the
  patient's target and of the arm's state it receives in WINDOW_S, and it puts PUTS samples
  of garbage (not CBOR) on the PID's `effort` key.
- "pid": the control, with the PID's own config file: the same counts and puts (the plant
  counts what reaches it as rejected, so the test can fail).

usage: python intruder.py ENDPOINT NAMESPACE MACHINE KEY_FILE WRONG_KEY_FILE PID_CONFIG
"""

import hashlib
import hmac
import json
import sys
import time

import zenoh

WINDOW_S = 2.0
PUTS = 20


def client(endpoint, user=None, password=None):
    c = {
        "mode": "client",
        "connect": {"endpoints": [endpoint], "timeout_ms": 1000, "exit_on_failure": True},
        "scouting": {"multicast": {"enabled": False}},
    }
    if user is not None:
        c["transport"] = {"auth": {"usrpwd": {"user": user, "password": password}}}
    return zenoh.Config.from_json5(json.dumps(c))


def daemon_password(key_file, machine):
    key = bytes.fromhex(open(key_file).read().strip())
    label = f"beamflow daemon {machine}".encode()
    return hmac.new(key, label, hashlib.sha256).hexdigest()[:32]


def opens(config):
    try:
        zenoh.open(config).close()
        return True
    except Exception:  # noqa: BLE001 - any refusal is the answer
        return False


def probe(config, ns):
    """Counts what it receives of the target and the state, and puts bad efforts."""
    with zenoh.open(config) as s:
        got = {"target": 0, "state": 0}

        def counter(name):
            def on(_sample):
                got[name] += 1

            return on

        subs = [
            s.declare_subscriber(f"{ns}/target/observed", counter("target")),
            s.declare_subscriber(f"{ns}/plant/state", counter("state")),
        ]
        enc = zenoh.Encoding("application/cbor;beamflow/JointEffort/v1")
        for _ in range(PUTS):
            s.put(f"{ns}/pid/effort", b"\xff\x00 not cbor", encoding=enc)
            time.sleep(0.01)
        time.sleep(WINDOW_S)
        for sub in subs:
            sub.undeclare()
        return got


def main():
    endpoint, ns, machine, key_file, wrong_key_file, pid_config = sys.argv[1:7]
    user = f"daemon.{machine}"
    pid = zenoh.Config.from_file(pid_config)  # before the run ends and the daemon removes it
    out = {
        "stranger": opens(client(endpoint)),
        "wrong_key": opens(client(endpoint, user, daemon_password(wrong_key_file, machine))),
        "daemon": probe(client(endpoint, user, daemon_password(key_file, machine)), ns),
        "pid": probe(pid, ns),
    }
    print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
