//! The base outlives its process, as the arm does (`beamflow-node-arm-plant`'s `resume`): a
//! real TurtleBot whose driver dies is still where it stopped. The plant keeps its tick, its
//! true and odometry poses and its contacts every [`KEEP_EVERY`] ticks (`beamflow_kit::Keep`;
//! the core emits them, the route stores them),
//! and a restarted plant goes on from them (stopped: no command yet), on the same clock, in
//! lockstep at the next tick, paced at the tick the wall clock has reached since. Its TUM
//! files are then appended to, and its summary counts the contacts of every life.

use beamflow_kit::{Keep, wall_ns};
use serde::{Deserialize, Serialize};

/// Ticks between two kept states (0.2 s at 50 Hz).
pub const KEEP_EVERY: u64 = 10;

/// What is kept.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Kept {
    /// The tick.
    pub tick: u64,
    /// True pose in the world: x, y (m), θ (rad).
    pub truth: [f64; 3],
    /// Odometry pose in `odom`.
    pub odom: [f64; 3],
    /// Contacts so far, over every life.
    pub contacts: u64,
    /// When it was kept, ns since the Unix epoch.
    pub wall_ns: u64,
}

/// Keeps the base's state: the core says what ([`crate::core::BaseOut::Keep`]), this
/// stores it.
#[derive(Debug, Clone, Default)]
pub struct Keeper {
    keep: Keep,
}

impl Keeper {
    /// A keeper in `keep`.
    pub fn new(keep: Keep) -> Self {
        Self { keep }
    }

    /// The earlier life's state, if this plant is a restart.
    pub fn load(&self) -> Option<Kept> {
        self.keep.load("base")
    }

    /// Keeps `kept`, stamped with the wall clock (best effort: a full disk costs the resume,
    /// not the run).
    pub fn store(&self, mut kept: Kept) {
        kept.wall_ns = wall_ns();
        let _ = self.keep.store("base", &kept);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_base_is_kept_with_its_odometry_and_goes_on_from_its_tick() {
        let dir = std::env::temp_dir().join(format!("beamflow-base-keep-{}", std::process::id()));
        let keeper = Keeper::new(Keep::new(Some(dir.clone())));
        assert_eq!(keeper.load(), None);
        keeper.store(Kept {
            tick: 30,
            truth: [1.0, 2.0, 0.5],
            odom: [0.1, 0.2, 0.3],
            contacts: 2,
            wall_ns: 0,
        });
        let kept = keeper.load().expect("kept");
        assert!(kept.wall_ns > 0, "stamped when stored");
        assert_eq!(
            (kept.tick, kept.truth, kept.odom, kept.contacts),
            (30, [1.0, 2.0, 0.5], [0.1, 0.2, 0.3], 2)
        );
        // Paced at 20 ms a tick, 1 s later: 50 ticks on (the kit's `next_tick`).
        let later = kept.wall_ns + 1_000_000_000;
        let at = beamflow_kit::next_tick(kept.tick, kept.wall_ns, Some(20_000_000), later);
        assert_eq!(at, 81);
        std::fs::remove_dir_all(&dir).expect("clean");
    }
}
