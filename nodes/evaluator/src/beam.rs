//! Scores of a treatment from the beam stream, joined with the evaluator's own beam-to-target
//! errors by state stamp: the true error on every beam-on state, and the monitor units
//! integrated from the beam-on periods (not the sequencer's counters).
//!
//! A `Beam` sample at stamp t says whether radiation is on from the state at t to the next
//! state; the MU of beam k are the sum over its beam-on samples of (next stamp − t) · rate.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::score::Stats;

/// The beam-on scores.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct BeamScore {
    /// Beam samples received.
    pub samples: u64,
    /// Of those, with the beam on.
    pub beam_on_samples: u64,
    /// Beam-on samples with no scored state at their stamp (a state lost or not scored).
    pub beam_on_unscored: u64,
    /// True beam-to-target error on beam-on states, mm.
    pub beam_on_error_mm: Option<Stats>,
    /// The bound checked, mm.
    pub limit_mm: f64,
    /// Beam-on states whose true error exceeds `limit_mm`.
    pub beam_on_over_limit: u64,
    /// The worst of them: (stamp s, error mm).
    pub worst: Option<(f64, f64)>,
    /// The tracker's own error to its predicted target at that state (its status), mm: how
    /// much of the worst true error the tracker saw (the arm off its prediction) and how much
    /// it could not (the prediction off the truth). None with the treatment's beam wired.
    pub worst_estimate_mm: Option<f64>,
    /// The first and last stamps of a beam-on state over `limit_mm`, s.
    pub over_limit_span_s: Option<(f64, f64)>,
    /// Beam-on time, s (sum of beam-on periods).
    pub beam_on_s: f64,
    /// Monitor units per beam index, from the beam-on periods at `mu_per_min`.
    pub mu_by_beam: BTreeMap<u64, f64>,
    /// The dose rate used, MU/min.
    pub mu_per_min: f64,
}

/// Collects the beam stream.
#[derive(Debug, Default)]
pub struct BeamLog {
    /// (stamp, on, beam index), by stamp.
    samples: BTreeMap<u64, (bool, u64)>,
    /// The tracker's error to its predicted target by stamp, m (from its status).
    estimates: BTreeMap<u64, f64>,
    received: u64,
}

impl BeamLog {
    /// A beam sample.
    pub fn on_beam(&mut self, stamp_ns: u64, on: bool, beam: u64) {
        self.received += 1;
        self.samples.insert(stamp_ns, (on, beam));
    }

    /// The tracker's own error to its predicted target at `stamp_ns`, m (diagnosis only).
    pub fn on_estimate(&mut self, stamp_ns: u64, error_m: f64) {
        self.estimates.insert(stamp_ns, error_m);
    }

    /// Whether any sample came.
    pub fn is_empty(&self) -> bool {
        self.received == 0
    }

    /// The scores, with `errors` the evaluator's true beam-to-target error (m) by state stamp.
    pub fn score(&self, errors: &BTreeMap<u64, f64>, limit_mm: f64, mu_per_min: f64) -> BeamScore {
        let mut out = BeamScore {
            samples: self.received,
            limit_mm,
            mu_per_min,
            ..Default::default()
        };
        let mut on_errors = Vec::new();
        let stamps: Vec<(u64, bool, u64)> = self
            .samples
            .iter()
            .map(|(&t, &(on, b))| (t, on, b))
            .collect();
        for (i, &(t, on, beam)) in stamps.iter().enumerate() {
            if !on {
                continue;
            }
            out.beam_on_samples += 1;
            if let Some(next) = stamps.get(i + 1) {
                let dt = (next.0 - t) as f64 * 1e-9;
                out.beam_on_s += dt;
                *out.mu_by_beam.entry(beam).or_default() += dt * mu_per_min / 60.0;
            }
            match errors.get(&t) {
                None => out.beam_on_unscored += 1,
                Some(&e) => {
                    on_errors.push(e);
                    let mm = e * 1e3;
                    if mm > limit_mm {
                        out.beam_on_over_limit += 1;
                        let ts = t as f64 * 1e-9;
                        let (first, _) = out.over_limit_span_s.unwrap_or((ts, ts));
                        out.over_limit_span_s = Some((first, ts));
                    }
                    if out.worst.is_none_or(|(_, w)| mm > w) {
                        out.worst = Some((t as f64 * 1e-9, mm));
                        out.worst_estimate_mm = self.estimates.get(&t).map(|e| e * 1e3);
                    }
                }
            }
        }
        out.beam_on_error_mm = Stats::of(&on_errors);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beam_on_states_are_scored_by_their_stamp_and_mu_come_from_the_on_periods() {
        let mut log = BeamLog::default();
        let mut errors = BTreeMap::new();
        // 1 kHz: beam 0 on for 6 periods, off for 2, beam 1 on for 3; one on-state has 2.5 mm.
        for k in 0..12u64 {
            let t = k * 1_000_000;
            let (on, beam) = match k {
                0..=5 => (true, 0),
                6 | 7 => (false, 0),
                _ => (true, 1),
            };
            log.on_beam(t, on, beam);
            if k != 9 {
                errors.insert(t, if k == 3 { 0.0025 } else { 0.0005 });
            }
            log.on_estimate(t, if k == 3 { 0.0009 } else { 0.0002 });
        }
        let s = log.score(&errors, 2.0, 1000.0);
        assert_eq!(s.beam_on_samples, 10);
        assert_eq!(s.beam_on_unscored, 1, "state 9 was not scored");
        assert_eq!(s.beam_on_over_limit, 1);
        assert_eq!(s.worst, Some((0.003, 2.5)));
        assert!((s.worst_estimate_mm.expect("estimate") - 0.9).abs() < 1e-12);
        assert_eq!(s.over_limit_span_s, Some((0.003, 0.003)));
        // The last sample has no next stamp: its period is not counted.
        let mu0 = s.mu_by_beam[&0];
        assert!((mu0 - 6.0 * 1e-3 * 1000.0 / 60.0).abs() < 1e-12, "{mu0}");
        assert!((s.mu_by_beam[&1] - 3.0 * 1e-3 * 1000.0 / 60.0).abs() < 1e-12);
        assert!((s.beam_on_s - 0.009).abs() < 1e-12);
    }
}
