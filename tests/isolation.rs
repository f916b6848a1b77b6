//! End to end: two copies of one dataflow, same namespace, same keys, run at the same time in
//! their own Zenoh scopes and never see each other's messages.

mod common;

use std::collections::HashSet;
use std::time::Duration;

use common::*;

fn flow(s: &Scratch, name: &str, position: [f64; 3]) -> std::path::PathBuf {
    let out = s.path(&format!("{name}.jsonl"));
    s.write(
        &format!("{name}.yaml"),
        &format!(
            r#"
namespace: twin
nodes:
  - id: target
    node: target-motion
    params: {{ rate_hz: 100, motion: {{ mode: static, position_m: {position:?} }} }}
  - id: probe
    command: ["{{probe}}", "{}"]
    inputs: {{ target: target/truth }}
"#,
            out.display()
        ),
    )
}

#[test]
fn two_runs_of_the_same_dataflow_do_not_cross_talk() {
    let s = Scratch::new();
    let (pa, pb) = ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
    let mut a = Running::start(&flow(&s, "a", pa), &["--for", "4s", "--timeout", "60s"]);
    let mut b = Running::start(&flow(&s, "b", pb), &["--for", "4s", "--timeout", "60s"]);
    assert_ne!(a.endpoint(), b.endpoint());
    assert_eq!(a.wait(Duration::from_secs(60)), Some(0));
    assert_eq!(b.wait(Duration::from_secs(60)), Some(0));
    for (name, own) in [("a", pa), ("b", pb)] {
        let samples = read_jsonl(&s.path(&format!("{name}.jsonl")));
        assert!(samples.len() > 200, "{name}: {} samples", samples.len());
        let mut seqs = HashSet::new();
        for smp in &samples {
            assert_eq!(smp["key"], "twin/target/truth");
            assert_eq!(
                vec3(&smp["value"]["position"]),
                own,
                "{name} saw the other run"
            );
            let seq = smp["value"]["header"]["seq"].as_u64().expect("seq");
            assert!(
                seqs.insert(seq),
                "{name}: seq {seq} twice: two publishers on one key"
            );
        }
    }
}
