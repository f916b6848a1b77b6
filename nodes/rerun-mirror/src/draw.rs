//! How each message type is drawn: series, the arm in 3-D, the map, the scan, the trails.

use beamflow_messages::{JointState, LaserScan, NodeStats, Target, TrackingCode, TrackingStatus};
use beamflow_robots::arm::forward;
use beamflow_robots::base::Pose2;
use beamflow_robots::world::World;

use crate::Mirror;

impl Mirror {
    pub(crate) fn joint_state(
        &mut self,
        key: &str,
        entity: &str,
        m: &JointState,
    ) -> anyhow::Result<bool> {
        if m.position.is_empty() {
            // A time-only clock.
            if !self.due(key, m.header.stamp_ns) {
                return Ok(false);
            }
            self.set_time(m.header.stamp_ns);
            self.scalar(&format!("{entity}/sim_time_s"), m.header.stamp_s())?;
            return Ok(true);
        }
        if !self.series(
            key,
            entity,
            m.header.stamp_ns,
            &[
                ("position", &m.position),
                ("velocity", &m.velocity),
                ("torque", &m.effort),
            ],
        )? {
            return Ok(false);
        }
        if m.header.frame == "couch" {
            // The couch's joints (nodes/couch-plant): series, and the room's couch and patient
            // moved by the couch's motion from home (the pose the room file draws them at).
            self.couch_pose(&m.position)?;
            return Ok(true);
        }
        self.torque_fraction(entity, &m.effort)?;
        let Some(model) = &self.model else {
            return Ok(true);
        };
        let Some(q) = model.jvec(&m.position) else {
            return Ok(true);
        };
        let frames = forward(model, &q);
        let mut points: Vec<[f32; 3]> = Vec::with_capacity(model.dof() + 2);
        points.push([0.0, 0.0, 0.0]);
        for i in 0..model.dof() {
            let p = frames.world_from_joint[i].translation;
            points.push([p.x as f32, p.y as f32, p.z as f32]);
        }
        let tool = frames.world_from_tool;
        let t = tool.translation;
        points.push([t.x as f32, t.y as f32, t.z as f32]);
        let starts: Vec<[f32; 3]> = points[..points.len() - 1].to_vec();
        let ends: Vec<[f32; 3]> = points[1..].to_vec();
        self.rec.log(
            format!("{entity}/arm/links"),
            &rerun::Capsules3D::from_endpoints_and_radii(starts, ends, [0.03f32])
                .with_colors([rerun::Color::from_rgb(255, 140, 0)]),
        )?;
        self.rec.log(
            format!("{entity}/arm/joints"),
            &rerun::Points3D::new(points[1..points.len() - 1].to_vec()).with_radii([0.04f32]),
        )?;
        let r = tool.rotation;
        let mat = [
            [r[(0, 0)] as f32, r[(1, 0)] as f32, r[(2, 0)] as f32],
            [r[(0, 1)] as f32, r[(1, 1)] as f32, r[(2, 1)] as f32],
            [r[(0, 2)] as f32, r[(1, 2)] as f32, r[(2, 2)] as f32],
        ];
        self.rec.log(
            format!("{entity}/arm/tool"),
            &rerun::Transform3D::from_translation_mat3x3([t.x as f32, t.y as f32, t.z as f32], mat),
        )?;
        let z = r.column(2);
        let beam_end = t + z * (self.sad_m * 1.25);
        self.rec.log(
            format!("{entity}/arm/beam"),
            &rerun::LineStrips3D::new([[
                [t.x as f32, t.y as f32, t.z as f32],
                [beam_end.x as f32, beam_end.y as f32, beam_end.z as f32],
            ]])
            .with_colors([rerun::Color::from_rgb(255, 40, 40)]),
        )?;
        // The traced paths: the beam's point at the source-to-target distance, and the tool's
        // origin (the linac's source).
        let bp = t + z * self.sad_m;
        for (axis, v) in ["x", "y", "z"].iter().zip([bp.x, bp.y, bp.z]) {
            self.scalar(&format!("{entity}/beam_point_mm/{axis}"), v * 1e3)?;
        }
        for (path, p, color) in [
            (
                "beam_path",
                [bp.x, bp.y, bp.z],
                rerun::Color::from_rgb(120, 200, 255),
            ),
            (
                "tool_path",
                [t.x, t.y, t.z],
                rerun::Color::from_rgb(255, 220, 120),
            ),
        ] {
            let trail = self
                .trails
                .entry(format!("{entity}/arm/{path}"))
                .or_default();
            trail.push_back(p.map(|c| c as f32));
            while trail.len() > self.trail_points {
                trail.pop_front();
            }
            let trail: Vec<[f32; 3]> = trail.iter().copied().collect();
            self.rec.log(
                format!("{entity}/arm/{path}"),
                &rerun::LineStrips3D::new([trail]).with_colors([color]),
            )?;
        }
        Ok(true)
    }

    /// Per-joint series, decimated per key; `true` when drawn.
    pub(crate) fn series(
        &mut self,
        key: &str,
        entity: &str,
        stamp_ns: u64,
        fields: &[(&str, &Vec<f64>)],
    ) -> anyhow::Result<bool> {
        if !self.due(key, stamp_ns) {
            return Ok(false);
        }
        self.set_time(stamp_ns);
        let n = fields.iter().map(|(_, v)| v.len()).max().unwrap_or(0);
        let names = self.joint_names(n);
        for (field, values) in fields {
            for (name, v) in names.iter().zip(values.iter()) {
                self.scalar(&format!("{entity}/{field}/{name}"), *v)?;
            }
        }
        Ok(true)
    }

    /// Torques as a fraction of each joint's limit, `…/torque_fraction/<joint>` (with a model
    /// of as many joints).
    pub(crate) fn torque_fraction(&self, entity: &str, effort: &[f64]) -> anyhow::Result<()> {
        let Some(model) = &self.model else {
            return Ok(());
        };
        if effort.len() != model.dof() {
            return Ok(());
        }
        for (j, tau) in model.joints.iter().zip(effort) {
            self.scalar(
                &format!("{entity}/torque_fraction/{}", j.name),
                tau / j.limits.effort_nm,
            )?;
        }
        Ok(())
    }

    pub(crate) fn target(&mut self, entity: &str, m: &Target) -> anyhow::Result<bool> {
        self.set_time(m.header.stamp_ns);
        for (axis, v) in ["x", "y", "z"].iter().zip(m.position) {
            self.scalar(&format!("{entity}/mm/{axis}"), v * 1e3)?;
        }
        let p = [
            m.position[0] as f32,
            m.position[1] as f32,
            m.position[2] as f32,
        ];
        self.rec.log(
            format!("{entity}/point"),
            &rerun::Points3D::new([p]).with_radii([0.01f32]),
        )?;
        let trail = self.trails.entry(entity.to_owned()).or_default();
        trail.push_back(p);
        while trail.len() > self.trail_points {
            trail.pop_front();
        }
        // Every sample is a point; the whole trail is re-logged at most `draw_hz`.
        let trail_key = format!("{entity}/trail");
        if self.due(&trail_key, m.header.stamp_ns) {
            let trail: Vec<[f32; 3]> = self.trails[entity].iter().copied().collect();
            self.rec
                .log(trail_key, &rerun::LineStrips3D::new([trail]))?;
        }
        Ok(true)
    }

    pub(crate) fn status(
        &mut self,
        key: &str,
        entity: &str,
        m: &TrackingStatus,
    ) -> anyhow::Result<bool> {
        let code = format!("{:?}", m.status).to_lowercase();
        let changed = self.last_status.get(key) != Some(&code);
        if changed {
            self.set_time(m.header.stamp_ns);
            self.text(&format!("{entity}/log"), format!("status: {code}"), "INFO")?;
            self.last_status.insert(key.to_owned(), code);
        }
        if !self.due(key, m.header.stamp_ns) {
            return Ok(changed);
        }
        self.set_time(m.header.stamp_ns);
        // The error is plotted while aiming: moving between nodes it is the length of the move.
        if !matches!(m.status, TrackingCode::Moving | TrackingCode::Holding) {
            self.scalar(&format!("{entity}/error_mm"), m.error_m * 1e3)?;
            if let Some(e) = m.error_to_truth_m {
                self.scalar(&format!("{entity}/error_to_truth_mm"), e * 1e3)?;
            }
        }
        if let Some(g) = self.gate_mm {
            self.scalar(&format!("{entity}/gate_mm"), g)?;
        }
        self.scalar(&format!("{entity}/condition_number"), m.condition_number)?;
        self.scalar(&format!("{entity}/beam_on"), f64::from(u8::from(m.beam_on)))?;
        Ok(true)
    }

    /// A proximity monitor's clearance: overall and per group (mm), the interlock (0/1), and a
    /// text line each time the interlock changes, naming the closest pair and the reason.
    pub(crate) fn proximity(
        &mut self,
        key: &str,
        entity: &str,
        m: &beamflow_messages::Proximity,
    ) -> anyhow::Result<bool> {
        let code = if m.interlock {
            format!(
                "interlock: {} ({} – {}, {:.1} mm)",
                m.reason,
                m.body_a,
                m.body_b,
                m.distance_m * 1e3
            )
        } else {
            "interlock off".to_owned()
        };
        let was = self
            .last_status
            .get(key)
            .map(|c| c.starts_with("interlock:"));
        let changed = was != Some(m.interlock);
        if changed {
            self.set_time(m.header.stamp_ns);
            let level = if m.interlock { "WARN" } else { "INFO" };
            self.text(&format!("{entity}/log"), code.clone(), level)?;
            self.last_status.insert(key.to_owned(), code);
        }
        if !self.due(key, m.header.stamp_ns) {
            return Ok(changed);
        }
        self.set_time(m.header.stamp_ns);
        for (name, v) in [
            ("distance_mm", m.distance_m),
            ("self_mm", m.self_m),
            ("couch_mm", m.couch_m),
            ("patient_mm", m.patient_m),
            ("imaging_mm", m.imaging_m),
            ("room_mm", m.room_m),
        ] {
            if v.is_finite() {
                self.scalar(&format!("{entity}/{name}"), v * 1e3)?;
            }
        }
        self.scalar(
            &format!("{entity}/interlock"),
            f64::from(u8::from(m.interlock)),
        )?;
        // The closest pair while near: a line between its points, labelled, red under the
        // interlock; cleared once the pair is far again.
        let path = format!("{entity}/closest");
        match m.points_m {
            Some([a, b]) => {
                let colour = if m.interlock {
                    rerun::Color::from_rgb(230, 30, 30)
                } else {
                    rerun::Color::from_rgb(255, 140, 0)
                };
                let f = |p: [f64; 3]| [p[0] as f32, p[1] as f32, p[2] as f32];
                self.rec.log(
                    path.as_str(),
                    &rerun::LineStrips3D::new([[f(a), f(b)]])
                        .with_colors([colour])
                        .with_radii([0.004f32])
                        .with_labels([format!(
                            "{} – {}: {:.0} mm",
                            m.body_a,
                            m.body_b,
                            m.distance_m * 1e3
                        )]),
                )?;
                self.near_drawn.insert(key.to_owned());
            }
            None => {
                if self.near_drawn.remove(key) {
                    self.rec.log(path.as_str(), &rerun::Clear::flat())?;
                }
            }
        }
        Ok(true)
    }

    /// The walls and pillars of a world, once, static.
    pub fn world(&self, world: &World) -> anyhow::Result<()> {
        let mut strips: Vec<Vec<[f32; 2]>> = world
            .walls
            .iter()
            .map(|w| vec![p2(w.a[0], w.a[1]), p2(w.b[0], w.b[1])])
            .collect();
        for p in &world.pillars {
            strips.push(
                (0..=24)
                    .map(|k| {
                        let a = k as f64 * std::f64::consts::TAU / 24.0;
                        p2(p.c[0] + p.r * a.cos(), p.c[1] + p.r * a.sin())
                    })
                    .collect(),
            );
        }
        self.rec.log_static(
            "world/walls",
            &rerun::LineStrips2D::new(strips)
                .with_colors([rerun::Color::from_rgb(60, 120, 255)])
                .with_radii([0.02f32])
                .with_draw_order(20.0),
        )?;
        Ok(())
    }

    /// A planar pose: a point, a heading line and a bounded trail.
    pub(crate) fn pose2d(
        &mut self,
        key: &str,
        entity: &str,
        stamp_ns: u64,
        p: &Pose2,
    ) -> anyhow::Result<bool> {
        if !self.due(key, stamp_ns) {
            return Ok(false);
        }
        self.set_time(stamp_ns);
        let color = if key.ends_with("/truth") {
            rerun::Color::from_rgb(40, 200, 40)
        } else if key.ends_with("/odom") {
            rerun::Color::from_rgb(230, 60, 60)
        } else {
            rerun::Color::from_rgb(255, 160, 0)
        };
        self.rec.log(
            format!("{entity}/pose"),
            &rerun::Points2D::new([p2(p.x, p.y)])
                .with_radii([0.105f32])
                .with_colors([color])
                .with_draw_order(30.0),
        )?;
        let nose = p.apply([0.2, 0.0]);
        self.rec.log(
            format!("{entity}/heading"),
            &rerun::LineStrips2D::new([[p2(p.x, p.y), p2(nose[0], nose[1])]])
                .with_colors([color])
                .with_draw_order(31.0),
        )?;
        // The trail grows by a point per 2 cm moved (a base at rest adds nothing), bounded.
        let trail = self.trails2d.entry(entity.to_owned()).or_default();
        let here = p2(p.x, p.y);
        let moved = trail
            .back()
            .is_none_or(|b| (b[0] - here[0]).hypot(b[1] - here[1]) >= 0.02);
        if moved {
            trail.push_back(here);
            while trail.len() > self.trail_points.max(2) * 10 {
                trail.pop_front();
            }
            let pts: Vec<[f32; 2]> = trail.iter().copied().collect();
            self.rec.log(
                format!("{entity}/trail"),
                &rerun::LineStrips2D::new([pts])
                    .with_colors([color])
                    .with_draw_order(25.0),
            )?;
        }
        self.scalar(&format!("{entity}/x"), p.x)?;
        self.scalar(&format!("{entity}/y"), p.y)?;
        self.scalar(&format!("{entity}/theta"), p.theta)?;
        Ok(true)
    }

    /// A scan as points in the map frame, placed with the newest base pose.
    pub(crate) fn scan(&mut self, entity: &str, m: &LaserScan) -> anyhow::Result<bool> {
        self.set_time(m.header.stamp_ns);
        let Some((_, base)) = self.base_pose else {
            self.scalar(
                &format!("{entity}/returns"),
                m.ranges.iter().filter(|r| r.is_finite()).count() as f64,
            )?;
            return Ok(true);
        };
        let laser = base.compose(&self.laser_pose);
        let pts: Vec<[f32; 2]> = m
            .ranges
            .iter()
            .enumerate()
            .filter(|(_, r)| (m.range_min..=m.range_max).contains(&(**r as f64)))
            .map(|(i, &r)| {
                let q = laser.apply({
                    let a = m.angle(i);
                    [r as f64 * a.cos(), r as f64 * a.sin()]
                });
                p2(q[0], q[1])
            })
            .collect();
        let n = pts.len();
        self.rec.log(
            format!("{entity}/points"),
            &rerun::Points2D::new(pts)
                .with_radii([0.025f32])
                .with_colors([rerun::Color::from_rgb(255, 0, 200)])
                .with_draw_order(28.0),
        )?;
        self.scalar(&format!("{entity}/returns"), n as f64)?;
        Ok(true)
    }

    pub(crate) fn stats(&mut self, entity: &str, m: &NodeStats) -> anyhow::Result<bool> {
        self.rec.set_time("wall_time", self.wall());
        for p in &m.ports {
            let base = format!("{entity}/{}", p.port);
            self.scalar(&format!("{base}/received"), p.received as f64)?;
            self.scalar(&format!("{base}/published"), p.published as f64)?;
            self.scalar(&format!("{base}/rejected"), p.rejected as f64)?;
        }
        Ok(true)
    }
}

/// A map-frame point in the 2-D view (y down there, so y is negated: north up).
pub(crate) fn p2(x: f64, y: f64) -> [f32; 2] {
    [x as f32, -y as f32]
}
