//! Where each value of a YAML document is: a path → line:column index, for diagnostics.
//!
//! serde gives positions only for its own errors; the semantic checks of `beamflow check`
//! (duplicate ids, wiring, schemas) find the position of the value they complain about here.
//! Paths look like `nodes[2].inputs.clock`.

use std::collections::HashMap;

use yaml_rust2::parser::{Event, Parser};
use yaml_rust2::scanner::Marker;

/// A 1-based line and column.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pos {
    /// Line, from 1.
    pub line: usize,
    /// Column, from 1.
    pub col: usize,
}

impl std::fmt::Display for Pos {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}", self.line, self.col)
    }
}

impl From<Marker> for Pos {
    fn from(m: Marker) -> Self {
        // yaml-rust2 counts lines from 1 and columns from 0.
        Pos {
            line: m.line(),
            col: m.col() + 1,
        }
    }
}

/// Positions of every value and every mapping key of a document.
#[derive(Debug, Default)]
pub struct Positions {
    values: HashMap<String, Pos>,
    keys: HashMap<String, Pos>,
}

impl Positions {
    /// Indexes `source`; a document that does not parse gives an empty index (serde reports the
    /// syntax error with its own position).
    pub fn of(source: &str) -> Self {
        let mut out = Positions::default();
        let mut parser = Parser::new_from_str(source);
        let mut next = || parser.next_token().ok();
        // StreamStart, DocumentStart, then the root node.
        while let Some((event, mark)) = next() {
            match event {
                Event::StreamStart | Event::DocumentStart => continue,
                Event::StreamEnd | Event::DocumentEnd => break,
                event => {
                    if walk(&mut next, event, mark, String::new(), &mut out).is_none() {
                        return out;
                    }
                    break;
                }
            }
        }
        out
    }

    /// Position of the value at `path`.
    pub fn value(&self, path: &str) -> Option<Pos> {
        self.values.get(path).copied()
    }

    /// Position of the key whose value is at `path` (for "unknown field" errors).
    pub fn key(&self, path: &str) -> Option<Pos> {
        self.keys.get(path).copied()
    }

    /// The position of `path`'s key, else its value, else the nearest ancestor's.
    pub fn best(&self, path: &str) -> Option<Pos> {
        let mut p = path;
        loop {
            if let Some(pos) = self.key(p).or_else(|| self.value(p)) {
                return Some(pos);
            }
            let cut = p.rfind(['.', '['])?;
            p = &p[..cut];
        }
    }
}

fn child(path: &str, key: &str) -> String {
    if path.is_empty() {
        key.to_owned()
    } else {
        format!("{path}.{key}")
    }
}

fn walk(
    next: &mut impl FnMut() -> Option<(Event, Marker)>,
    event: Event,
    mark: Marker,
    path: String,
    out: &mut Positions,
) -> Option<()> {
    out.values.insert(path.clone(), mark.into());
    match event {
        Event::MappingStart(..) => {
            let mut first = true;
            loop {
                let (key, key_mark) = next()?;
                // A block mapping's start marker lies past its first key (a flow mapping's is its `{`):
                // the key is where the mapping begins.
                if std::mem::take(&mut first) && key_mark.index() < mark.index() {
                    out.values.insert(path.clone(), key_mark.into());
                }
                let key = match key {
                    Event::MappingEnd => return Some(()),
                    Event::Scalar(text, ..) => text,
                    // Complex keys are not used by dataflow files; index them under a placeholder.
                    other => {
                        walk(next, other, key_mark, child(&path, "?"), out)?;
                        "?".to_owned()
                    }
                };
                let at = child(&path, &key);
                out.keys.insert(at.clone(), key_mark.into());
                let (value, value_mark) = next()?;
                walk(next, value, value_mark, at, out)?;
            }
        }
        Event::SequenceStart(..) => {
            let mut i = 0;
            loop {
                let (item, item_mark) = next()?;
                if matches!(item, Event::SequenceEnd) {
                    return Some(());
                }
                walk(next, item, item_mark, format!("{path}[{i}]"), out)?;
                i += 1;
            }
        }
        _ => Some(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_nested_keys_and_values() {
        let src =
            "namespace: demo\nnodes:\n  - id: a\n    inputs:\n      clock: b/state\n  - id: b\n";
        let p = Positions::of(src);
        assert_eq!(p.value("namespace"), Some(Pos { line: 1, col: 12 }));
        assert_eq!(p.value("nodes[0].id"), Some(Pos { line: 3, col: 9 }));
        assert_eq!(
            p.key("nodes[0].inputs.clock"),
            Some(Pos { line: 5, col: 7 })
        );
        assert_eq!(
            p.value("nodes[0].inputs.clock"),
            Some(Pos { line: 5, col: 14 })
        );
        assert_eq!(p.value("nodes[1].id"), Some(Pos { line: 6, col: 9 }));
        assert_eq!(p.best("nodes[1].params.x"), Some(Pos { line: 6, col: 5 }));
    }
}
