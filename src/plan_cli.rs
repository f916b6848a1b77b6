//! `beamflow plan`: the candidate nodes of a treatment plan for an arm, a room and a target
//! (`beamflow-treatment`'s generator), written as YAML with every rejected candidate and why.

use std::path::PathBuf;

use anyhow::Context;
use beamflow_robots::arm::load_model;
use beamflow_treatment::dose_plan::normalise;
use beamflow_treatment::geometry::P3;
use beamflow_treatment::plan::{PlanSettings, generate};
use beamflow_treatment::room::default_target;
use beamflow_treatment::{Plan, Prescription, Rejection, Room, Scene};
use clap::Args;

/// `beamflow plan` arguments.
#[derive(Args, Debug)]
pub struct PlanArgs {
    /// Arm description.
    #[arg(long, default_value = "models/lbr-iiwa-report.yaml")]
    model: PathBuf,
    /// Room file.
    #[arg(long, default_value = "rooms/cyberknife.yaml")]
    room: PathBuf,
    /// Target x,y,z in the robot world frame, m (default: the arm's beam point at its home
    /// pose, SAD along the beam).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    target_m: Option<Vec<f64>>,
    /// Source-to-axis distance, m.
    #[arg(long, default_value_t = 0.8)]
    sad_m: f64,
    /// Candidate nodes on the whole sphere (those within --max-polar-deg of the vertical are
    /// tried).
    #[arg(long, default_value_t = 200)]
    candidates: usize,
    /// Largest angle of a source from the vertical above the target, degrees.
    #[arg(long, default_value_t = 80.0)]
    max_polar_deg: f64,
    /// Clearance every arm body keeps from everything, m.
    #[arg(long, default_value_t = 0.05)]
    clearance_m: f64,
    /// Paths to group the nodes into.
    #[arg(long, default_value_t = 3)]
    paths: usize,
    /// Where to write the node set with every rejected candidate (YAML).
    #[arg(long, default_value = "out/plans/nodes.yaml")]
    out: PathBuf,
    /// Beams of the plan, spread over the nodes path by path.
    #[arg(long, default_value_t = 20)]
    beams: usize,
    /// Cones the beams take in turn, mm at 800 mm (the default suits the 24 mm PTV of the
    /// patient model, `beamflow-dose`).
    #[arg(long, value_delimiter = ',', default_value = "25,30")]
    cones: Vec<f64>,
    /// Monitor units of the whole plan, as given; without it the MU are normalised so the
    /// planned dose covers 95 % of the PTV with the prescription per fraction.
    #[arg(long)]
    total_mu: Option<f64>,
    /// Prescribed dose, Gy, over all fractions (50 Gy in 5: a usual lung SBRT course).
    #[arg(long, default_value_t = 50.0)]
    dose_gy: f64,
    /// Fractions.
    #[arg(long, default_value_t = 5)]
    fractions: u32,
    /// Plan name.
    #[arg(long, default_value = "cyberknife-example")]
    name: String,
    /// Where to write the plan (YAML, as `plans/*.yaml`).
    #[arg(long, default_value = "out/plans/plan.yaml")]
    plan_out: PathBuf,
}

/// Runs `beamflow plan`.
pub fn run(a: PlanArgs) -> anyhow::Result<()> {
    let model = load_model(&a.model).map_err(|e| anyhow::anyhow!("{e}"))?;
    let room = Room::load(&a.room)?;
    let home = model
        .home_rad
        .as_deref()
        .and_then(|h| model.jvec(h))
        .with_context(|| format!("{}: no home pose to seed IK from", a.model.display()))?;
    let scene = Scene::new(room, model);
    let target = match &a.target_m {
        Some(t) if t.len() == 3 && t.iter().all(|v| v.is_finite()) => P3::new(t[0], t[1], t[2]),
        Some(t) => anyhow::bail!("--target-m: three finite numbers, not {t:?}"),
        None => default_target(&scene, &home, a.sad_m),
    };
    anyhow::ensure!(
        a.sad_m > 0.0 && a.clearance_m >= 0.0 && a.candidates > 0,
        "--sad-m must be > 0, --clearance-m ≥ 0, --candidates > 0"
    );
    let settings = PlanSettings {
        sad_m: a.sad_m,
        candidates: a.candidates,
        max_polar_deg: a.max_polar_deg,
        clearance_m: a.clearance_m,
        paths: a.paths,
        ..PlanSettings::default()
    };
    let set = generate(&scene, &target, &home, &settings);
    let (unreachable, limit, collision) = set.rejected_by();
    println!(
        "plan: {} candidates tried around ({:.3}, {:.3}, {:.3}) m at SAD {} m in `{}`: {} nodes kept in {} paths; rejected {unreachable} unreachable, {limit} at a joint limit (margin {:.1}°), {collision} closer than {} m",
        set.tried,
        target.x,
        target.y,
        target.z,
        a.sad_m,
        scene.room.name,
        set.nodes.len(),
        set.paths.len(),
        settings.limit_margin_rad.to_degrees(),
        a.clearance_m
    );
    let mut pairs: std::collections::BTreeMap<(String, String), usize> = Default::default();
    for r in &set.rejected {
        if let Rejection::Collision { a, b, .. } = &r.why {
            *pairs.entry((a.clone(), b.clone())).or_default() += 1;
        }
    }
    for ((x, y), n) in &pairs {
        println!("plan:   {n} rejected for {x} – {y}");
    }
    if let Some(dir) = a.out.parent() {
        std::fs::create_dir_all(dir).with_context(|| dir.display().to_string())?;
    }
    let yaml = serde_yaml_ng::to_string(&set)?;
    std::fs::write(&a.out, yaml).with_context(|| a.out.display().to_string())?;
    println!("plan: wrote {}", a.out.display());
    let total_mu = a.total_mu.unwrap_or(1000.0);
    anyhow::ensure!(
        !set.nodes.is_empty() && a.beams > 0 && total_mu > 0.0,
        "no plan: {} nodes, --beams {}, --total-mu {total_mu}",
        set.nodes.len(),
        a.beams,
    );
    anyhow::ensure!(
        a.dose_gy > 0.0 && a.fractions > 0,
        "--dose-gy must be > 0 and --fractions ≥ 1"
    );
    let mut plan = Plan::from_nodes(
        &a.name,
        &set,
        a.beams,
        &a.cones,
        total_mu,
        Prescription {
            dose_gy: a.dose_gy,
            fractions: a.fractions,
        },
    );
    plan.check()?;
    let how = if a.total_mu.is_some() {
        "spread over the beams by a fixed pattern, as given (--total-mu)".to_owned()
    } else {
        let anatomy = beamflow_dose::Anatomy::default();
        let grid = beamflow_dose::Grid::shipped();
        normalise(&mut plan, &anatomy, &grid);
        format!(
            "weighed by a fixed pattern, then scaled so the planned dose covers 95 % of the PTV\n\
             # with {:.2} Gy per fraction (the patient model of beamflow-dose)",
            a.dose_gy / f64::from(a.fractions)
        )
    };
    if let Some(dir) = a.plan_out.parent() {
        std::fs::create_dir_all(dir).with_context(|| dir.display().to_string())?;
    }
    let header = format!(
        "# Written by `beamflow plan` ({} beams, {:.1} MU on {} nodes in {} paths). MU are\n\
         # {how}.\n",
        plan.beams.len(),
        plan.total_mu(),
        plan.nodes.len(),
        plan.paths.len()
    );
    let yaml = format!("{header}{}", serde_yaml_ng::to_string(&plan)?);
    std::fs::write(&a.plan_out, yaml).with_context(|| a.plan_out.display().to_string())?;
    println!(
        "plan: {} beams, {:.1} MU, on {} nodes: wrote {}",
        plan.beams.len(),
        plan.total_mu(),
        plan.nodes.len(),
        a.plan_out.display()
    );
    Ok(())
}
