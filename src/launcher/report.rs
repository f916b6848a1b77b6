//! The end of a run, told: the node table (status, restarts, what each port published, received
//! and rejected) and what the run produced, with how to open it.

use std::collections::BTreeMap;
use std::path::Path;

use beamflow_messages::NodeStats;

use super::supervise::Outcome;
use crate::dataflow::Dataflow;

/// What the table is made of.
pub(super) struct Report<'a> {
    pub elapsed_s: f64,
    pub reason: &'a str,
    /// Width of the node id column.
    pub width: usize,
    /// Node id → kind label.
    pub kinds: &'a BTreeMap<String, String>,
    pub outcomes: &'a BTreeMap<String, Outcome>,
    /// Each node's last stats.
    pub stats: &'a BTreeMap<String, NodeStats>,
}

/// Prints the run's last line and the node table.
pub(super) fn print(r: &Report) {
    let width = r.width;
    println!(
        "beamflow: run finished after {:.1} s ({})",
        r.elapsed_s, r.reason
    );
    let kind_w = r.kinds.values().map(String::len).max().unwrap_or(4).max(4);
    println!(
        "  {:<width$}  {:<kind_w$}  {:<22} {:>8}  ports",
        "node", "kind", "status", "restarts"
    );
    for (id, kind) in r.kinds {
        let (status, restarts) = match r.outcomes.get(id) {
            Some(o) => (o.describe(), o.restarts().to_string()),
            None => ("external".to_owned(), "-".to_owned()),
        };
        println!(
            "  {id:<width$}  {kind:<kind_w$}  {status:<22} {restarts:>8}  {}",
            port_summary(r.stats.get(id))
        );
    }
}

/// Prints where each recorder's recording is and how to open it.
pub(super) fn print_recordings(df: &Dataflow, base: &Path) {
    for n in df
        .nodes
        .iter()
        .filter(|n| n.node.as_deref() == Some("mcap-recorder"))
    {
        if let Some(f) = n.params.get("path").and_then(|f| f.as_str()) {
            let f = base.join(f);
            println!(
                "beamflow: the MCAP recording is {}; read it with `mcap info {}`, Foxglove or Python's `mcap` (nodes/mcap-recorder/README.md)",
                f.display(),
                f.display()
            );
        }
    }
    for n in df
        .nodes
        .iter()
        .filter(|n| n.node.as_deref() == Some("rerun-mirror"))
    {
        if let Some(f) = n
            .params
            .get("sink")
            .and_then(|s| s.get("save"))
            .and_then(|f| f.as_str())
        {
            let f = base.join(f);
            // A long run is saved in parts (`FILE.part2.rrd`, …): opened together, one recording.
            let files: Vec<String> = (1..)
                .map(|n| beamflow_kit::recording_part(&f, n))
                .take_while(|part| part == &f || part.exists())
                .map(|part| part.display().to_string())
                .collect();
            let what = if files.len() == 1 {
                format!("the Rerun recording is {}", files[0])
            } else {
                format!(
                    "the Rerun recording is in {} parts: {}",
                    files.len(),
                    files.join(", ")
                )
            };
            println!(
                "beamflow: {what}; view it with `rerun {}` (pip install rerun-sdk==0.36.3)",
                files.join(" ")
            );
        }
    }
}

fn port_summary(stats: Option<&NodeStats>) -> String {
    let Some(stats) = stats else {
        return "(no stats)".to_owned();
    };
    stats
        .ports
        .iter()
        .map(|p| {
            let mut s = if p.direction == "output" {
                format!("{} → {} published", p.port, p.published)
            } else {
                format!("{} ← {} received", p.port, p.received)
            };
            if p.rejected > 0 {
                s.push_str(&format!(", {} rejected", p.rejected));
            }
            if p.lost > 0 {
                s.push_str(&format!(", {} lost", p.lost));
            }
            if let Some(age) = p.max_age_ms {
                let gap = p.longest_gap_ms;
                s.push_str(&match p.silences {
                    0 => format!(", never silent (longest gap {gap:.1} ms, max_age {age} ms)"),
                    n => format!(", silent {n}× (longest gap {gap:.0} ms, max_age {age} ms)"),
                });
            }
            s
        })
        .collect::<Vec<_>>()
        .join("; ")
}
