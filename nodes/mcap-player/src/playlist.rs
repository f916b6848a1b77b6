//! The player's core: a node's recorded outputs, port by port in recorded order, and which are
//! due at a clock time. No network and no clock of its own.

use std::collections::{BTreeMap, VecDeque};

/// One recorded sample.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recorded {
    /// Its publish time (the header's simulated stamp), ns.
    pub time_ns: u64,
    /// Its place in the recording (file order).
    pub index: u64,
    /// The payload as published.
    pub payload: Vec<u8>,
}

/// The recorded outputs of one node.
#[derive(Debug, Clone, Default)]
pub struct Playlist {
    ports: BTreeMap<String, VecDeque<Recorded>>,
    /// Schema of each port, as recorded.
    pub schemas: BTreeMap<String, String>,
}

impl Playlist {
    /// Reads the channels `<node>/<port>` of an MCAP file.
    pub fn from_mcap(bytes: &[u8], node: &str) -> anyhow::Result<Self> {
        let prefix = format!("{node}/");
        let mut list = Playlist::default();
        for (index, m) in mcap::MessageStream::new(bytes)?.enumerate() {
            let m = m?;
            let Some(port) = m.channel.topic.strip_prefix(&prefix) else {
                continue;
            };
            let schema = m.channel.schema.as_ref().map(|s| s.name.clone());
            list.push(
                port,
                schema.as_deref().unwrap_or(""),
                Recorded {
                    time_ns: m.publish_time,
                    index: index as u64,
                    payload: m.data.into_owned(),
                },
            );
        }
        Ok(list)
    }

    /// Adds a sample at the end of `port`'s queue.
    pub fn push(&mut self, port: &str, schema: &str, r: Recorded) {
        self.schemas
            .entry(port.to_owned())
            .or_insert_with(|| schema.to_owned());
        self.ports.entry(port.to_owned()).or_default().push_back(r);
    }

    /// Samples left.
    pub fn len(&self) -> usize {
        self.ports.values().map(VecDeque::len).sum()
    }

    /// Whether every sample has been played.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Takes every sample due at clock time `t_ns` (its time ≤ `t_ns`), each port's in
    /// recorded order, all of them in recorded order.
    pub fn due(&mut self, t_ns: u64) -> Vec<(String, Recorded)> {
        let mut out = Vec::new();
        for (port, q) in &mut self.ports {
            while q.front().is_some_and(|r| r.time_ns <= t_ns) {
                if let Some(r) = q.pop_front() {
                    out.push((port.clone(), r));
                }
            }
        }
        out.sort_by_key(|(_, r)| r.index);
        out
    }

    /// Takes the next sample in recorded order (wall-clock playback).
    pub fn pop_next(&mut self) -> Option<(String, Recorded)> {
        let port = self
            .ports
            .iter()
            .filter_map(|(p, q)| q.front().map(|r| (r.index, p.clone())))
            .min()?
            .1;
        let r = self.ports.get_mut(&port)?.pop_front()?;
        Some((port, r))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn r(time_ns: u64, index: u64) -> Recorded {
        Recorded {
            time_ns,
            index,
            payload: vec![index as u8],
        }
    }

    #[test]
    fn what_is_due_at_a_clock_time_comes_in_recorded_order_and_once() {
        let mut p = Playlist::default();
        p.push("truth", "beamflow/Target/v1", r(0, 0));
        p.push("observed", "beamflow/Target/v1", r(0, 1));
        p.push("truth", "beamflow/Target/v1", r(10, 2));
        p.push("observed", "beamflow/Target/v1", r(5, 3));
        // A stamp out of order on one port keeps its place behind the one before it.
        p.push("observed", "beamflow/Target/v1", r(4, 4));
        let at0: Vec<u64> = p.due(0).iter().map(|(_, r)| r.index).collect();
        assert_eq!(at0, [0, 1]);
        assert!(p.due(3).is_empty());
        let at5: Vec<(String, u64)> = p.due(5).into_iter().map(|(p, r)| (p, r.index)).collect();
        assert_eq!(
            at5,
            [("observed".to_owned(), 3), ("observed".to_owned(), 4)]
        );
        assert_eq!(p.len(), 1);
        assert_eq!(p.due(100).len(), 1);
        assert!(p.is_empty() && p.due(1000).is_empty());
        assert_eq!(p.schemas["truth"], "beamflow/Target/v1");
    }

    #[test]
    fn wall_clock_playback_goes_in_recorded_order() {
        let mut p = Playlist::default();
        p.push("a", "", r(5, 1));
        p.push("b", "", r(0, 0));
        p.push("a", "", r(6, 2));
        let order: Vec<u64> = std::iter::from_fn(|| p.pop_next())
            .map(|(_, r)| r.index)
            .collect();
        assert_eq!(order, [0, 1, 2]);
    }
}
