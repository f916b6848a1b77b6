//! Issue 17: the ROS 2 bridge on a live run, read by a ROS 2 program's means: plain
//! `eclipse-zenoh` and `rosbags`' CDR deserialisers for ROS 2 Jazzy (`tests/py/ros2_bridge_check.py`).
//! Every bridged scan, odometry sample and map decodes to the values of its CBOR original; each
//! sample carries rmw_zenoh's 33-byte attachment; the keys and the liveliness tokens have
//! rmw_zenoh's layout with the type hashes rosbags computes; a `/cmd_vel` put in rmw_zenoh form
//! moves the simulated base; `/joint_states` CDR from the bridge's code decodes to its input.

mod common;

use std::time::Duration;

use beamflow_kit::Harness;
use beamflow_messages::{Header, JointState};
use beamflow_node_ros2_bridge::{Bridge, BridgeIn, BridgeOut};
use common::*;

fn joint_state_vectors(s: &Scratch) -> (std::path::PathBuf, JointState) {
    let js = JointState {
        header: Header::new(2_500_000_001, "world"),
        position: vec![0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 0.7],
        velocity: vec![0.0, 1.0, 0.0, -1.0, 0.0, 0.5, 0.0],
        effort: vec![1.5, -2.5, 3.5, 0.0, 0.0, 0.0, -0.25],
        safety: None,
    };
    let mut h = Harness::new(Bridge::new(
        vec!["a1".into(), "a2".into()],
        "base_footprint",
    ));
    let out = h.input(BridgeIn::Joints(js.clone()));
    let Some(BridgeOut::Ros(_, cdr)) = out.first() else {
        panic!("{out:?}");
    };
    let hex: String = cdr.iter().map(|b| format!("{b:02x}")).collect();
    let path = s.write(
        "vectors.json",
        &serde_json::json!([{ "cdr": hex }]).to_string(),
    );
    (path, js)
}

#[test]
fn a_ros2_program_reads_the_bridged_topics_and_drives_the_base_through_cmd_vel() {
    let s = Scratch::new();
    let root = env!("CARGO_MANIFEST_DIR");
    let world = format!("{root}/worlds/house.yaml");
    let file = s.write(
        "bridge.yaml",
        &format!(
            "namespace: rosb\nnodes:\n  - id: base\n    node: base-plant\n    params: {{ world: {world}, time: realtime }}\n    inputs: {{ cmd_vel: bridge/cmd_vel }}\n  - id: lidar\n    node: lidar-sim\n    params: {{ world: {world}, seed: 3 }}\n    inputs: {{ pose: base/truth }}\n  - id: mapper\n    node: grid-mapper\n    params: {{ initial_pose: [0.7, 3.1, 0.0], update_min_m: 0.0, update_min_rad: 0.0 }}\n    inputs: {{ scan: lidar/scan, odom: base/odom }}\n  - id: bridge\n    node: ros2-bridge\n    inputs: {{ scan: lidar/scan, map: mapper/map, odom: base/odom, pose: mapper/pose }}\n"
        ),
    );
    let (vectors, js) = joint_state_vectors(&s);
    let mut run = Running::start(&file, &["--timeout", "120s"]);
    // The ROS 2 programs' credentials in the (default) closed scope.
    let endpoint = run.config_of("ros2").into_os_string();
    run.wait_started(4);
    std::thread::sleep(Duration::from_secs(2));
    let out = python_tool(
        "ros2_bridge_check.py",
        &[
            endpoint.as_os_str(),
            "rosb".as_ref(),
            "4".as_ref(),
            vectors.as_os_str(),
        ],
    );
    run.signal(libc::SIGINT);
    assert_eq!(
        run.wait(Duration::from_secs(60)),
        Some(0),
        "{}",
        run.stderr()
    );
    let r: serde_json::Value = serde_json::from_slice(&out).expect("report");
    println!(
        "bridged {}, compared with their originals {}, tf {}, /cmd_vel moved {} odometry samples, tokens {}",
        r["counts"],
        r["mismatches"]["compared"],
        r["mismatches"]["tf_frames"],
        r["cmd_vel_moved_odom_samples"],
        r["tokens"].as_array().map_or(0, |t| t.len())
    );
    assert_eq!(
        r["errors"],
        serde_json::json!([]),
        "rosbags decoded every sample"
    );
    // Every sample compared with its original, and none differs.
    let m = &r["mismatches"];
    assert_eq!(m["differences"], serde_json::json!([]), "{m}");
    for (topic, at_least) in [("scan", 10), ("odom", 100), ("map", 1)] {
        // (/tf carries the odometry's transforms and the mapper's: compared below.)
        let (got, compared) = (
            r["counts"][topic].as_u64().expect("count"),
            m["compared"][topic].as_u64().expect("compared"),
        );
        assert!(
            compared >= at_least,
            "{topic}: {compared} compared of {got}"
        );
        assert!(
            got - compared <= 2,
            "{topic}: {got} bridged, {compared} matched an original"
        );
    }
    assert!(
        m["tf_frames"]["odom->base_footprint"].as_u64() > Some(100),
        "{m}"
    );
    assert!(m["tf_frames"]["map->odom"].as_u64() >= Some(10), "{m}");
    assert!(
        m["compared"]["tf"].as_u64() > Some(100),
        "odom → base_footprint against the odometry: {m}"
    );
    // Keys: <domain>/<topic>/<dds type>/<the type hash rosbags computes>.
    for (topic, dds) in [
        ("scan", "sensor_msgs::msg::dds_::LaserScan_"),
        ("map", "nav_msgs::msg::dds_::OccupancyGrid_"),
        ("odom", "nav_msgs::msg::dds_::Odometry_"),
        ("tf", "tf2_msgs::msg::dds_::TFMessage_"),
    ] {
        let hash = r["type_hashes"][topic].as_str().expect("hash");
        assert_eq!(r["keys"][topic], format!("0/{topic}/{dds}/{hash}"));
        // The attachment: seq (i64 LE) counting from 1, a source time, 16, a 16-byte GID.
        let atts: Vec<Vec<u8>> = r["attachments"][topic]
            .as_array()
            .expect("attachments")
            .iter()
            .map(|h| {
                let h = h.as_str().expect("hex");
                (0..h.len())
                    .step_by(2)
                    .map(|i| u8::from_str_radix(&h[i..i + 2], 16).expect("hex"))
                    .collect()
            })
            .collect();
        let seqs: Vec<i64> = atts
            .iter()
            .map(|a| {
                assert_eq!(a.len(), 33, "{topic}: {a:?}");
                assert_eq!(a[16], 16, "{topic}: the GID's length");
                let t = i64::from_le_bytes(a[8..16].try_into().expect("8"));
                assert!(
                    t > 1_600_000_000_000_000_000,
                    "{topic}: a wall-clock source time"
                );
                i64::from_le_bytes(a[..8].try_into().expect("8"))
            })
            .collect();
        assert!(
            seqs.windows(2).all(|w| w[1] == w[0] + 1),
            "{topic}: {seqs:?}"
        );
    }
    // Liveliness, rmw_zenoh's layout: 9 parts for the node, 13 for its publishers and its
    // subscription, the names mangled (`/` → `%`), the type hash in part 11.
    let tokens: Vec<Vec<String>> = r["tokens"]
        .as_array()
        .expect("tokens")
        .iter()
        .map(|t| {
            t.as_str()
                .expect("token")
                .split('/')
                .map(str::to_owned)
                .collect()
        })
        .collect();
    let find = |kind: &str, topic: Option<&str>| {
        tokens.iter().find(|t| {
            t[0] == "@ros2_lv"
                && t[1] == "0"
                && t[5] == kind
                && t[8] == "beamflow_bridge"
                && topic.is_none_or(|n| t.get(9).is_some_and(|x| x == n))
        })
    };
    let node = find("NN", None).expect("the node's token");
    assert_eq!(
        (node.len(), &node[6], &node[7]),
        (9, &"%".to_owned(), &"%".to_owned())
    );
    for (kind, topic, hash) in [
        ("MP", "%scan", "scan"),
        ("MP", "%map", "map"),
        ("MP", "%odom", "odom"),
        ("MP", "%tf", "tf"),
        ("MS", "%cmd_vel", "cmd_vel"),
    ] {
        let t = find(kind, Some(topic)).unwrap_or_else(|| panic!("{kind} {topic}: {tokens:?}"));
        assert_eq!(t.len(), 13, "{t:?}");
        assert_eq!(
            t[11],
            r["type_hashes"][hash].as_str().expect("hash"),
            "{t:?}"
        );
        assert_eq!(t[2], node[2], "one session");
    }
    // /cmd_vel from the ROS side moved the base; the garbage sample was counted.
    assert!(r["cmd_vel_moved_odom_samples"].as_u64() > Some(10), "{r}");
    let stdout = run.stdout();
    assert!(
        stdout.contains("\"bad_cmd_vel\":1") && stdout.contains("\"cmd_vel\":20"),
        "{stdout}"
    );
    // /joint_states: the bridge's CDR, decoded by rosbags, is its input.
    let j = &r["joint_states"][0];
    assert_eq!(j["stamp_ns"], 2_500_000_001u64);
    assert_eq!(j["frame"], "world");
    assert_eq!(
        j["name"],
        serde_json::json!([
            "a1", "a2", "joint_3", "joint_4", "joint_5", "joint_6", "joint_7"
        ])
    );
    assert_eq!(j["position"], serde_json::json!(js.position));
    assert_eq!(j["velocity"], serde_json::json!(js.velocity));
    assert_eq!(j["effort"], serde_json::json!(js.effort));
}
