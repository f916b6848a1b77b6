//! `beamflow check`: every mistake a user can make in a dataflow file, found before anything
//! starts, each with its line and column and a hint.

use std::collections::HashMap;
use std::path::Path;

use crate::dataflow::{Dataflow, base_dir, parse_duration, resolve_program};
use crate::kinds;
use crate::yaml_pos::{Pos, Positions};

/// One problem in a dataflow file.
#[derive(Debug, Clone, PartialEq)]
pub struct Diagnostic {
    /// Where, if known.
    pub pos: Option<Pos>,
    /// What is wrong.
    pub message: String,
    /// How to fix it.
    pub hint: Option<String>,
}

impl Diagnostic {
    fn new(pos: Option<Pos>, message: impl Into<String>) -> Self {
        Self {
            pos,
            message: message.into(),
            hint: None,
        }
    }

    fn hint(mut self, hint: impl Into<String>) -> Self {
        self.hint = Some(hint.into());
        self
    }

    /// `file:line:col: error: message` and an indented hint line.
    pub fn render(&self, file: &str) -> String {
        let at = match self.pos {
            Some(p) => format!("{file}:{p}"),
            None => file.to_owned(),
        };
        let mut out = format!("{at}: error: {}", self.message);
        if let Some(h) = &self.hint {
            out.push_str(&format!("\n  hint: {h}"));
        }
        out
    }
}

/// Reads and checks the file at `path`: the dataflow if it is valid, else every problem found.
pub fn load(path: &Path) -> Result<Dataflow, Vec<Diagnostic>> {
    let source = std::fs::read_to_string(path)
        .map_err(|e| vec![Diagnostic::new(None, format!("cannot read the file: {e}"))])?;
    check_source(&source, &base_dir(path))
}

/// Checks a dataflow given as text; `base` is the folder `command:` paths are relative to.
pub fn check_source(source: &str, base: &Path) -> Result<Dataflow, Vec<Diagnostic>> {
    let dataflow: Dataflow = serde_yaml_ng::from_str(source).map_err(|e| {
        let pos = e.location().map(|l| Pos {
            line: l.line(),
            col: l.column(),
        });
        // serde_yaml_ng appends " at line L column C" to its message; the position is ours.
        let mut message = e.to_string();
        if let Some(cut) = message.find(" at line ") {
            message.truncate(cut);
        }
        let hint = if message.contains("unknown field") {
            "remove or rename the field; the expected ones are listed above"
        } else if message.contains("missing field") {
            "add the field"
        } else {
            "fix the YAML syntax at this point"
        };
        vec![Diagnostic::new(pos, message).hint(hint)]
    })?;
    let positions = Positions::of(source);
    let problems = semantic_checks(&dataflow, &positions, base);
    if problems.is_empty() {
        Ok(dataflow)
    } else {
        Err(problems)
    }
}

fn valid_chunk(s: &str) -> bool {
    !s.is_empty()
        && !s.starts_with('@')
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
}

/// The closest of `candidates` to `word` (edit distance ≤ 3), for "did you mean" hints.
fn closest<'a>(word: &str, candidates: impl IntoIterator<Item = &'a str>) -> Option<&'a str> {
    fn distance(a: &str, b: &str) -> usize {
        let b: Vec<char> = b.chars().collect();
        let mut row: Vec<usize> = (0..=b.len()).collect();
        for (i, ca) in a.chars().enumerate() {
            let mut prev = row[0];
            row[0] = i + 1;
            for (j, &cb) in b.iter().enumerate() {
                let cur = row[j + 1];
                row[j + 1] = (prev + usize::from(ca != cb)).min(row[j] + 1).min(cur + 1);
                prev = cur;
            }
        }
        row[b.len()]
    }
    candidates
        .into_iter()
        .map(|c| (distance(word, c), c))
        .filter(|(d, _)| *d <= 3)
        .min_by_key(|(d, _)| *d)
        .map(|(_, c)| c)
}

fn did_you_mean<'a>(word: &str, candidates: impl IntoIterator<Item = &'a str> + Clone) -> String {
    let list: Vec<&str> = candidates.clone().into_iter().collect();
    match closest(word, candidates) {
        Some(c) => format!("did you mean `{c}`? (one of: {})", list.join(", ")),
        None if list.is_empty() => "there are none".to_owned(),
        None => format!("one of: {}", list.join(", ")),
    }
}

fn semantic_checks(df: &Dataflow, pos: &Positions, base: &Path) -> Vec<Diagnostic> {
    let mut out = Vec::new();
    if !valid_chunk(&df.namespace) {
        out.push(
            Diagnostic::new(
                pos.value("namespace"),
                format!("namespace `{}` is not a valid key segment", df.namespace),
            )
            .hint("use letters, digits, `_` and `-` only"),
        );
    }
    if let Some(d) = &df.duration
        && let Err(e) = parse_duration(d)
    {
        out.push(Diagnostic::new(pos.value("duration"), e));
    }
    if let Some(z) = &df.zenoh {
        let p = base.join(z);
        if !p.is_file() {
            out.push(
                Diagnostic::new(
                    pos.value("zenoh"),
                    format!("Zenoh config file `{z}` does not exist"),
                )
                .hint(format!("looked for {}", p.display())),
            );
        }
    }

    // One keyboard: at most one node gets the terminal, and never one started elsewhere.
    let mut keyboard: Option<&str> = None;
    for (i, n) in df.nodes.iter().enumerate() {
        if !n.wants_terminal() {
            continue;
        }
        let at = pos.best(&format!("nodes[{i}].terminal"));
        if n.external {
            out.push(
                Diagnostic::new(
                    at,
                    format!(
                        "node `{}` is external: the launcher cannot hand it the terminal",
                        n.id
                    ),
                )
                .hint("remove `terminal: true`; a node started elsewhere reads its own keyboard"),
            );
        } else if let Some(first) = keyboard {
            out.push(
                Diagnostic::new(
                    at,
                    format!(
                        "nodes `{first}` and `{}` both want the terminal; one run has one keyboard",
                        n.id
                    ),
                )
                .hint("set `terminal: false` on all but one (teleop asks for it by its kind)"),
            );
        } else {
            keyboard = Some(&n.id);
        }
    }

    // Groups: only built-in kinds share a process, and a group is not named after a node.
    for (i, n) in df.nodes.iter().enumerate() {
        let Some(group) = &n.group else { continue };
        let at = pos.best(&format!("nodes[{i}].group"));
        if !n.can_share_a_process() {
            let why = if n.node.is_none() {
                "it is not a built-in kind (a `command:` or external node is its own process)"
            } else if n.is_recorder() {
                "it is a recorder (it starts first and stops last)"
            } else if n.is_hardware() {
                "it talks to a device (hardware-facing nodes are their own processes)"
            } else {
                "it has the keyboard (the standard input of its own process)"
            };
            out.push(
                Diagnostic::new(at, format!("node `{}` cannot share a process: {why}", n.id))
                    .hint("remove its `group:`"),
            );
        } else if df.node(group).is_some() {
            out.push(
                Diagnostic::new(
                    at,
                    format!("group `{group}` of node `{}` has the name of a node", n.id),
                )
                .hint("name groups apart from nodes: the launcher prefixes the group's output with it"),
            );
        }
    }

    // Machines: a daemon's name is a key segment; what it cannot run stays here.
    let mut group_machine: HashMap<&str, Option<&str>> = HashMap::new();
    for (i, n) in df.nodes.iter().enumerate() {
        let at = pos.best(&format!("nodes[{i}].machine"));
        if let Some(g) = &n.group {
            let first = *group_machine.entry(g).or_insert(n.machine.as_deref());
            if first != n.machine.as_deref() {
                let m = first.unwrap_or("this one");
                out.push(
                    Diagnostic::new(
                        at,
                        format!("group `{g}` spans machines (`{m}` and node `{}`)", n.id),
                    )
                    .hint("a group is one process: give its nodes one `machine:`"),
                );
            }
        }
        let Some(m) = &n.machine else { continue };
        let why = if !valid_chunk(m) {
            Some("is not a valid key segment (letters, digits, `_` and `-`)")
        } else if n.external {
            Some("is on an external node, which nothing starts")
        } else if n.wants_terminal() {
            Some("is on the keyboard node (the keyboard is the launcher's terminal)")
        } else {
            None
        };
        if let Some(why) = why {
            out.push(
                Diagnostic::new(at, format!("`machine: {m}` of node `{}` {why}", n.id))
                    .hint("remove its `machine:`"),
            );
        }
    }

    let mut first_seen: HashMap<&str, usize> = HashMap::new();
    for (i, n) in df.nodes.iter().enumerate() {
        let at = |field: &str| format!("nodes[{i}].{field}");
        if !valid_chunk(&n.id) {
            out.push(
                Diagnostic::new(
                    pos.value(&at("id")),
                    format!("node id `{}` is not a valid key segment", n.id),
                )
                .hint("use letters, digits, `_` and `-` only"),
            );
        }
        if let Some(&first) = first_seen.get(n.id.as_str()) {
            let first_pos = pos.value(&format!("nodes[{first}].id"));
            out.push(
                Diagnostic::new(
                    pos.value(&at("id")),
                    format!("duplicate node id `{}`", n.id),
                )
                .hint(match first_pos {
                    Some(p) => format!("first defined at {p}; ids must be unique"),
                    None => "ids must be unique".to_owned(),
                }),
            );
        } else {
            first_seen.insert(&n.id, i);
        }

        let how = [n.node.is_some(), n.command.is_some(), n.external]
            .iter()
            .filter(|b| **b)
            .count();
        if how != 1 {
            out.push(
                Diagnostic::new(pos.value(&format!("nodes[{i}]")), format!("node `{}` must have exactly one of `node:`, `command:` or `external: true`", n.id))
                    .hint("`node: KIND` for a built-in kind, `command: [program, args...]` for any executable, `external: true` for one started elsewhere"),
            );
            continue;
        }
        if let Some(kind) = &n.node {
            let Some(spec) = kinds::find(kind) else {
                out.push(
                    Diagnostic::new(
                        pos.value(&at("node")),
                        format!("unknown node kind `{kind}`"),
                    )
                    .hint(did_you_mean(kind, kinds::names())),
                );
                continue;
            };
            if let Err(e) =
                (spec.check_params)(&serde_json::to_value(&n.params).unwrap_or_default())
            {
                let field = e.field_path();
                let p = if field.is_empty() {
                    pos.best(&at("params"))
                } else {
                    pos.best(&format!("{}.{field}", at("params")))
                };
                out.push(
                    Diagnostic::new(
                        p,
                        format!(
                            "node `{}` ({kind}): parameter `{field}`: {}",
                            n.id, e.message
                        ),
                    )
                    .hint(format!(
                        "see the parameters of `{kind}` in nodes/{kind}/README.md"
                    )),
                );
            }
            for port in n.inputs.keys() {
                if !spec.open_ports && spec.input(port).is_none() {
                    out.push(
                        Diagnostic::new(
                            pos.key(&format!("{}.{port}", at("inputs"))),
                            format!("kind `{kind}` has no input `{port}`"),
                        )
                        .hint(did_you_mean(port, spec.inputs.iter().map(|p| p.name))),
                    );
                }
            }
            for p in spec.inputs.iter().filter(|p| p.required) {
                if !n.inputs.contains_key(p.name) {
                    out.push(
                        Diagnostic::new(
                            pos.value(&at("id")),
                            format!(
                                "input `{}` of node `{}` ({kind}) must be wired",
                                p.name, n.id
                            ),
                        )
                        .hint(format!(
                            "add `inputs: {{ {}: <node>/<output> }}` ({})",
                            p.name, p.schema
                        )),
                    );
                }
            }
            for (port, schema) in n.outputs.iter().filter(|_| !spec.open_ports) {
                match spec.output(port) {
                    None => out.push(
                        Diagnostic::new(pos.key(&format!("{}.{port}", at("outputs"))), format!("kind `{kind}` has no output `{port}`"))
                            .hint(did_you_mean(port, spec.outputs.iter().map(|p| p.name))),
                    ),
                    Some(p) if p.schema != schema => out.push(
                        Diagnostic::new(pos.value(&format!("{}.{port}", at("outputs"))), format!("output `{port}` of kind `{kind}` has schema `{}`, not `{schema}`", p.schema))
                            .hint("built-in kinds declare their own outputs; remove the line or fix the schema"),
                    ),
                    Some(_) => {}
                }
            }
        }
        if let Some(cmd) = &n.command {
            match cmd.first() {
                None => out.push(
                    Diagnostic::new(
                        pos.value(&at("command")),
                        format!("node `{}` has an empty command", n.id),
                    )
                    .hint("give the program and its arguments, e.g. [python3, driver.py]"),
                ),
                Some(program) => {
                    if resolve_program(program, base).is_none() {
                        let hint = if program.contains('/') {
                            format!(
                                "no executable file at {}",
                                base.join(program.trim_start_matches("./")).display()
                            )
                        } else {
                            "not found on PATH".to_owned()
                        };
                        out.push(
                            Diagnostic::new(
                                pos.value(&format!("{}[0]", at("command"))),
                                format!("executable `{program}` of node `{}` not found", n.id),
                            )
                            .hint(hint),
                        );
                    }
                }
            }
        }
        if n.node.is_none() {
            for (port, schema) in &n.outputs {
                if !schema.starts_with("beamflow/") && !schema.contains('/') {
                    out.push(
                        Diagnostic::new(
                            pos.value(&format!("{}.{port}", at("outputs"))),
                            format!("`{schema}` is not a schema name"),
                        )
                        .hint("schemas look like beamflow/Target/v1"),
                    );
                }
            }
        }
        for port in n.outputs.keys() {
            if !valid_chunk(port) {
                out.push(Diagnostic::new(
                    pos.key(&format!("{}.{port}", at("outputs"))),
                    format!("output name `{port}` is not a valid key segment"),
                ));
            }
        }
    }

    // Wiring: every input names an existing node and output, with a matching schema.
    for (i, n) in df.nodes.iter().enumerate() {
        for (port, input) in &n.inputs {
            let path = format!("nodes[{i}].inputs.{port}");
            let at = pos.value(&path).or_else(|| pos.key(&path));
            if let Err(e) = input.max_age() {
                out.push(
                    Diagnostic::new(
                        at,
                        format!("input `{port}` of node `{}`: max_age {e}", n.id),
                    )
                    .hint("a duration, e.g. `max_age: 20ms`"),
                );
            }
            let from = input.from();
            let Some((src, output)) = from.split_once('/') else {
                out.push(
                    Diagnostic::new(
                        at,
                        format!(
                            "input `{port}` of node `{}`: `{from}` is not `<node>/<output>`",
                            n.id
                        ),
                    )
                    .hint("e.g. `clock: plant/state`"),
                );
                continue;
            };
            let Some(src_node) = df.node(src) else {
                out.push(
                    Diagnostic::new(
                        at,
                        format!(
                            "input `{port}` of node `{}` names node `{src}`, which does not exist",
                            n.id
                        ),
                    )
                    .hint(did_you_mean(src, df.nodes.iter().map(|n| n.id.as_str()))),
                );
                continue;
            };
            let outputs = src_node.output_schemas();
            let Some(out_schema) = outputs.get(output) else {
                out.push(
                    Diagnostic::new(at, format!("input `{port}` of node `{}` names output `{output}` of `{src}`, which it does not have", n.id))
                        .hint(did_you_mean(output, outputs.keys().map(String::as_str))),
                );
                continue;
            };
            if let Some(in_schema) = n.input_schema(port)
                && &in_schema != out_schema
            {
                out.push(
                    Diagnostic::new(at, format!("input `{port}` of node `{}` expects `{in_schema}`, but `{from}` publishes `{out_schema}`", n.id))
                        .hint("wire it to an output of the same schema"),
                );
            }
        }
    }
    out
}

#[cfg(test)]
mod tests;
