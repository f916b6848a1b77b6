//! What a node keeps across its restarts within one run: a folder of its own
//! (`BEAMFLOW_STATE_DIR`), which the launcher names per run and per node and removes when the
//! run ends. A simulated plant keeps its physical state there: the arm or the base a process
//! stood for does not vanish with the process, and a restarted plant goes on from where it
//! was, on the same clock, instead of starting the world again.

use std::path::PathBuf;

use serde::{Serialize, de::DeserializeOwned};

/// A node's kept values (JSON files in its state folder); without a folder (a node started by
/// hand), nothing is kept and nothing is found.
#[derive(Debug, Clone, Default)]
pub struct Keep {
    dir: Option<PathBuf>,
}

impl Keep {
    /// Values kept in `dir`.
    pub fn new(dir: Option<PathBuf>) -> Self {
        Self { dir }
    }

    /// The value kept as `name` by this node's earlier life in this run, if any (and if it
    /// reads as a `T`: a damaged file is no value).
    pub fn load<T: DeserializeOwned>(&self, name: &str) -> Option<T> {
        let path = self.dir.as_ref()?.join(format!("{name}.json"));
        let text = std::fs::read(&path).ok()?;
        serde_json::from_slice(&text).ok()
    }

    /// Keeps `value` as `name`: written beside, then renamed over the last, so a kill at any
    /// moment leaves the last whole value. The folder is made (mode 0700) if missing.
    pub fn store<T: Serialize>(&self, name: &str, value: &T) -> std::io::Result<()> {
        let Some(dir) = &self.dir else {
            return Ok(());
        };
        if !dir.exists() {
            use std::os::unix::fs::DirBuilderExt;
            std::fs::DirBuilder::new()
                .recursive(true)
                .mode(0o700)
                .create(dir)?;
        }
        let tmp = dir.join(format!(".{name}.json.new"));
        std::fs::write(&tmp, serde_json::to_vec(value)?)?;
        std::fs::rename(&tmp, dir.join(format!("{name}.json")))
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
}
