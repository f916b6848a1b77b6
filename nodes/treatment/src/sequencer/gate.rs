//! The beam gate: why the beam may not be on.

use beamflow_messages::TrackingCode;

use super::{Phase, Sequencer};

impl Sequencer {
    /// Why the beam may not be on at `t_ns`, if it may not: (the kind of reason, in full).
    pub(super) fn gate(&self, t_ns: u64) -> Option<(String, String)> {
        let why = |kind: &str, full: String| Some((kind.to_owned(), full));
        match self.phase {
            Phase::Start | Phase::Moving => return why("moving", "moving".into()),
            Phase::Done => return why("done", "done".into()),
            Phase::AtNode => {}
        }
        if self.proximity_wired {
            let stale_ns = self.p.proximity_stale_ms * 1_000_000;
            match &self.proximity {
                None => return why("proximity stale", "proximity: none yet".into()),
                Some(p) if p.interlock => {
                    return why("interlock", format!("interlock: {}", p.reason));
                }
                Some(p) if t_ns.saturating_sub(p.header.stamp_ns) > stale_ns => {
                    return why("proximity stale", "proximity stale".into());
                }
                Some(_) => {}
            }
        }
        if let Some(w) = self.setup.gate(t_ns) {
            return Some(w);
        }
        let Some(s) = &self.tracking else {
            return why("tracking stale", "tracking: none yet".into());
        };
        if t_ns.saturating_sub(s.header.stamp_ns) > self.p.status_stale_ms * 1_000_000 {
            return why("tracking stale", "tracking stale".into());
        }
        if s.status != TrackingCode::Tracking {
            let code = format!("{:?}", s.status).to_lowercase();
            return why("tracking not healthy", format!("tracking: {code}"));
        }
        if s.error_m * 1e3 >= self.p.gate_mm {
            return why(
                "error over gate",
                format!(
                    "error {:.2} mm > gate {:.2} mm",
                    s.error_m * 1e3,
                    self.p.gate_mm
                ),
            );
        }
        None
    }
}
