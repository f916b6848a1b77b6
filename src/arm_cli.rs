//! `beamflow arm ...`: the arm model from the command line, for people who check a model by
//! hand (as users of KDL's tools or `tf_echo` do). Every command prints JSON; bad arguments
//! (wrong joint count, an angle outside the joint's range) are an error with exit code 2.

use std::path::{Path, PathBuf};

use anyhow::Context;
use beamflow_robots::arm::circle::{CircleMethod, CircleRun, draw_circle, report_circle};
use beamflow_robots::arm::{
    ArmModel, JVec, Pose, SolveOptions, gravity_torques, jacobian, load_model, solve_ik,
    static_torques,
};
use clap::{Args, Subcommand};
use nalgebra::Vector6;
use serde_json::json;

/// Arguments every arm command takes.
#[derive(Args, Debug, Clone)]
pub struct ModelArgs {
    /// Arm description: a standard-DH `.yaml` or a `.urdf`.
    #[arg(long, default_value = "models/lbr-iiwa-report.yaml")]
    model: PathBuf,
}

/// Joint angles.
#[derive(Args, Debug, Clone)]
pub struct JointArgs {
    /// Joint angles in degrees, comma separated, one per moving joint.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    q_deg: Vec<f64>,
}

/// `beamflow arm` subcommands.
#[derive(Subcommand, Debug)]
pub enum ArmCmd {
    /// Forward kinematics: the tool pose and every joint frame.
    Fk {
        #[command(flatten)]
        model: ModelArgs,
        #[command(flatten)]
        q: JointArgs,
    },
    /// The geometric Jacobian at the tool point (world frame; rows vx vy vz wx wy wz).
    Jacobian {
        #[command(flatten)]
        model: ModelArgs,
        #[command(flatten)]
        q: JointArgs,
    },
    /// Gravity torques g(q), and the static torques g(q) − Jᵀ F_ext for a tool wrench.
    Gravity {
        #[command(flatten)]
        model: ModelArgs,
        #[command(flatten)]
        q: JointArgs,
        /// Wrench applied by the environment on the tool: fx,fy,fz,mx,my,mz (N, N·m, world).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        wrench: Option<Vec<f64>>,
    },
    /// Position IK: joint angles that put the tool at a pose, from the seed `--q-deg`.
    Ik {
        #[command(flatten)]
        model: ModelArgs,
        #[command(flatten)]
        q: JointArgs,
        /// Tool position x,y,z in m (world frame).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        xyz: Vec<f64>,
        /// Tool orientation as roll,pitch,yaw in degrees (URDF convention); default: the seed's.
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        rpy_deg: Option<Vec<f64>>,
    },
    /// Reproduce the report's validation: draw the 100 mm circle in the XZ plane in 5 s (N
    /// steps) open loop as the report does and closed loop; write CSVs and a PNG.
    Circle {
        #[command(flatten)]
        model: ModelArgs,
        /// Start configuration in degrees (the report's by default).
        #[arg(
            long,
            value_delimiter = ',',
            allow_hyphen_values = true,
            default_value = "0,30,-45,0,75,0"
        )]
        q_deg: Vec<f64>,
        /// Steps over the 5 s circle.
        #[arg(long, default_value_t = 500)]
        steps: usize,
        /// Wrench applied on the tool, fx,fy,fz,mx,my,mz (the report's by default).
        #[arg(
            long,
            value_delimiter = ',',
            allow_hyphen_values = true,
            default_value = "0,-5,0,0,0,0"
        )]
        wrench: Vec<f64>,
        /// Output folder.
        #[arg(long, default_value = "out/circle")]
        out: PathBuf,
    },
}

/// A usage error: printed, exit code 2.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

fn usage(msg: impl Into<String>) -> anyhow::Error {
    UsageError(msg.into()).into()
}

fn load(args: &ModelArgs) -> anyhow::Result<ArmModel> {
    load_model(&args.model).map_err(|e| usage(e.to_string()))
}

fn joints(model: &ArmModel, q_deg: &[f64]) -> anyhow::Result<JVec> {
    if q_deg.len() != model.dof() {
        return Err(usage(format!(
            "--q-deg has {} values; `{}` has {} moving joints ({})",
            q_deg.len(),
            model.name,
            model.dof(),
            model
                .joints
                .iter()
                .map(|j| j.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        )));
    }
    for (v, j) in q_deg.iter().zip(&model.joints) {
        let (lo, hi) = (
            j.limits.lower_rad.to_degrees(),
            j.limits.upper_rad.to_degrees(),
        );
        if !v.is_finite() || *v < lo - 1e-9 || *v > hi + 1e-9 {
            return Err(usage(format!(
                "joint `{}`: {v}° is outside its range [{lo:.1}°, {hi:.1}°]",
                j.name
            )));
        }
    }
    model
        .jvec(&q_deg.iter().map(|d| d.to_radians()).collect::<Vec<_>>())
        .context("joint vector")
}

fn wrench_of(values: &[f64]) -> anyhow::Result<Vector6<f64>> {
    match values {
        [a, b, c, d, e, f] if values.iter().all(|v| v.is_finite()) => {
            Ok(Vector6::new(*a, *b, *c, *d, *e, *f))
        }
        _ => Err(usage(format!(
            "--wrench needs 6 finite values fx,fy,fz,mx,my,mz; got {values:?}"
        ))),
    }
}

fn pose_json(p: &Pose) -> serde_json::Value {
    json!({
        "position_m": p.translation.as_slice(),
        "rotation": (0..3).map(|r| (0..3).map(|c| p.rotation[(r, c)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
    })
}

fn print(value: serde_json::Value) -> anyhow::Result<()> {
    println!("{}", serde_json::to_string_pretty(&value)?);
    Ok(())
}

/// Runs an arm command.
pub fn run(cmd: ArmCmd) -> anyhow::Result<()> {
    match cmd {
        ArmCmd::Fk { model, q } => {
            let m = load(&model)?;
            let qv = joints(&m, &q.q_deg)?;
            let f = beamflow_robots::arm::forward(&m, &qv);
            let frames: Vec<_> = m
                .joints
                .iter()
                .enumerate()
                .map(|(i, j)| json!({"joint": j.name, "world_from_joint": pose_json(&f.world_from_joint[i])}))
                .collect();
            print(json!({
                "model": m.name,
                "q_rad": m.slice(&qv),
                "tool": pose_json(&f.world_from_tool),
                "frames": frames,
            }))
        }
        ArmCmd::Jacobian { model, q } => {
            let m = load(&model)?;
            let qv = joints(&m, &q.q_deg)?;
            let (j, _) = jacobian(&m, &qv);
            let rows: Vec<Vec<f64>> = (0..6)
                .map(|r| (0..m.dof()).map(|c| j[(r, c)]).collect())
                .collect();
            print(
                json!({"model": m.name, "q_rad": m.slice(&qv), "frame": "world", "point": "tool", "rows": rows}),
            )
        }
        ArmCmd::Gravity { model, q, wrench } => {
            let m = load(&model)?;
            let qv = joints(&m, &q.q_deg)?;
            let g = gravity_torques(&m, &qv);
            let mut out =
                json!({"model": m.name, "q_rad": m.slice(&qv), "gravity_nm": m.slice(&g)});
            if let Some(w) = wrench {
                let w = wrench_of(&w)?;
                let tau = static_torques(&m, &qv, &w);
                out["wrench_ext"] = json!(w.as_slice());
                out["static_tau_nm"] = json!(m.slice(&tau));
                out["convention"] =
                    json!("tau = g(q) - J^T F_ext, F_ext applied by the environment on the tool");
            }
            print(out)
        }
        ArmCmd::Ik {
            model,
            q,
            xyz,
            rpy_deg,
        } => {
            let m = load(&model)?;
            let seed = joints(&m, &q.q_deg)?;
            let [x, y, z] = xyz[..] else {
                return Err(usage(format!(
                    "--xyz needs 3 values x,y,z in m; got {xyz:?}"
                )));
            };
            let mut target = beamflow_robots::arm::tool_pose(&m, &seed);
            target.translation = nalgebra::Vector3::new(x, y, z);
            if let Some(rpy) = rpy_deg {
                let [r, p, yw] = rpy[..] else {
                    return Err(usage(format!("--rpy-deg needs 3 values; got {rpy:?}")));
                };
                target.rotation =
                    Pose::from_xyz_rpy([0.0; 3], [r, p, yw].map(f64::to_radians)).rotation;
            }
            match solve_ik(&m, &target, &seed, &SolveOptions::default()) {
                Ok(s) => print(json!({
                    "model": m.name,
                    "converged": true,
                    "q_rad": m.slice(&s.q),
                    "q_deg": m.slice(&s.q).iter().map(|v| v.to_degrees()).collect::<Vec<_>>(),
                    "iterations": s.iterations,
                    "residual_m": s.residual_m,
                    "residual_rad": s.residual_rad,
                })),
                Err(e) => {
                    print(json!({"model": m.name, "converged": false, "error": e.to_string()}))?;
                    anyhow::bail!("{e}")
                }
            }
        }
        ArmCmd::Circle {
            model,
            q_deg,
            steps,
            wrench,
            out,
        } => {
            let m = load(&model)?;
            let q0 = joints(&m, &q_deg)?;
            let w = wrench_of(&wrench)?;
            if steps < 10 {
                return Err(usage("--steps must be at least 10"));
            }
            let circle = report_circle(&m, &q0);
            let runs: Vec<CircleRun> = [CircleMethod::OpenLoop, CircleMethod::ClosedLoop]
                .into_iter()
                .map(|method| {
                    draw_circle(&m, &q0, &circle, steps, &w, method)
                        .with_context(|| format!("{method:?}: the arm hit a singularity"))
                })
                .collect::<anyhow::Result<_>>()?;
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            let mut files = Vec::new();
            for run in &runs {
                let name = match run.method {
                    CircleMethod::OpenLoop => "circle_open_loop.csv",
                    CircleMethod::ClosedLoop => "circle_closed_loop.csv",
                };
                let path = out.join(name);
                write_csv(&path, &m, run)?;
                files.push(path.display().to_string());
            }
            let png = out.join("circle.png");
            crate::plot::circle_figure(&png, &m, &runs)
                .with_context(|| format!("writing {}", png.display()))?;
            files.push(png.display().to_string());
            let stats = |r: &CircleRun| {
                json!({
                    "radius_error_rms_mm": r.radius_error_rms_m() * 1e3,
                    "radius_error_max_mm": r.radius_error_max_m() * 1e3,
                    "plane_error_max_mm": r.plane_error_max_m() * 1e3,
                })
            };
            print(json!({
                "model": m.name,
                "circle": {"center_m": circle.center_m.as_slice(), "radius_m": circle.radius_m, "period_s": circle.period_s, "steps": steps},
                "open_loop": stats(&runs[0]),
                "closed_loop": stats(&runs[1]),
                "files": files,
            }))
        }
    }
}

fn write_csv(path: &Path, m: &ArmModel, run: &CircleRun) -> anyhow::Result<()> {
    use std::io::Write;
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    write!(f, "t_s,x_m,y_m,z_m,radius_error_m")?;
    for j in &m.joints {
        write!(f, ",tau_{}_nm", j.name)?;
    }
    writeln!(f)?;
    for s in &run.samples {
        write!(
            f,
            "{:.4},{:.9},{:.9},{:.9},{:.3e}",
            s.t_s, s.tool_m.x, s.tool_m.y, s.tool_m.z, s.radius_error_m
        )?;
        for i in 0..m.dof() {
            write!(f, ",{:.6}", s.tau_nm[i])?;
        }
        writeln!(f)?;
    }
    f.flush()?;
    Ok(())
}
