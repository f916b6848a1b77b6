//! `beamflow graph`: the dataflow as a Mermaid flowchart (nodes, ports, schemas).

use crate::dataflow::Dataflow;

fn short(schema: &str) -> &str {
    // `beamflow/Target/v1` → `Target/v1`
    schema.strip_prefix("beamflow/").unwrap_or(schema)
}

/// The Mermaid text of `df`.
pub fn mermaid(df: &Dataflow) -> String {
    let mut out = String::from("flowchart LR\n");
    for n in &df.nodes {
        let shape = if n.external { ("[/", "/]") } else { ("[", "]") };
        out.push_str(&format!(
            "  {id}{open}\"<b>{id}</b><br/><i>{kind}</i>\"{close}\n",
            id = n.id,
            kind = n.kind_label(),
            open = shape.0,
            close = shape.1
        ));
    }
    for n in &df.nodes {
        for (port, input) in &n.inputs {
            let Some((src, output)) = input.from().split_once('/') else {
                continue;
            };
            let schema = df
                .node(src)
                .and_then(|s| s.output_schemas().get(output).cloned())
                .unwrap_or_else(|| "?".to_owned());
            out.push_str(&format!(
                "  {src} -->|\"{output} → {port}<br/>{}\"| {}\n",
                short(&schema),
                n.id
            ));
        }
    }
    // Outputs nobody in the file consumes (still published; the Rerun mirror sees them all).
    for n in &df.nodes {
        for (output, schema) in n.output_schemas() {
            let used = df.nodes.iter().any(|m| {
                m.inputs
                    .values()
                    .any(|i| i.from() == format!("{}/{output}", n.id))
            });
            if !used {
                let sink = format!("{}_{}_out", n.id, output.replace('-', "_"));
                out.push_str(&format!(
                    "  {sink}((\" \")):::sink\n  {} -.->|\"{output}<br/>{}\"| {sink}\n",
                    n.id,
                    short(&schema)
                ));
            }
        }
    }
    out.push_str("  classDef sink fill:none,stroke:none\n");
    out
}
