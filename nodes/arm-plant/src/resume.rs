//! The arm outlives its process. A real arm whose driver process dies stays where it was, on
//! its brakes; the simulated one does the same: the plant keeps its joints and its tick every
//! [`KEEP_EVERY`] ticks (`beamflow_kit::Keep`, the run's folder of this node), and a plant the
//! launcher restarts (`restart: on-failure | always`) goes on from them, braked, on the same
//! clock: in lockstep at the next tick, in real time at the tick the wall clock has reached
//! since. Without this, a restarted plant was a new arm at its home pose at time 0: every
//! reader saw the world jump and time run backwards.

use beamflow_kit::{Keep, next_tick, wall_ns};
use beamflow_messages::JointState;
use serde::{Deserialize, Serialize};

/// Ticks between two kept states (10 ms at 1 kHz: at the arm's tracking speed, ≤ 0.3 mm of
/// beam point between the last kept state and the kill).
pub const KEEP_EVERY: u64 = 10;

/// What is kept.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Kept {
    /// The tick of the state.
    pub tick: u64,
    /// Its joint positions, rad.
    pub q: Vec<f64>,
    /// When it was kept, ns since the Unix epoch.
    pub wall_ns: u64,
}

/// Keeps the plant's state.
#[derive(Debug, Clone, Default)]
pub struct Keeper {
    keep: Keep,
}

impl Keeper {
    /// A keeper in `keep`.
    pub fn new(keep: Keep) -> Self {
        Self { keep }
    }

    /// The state of tick `k` went out: kept every [`KEEP_EVERY`] ticks (best effort: a full
    /// disk costs the resume, not the run).
    pub fn note(&self, k: u64, state: &JointState) {
        if k.is_multiple_of(KEEP_EVERY) {
            let kept = Kept {
                tick: k,
                q: state.position.clone(),
                wall_ns: wall_ns(),
            };
            let _ = self.keep.store("arm", &kept);
        }
    }

    /// The earlier life's state, if this plant is a restart.
    pub fn load(&self) -> Option<Kept> {
        self.keep.load("arm")
    }

    /// Where the plant starts: at `q0` and tick 0, or, restarted, at the kept joints (if
    /// `jvec` takes them) and the tick after ([`next_tick`]; real time: `tick_wall_ns` a tick).
    pub fn restart<Q>(
        &self,
        q0: Q,
        jvec: impl Fn(&[f64]) -> Option<Q>,
        tick_wall_ns: Option<u64>,
    ) -> (Q, u64) {
        let Some((kept, q)) = self.load().and_then(|k| jvec(&k.q).map(|q| (k, q))) else {
            return (q0, 0);
        };
        let k0 = next_tick(kept.tick, kept.wall_ns, tick_wall_ns, wall_ns());
        println!(
            "arm-plant: restarted: on from tick {k0} at the joints kept at tick {}, braked",
            kept.tick
        );
        (q, k0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_joints_are_kept_every_ten_ticks_and_a_restart_goes_on_after_them() {
        let dir = std::env::temp_dir().join(format!("beamflow-arm-keep-{}", std::process::id()));
        let keeper = Keeper::new(Keep::new(Some(dir.clone())));
        let mut st = JointState {
            position: vec![0.5; 6],
            ..Default::default()
        };
        keeper.note(7, &st);
        assert_eq!(keeper.load(), None, "only every KEEP_EVERY ticks");
        keeper.note(20, &st);
        st.position = vec![0.7; 6];
        keeper.note(25, &st);
        let back = keeper.load().expect("kept");
        assert_eq!((back.tick, back.q.clone()), (20, vec![0.5; 6]));
        // Lockstep: on from the next tick, at the kept joints.
        let (q, k0) = keeper.restart(vec![0.0; 6], |q| Some(q.to_vec()), None);
        assert_eq!((q, k0), (vec![0.5; 6], 21));
        std::fs::remove_dir_all(&dir).expect("clean");
    }
}
