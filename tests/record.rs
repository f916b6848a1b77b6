//! End to end: `beamflow run FILE --record FILE.mcap` on the tracking loop, as real processes
//! over a real Zenoh scope, the recording read back with the `mcap` package's own Python reader
//! (`tests/py/mcap_read.py`), apart from the recorder's code.

mod common;

use std::collections::BTreeMap;
use std::time::Duration;

use common::*;

/// `node → port → published`, from the launcher's end-of-run table (`port → N published`).
fn published(stdout: &str, ids: &[&str]) -> BTreeMap<String, u64> {
    let mut out = BTreeMap::new();
    for line in stdout.lines() {
        let words: Vec<&str> = line.split_whitespace().collect();
        let Some(id) = words.first().filter(|w| ids.contains(w)) else {
            continue;
        };
        for part in line.split(';') {
            let w: Vec<&str> = part.split_whitespace().collect();
            if let Some(i) = w.iter().position(|x| *x == "→")
                && w.get(i + 2) == Some(&"published")
                && let Ok(n) = w[i + 1].parse::<u64>()
            {
                out.insert(format!("{id}/{}", w[i - 1]), n);
            }
        }
    }
    out
}

#[test]
fn a_recorded_tracking_run_reads_back_every_published_sample_with_its_schema() {
    let s = Scratch::new();
    let flow = s.write("flow.yaml", &shipped_dataflow_in(&s, "tracking.yaml"));
    let mcap = s.path("run.mcap");
    let mcap_arg = mcap.to_str().expect("utf-8");
    let live = s.path("live.rrd");
    let live_arg = format!("save:{}", live.display());
    let mut run = Running::start(
        &flow,
        &[
            "--for",
            "2s",
            "--timeout",
            "300s",
            "--record",
            mcap_arg,
            "--rerun",
            &live_arg,
        ],
    );
    assert_eq!(
        run.wait(Duration::from_secs(300)),
        Some(0),
        "{}",
        run.stderr()
    );
    let stdout = run.stdout();
    assert!(
        stdout.contains(&format!("the MCAP recording is {mcap_arg}")),
        "{stdout}"
    );
    let read: serde_json::Value =
        serde_json::from_slice(&python_tool("mcap_read.py", &[mcap.as_os_str()])).expect("json");
    let topics = read["topics"].as_object().expect("topics");

    // Every key a node published, recorded as often as its publisher says it published.
    let ids = ["plant", "pid", "tracker", "target", "evaluator"];
    let published = published(&stdout, &ids);
    assert!(published.len() >= 5, "{published:?}\n{stdout}");
    for (key, n) in &published {
        let got = topics
            .get(key)
            .map_or(0, |t| t["count"].as_u64().expect("count"));
        assert_eq!(got, *n, "{key}: recorded {got} of {n} published");
    }
    // The 1 kHz state: one per tick of the 2 s, plus the state at t = 0.
    let states = &topics["plant/state"];
    assert_eq!(states["count"], 2001, "{states}");
    for (topic, t) in topics {
        assert_eq!(t["message_encoding"], "cbor", "{topic}");
        assert_eq!(t["undecodable"], 0, "{topic}: {t}");
        assert_eq!(t["sequences_in_order"], true, "{topic}: {t}");
        assert_eq!(t["schema_encoding"], "jsonschema", "{topic}: {t}");
        assert_eq!(t["schema_has_properties"], true, "{topic}: {t}");
        let schema = t["schema"].as_str().expect("schema");
        assert!(
            schema.starts_with("beamflow/") && schema.ends_with("/v1"),
            "{schema}"
        );
        // The simulated stamp is the publish time of every message.
        assert_eq!(t["stamp_is_publish_time"], t["count"], "{topic}: {t}");
        assert_eq!(
            t["zenoh_key"].as_str(),
            Some(format!("tracking/{topic}").as_str())
        );
    }
    assert_eq!(states["schema"], "beamflow/JointState/v1");
    let first: Vec<u64> = states["publish_times"]
        .as_array()
        .expect("times")
        .iter()
        .map(|v| v.as_u64().expect("ns"))
        .collect();
    assert_eq!(first, [0, 1_000_000, 2_000_000, 3_000_000, 4_000_000]);

    // What produced it, and the summary section.
    assert_eq!(read["metadata"]["beamflow"]["namespace"], "tracking");
    assert_eq!(read["metadata"]["beamflow"]["time"], "lockstep");
    let attached = read["attachments"]["dataflow.yaml"]
        .as_str()
        .expect("attachment");
    assert_eq!(
        attached,
        std::fs::read_to_string(&flow).expect("flow"),
        "the dataflow file is attached"
    );
    let total: u64 = topics
        .values()
        .map(|t| t["count"].as_u64().expect("n"))
        .sum();
    assert_eq!(read["statistics"]["message_count"], total);
    assert_eq!(read["statistics"]["channel_count"], topics.len());
    assert!(read["chunk_indexes"].as_u64().expect("chunks") >= 1);
    // The recorder's own word agrees.
    assert!(
        stdout.contains("every key with a known publisher: recorded = published"),
        "{stdout}"
    );

    // `beamflow rerun`: the recording through the mirror's code draws what the live mirror
    // drew (the same rows and last values on the simulated timeline), read back with the
    // Rerun SDK.
    let converted = s.path("converted.rrd");
    let out = std::process::Command::new(beamflow())
        .arg("rerun")
        .arg(&mcap)
        .arg("--out")
        .arg(&converted)
        .output()
        .expect("beamflow rerun");
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{said}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        said.contains(&format!("{total} messages")) && said.contains("0 undecodable"),
        "{said}"
    );
    let last = |rrd: &std::path::Path| -> serde_json::Value {
        let arg = rrd.as_os_str();
        let prefixes = ["/plant/state/position", "/tracker/setpoint", "/pid/effort"];
        let mut args = vec![arg];
        args.extend(prefixes.iter().map(std::ffi::OsStr::new));
        serde_json::from_slice(&python_tool("rrd_last.py", &args)).expect("json")
    };
    let (was, now) = (last(&live), last(&converted));
    let entities = now.as_object().expect("entities");
    assert!(entities.len() >= 21, "7 joints × 3 streams: {now}");
    assert_eq!(
        was, now,
        "the converted recording draws what the live mirror drew"
    );
    for (e, v) in entities {
        if e.starts_with("/plant/state/position") {
            assert_eq!(v["sim_time_ns"], 2_000_000_000u64, "{e}: {v}");
        }
    }
    // A file that is not a recording: a clear error.
    let out = std::process::Command::new(beamflow())
        .arg("rerun")
        .arg(&flow)
        .output()
        .expect("beamflow rerun");
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("not a readable MCAP file"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
