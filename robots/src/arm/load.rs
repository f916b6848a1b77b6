//! Loading arm descriptions: a standard-DH table in YAML, or a URDF serial chain.
//!
//! Both become a list of raw joints (revolute or fixed, each with the body it carries), which one
//! merge pass turns into the internal [`ArmModel`]: each fixed joint's body is lumped into the
//! moving joint before it, and its transform folded into the next joint's origin.

use std::path::Path;

use nalgebra::{Matrix3, Vector3};
use serde::Deserialize;

use super::model::{ArmModel, Inertial, Joint, JointLimits, ModelError, Pose};

/// Standard gravity, m/s² (ISO 80000-3; the default where a description gives none).
pub const STANDARD_GRAVITY: f64 = 9.80665;

enum RawKind {
    Revolute {
        axis: Vector3<f64>,
        limits: JointLimits,
        damping: f64,
    },
    Fixed,
}

struct RawJoint {
    name: String,
    origin: Pose,
    kind: RawKind,
    body: Inertial,
}

fn merge(
    name: String,
    source: String,
    raws: Vec<RawJoint>,
    tool: Pose,
    gravity_m_s2: Vector3<f64>,
) -> ArmModel {
    let mut joints: Vec<Joint> = Vec::new();
    // Transform from the last moving joint's frame (or the base) to the current raw frame.
    let mut acc = Pose::identity();
    for raw in raws {
        match raw.kind {
            RawKind::Fixed => {
                acc = acc.compose(&raw.origin);
                if let Some(last) = joints.last_mut() {
                    last.body = last.body.combined(&raw.body.transformed(&acc));
                }
                // Bodies fixed before the first moving joint are part of the base: they never move.
            }
            RawKind::Revolute {
                axis,
                limits,
                damping,
            } => {
                joints.push(Joint {
                    name: raw.name,
                    parent_from_joint: acc.compose(&raw.origin),
                    axis,
                    limits,
                    damping_nms_rad: damping,
                    body: raw.body,
                });
                acc = Pose::identity();
            }
        }
    }
    ArmModel {
        name,
        source,
        joints,
        last_from_tool: acc.compose(&tool),
        gravity_m_s2,
        home_rad: None,
    }
}

// ---------------------------------------------------------------- standard DH (YAML)

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct DhFile {
    name: String,
    #[serde(default)]
    source: String,
    /// Only `standard` (A_i = Rz(θ) Tz(d) Tx(a) Rx(α)) is supported.
    convention: String,
    /// `mm` or `m`.
    length_unit: String,
    /// `deg` or `rad`.
    angle_unit: String,
    #[serde(default = "default_gravity")]
    gravity_m_s2: f64,
    /// Radius of the uniform solid cylinder each link is modelled as, m.
    link_radius_m: f64,
    joints: Vec<DhJoint>,
    #[serde(default)]
    tool: DhTool,
    /// A start pose for the moving joints, in `angle_unit`.
    #[serde(default)]
    home: Option<Vec<f64>>,
}

fn default_gravity() -> f64 {
    STANDARD_GRAVITY
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct DhJoint {
    name: String,
    alpha: f64,
    a: f64,
    d: f64,
    #[serde(default)]
    theta_offset: f64,
    /// A joint held at this angle (the report locks joint 3 at 0): no degree of freedom.
    #[serde(default)]
    locked: Option<f64>,
    #[serde(default)]
    lower: Option<f64>,
    #[serde(default)]
    upper: Option<f64>,
    /// Speed limit, in `angle_unit` per second.
    #[serde(default)]
    velocity: Option<f64>,
    /// Torque limit, N·m.
    #[serde(default)]
    effort_nm: Option<f64>,
    /// Mass of the link after this joint (segment O_{i-1} → O_i), kg.
    #[serde(default)]
    mass_kg: f64,
    /// Viscous friction, N·m·s/rad.
    #[serde(default)]
    damping_nms_rad: f64,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct DhTool {
    /// Offset in the last DH frame, `length_unit`.
    #[serde(default)]
    xyz: [f64; 3],
    /// URDF roll-pitch-yaw in the last DH frame, `angle_unit`.
    #[serde(default)]
    rpy: [f64; 3],
}

/// A link of mass `m` spanning the segment from the origin to `end` (its joint frame), modelled
/// as a uniform solid cylinder of radius `r` (a solid sphere of radius `r` when the segment is
/// empty): the centre of mass at the segment's midpoint, as the report lumps its link masses.
fn cylinder_link(m: f64, end: Vector3<f64>, r: f64) -> Inertial {
    let length = end.norm();
    let inertia = if length < 1e-12 {
        Matrix3::identity() * (0.4 * m * r * r)
    } else {
        let u = end / length;
        let uu = u * u.transpose();
        let perp = m * (3.0 * r * r + length * length) / 12.0;
        let axial = 0.5 * m * r * r;
        (Matrix3::identity() - uu) * perp + uu * axial
    };
    Inertial {
        mass_kg: m,
        com_m: end * 0.5,
        inertia_kgm2: inertia,
    }
}

/// Parses a standard-DH description (see `models/lbr-iiwa-report.yaml`).
pub fn parse_dh_yaml(text: &str, file: &str) -> Result<ArmModel, ModelError> {
    let err = |joint: Option<&str>, problem: String| ModelError {
        file: file.to_owned(),
        joint: joint.map(str::to_owned),
        problem,
    };
    let f: DhFile = serde_yaml_ng::from_str(text).map_err(|e| err(None, e.to_string()))?;
    if f.convention != "standard" {
        return Err(err(
            None,
            format!(
                "convention `{}`: only `standard` DH is supported",
                f.convention
            ),
        ));
    }
    let length = match f.length_unit.as_str() {
        "m" => 1.0,
        "mm" => 1e-3,
        other => return Err(err(None, format!("length_unit `{other}`: use m or mm"))),
    };
    let angle = match f.angle_unit.as_str() {
        "rad" => 1.0,
        "deg" => std::f64::consts::PI / 180.0,
        other => return Err(err(None, format!("angle_unit `{other}`: use rad or deg"))),
    };
    let mut raws = Vec::new();
    let mut prev_tail = Pose::identity();
    for j in &f.joints {
        let tail = Pose::dh_tail(j.d * length, j.a * length, j.alpha * angle);
        let body = cylinder_link(j.mass_kg, tail.translation, f.link_radius_m);
        let kind = match j.locked {
            Some(_) => RawKind::Fixed,
            None => {
                let need = |v: Option<f64>, what: &str| {
                    v.ok_or_else(|| err(Some(&j.name), format!("`{what}` is missing")))
                };
                RawKind::Revolute {
                    axis: Vector3::z(),
                    limits: JointLimits {
                        lower_rad: need(j.lower, "lower")? * angle,
                        upper_rad: need(j.upper, "upper")? * angle,
                        velocity_rad_s: need(j.velocity, "velocity")? * angle,
                        effort_nm: need(j.effort_nm, "effort_nm")?,
                    },
                    damping: j.damping_nms_rad,
                }
            }
        };
        // Our joint frame i is DH frame i-1 rotated by θ_i about z; DH frame i is that frame
        // times the tail. A locked joint's rotation is constant and folds into its origin.
        let theta_const = (j.theta_offset + j.locked.unwrap_or(0.0)) * angle;
        let origin = prev_tail.compose(&Pose::rot_z(theta_const));
        raws.push(RawJoint {
            name: j.name.clone(),
            origin,
            kind,
            body,
        });
        prev_tail = tail;
    }
    let tool = prev_tail.compose(&Pose::from_xyz_rpy(
        f.tool.xyz.map(|v| v * length),
        f.tool.rpy.map(|v| v * angle),
    ));
    let mut model = merge(
        f.name,
        f.source,
        raws,
        tool,
        Vector3::new(0.0, 0.0, -f.gravity_m_s2),
    );
    model.home_rad = f.home.map(|h| h.iter().map(|v| v * angle).collect());
    model.validate(file)?;
    Ok(model)
}

// ---------------------------------------------------------------- URDF

/// Parses a URDF serial chain from its root link to `tip` (default: the one leaf link).
/// Revolute and continuous joints move; fixed joints are merged; anything else is an error.
pub fn parse_urdf(text: &str, file: &str, tip: Option<&str>) -> Result<ArmModel, ModelError> {
    let err = |joint: Option<&str>, problem: String| ModelError {
        file: file.to_owned(),
        joint: joint.map(str::to_owned),
        problem,
    };
    let robot =
        urdf_rs::read_from_string(text).map_err(|e| err(None, format!("not a valid URDF: {e}")))?;
    let has_parent = |link: &str| robot.joints.iter().any(|j| j.child.link == link);
    let roots: Vec<&str> = robot
        .links
        .iter()
        .map(|l| l.name.as_str())
        .filter(|l| !has_parent(l))
        .collect();
    let [root] = roots.as_slice() else {
        return Err(err(
            None,
            format!("expected one root link, found {roots:?}"),
        ));
    };
    let inertial_of = |link: &str| -> Inertial {
        robot
            .links
            .iter()
            .find(|l| l.name == link)
            .map(|l| {
                let i = &l.inertial.inertia;
                let tensor = Matrix3::new(
                    i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz,
                );
                Inertial {
                    mass_kg: l.inertial.mass.value,
                    com_m: Vector3::zeros(),
                    inertia_kgm2: tensor,
                }
                .transformed(&Pose::from_xyz_rpy(
                    l.inertial.origin.xyz.0,
                    l.inertial.origin.rpy.0,
                ))
            })
            .unwrap_or_else(Inertial::zero)
    };
    let mut raws = Vec::new();
    let mut link = root.to_string();
    loop {
        if Some(link.as_str()) == tip {
            break;
        }
        let children: Vec<_> = robot
            .joints
            .iter()
            .filter(|j| j.parent.link == link)
            .collect();
        let joint = match children.as_slice() {
            [] => break,
            [j] => *j,
            many => {
                return Err(err(
                    None,
                    format!(
                        "link `{link}` branches into {} joints; give the tip link of the arm",
                        many.len()
                    ),
                ));
            }
        };
        let origin = Pose::from_xyz_rpy(joint.origin.xyz.0, joint.origin.rpy.0);
        let kind = match &joint.joint_type {
            urdf_rs::JointType::Fixed => RawKind::Fixed,
            urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => {
                let axis = Vector3::from(joint.axis.xyz.0);
                if axis.norm() < 1e-9 {
                    return Err(err(Some(&joint.name), "axis is zero".into()));
                }
                let l = &joint.limit;
                let (lower, upper) = if matches!(joint.joint_type, urdf_rs::JointType::Continuous) {
                    (-std::f64::consts::PI * 2.0, std::f64::consts::PI * 2.0)
                } else {
                    (l.lower, l.upper)
                };
                RawKind::Revolute {
                    axis: axis.normalize(),
                    limits: JointLimits {
                        lower_rad: lower,
                        upper_rad: upper,
                        velocity_rad_s: l.velocity,
                        effort_nm: l.effort,
                    },
                    damping: joint.dynamics.as_ref().map(|d| d.damping).unwrap_or(0.0),
                }
            }
            other => {
                return Err(err(
                    Some(&joint.name),
                    format!("joint type {other:?} is not supported (revolute, continuous, fixed)"),
                ));
            }
        };
        raws.push(RawJoint {
            name: joint.name.clone(),
            origin,
            kind,
            body: inertial_of(&joint.child.link),
        });
        link = joint.child.link.clone();
    }
    if let Some(t) = tip
        && link != t
    {
        return Err(err(
            None,
            format!("tip link `{t}` is not on the chain from `{root}`"),
        ));
    }
    let model = merge(
        robot.name.clone(),
        format!("URDF {file}"),
        raws,
        Pose::identity(),
        Vector3::new(0.0, 0.0, -STANDARD_GRAVITY),
    );
    model.validate(file)?;
    Ok(model)
}

/// An arm profile: a URDF (relative to the profile) and what URDF has no place for.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Profile {
    /// The URDF file.
    urdf: String,
    /// Tip link, if the URDF has more than one leaf.
    #[serde(default)]
    tip: Option<String>,
    /// A start pose for the moving joints, degrees.
    #[serde(default)]
    home_deg: Option<Vec<f64>>,
}

fn load_profile(path: &Path, text: &str, file: &str) -> Result<ArmModel, ModelError> {
    let p: Profile = serde_yaml_ng::from_str(text).map_err(|e| ModelError {
        file: file.to_owned(),
        joint: None,
        problem: e.to_string(),
    })?;
    let urdf = path.parent().unwrap_or(Path::new(".")).join(&p.urdf);
    let urdf_file = urdf.display().to_string();
    let urdf_text = std::fs::read_to_string(&urdf).map_err(|e| ModelError {
        file: file.to_owned(),
        joint: None,
        problem: format!("urdf `{urdf_file}`: cannot read: {e}"),
    })?;
    let mut model = parse_urdf(&urdf_text, &urdf_file, p.tip.as_deref())?;
    model.home_rad = p
        .home_deg
        .map(|h| h.iter().map(|v| v.to_radians()).collect());
    model.validate(file)?;
    Ok(model)
}

/// Loads an arm description by its extension: `.yaml` standard DH (or an arm profile, a YAML
/// naming a `urdf:` file and its `home_deg`), `.urdf` URDF.
pub fn load_model(path: &Path) -> Result<ArmModel, ModelError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| ModelError {
        file: file.clone(),
        joint: None,
        problem: format!("cannot read: {e}"),
    })?;
    match path.extension().and_then(|e| e.to_str()) {
        Some("yaml" | "yml") if text.lines().any(|l| l.starts_with("urdf:")) => {
            load_profile(path, &text, &file)
        }
        Some("yaml" | "yml") => parse_dh_yaml(&text, &file),
        Some("urdf") => parse_urdf(&text, &file, None),
        _ => Err(ModelError {
            file,
            joint: None,
            problem: "unknown description kind: use .yaml (standard DH) or .urdf".into(),
        }),
    }
}
