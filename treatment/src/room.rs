//! The treatment room: static obstacles (floor, walls, the arm's pedestal, the couch, the
//! imaging system, the patient) as primitives, the arm's links as capsules, and the query that
//! keeps the arm out of all of them: the minimum signed distance over every pair that may touch,
//! and which pair it is.
//!
//! Frames (the report's, section 4): the robot world frame is at the arm's base, z up (REP-103);
//! the room file gives every obstacle in it, so the floor sits the pedestal's height below
//! z = 0. The user frame is at the machine centre (`machine_centre_m`), where the imaging axes
//! cross; the tool frame is at the X-ray source, z along the beam.

use std::path::Path;

use beamflow_robots::arm::{ArmModel, JVec, MAX_DOF, forward};
use serde::Deserialize;

use crate::geometry::{P3, Shape, ShapeSpec, distance, distance_lower_bound};

/// A room file that cannot be used: names the file and the problem.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {message}")]
pub struct RoomError {
    /// The file.
    pub file: String,
    /// What is wrong.
    pub message: String,
}

/// What an obstacle is (the proximity monitor reports distances per group).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Group {
    /// Floor, walls, ceiling, the pedestal.
    Room,
    /// The patient couch.
    Couch,
    /// The patient.
    Patient,
    /// X-ray sources and detectors.
    Imaging,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ObstacleSpec {
    name: String,
    group: Group,
    #[serde(with = "serde_yaml_ng::with::singleton_map")]
    shape: ShapeSpec,
    /// Arm bodies this obstacle touches by design (the pedestal and the first link).
    #[serde(default)]
    touches: Vec<String>,
}

/// The arm's collision bodies: each link a capsule between successive joint origins, and the
/// linac as a capsule along the tool's z through the source.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmBody {
    /// Radius of every link capsule, m.
    pub link_radius_m: f64,
    /// Radius of the linac capsule, m.
    pub linac_radius_m: f64,
    /// How far the linac reaches behind the source (against the beam), m.
    pub linac_behind_m: f64,
    /// How far the linac (its collimator) reaches ahead of the source, m.
    pub linac_ahead_m: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RoomSpec {
    name: String,
    source: String,
    machine_centre_m: [f64; 3],
    arm: ArmBody,
    obstacles: Vec<ObstacleSpec>,
}

/// A static obstacle.
#[derive(Debug, Clone, PartialEq)]
pub struct Obstacle {
    /// Its name in reports (`couch-top`, `floor`).
    pub name: String,
    /// What it is.
    pub group: Group,
    /// Its shape, robot world frame.
    pub shape: Shape,
    /// Arm bodies it may touch (skipped in the query).
    pub touches: Vec<String>,
}

/// A treatment room.
#[derive(Debug, Clone, PartialEq)]
pub struct Room {
    /// Name.
    pub name: String,
    /// Where its dimensions come from.
    pub source: String,
    /// The machine centre (user frame origin), robot world frame, m.
    pub machine_centre: P3,
    /// The arm's bodies.
    pub arm: ArmBody,
    /// The static obstacles.
    pub obstacles: Vec<Obstacle>,
}

impl Room {
    /// Reads a room file.
    pub fn load(path: &Path) -> Result<Room, RoomError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| RoomError {
            file: file.clone(),
            message: e.to_string(),
        })?;
        Room::parse(&text, &file)
    }

    /// Parses a room file's text (`file` names it in errors).
    pub fn parse(text: &str, file: &str) -> Result<Room, RoomError> {
        let err = |message: String| RoomError {
            file: file.to_owned(),
            message,
        };
        let spec: RoomSpec = serde_yaml_ng::from_str(text).map_err(|e| err(e.to_string()))?;
        let a = spec.arm;
        let lengths = [
            a.link_radius_m,
            a.linac_radius_m,
            a.linac_behind_m,
            a.linac_ahead_m,
        ];
        if !lengths.iter().all(|v| v.is_finite() && *v >= 0.0) {
            return Err(err("arm: radii and lengths must be finite and ≥ 0".into()));
        }
        if !spec.machine_centre_m.iter().all(|v| v.is_finite()) {
            return Err(err("machine_centre_m must be finite".into()));
        }
        let mut obstacles = Vec::new();
        for o in spec.obstacles {
            let shape = o
                .shape
                .shape()
                .map_err(|m| err(format!("obstacle `{}`: {m}", o.name)))?;
            obstacles.push(Obstacle {
                name: o.name,
                group: o.group,
                shape,
                touches: o.touches,
            });
        }
        Ok(Room {
            name: spec.name,
            source: spec.source,
            machine_centre: P3::from(spec.machine_centre_m),
            arm: spec.arm,
            obstacles,
        })
    }
}

/// The closest pair found by a query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Closest<'a> {
    /// The arm body (`link3`, `linac`).
    pub a: &'a str,
    /// The other body: an obstacle's name or another arm body.
    pub b: &'a str,
    /// Signed distance, m (negative: they overlap).
    pub distance_m: f64,
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Pass {
    Swept,
    Boxes,
}

/// Number of arm bodies: every link and the linac.
const MAX_BODIES: usize = MAX_DOF + 2;

/// An arm in a room: what the distance query needs, prepared once.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The room.
    pub room: Room,
    /// The arm.
    pub model: ArmModel,
    /// Names of the arm's bodies: `link1`…`linkN`, `linac`.
    pub bodies: Vec<String>,
    /// Per body, per obstacle: checked (not listed in the obstacle's `touches`).
    checked: Vec<Vec<bool>>,
    /// The obstacles as the room file places them (the couch at its home pose).
    home: Vec<Shape>,
}

impl Scene {
    /// The arm `model` in `room`. Its links are the segments base → joint 1 → … → joint N →
    /// tool, so N + 1 links for N joints (zero-length ones, where successive origins coincide,
    /// are spheres).
    pub fn new(room: Room, model: ArmModel) -> Scene {
        let n_links = model.joints.len() + 1;
        let mut bodies: Vec<String> = (1..=n_links).map(|i| format!("link{i}")).collect();
        bodies.push("linac".to_owned());
        let checked = bodies
            .iter()
            .map(|b| {
                room.obstacles
                    .iter()
                    .map(|o| !o.touches.iter().any(|t| t == b))
                    .collect()
            })
            .collect();
        let home = room.obstacles.iter().map(|o| o.shape).collect();
        Scene {
            room,
            model,
            bodies,
            checked,
            home,
        }
    }

    /// Moves the couch and the patient on it rigidly by `delta` (world from world: the couch
    /// top's pose now composed with the inverse of its home pose, as the room file places
    /// them); the identity puts them back.
    pub fn move_couch(&mut self, delta: &crate::couch::TopPose) {
        for (o, home) in self.room.obstacles.iter_mut().zip(&self.home) {
            if matches!(o.group, Group::Couch | Group::Patient) {
                o.shape = home.transformed(&delta.rotation, &delta.translation);
            }
        }
    }

    /// The closest points of the pair named `a` (an arm body) and `b` (an obstacle or another
    /// arm body) at joints `q`, as a query named them: for drawing the pair. None for a name
    /// the scene does not have.
    pub fn witness(&self, q: &JVec, a: &str, b: &str) -> Option<(P3, P3)> {
        let (arm, _) = self.arm_shapes(q);
        let body = |name: &str| self.bodies.iter().position(|n| n == name).map(|i| arm[i]);
        let shape_a = body(a)?;
        let shape_b = body(b).or_else(|| {
            self.room
                .obstacles
                .iter()
                .find(|o| o.name == b)
                .map(|o| o.shape)
        })?;
        Some(crate::geometry::closest_points(&shape_a, &shape_b))
    }

    /// The arm's bodies at joint positions `q`, in the order of [`Scene::bodies`].
    pub fn arm_shapes(&self, q: &JVec) -> ([Shape; MAX_BODIES], usize) {
        let frames = forward(&self.model, q);
        let r = self.room.arm.link_radius_m;
        let mut out = [Shape::Sphere {
            centre: P3::zeros(),
            radius: 0.0,
        }; MAX_BODIES];
        let mut prev = P3::zeros();
        let n = frames.dof;
        for (i, slot) in out.iter_mut().enumerate().take(n + 1) {
            let next = if i < n {
                frames.world_from_joint[i].translation
            } else {
                frames.world_from_tool.translation
            };
            *slot = Shape::Capsule {
                a: prev,
                b: next,
                radius: r,
            };
            prev = next;
        }
        let tool = frames.world_from_tool;
        let z = tool.rotation.column(2).into_owned();
        let arm = &self.room.arm;
        out[n + 1] = Shape::Capsule {
            a: tool.translation - z * arm.linac_behind_m,
            b: tool.translation + z * arm.linac_ahead_m,
            radius: arm.linac_radius_m,
        };
        (out, n + 2)
    }

    /// Whether arm bodies `i` < `j` are checked against each other: links three or more apart
    /// (neighbours share a joint, and a zero-length wrist segment makes the next ones touch
    /// too), and the linac against every link but the last three (the wrist it is mounted on).
    fn self_pair(&self, i: usize, j: usize) -> bool {
        let linac = self.bodies.len() - 1;
        if j == linac { j >= i + 4 } else { j >= i + 3 }
    }

    /// The closest pair at `q`, over the arm against every obstacle it does not touch by design
    /// and against itself. `extra` are moving bodies (the couch, a shifted patient) named as
    /// given.
    pub fn closest<'s>(&'s self, q: &JVec, extra: &'s [(String, Shape)]) -> Closest<'s> {
        let (arm, n) = self.arm_shapes(q);
        let mut best = Closest {
            a: "",
            b: "",
            distance_m: f64::INFINITY,
        };
        fn consider<'s>(best: &mut Closest<'s>, d: f64, a: &'s str, b: &'s str) {
            if d < best.distance_m {
                *best = Closest {
                    a,
                    b,
                    distance_m: d,
                };
            }
        }
        // Two passes: first every pair whose distance is cheap and exact (capsules and spheres,
        // the arm against itself), then the boxes, each only when its cheap lower bound is below
        // the best pair so far.
        for pass in [Pass::Swept, Pass::Boxes] {
            for (i, body) in arm.iter().enumerate().take(n) {
                let a = self.bodies[i].as_str();
                for (k, o) in self.room.obstacles.iter().enumerate() {
                    let is_box = matches!(o.shape, Shape::Cuboid { .. });
                    if self.checked[i][k] && is_box == (pass == Pass::Boxes) {
                        if is_box && distance_lower_bound(body, &o.shape) >= best.distance_m {
                            continue;
                        }
                        consider(&mut best, distance(body, &o.shape), a, &o.name);
                    }
                }
                for (name, shape) in extra {
                    if matches!(shape, Shape::Cuboid { .. }) == (pass == Pass::Boxes) {
                        consider(&mut best, distance(body, shape), a, name);
                    }
                }
                if pass == Pass::Swept {
                    for (j, other) in arm.iter().enumerate().take(n).skip(i + 1) {
                        if self.self_pair(i, j) {
                            consider(&mut best, distance(body, other), a, &self.bodies[j]);
                        }
                    }
                }
            }
        }
        best
    }
}

/// The shipped scene: `models/lbr-iiwa-report.yaml` in `rooms/cyberknife.yaml` under the
/// repository `root`, and the arm's home pose (what the tests, the bench and `beamflow plan`
/// start from).
pub fn shipped_scene(root: &Path) -> Result<(Scene, JVec), RoomError> {
    let file = root.join("models/lbr-iiwa-report.yaml");
    let err = |message: String| RoomError {
        file: file.display().to_string(),
        message,
    };
    let model = beamflow_robots::arm::load_model(&file).map_err(|e| err(e.to_string()))?;
    let room = Room::load(&root.join("rooms/cyberknife.yaml"))?;
    let home = model
        .home_rad
        .as_deref()
        .and_then(|h| model.jvec(h))
        .ok_or_else(|| err("no home pose".into()))?;
    Ok((Scene::new(room, model), home))
}

/// The beam point of the arm at `q`: `sad_m` along the tool's z from the source (where the
/// tracking dataflows put the target at their start pose).
pub fn default_target(scene: &Scene, q: &JVec, sad_m: f64) -> P3 {
    let tool = beamflow_robots::arm::tool_pose(&scene.model, q);
    tool.translation + tool.rotation.column(2) * sad_m
}

/// The arm's clearance per group at one state, and the closest pair overall.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Distances<'a> {
    /// The closest pair overall.
    pub closest: Closest<'a>,
    /// Arm to its own non-adjacent links, m (+inf if none are checked).
    pub self_m: f64,
    /// Arm to the couch, m.
    pub couch_m: f64,
    /// Arm to the patient, m.
    pub patient_m: f64,
    /// Arm to the imaging system, m.
    pub imaging_m: f64,
    /// Arm to the room, m.
    pub room_m: f64,
}

impl Scene {
    /// The minimum distance per group at `q` (each box measured only when its lower bound is
    /// below its group's best so far), and the closest pair overall.
    pub fn distances(&self, q: &JVec) -> Distances<'_> {
        let (arm, n) = self.arm_shapes(q);
        let mut per = [f64::INFINITY; 4];
        let mut names: [(&str, &str); 4] = [("", ""); 4];
        let slot = |g: Group| match g {
            Group::Room => 0,
            Group::Couch => 1,
            Group::Patient => 2,
            Group::Imaging => 3,
        };
        let mut self_m = f64::INFINITY;
        let mut self_pair = ("", "");
        for (i, body) in arm.iter().enumerate().take(n) {
            for (k, o) in self.room.obstacles.iter().enumerate() {
                if !self.checked[i][k] {
                    continue;
                }
                let g = slot(o.group);
                if distance_lower_bound(body, &o.shape) >= per[g] {
                    continue;
                }
                let d = distance(body, &o.shape);
                if d < per[g] {
                    per[g] = d;
                    names[g] = (&self.bodies[i], &o.name);
                }
            }
            for (j, other) in arm.iter().enumerate().take(n).skip(i + 1) {
                if self.self_pair(i, j) {
                    let d = distance(body, other);
                    if d < self_m {
                        self_m = d;
                        self_pair = (&self.bodies[i], &self.bodies[j]);
                    }
                }
            }
        }
        let mut closest = Closest {
            a: self_pair.0,
            b: self_pair.1,
            distance_m: self_m,
        };
        for g in 0..4 {
            if per[g] < closest.distance_m {
                closest = Closest {
                    a: names[g].0,
                    b: names[g].1,
                    distance_m: per[g],
                };
            }
        }
        Distances {
            closest,
            self_m,
            couch_m: per[1],
            patient_m: per[2],
            imaging_m: per[3],
            room_m: per[0],
        }
    }
}
