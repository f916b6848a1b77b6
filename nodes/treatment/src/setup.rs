//! The patient's setup during treatment: each image pair's offset (`beamflow/Imaging/v1`)
//! against the limits, the couch correction of a shift, and the check that it worked.
//!
//! An offset over `shift_limit_mm` or `rotation_limit_deg` turns the beam off. With the couch's
//! state known, the correction is [`CouchModel::realign`] from the couch's joints when the
//! image came (the patient rides on the top, so the top moves by the offset's inverse); the
//! command goes to the couch plant, again every resend, until the couch is there. The beam
//! stays off until an image acquired after the couch arrived shows the offset under the limits.
//! An offset beyond `max_correction_mm` or `max_correction_deg` is not corrected: the beam
//! stays off, for a new setup. A correction that the next image does not confirm is tried
//! again, up to [`MAX_ATTEMPTS`]
//! times; then the beam stays off. Without a couch the beam stays off until an image shows the
//! patient back. With imaging wired, no image for `imaging_stale_ms` holds the beam off too,
//! and with the couch's state known, so does the couch's motion.

use beamflow_messages::{Header, Imaging, JointSetpoint, JointState};
use beamflow_treatment::couch::{COUCH_DOF, CouchModel, CouchQ, TopPose};
use beamflow_treatment::geometry::P3;
use serde::Serialize;

/// Corrections tried for one shift before the beam stays off.
pub const MAX_ATTEMPTS: usize = 3;

/// A couch joint within this of its goal has arrived, m or rad (the plant reaches it exactly).
const ARRIVED: f64 = 1e-6;

/// A correction the couch has not reached in this long is given up (the couch is stopped, or
/// another command moves it), s: the largest automatic correction takes about 1 s (10 mm at
/// 20 mm/s, 3° at 3°/s).
pub const CORRECTION_TIMEOUT_S: f64 = 5.0;

/// One correction of the patient's setup, in the record.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Correction {
    /// The image that showed the offset: its number and acquisition time, s.
    pub image: u64,
    /// Acquisition time of that image, s.
    pub acquired_s: f64,
    /// When the treatment had it (and turned the beam off), s of simulation time.
    pub detected_s: f64,
    /// The offset's translation, mm, and its length.
    pub offset_mm: [f64; 3],
    /// Its length, mm.
    pub offset_norm_mm: f64,
    /// Its rotation's angle, degrees.
    pub rotation_deg: f64,
    /// The couch's joints before and the joints commanded (none: no couch, or unreachable).
    pub couch_from: Option<CouchQ>,
    /// The joints commanded.
    pub couch_to: Option<CouchQ>,
    /// Why no command was sent, if none was.
    pub error: Option<String>,
    /// When the couch state reached the command, s.
    pub arrived_s: Option<f64>,
    /// When an image acquired after that confirmed the setup, s (its acquisition time), and
    /// what it showed, mm.
    pub confirmed_s: Option<f64>,
    /// The offset the confirming image showed, mm.
    pub residual_mm: Option<f64>,
}

/// The setup's state.
#[derive(Debug, Clone, Copy, PartialEq)]
enum State {
    Aligned,
    /// A shift is being corrected: the goal, when the couch got there, the attempt.
    Shifted {
        goal: Option<CouchQ>,
        arrived_ns: Option<u64>,
        attempt: usize,
    },
}

/// The limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Translation, m.
    pub shift_m: f64,
    /// Rotation, rad.
    pub rotation_rad: f64,
    /// An image older than this holds the beam off, ns.
    pub stale_ns: u64,
    /// Offsets beyond this translation are not corrected automatically (a new setup is
    /// needed), m.
    pub max_correction_m: f64,
    /// Nor beyond this rotation, rad.
    pub max_correction_rad: f64,
}

/// The patient's setup.
#[derive(Debug, Clone)]
pub struct Setup {
    limits: Limits,
    model: CouchModel,
    wired: bool,
    couch: Option<(u64, CouchQ)>,
    couch_moving: bool,
    last_image_ns: Option<u64>,
    last_offset: Option<(f64, f64)>,
    state: State,
    /// Every correction.
    pub corrections: Vec<Correction>,
}

impl Setup {
    /// A setup checked against `limits`.
    pub fn new(limits: Limits) -> Self {
        Self {
            limits,
            model: CouchModel::default(),
            wired: false,
            couch: None,
            couch_moving: false,
            last_image_ns: None,
            last_offset: None,
            state: State::Aligned,
            corrections: Vec::new(),
        }
    }

    /// Imaging is wired: the beam needs a fresh image.
    pub fn expect_imaging(&mut self) {
        self.wired = true;
    }

    /// A couch state.
    pub fn on_couch(&mut self, s: &JointState) {
        let Ok(q) = CouchQ::try_from(s.position.as_slice()) else {
            tracing::warn!(
                "treatment: a couch state of {} joints (expected {COUCH_DOF}): ignored",
                s.position.len()
            );
            return;
        };
        let t = s.header.stamp_ns;
        if self.couch.is_some_and(|(l, _)| t < l) {
            return;
        }
        self.couch = Some((t, q));
        self.couch_moving = s.velocity.iter().any(|v| v.abs() > ARRIVED);
        if let State::Shifted {
            goal: Some(goal),
            arrived_ns: arrived @ None,
            ..
        } = &mut self.state
            && q.iter()
                .zip(goal.iter())
                .all(|(a, b)| (a - b).abs() < ARRIVED)
        {
            *arrived = Some(t);
            if let Some(c) = self.corrections.last_mut() {
                c.arrived_s = Some(t as f64 * 1e-9);
            }
        }
    }

    /// An image pair, had at `now_ns` (simulation time): the couch command to send, if any.
    pub fn on_image(&mut self, img: &Imaging, now_ns: u64) -> Option<JointSetpoint> {
        let stamp = img.header.stamp_ns;
        if self.last_image_ns.is_some_and(|l| stamp <= l) {
            return None;
        }
        self.wired = true;
        self.last_image_ns = Some(stamp);
        let planned = P3::from(img.planned_m);
        let offset = TopPose::about(&planned, img.translation_m, img.rotation_rad);
        let (norm, angle) = (img.translation_norm(), offset.angle());
        self.last_offset = Some((norm, angle));
        let over = norm > self.limits.shift_m || angle > self.limits.rotation_rad;
        if self.couch_moving {
            // An image taken while the couch moves (the beam is off for that) is not acted on:
            // the couch is still on its way, ours or another command's.
            return None;
        }
        let attempt = match self.state {
            State::Aligned if !over => return None,
            State::Aligned => 1,
            // The couch is still on its way: this image shows it mid-move.
            State::Shifted {
                goal: Some(_),
                arrived_ns: None,
                ..
            } => return None,
            State::Shifted {
                goal: Some(_),
                arrived_ns: Some(a),
                ..
            } if stamp < a => return None,
            State::Shifted { attempt, .. } => {
                if !over {
                    self.state = State::Aligned;
                    if let Some(c) = self.corrections.last_mut() {
                        c.confirmed_s = Some(stamp as f64 * 1e-9);
                        c.residual_mm = Some(norm * 1e3);
                    }
                    return None;
                }
                if attempt >= MAX_ATTEMPTS {
                    return None;
                }
                attempt + 1
            }
        };
        let from = self.couch.map(|(_, q)| q);
        let too_far = norm > self.limits.max_correction_m || angle > self.limits.max_correction_rad;
        let to = from.map(|q| self.model.realign(&q, &offset));
        let (goal, error) = match to {
            _ if too_far => (
                None,
                Some(format!(
                    "an offset of {:.1} mm, {:.2}° is beyond the automatic correction ({:.1} mm, \
                     {:.1}°): a new setup is needed",
                    norm * 1e3,
                    angle.to_degrees(),
                    self.limits.max_correction_m * 1e3,
                    self.limits.max_correction_rad.to_degrees()
                )),
            ),
            None => (None, Some("no couch state".to_owned())),
            Some(Ok(q)) => (Some(q), None),
            Some(Err(e)) => (None, Some(e.to_string())),
        };
        self.corrections.push(Correction {
            image: img.image,
            acquired_s: stamp as f64 * 1e-9,
            detected_s: now_ns as f64 * 1e-9,
            offset_mm: img.translation_m.map(|v| v * 1e3),
            offset_norm_mm: norm * 1e3,
            rotation_deg: angle.to_degrees(),
            couch_from: from,
            couch_to: goal,
            error,
            arrived_s: None,
            confirmed_s: None,
            residual_mm: None,
        });
        self.state = State::Shifted {
            goal,
            arrived_ns: None,
            attempt,
        };
        self.command(now_ns)
    }

    /// Gives up a correction the couch has not reached within [`CORRECTION_TIMEOUT_S`] of
    /// simulation time: no more commands; the beam stays off until an image shows the patient
    /// back.
    pub fn tick(&mut self, now_ns: u64) {
        if let State::Shifted {
            goal: goal @ Some(_),
            arrived_ns: None,
            ..
        } = &mut self.state
            && let Some(c) = self.corrections.last_mut()
            && now_ns as f64 * 1e-9 - c.detected_s > CORRECTION_TIMEOUT_S
        {
            *goal = None;
            c.error = Some(format!(
                "the couch did not reach the correction within {CORRECTION_TIMEOUT_S} s"
            ));
            tracing::warn!("treatment: {}", c.error.as_deref().unwrap_or_default());
        }
    }

    /// The couch command of the correction under way (to send again), if one is.
    pub fn command(&self, now_ns: u64) -> Option<JointSetpoint> {
        match self.state {
            State::Shifted {
                goal: Some(q),
                arrived_ns: None,
                ..
            } => Some(JointSetpoint {
                header: Header::new(now_ns, "couch"),
                position: q.to_vec(),
                velocity: vec![0.0; COUCH_DOF],
            }),
            _ => None,
        }
    }

    /// Whether the couch's newest state has a joint speed.
    pub fn couch_moving(&self) -> bool {
        self.couch_moving
    }

    /// Whether the couch moves and not for a correction of ours (another command moves it).
    pub fn couch_moving_unbidden(&self) -> bool {
        self.couch_moving
            && !matches!(
                self.state,
                State::Shifted {
                    goal: Some(_),
                    arrived_ns: None,
                    ..
                }
            )
    }

    /// Why the beam may not be on at `t_ns` for the setup: (kind, in full). The beam is off
    /// while the couch moves (its newest state has a joint speed), whoever moves it: the
    /// patient moves with it faster than the target stream says.
    pub fn gate(&self, t_ns: u64) -> Option<(String, String)> {
        if self.couch_moving {
            return Some(("couch moving".into(), "couch moving".into()));
        }
        if let State::Shifted { arrived_ns, .. } = self.state {
            let (n, a) = self.last_offset.unwrap_or_default();
            let doing = match (self.corrections.last(), arrived_ns) {
                (Some(c), _) if c.error.is_some() => "no correction",
                (_, None) => "couch correcting",
                (_, Some(_)) => "awaiting an image",
            };
            return Some((
                "patient shift".into(),
                format!(
                    "patient shift {:.1} mm, {:.2}°: {doing}",
                    n * 1e3,
                    a.to_degrees()
                ),
            ));
        }
        if self.wired {
            match self.last_image_ns {
                None => return Some(("imaging stale".into(), "imaging: none yet".into())),
                Some(l) if t_ns.saturating_sub(l) > self.limits.stale_ns => {
                    return Some(("imaging stale".into(), "imaging stale".into()));
                }
                Some(_) => {}
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use beamflow_treatment::couch::HOME;

    const S: u64 = 1_000_000_000;

    fn image(k: u64, offset_m: [f64; 3]) -> Imaging {
        Imaging {
            header: Header::new(k * S, "world"),
            image: k,
            translation_m: offset_m,
            planned_m: [1.1, 0.0, -0.04],
            ..Default::default()
        }
    }

    fn couch(t: u64, q: &[f64]) -> JointState {
        JointState {
            header: Header::new(t, "couch"),
            position: q.to_vec(),
            ..Default::default()
        }
    }

    fn limits() -> Limits {
        Limits {
            shift_m: 0.002,
            rotation_rad: 1f64.to_radians(),
            stale_ns: 3 * S,
            max_correction_m: 0.01,
            max_correction_rad: 3f64.to_radians(),
        }
    }

    #[test]
    fn a_shift_holds_the_beam_commands_the_couch_and_an_image_after_arrival_releases_it() {
        let mut s = Setup::new(limits());
        s.on_couch(&couch(0, &HOME));
        assert_eq!(s.on_image(&image(0, [0.0; 3]), S / 10), None);
        assert_eq!(s.gate(S / 2), None);
        // A 5 mm shift: beam off, a command that undoes it.
        let cmd = s
            .on_image(&image(1, [0.005, 0.0, 0.0]), S + S / 10)
            .expect("a couch command");
        let (kind, full) = s.gate(S + S / 10).expect("held");
        assert_eq!(kind, "patient shift");
        assert!(
            full.contains("5.0 mm") && full.contains("correcting"),
            "{full}"
        );
        let m = CouchModel::default();
        let goal = CouchQ::try_from(cmd.position.as_slice()).expect("6");
        let moved = m.motion(&HOME, &goal);
        let centre = P3::new(1.105, 0.0, -0.04);
        assert!((moved.transform(&centre) - P3::new(1.1, 0.0, -0.04)).norm() < 1e-9);
        // Still moving at the next image: no decision, the command stands; the beam is off for
        // the couch's motion too.
        let mut moving = couch(S + S / 2, &HOME);
        moving.velocity = vec![0.0, 0.05, 0.0, 0.0, 0.0, 0.0];
        s.on_couch(&moving);
        assert_eq!(s.gate(S + S / 2).expect("moving").0, "couch moving");
        assert_eq!(s.on_image(&image(2, [0.004, 0.0, 0.0]), 2 * S), None);
        assert!(s.command(2 * S).is_some());
        // Arrived at 2.5 s; the image of 2 s was before that; the one of 3 s confirms.
        s.on_couch(&couch(2 * S + S / 2, &goal));
        assert!(s.command(2 * S + S / 2).is_none());
        assert!(s.gate(2 * S + S / 2).expect("held").1.contains("awaiting"));
        assert_eq!(s.on_image(&image(3, [0.0001, 0.0, 0.0]), 3 * S), None);
        assert_eq!(s.gate(3 * S), None);
        let c = &s.corrections[0];
        assert_eq!(
            (c.image, c.arrived_s, c.confirmed_s),
            (1, Some(2.5), Some(3.0))
        );
        assert!((c.offset_norm_mm - 5.0).abs() < 1e-9);
        assert!((c.residual_mm.expect("residual") - 0.1).abs() < 1e-9);
    }

    #[test]
    fn without_a_couch_or_images_the_beam_stays_off() {
        let mut s = Setup::new(limits());
        s.expect_imaging();
        assert_eq!(s.gate(0).expect("none yet").0, "imaging stale");
        assert_eq!(s.on_image(&image(0, [0.0, 0.003, 0.0]), 0), None);
        assert_eq!(s.corrections[0].error.as_deref(), Some("no couch state"));
        assert!(s.gate(0).expect("held").1.contains("no correction"));
        // The patient moves back by itself: the next image releases the beam.
        assert_eq!(s.on_image(&image(1, [0.0; 3]), S), None);
        assert_eq!(s.gate(S), None);
        // Then imaging falls silent.
        assert_eq!(s.gate(4 * S + 1).expect("stale").0, "imaging stale");
        // An offset beyond the automatic range is not corrected, though the couch is known.
        s.on_couch(&couch(4 * S, &HOME));
        assert_eq!(s.on_image(&image(5, [0.0, 0.2, 0.0]), 5 * S), None);
        let c = s.corrections.last().expect("recorded");
        assert!(
            c.error.as_deref().is_some_and(|e| e.contains("new setup")),
            "{c:?}"
        );
        assert!(s.gate(5 * S).is_some());
        // Images taken while the couch moves are not acted on.
        let mut t = Setup::new(limits());
        let mut moving = couch(0, &HOME);
        moving.velocity = vec![0.0, 0.05, 0.0, 0.0, 0.0, 0.0];
        t.on_couch(&moving);
        assert_eq!(t.on_image(&image(0, [0.004, 0.0, 0.0]), 0), None);
        assert!(t.corrections.is_empty());
    }

    #[test]
    fn a_correction_the_next_image_does_not_confirm_is_tried_again_then_given_up() {
        let mut s = Setup::new(limits());
        let mut t = 0;
        s.on_couch(&couch(t, &HOME));
        let mut commands = 0;
        for k in 0..8u64 {
            t = k * S;
            // The patient keeps slipping: every image shows 3 mm.
            if let Some(c) = s.on_image(&image(k, [0.0, 0.0, 0.003]), t) {
                commands += 1;
                let q = CouchQ::try_from(c.position.as_slice()).expect("6");
                s.on_couch(&couch(t + 1, &q));
            }
        }
        assert_eq!(commands, MAX_ATTEMPTS);
        assert_eq!(s.corrections.len(), MAX_ATTEMPTS);
        assert!(s.gate(t).is_some(), "the beam stays off");
    }

    #[test]
    fn a_correction_the_couch_never_reaches_is_given_up() {
        let mut s = Setup::new(limits());
        s.on_couch(&couch(0, &HOME));
        assert!(s.on_image(&image(1, [0.004, 0.0, 0.0]), S).is_some());
        s.tick(5 * S);
        assert!(s.command(5 * S).is_some(), "still within the timeout");
        s.tick(7 * S);
        assert!(s.command(7 * S).is_none(), "given up");
        let c = s.corrections.last().expect("recorded");
        assert!(
            c.error
                .as_deref()
                .is_some_and(|e| e.contains("did not reach")),
            "{c:?}"
        );
        assert!(s.gate(7 * S).expect("held").1.contains("no correction"));
        // The patient back (moved by hand): released.
        assert_eq!(s.on_image(&image(8, [0.0; 3]), 8 * S), None);
        assert_eq!(s.gate(8 * S), None);
    }
}
