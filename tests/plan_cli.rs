//! `beamflow plan` as a user runs it: a node set for the report's arm in the shipped room,
//! written as YAML, with the rejections counted by reason; bad arguments are an error.

mod common;

use common::{Scratch, beamflow_cmd};

fn repo(path: &str) -> String {
    format!("{}/{path}", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn plan_writes_reachable_clear_nodes_and_counts_the_rejections() {
    let s = Scratch::new();
    let out = s.path("plans/nodes.yaml");
    let (model, room) = (
        repo("models/lbr-iiwa-report.yaml"),
        repo("rooms/cyberknife.yaml"),
    );
    let run = beamflow_cmd(&[
        "plan",
        "--model",
        &model,
        "--room",
        &room,
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(stdout.contains("nodes kept in 3 paths"), "{stdout}");
    let set: serde_yaml_ng::Value =
        serde_yaml_ng::from_str(&std::fs::read_to_string(&out).expect("the node set"))
            .expect("yaml");
    let nodes = set["nodes"].as_sequence().expect("nodes");
    let rejected = set["rejected"].as_sequence().expect("rejected");
    let tried = set["tried"].as_u64().expect("tried") as usize;
    assert!(nodes.len() >= 10, "{} nodes", nodes.len());
    assert_eq!(nodes.len() + rejected.len(), tried);
    for n in nodes {
        let clearance = n["clearance_m"].as_f64().expect("clearance");
        assert!(clearance >= 0.05, "{n:?}");
        assert_eq!(n["q_rad"].as_sequence().expect("q").len(), 6);
    }
    for r in rejected {
        let why = r["reason"].as_str().expect("reason");
        assert!(
            ["unreachable", "joint_limit", "collision"].contains(&why),
            "{why}"
        );
    }
    let bad = beamflow_cmd(&[
        "plan",
        "--model",
        &model,
        "--room",
        &room,
        "--target-m",
        "1,2",
    ]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--target-m"));
}
