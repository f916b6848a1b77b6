"""The ROS 2 side of the bridge test (tests/ros2_bridge.rs), with plain `eclipse-zenoh` and
`rosbags`' CDR deserialisers for ROS 2 Jazzy: joins a run's Zenoh scope, reads the bridged
topics and their CBOR originals for SECONDS, puts `/cmd_vel` in rmw_zenoh form, reads the
liveliness tokens, decodes the JointState CDR of VECTORS (hex), and prints one JSON report.

usage: python ros2_bridge_check.py ENDPOINT NAMESPACE SECONDS VECTORS.json
"""

import json
import math
import os
import struct
import sys
import threading
import time

import cbor2
import zenoh
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
TOPICS = {
    "scan": "sensor_msgs/msg/LaserScan",
    "map": "nav_msgs/msg/OccupancyGrid",
    "odom": "nav_msgs/msg/Odometry",
    "tf": "tf2_msgs/msg/TFMessage",
}
ORIGINALS = {"scan": "lidar/scan", "map": "mapper/map", "odom": "base/odom", "pose": "mapper/pose"}


def stamp_ns(h):
    return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec


def dds(typename):
    pkg, _, name = typename.split("/")
    return f"{pkg}::msg::dds_::{name}_"


def main():
    endpoint, ns, seconds, vectors = sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4]
    if os.path.isfile(endpoint):
        # A closed scope: the Zenoh config file with the ROS 2 programs' credentials.
        config = zenoh.Config.from_file(endpoint)
    else:
        config = zenoh.Config()
        config.insert_json5("mode", '"peer"')
        config.insert_json5("connect/endpoints", json.dumps([endpoint]))
        config.insert_json5("scouting/multicast/enabled", "false")
    lock = threading.Lock()
    ros = {t: [] for t in TOPICS}
    orig = {k: [] for k in ORIGINALS}
    report = {"keys": {}, "attachments": {}, "errors": []}

    def on_ros(sample):
        key = str(sample.key_expr)
        topic = key.split("/")[1]
        att = sample.attachment.to_bytes() if sample.attachment is not None else b""
        try:
            msg = TS.deserialize_cdr(sample.payload.to_bytes(), TOPICS[topic])
        except Exception as e:  # a payload rosbags cannot read is the finding
            with lock:
                report["errors"].append(f"{key}: {e}")
            return
        with lock:
            ros[topic].append(msg)
            report["keys"][topic] = key
            report["attachments"].setdefault(topic, []).append(att.hex())

    def on_orig(name):
        def cb(sample):
            with lock:
                orig[name].append(cbor2.loads(sample.payload.to_bytes()))
        return cb

    with zenoh.open(config) as session:
        subs = [session.declare_subscriber(f"0/{t}/**", on_ros) for t in TOPICS]
        subs += [session.declare_subscriber(f"{ns}/{k}", on_orig(n)) for n, k in ORIGINALS.items()]
        time.sleep(seconds)
        # /cmd_vel as rmw_zenoh puts it: forward 0.15 m/s for 2 s at 10 Hz.
        twist_t = TS.types["geometry_msgs/msg/Twist"]
        vec = TS.types["geometry_msgs/msg/Vector3"]
        twist = twist_t(linear=vec(x=0.15, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.0))
        cdr = TS.serialize_cdr(twist, "geometry_msgs/msg/Twist")
        key = f"0/cmd_vel/{dds('geometry_msgs/msg/Twist')}/{TS.hash_rihs01('geometry_msgs/msg/Twist')}"
        pub = session.declare_publisher(key)
        with lock:
            n_odom = len(orig["odom"])
        for seq in range(20):
            att = struct.pack("<qq", seq + 1, time.time_ns()) + bytes([16]) + bytes(16)
            pub.put(bytes(cdr), attachment=att)
            time.sleep(0.1)
        pub.put(b"\x00\x01\x00\x00garbage", attachment=bytes(33))  # counted, not a panic
        time.sleep(0.5)
        tokens = [str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/0/**") if r.ok]
        for s in subs:
            s.undeclare()
    with lock:
        moved = [o for o in orig["odom"][n_odom:] if o["v"] > 0.1]
        report["cmd_vel_moved_odom_samples"] = len(moved)
        report["tokens"] = tokens
        report["type_hashes"] = {t: TS.hash_rihs01(n) for t, n in TOPICS.items()}
        report["type_hashes"]["cmd_vel"] = TS.hash_rihs01("geometry_msgs/msg/Twist")
        report["type_hashes"]["joint_states"] = TS.hash_rihs01("sensor_msgs/msg/JointState")
        report["counts"] = {t: len(v) for t, v in ros.items()}
        report["original_counts"] = {t: len(v) for t, v in orig.items()}
        report["mismatches"] = compare(ros, orig)
    # The JointState vectors: CDR made by the bridge's code, decoded here.
    js = []
    for v in json.load(open(vectors)):
        m = TS.deserialize_cdr(bytes.fromhex(v["cdr"]), "sensor_msgs/msg/JointState")
        js.append({
            "stamp_ns": stamp_ns(m.header), "frame": m.header.frame_id, "name": list(m.name),
            "position": m.position.tolist(), "velocity": m.velocity.tolist(),
            "effort": m.effort.tolist(),
        })
    report["joint_states"] = js
    print(json.dumps(report))


def compare(ros, orig):
    """Every bridged sample against the CBOR original with its stamp: the count of samples
    compared and the list of differences."""
    out = {"compared": {}, "differences": []}
    diff = out["differences"].append
    scans = {o["header"]["stamp_ns"]: o for o in orig["scan"]}
    n = 0
    for m in ros["scan"]:
        o = scans.get(stamp_ns(m.header))
        if o is None:
            continue
        n += 1
        r = [float(x) for x in m.ranges]
        if len(r) != len(o["ranges"]) or any(
            not (a == b or (a != a and b != b)) for a, b in zip(r, o["ranges"])
        ):
            diff(f"scan {stamp_ns(m.header)}: ranges")
        if m.header.frame_id != o["header"]["frame"] or abs(m.angle_increment - o["angle_increment"]) > 1e-6:
            diff(f"scan {stamp_ns(m.header)}: geometry")
    out["compared"]["scan"] = n
    odoms = {o["header"]["stamp_ns"]: o for o in orig["odom"]}
    n = 0
    for m in ros["odom"]:
        o = odoms.get(stamp_ns(m.header))
        if o is None:
            continue
        n += 1
        p = m.pose.pose
        yaw = 2.0 * math.atan2(p.orientation.z, p.orientation.w)
        if abs(p.position.x - o["x"]) > 1e-12 or abs(p.position.y - o["y"]) > 1e-12:
            diff(f"odom {stamp_ns(m.header)}: position")
        if abs(math.remainder(yaw - o["theta"], 2 * math.pi)) > 1e-9:
            diff(f"odom {stamp_ns(m.header)}: yaw")
        if abs(m.twist.twist.linear.x - o["v"]) > 1e-12 or m.child_frame_id != "base_footprint":
            diff(f"odom {stamp_ns(m.header)}: twist or child frame")
    out["compared"]["odom"] = n
    maps = {o["header"]["stamp_ns"]: o for o in orig["map"]}
    n = 0
    for m in ros["map"]:
        o = maps.get(stamp_ns(m.header))
        if o is None:
            continue
        n += 1
        data = bytes(m.data.astype("int8").tobytes())
        if (m.info.width, m.info.height) != (o["width"], o["height"]) or data != bytes(o["data"]):
            diff(f"map {stamp_ns(m.header)}: cells")
        if abs(m.info.resolution - o["resolution"]) > 1e-6 or abs(m.info.origin.position.x - o["origin"]["x"]) > 1e-12:
            diff(f"map {stamp_ns(m.header)}: geometry")
    out["compared"]["map"] = n
    frames = {}
    n = 0
    for m in ros["tf"]:
        for t in m.transforms:
            name = f"{t.header.frame_id}->{t.child_frame_id}"
            frames[name] = frames.get(name, 0) + 1
            if name != "odom->base_footprint":
                continue
            o = odoms.get(stamp_ns(t.header))
            if o is None:
                continue
            n += 1
            tr, q = t.transform.translation, t.transform.rotation
            yaw = 2.0 * math.atan2(q.z, q.w)
            if abs(tr.x - o["x"]) > 1e-12 or abs(tr.y - o["y"]) > 1e-12 or tr.z != 0.0:
                diff(f"tf {stamp_ns(t.header)}: translation")
            if abs(math.remainder(yaw - o["theta"], 2 * math.pi)) > 1e-9:
                diff(f"tf {stamp_ns(t.header)}: rotation")
    out["compared"]["tf"] = n
    out["tf_frames"] = frames
    return out


if __name__ == "__main__":
    main()
