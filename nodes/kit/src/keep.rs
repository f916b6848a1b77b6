//! What a node keeps across its restarts within one run: a folder of its own
//! (`BEAMFLOW_STATE_DIR`), which the launcher names per run and per node and removes when the
//! run ends. A simulated plant keeps its physical state there: the arm or the base a process
//! stood for does not vanish with the process, and a restarted plant goes on from where it
//! was, on the same clock, instead of starting the world again.

use std::collections::HashMap;
use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use serde::{Serialize, de::DeserializeOwned};

/// The first bytes of a slot: a kept value's format.
const MAGIC: &[u8; 4] = b"BFK1";
/// Magic, sequence number (u64), payload length (u32), payload hash (u64); little-endian.
const HEADER: usize = 4 + 8 + 4 + 8;

/// A node's kept values in its state folder; without a folder (a node started by hand),
/// nothing is kept and nothing is found.
///
/// Each value has two slot files (`NAME.0.slot`, `NAME.1.slot`), written in turn in place: a
/// header with a sequence number and a hash of the JSON payload, then the payload. A kill in
/// the middle of a write leaves that slot torn (its hash does not match) and the other whole,
/// and a load takes the newest whole one. A plant keeps its state every 10 ticks, which in
/// lockstep is ~1 000 times a second: a new file renamed over the last each time cost the
/// one-process loop a fifth of its time (a file created, an inode freed and its blocks
/// discarded per store); a write in place costs a copy into the page cache.
#[derive(Debug, Clone, Default)]
pub struct Keep {
    dir: Option<PathBuf>,
    open: Arc<Mutex<HashMap<String, Slots>>>,
}

/// The open slot files of one value, and the last sequence number written.
#[derive(Debug)]
struct Slots {
    files: [File; 2],
    seq: u64,
}

/// FNV-1a, 64 bits (Fowler, Noll, Vo): enough to tell a torn slot from a whole one.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// The sequence number and payload of a slot's bytes, if it is whole.
fn read_slot(bytes: &[u8]) -> Option<(u64, &[u8])> {
    if bytes.len() < HEADER || &bytes[..4] != MAGIC {
        return None;
    }
    let seq = u64::from_le_bytes(bytes[4..12].try_into().ok()?);
    let len = u32::from_le_bytes(bytes[12..16].try_into().ok()?) as usize;
    let hash = u64::from_le_bytes(bytes[16..24].try_into().ok()?);
    let payload = bytes.get(HEADER..HEADER + len)?;
    (fnv1a(payload) == hash).then_some((seq, payload))
}

impl Keep {
    /// Values kept in `dir`.
    pub fn new(dir: Option<PathBuf>) -> Self {
        Self {
            dir,
            open: Arc::default(),
        }
    }

    fn slot_path(&self, name: &str, i: usize) -> Option<PathBuf> {
        Some(self.dir.as_ref()?.join(format!("{name}.{i}.slot")))
    }

    /// The newest whole slot of `name`: its sequence number and payload.
    fn newest(&self, name: &str) -> Option<(u64, Vec<u8>)> {
        (0..2)
            .filter_map(|i| {
                let bytes = std::fs::read(self.slot_path(name, i)?).ok()?;
                let (seq, payload) = read_slot(&bytes)?;
                Some((seq, payload.to_vec()))
            })
            .max_by_key(|(seq, _)| *seq)
    }

    /// The value kept as `name` by this node's earlier life in this run, if any (and if it
    /// reads as a `T`: a damaged slot is no value).
    pub fn load<T: DeserializeOwned>(&self, name: &str) -> Option<T> {
        let (_, payload) = self.newest(name)?;
        serde_json::from_slice(&payload).ok()
    }

    /// Keeps `value` as `name`, over the older of its two slots, so that a kill at any moment
    /// leaves the last whole value. The folder is made (mode 0700) if missing.
    pub fn store<T: Serialize>(&self, name: &str, value: &T) -> std::io::Result<()> {
        let Some(dir) = &self.dir else {
            return Ok(());
        };
        let payload = serde_json::to_vec(value)?;
        let len = u32::try_from(payload.len())
            .map_err(|_| std::io::Error::other("a kept value over 4 GiB"))?;
        let mut open = self.open.lock().unwrap_or_else(|e| e.into_inner());
        let slots = match open.get_mut(name) {
            Some(s) => s,
            None => {
                if !dir.exists() {
                    use std::os::unix::fs::DirBuilderExt;
                    std::fs::DirBuilder::new()
                        .recursive(true)
                        .mode(0o700)
                        .create(dir)?;
                }
                // Go on from an earlier life's numbers, so its newest slot is not newer.
                let seq = self.newest(name).map_or(0, |(seq, _)| seq);
                let file = |i| {
                    std::fs::OpenOptions::new()
                        .create(true)
                        .truncate(false)
                        .read(true)
                        .write(true)
                        .open(dir.join(format!("{name}.{i}.slot")))
                };
                open.entry(name.to_owned()).or_insert(Slots {
                    files: [file(0)?, file(1)?],
                    seq,
                })
            }
        };
        let seq = slots.seq + 1;
        let mut bytes = Vec::with_capacity(HEADER + payload.len());
        bytes.extend_from_slice(MAGIC);
        bytes.extend_from_slice(&seq.to_le_bytes());
        bytes.extend_from_slice(&len.to_le_bytes());
        bytes.extend_from_slice(&fnv1a(&payload).to_le_bytes());
        bytes.extend_from_slice(&payload);
        slots.files[(seq % 2) as usize].write_all_at(&bytes, 0)?;
        slots.seq = seq;
        Ok(())
    }
}

/// Now, ns since the Unix epoch: the stamp of a kept state, read by a later life.
pub fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// The tick a restarted clock goes on from, its state kept at `tick` at `kept_wall_ns`: the
/// next tick, and when paced (`tick_wall_ns` of wall time a tick) also past the ticks the wall
/// clock has run since (`now_wall_ns`). In lockstep, time stood still while nothing ran.
pub fn next_tick(tick: u64, kept_wall_ns: u64, tick_wall_ns: Option<u64>, now_wall_ns: u64) -> u64 {
    let since = match tick_wall_ns {
        Some(t) if t > 0 => now_wall_ns.saturating_sub(kept_wall_ns) / t,
        _ => 0,
    };
    tick + 1 + since
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_restart_goes_on_from_the_kept_tick_and_when_paced_from_the_clock() {
        // Lockstep: time stood still while no plant ran.
        assert_eq!(next_tick(3000, 1_000_000_000, None, 9_000_000_000), 3001);
        // Paced at 1 ms a tick: 250 ms later is 250 ticks on.
        assert_eq!(
            next_tick(3000, 1_000_000_000, Some(1_000_000), 1_250_000_000),
            3251
        );
        // A wall clock set back: no time passed.
        assert_eq!(next_tick(3000, 1_000_000_000, Some(1_000_000), 0), 3001);
        assert!(wall_ns() > 1_700_000_000_000_000_000);
    }

    #[test]
    fn a_kept_value_is_found_by_the_next_life_and_nothing_without_a_folder() {
        let dir = std::env::temp_dir().join(format!("beamflow-keep-{}", std::process::id()));
        let keep = Keep::new(Some(dir.join("plant")));
        assert_eq!(keep.load::<Vec<f64>>("arm"), None);
        keep.store("arm", &vec![1.0, 2.5]).expect("store");
        keep.store("arm", &vec![3.0]).expect("store again");
        let next = Keep::new(Some(dir.join("plant")));
        assert_eq!(next.load::<Vec<f64>>("arm"), Some(vec![3.0]));
        // Not a `T`: nothing.
        assert_eq!(next.load::<String>("arm"), None);
        let none = Keep::default();
        none.store("arm", &1).expect("a no-op");
        assert_eq!(none.load::<i32>("arm"), None);
        std::fs::remove_dir_all(&dir).expect("clean");
    }

    #[test]
    fn a_torn_slot_is_passed_over_and_a_longer_value_then_a_shorter_one_reads_back() {
        let dir = std::env::temp_dir().join(format!("beamflow-torn-{}", std::process::id()));
        let keep = Keep::new(Some(dir.clone()));
        keep.store("arm", &vec![1.0; 40]).expect("store");
        keep.store("arm", &vec![2.0; 40]).expect("store");
        keep.store("arm", &vec![3.0]).expect("store");
        assert_eq!(
            Keep::new(Some(dir.clone())).load::<Vec<f64>>("arm"),
            Some(vec![3.0])
        );
        // The newest slot torn mid-payload (a kill in the middle of a write): the other one.
        let newest = dir.join("arm.1.slot");
        let mut bytes = std::fs::read(&newest).expect("slot");
        bytes[HEADER] ^= 0xff;
        std::fs::write(&newest, &bytes).expect("tear");
        let next = Keep::new(Some(dir.clone()));
        assert_eq!(next.load::<Vec<f64>>("arm"), Some(vec![2.0; 40]));
        // The next life numbers on from there, so its first store is the newest.
        next.store("arm", &vec![4.0]).expect("store");
        assert_eq!(
            Keep::new(Some(dir.clone())).load::<Vec<f64>>("arm"),
            Some(vec![4.0])
        );
        std::fs::remove_dir_all(&dir).expect("clean");
    }
}
