//! The sequencer's moves: node to node, each checked against the room before it is asked for.

use beamflow_kit::Outbox;
use beamflow_messages::{Aim, AimMode, Header};
use beamflow_robots::arm::JVec;
use beamflow_treatment::transit::{Move, MoveLimits, move_clearance};

use super::{NAIVE_SPEED_DEG_S, Phase, SeqOut, Sequencer};
use crate::record::TransitRecord;

impl Sequencer {
    pub(super) fn limits(&self) -> MoveLimits {
        let mut l = MoveLimits {
            speed_rad_s: JVec::zeros(),
            accel_rad_s2: JVec::zeros(),
        };
        for (i, j) in self.model.joints.iter().enumerate() {
            l.speed_rad_s[i] = j.limits.velocity_rad_s * self.p.speed_fraction;
            l.accel_rad_s2[i] = self.p.accel_rad_s2;
        }
        l
    }

    /// Sends the tracker to the node of the current beam, from `from` (joints).
    /// A move that would pass closer than `transit_clearance_m` to anything is not made: the
    /// beams on that node are skipped (each recorded with why), and the next node is tried
    /// from where the arm is; with none left, the plan ends undelivered.
    pub(super) fn go_to_beam_node(
        &mut self,
        from: JVec,
        from_node: Option<usize>,
        out: &mut Outbox<SeqOut>,
    ) {
        loop {
            if self.try_move(from, from_node, out) {
                return;
            }
            let node = self.plan.beams[self.beam].node;
            let why = self
                .record
                .transits
                .last()
                .map(|t| {
                    format!(
                        "the move to node {node} would pass {:.1} mm from {:?} (< {:.1} mm): not made",
                        t.clearance_m.unwrap_or(0.0) * 1e3,
                        t.pair,
                        self.p.transit_clearance_m * 1e3
                    )
                })
                .unwrap_or_default();
            tracing::warn!("treatment: {why}");
            while self.beam < self.plan.beams.len() && self.plan.beams[self.beam].node == node {
                self.record.beams[self.beam].skipped = Some(why.clone());
                self.beam += 1;
            }
            if self.beam == self.plan.beams.len() {
                self.beam -= 1;
                self.end_plan(self.last_t_ns.unwrap_or(0), out);
                return;
            }
        }
    }

    /// The plan is over: hold the arm, close the record, tell the launcher.
    pub(super) fn end_plan(&mut self, t_ns: u64, out: &mut Outbox<SeqOut>) {
        self.phase = Phase::Done;
        let skipped = self
            .record
            .beams
            .iter()
            .filter(|b| b.skipped.is_some())
            .count();
        self.record.delivered = skipped == 0;
        self.record.total_s = (t_ns - self.first_t_ns.unwrap_or(t_ns)) as f64 * 1e-9;
        self.hold();
        let mu: f64 = self.record.beams.iter().map(|b| b.mu_delivered).sum();
        let what = if skipped == 0 {
            "delivered".to_owned()
        } else {
            format!("ended with {skipped} beams skipped (their moves were blocked)")
        };
        out.emit(SeqOut::Done(format!(
            "plan `{}` {what}: {} beams, {:.1} MU in {:.1} s ({:.1} s beam on)",
            self.plan.name,
            self.plan.beams.len() - skipped,
            mu,
            self.record.total_s,
            self.record.beam_on_s
        )));
    }

    /// Asks for the move to the current beam's node, unless it is blocked (then `false`).
    fn try_move(&mut self, from: JVec, from_node: Option<usize>, out: &mut Outbox<SeqOut>) -> bool {
        let b = &self.plan.beams[self.beam];
        let Some(node) = self.plan.node(b.node).cloned() else {
            out.fail(format!("beam {}: no node {}", self.beam, b.node));
            return true;
        };
        let Some(q_to) = self.model.jvec(&node.q_rad) else {
            out.fail(format!(
                "node {}: {} joints for this arm",
                node.id,
                node.q_rad.len()
            ));
            return true;
        };
        let dof = self.model.dof();
        let mv = Move::new(from, q_to, dof, &self.limits());
        let (clearance, pair) = match &self.scene {
            Some(scene) => {
                let (c, a, b) = move_clearance(scene, &mv, 0.01);
                (Some(c), Some((a, b)))
            }
            None => (None, None),
        };
        let blocked = clearance.is_some_and(|c| c < self.p.transit_clearance_m);
        self.record.transits.push(TransitRecord {
            from_node,
            to_node: node.id,
            planned_s: mv.duration_s,
            naive_s: mv.naive_duration_s(dof, NAIVE_SPEED_DEG_S.to_radians()),
            took_s: None,
            clearance_m: clearance,
            pair,
            blocked,
        });
        if blocked {
            return false;
        }
        self.aim_seq += 1;
        let aim = Aim {
            header: Header::new(0, "world"),
            aim_seq: self.aim_seq,
            mode: AimMode::Node,
            node: node.id as u64,
            q_to: node.q_rad.clone(),
            direction: node.direction,
            speed_fraction: self.p.speed_fraction,
            accel_rad_s2: self.p.accel_rad_s2,
            next_ns: None,
        };
        self.aim = Some(aim);
        self.aim_sent_s = f64::NEG_INFINITY;
        self.phase = Phase::Moving;
        self.gate_since_ns = None;
        true
    }

    pub(super) fn hold(&mut self) {
        self.aim_seq += 1;
        self.aim = Some(Aim {
            header: Header::new(0, "world"),
            aim_seq: self.aim_seq,
            mode: AimMode::Hold,
            ..Default::default()
        });
        self.aim_sent_s = f64::NEG_INFINITY;
    }
}
