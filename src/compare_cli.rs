//! `beamflow compare`: does tracking pay? The same plan on the same breathing trace, four ways,
//! each a whole treatment run as its own dataflow (issue 14):
//!
//! 1. **no motion** — the target still at the plan's target: the reference;
//! 2. **tracked, gated** — as shipped: the arm follows the target, the beam gated on 1 mm;
//! 3. **tracked, not gated** — the same with the error gate opened (`gate_mm: 1000`);
//! 4. **not tracked** — the arm aims at the breathing's mean position (a `static` target-motion
//!    node feeds the tracker), as a static treatment would, with no gating.
//!
//! Each writes its files under `--out/<variant>/`; the table (`comparison.md`, `comparison.json`)
//! has GTV D95, PTV V100, the ring's mean dose, TCP, the treatment time, and the gamma 3 %/1 mm
//! pass rate over the GTV of each dose against the no-motion one (`beamflow_dose::gamma`, read
//! back from the NRRD grids). The plan is not re-planned for the untracked run: a static
//! treatment would cover an ITV (the GTV swept by the motion) plus its set-up margin, stated in
//! the table's notes.

use std::path::{Path, PathBuf};

use anyhow::Context;
use beamflow_dose::gamma::gamma;
use beamflow_dose::grid::read_nrrd;
use beamflow_dose::summary::voxels;
use beamflow_dose::{Anatomy, Structure};
use beamflow_treatment::Plan;
use clap::Args;
use serde::Serialize;
use serde_yaml_ng::{Mapping, Value};

/// `beamflow compare` arguments.
#[derive(Args, Debug)]
pub struct CompareArgs {
    /// The treatment dataflow to vary.
    #[arg(long, default_value = "dataflows/treatment.yaml")]
    dataflow: PathBuf,
    /// Deliver this plan instead of the dataflow's (e.g. one from `beamflow plan`).
    #[arg(long)]
    plan: Option<PathBuf>,
    /// Where each run and the table go.
    #[arg(long, default_value = "out/compare")]
    out: PathBuf,
}

/// The four ways.
const VARIANTS: [(&str, &str); 4] = [
    ("no-motion", "no motion (reference)"),
    ("tracked-gated", "motion, tracking and gating (as shipped)"),
    ("tracked-ungated", "motion, tracking, no gating"),
    (
        "untracked",
        "motion, no tracking (aimed at the mean position)",
    ),
];

/// One row of the table.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// Variant id.
    pub variant: String,
    /// What it is.
    pub what: String,
    /// GTV D95, Gy, and as a fraction of the prescription.
    pub gtv_d95_gy: f64,
    /// GTV D95 over the prescription.
    pub gtv_d95_of_rx: f64,
    /// PTV V100.
    pub ptv_v100: f64,
    /// Mean dose of the normal-tissue ring, Gy.
    pub normal_tissue_mean_gy: f64,
    /// Tumour control probability.
    pub tcp: f64,
    /// log₁₀ of the tumour's clonogens over its expected survivors (the cells destroyed).
    pub log10_kill: f64,
    /// Treatment time (simulated), s.
    pub treatment_s: f64,
    /// Beam-on time, s.
    pub beam_on_s: f64,
    /// Gamma 3 %/1 mm pass rate over the GTV against no motion.
    pub gamma_pass_gtv: f64,
}

fn get<'a>(v: &'a mut Value, key: &str) -> Option<&'a mut Value> {
    v.as_mapping_mut()?.get_mut(Value::from(key))
}

fn node<'a>(flow: &'a mut Value, id: &str) -> anyhow::Result<&'a mut Value> {
    get(flow, "nodes")
        .and_then(Value::as_sequence_mut)
        .and_then(|ns| {
            ns.iter_mut()
                .find(|n| n.get("id").and_then(Value::as_str) == Some(id))
        })
        .with_context(|| format!("the dataflow has no node `{id}`"))
}

fn params<'a>(flow: &'a mut Value, id: &str) -> anyhow::Result<&'a mut Mapping> {
    get(node(flow, id)?, "params")
        .and_then(Value::as_mapping_mut)
        .with_context(|| format!("node `{id}` has no params"))
}

/// Every relative path parameter made absolute (against `dir`), every output file sent into
/// `into` by its file name.
fn relocate(v: &mut Value, key: Option<&str>, dir: &Path, into: &Path) {
    match v {
        Value::Mapping(m) => {
            for (k, x) in m.iter_mut() {
                relocate(x, k.as_str(), dir, into);
            }
        }
        Value::Sequence(s) => s.iter_mut().for_each(|x| relocate(x, None, dir, into)),
        Value::String(s) if s.starts_with("../") || s.starts_with("./") => {
            let output = key.is_some_and(|k| k.ends_with("_path") || k == "save");
            let path = Path::new(s.as_str());
            *s = if output {
                into.join(path.file_name().unwrap_or_default())
            } else {
                dir.join(path)
            }
            .display()
            .to_string();
        }
        _ => {}
    }
}

/// The dataflow of `variant`.
fn variant_flow(
    base: &Value,
    variant: &str,
    dir: &Path,
    into: &Path,
    plan: &Option<String>,
    mean_m: [f64; 3],
) -> anyhow::Result<Value> {
    let mut flow = base.clone();
    // The table is made of numbers: no recording.
    if let Some(ns) = get(&mut flow, "nodes").and_then(Value::as_sequence_mut) {
        ns.retain(|n| n.get("node").and_then(Value::as_str) != Some("rerun-mirror"));
    }
    relocate(&mut flow, None, dir, into);
    if let Some(plan) = plan {
        for id in ["treatment", "dose"] {
            params(&mut flow, id)?.insert("plan".into(), plan.clone().into());
        }
    }
    let target_params = params(&mut flow, "target")?;
    let motion = target_params
        .get("motion")
        .cloned()
        .context("target has no motion")?;
    match variant {
        "no-motion" => {
            let centre = motion.get("center_m").cloned().context("center_m")?;
            let mut m = Mapping::new();
            m.insert("mode".into(), "static".into());
            m.insert("position_m".into(), centre);
            target_params.insert("motion".into(), Value::Mapping(m));
        }
        "tracked-ungated" => {
            params(&mut flow, "treatment")?.insert("gate_mm".into(), 1000.0.into());
        }
        "untracked" => {
            // A second target-motion node, static at the breathing's mean position, is what
            // the tracker aims at; the true target still breathes for the dose and the scores.
            let mut aim = node(&mut flow, "target")?.clone();
            let m = aim.as_mapping_mut().context("target")?;
            m.insert("id".into(), "aimpoint".into());
            let p = get(&mut aim, "params")
                .and_then(Value::as_mapping_mut)
                .context("params")?;
            let mut motion = Mapping::new();
            motion.insert("mode".into(), "static".into());
            motion.insert(
                "position_m".into(),
                serde_yaml_ng::to_value(mean_m).context("mean")?,
            );
            p.insert("motion".into(), Value::Mapping(motion));
            p.remove("imaging");
            if let Some(ns) = get(&mut flow, "nodes").and_then(Value::as_sequence_mut) {
                ns.push(aim);
            }
            let inputs = get(node(&mut flow, "tracker")?, "inputs")
                .and_then(Value::as_mapping_mut)
                .context("tracker inputs")?;
            inputs.insert("target".into(), "aimpoint/observed".into());
            params(&mut flow, "treatment")?.insert("gate_mm".into(), 1000.0.into());
        }
        _ => {}
    }
    Ok(flow)
}

fn json(path: &Path) -> anyhow::Result<serde_json::Value> {
    let text = std::fs::read_to_string(path).with_context(|| path.display().to_string())?;
    Ok(serde_json::from_str(&text)?)
}

/// The breathing's mean position: Lujan's `z0 − b cos²ⁿ` averages `z0 − b·C(2n, n)/4ⁿ` along
/// its direction (the mean of cos²ⁿ over a period).
fn mean_position(motion: &Value) -> anyhow::Result<[f64; 3]> {
    let f = |k: &str| -> anyhow::Result<Vec<f64>> {
        serde_yaml_ng::from_value(motion.get(k).cloned().context(k.to_owned())?).map_err(Into::into)
    };
    let c = f("center_m")?;
    let d = f("direction").unwrap_or_else(|_| vec![0.0, 1.0, 0.0]);
    let b: f64 =
        serde_yaml_ng::from_value(motion.get("amplitude_m").cloned().context("amplitude_m")?)?;
    let n: u32 = motion.get("n").and_then(Value::as_u64).unwrap_or(2) as u32;
    let mut mean_cos = 1.0;
    for k in 1..=n {
        mean_cos *= (n + k) as f64 / k as f64 / 4.0;
    }
    let norm = d.iter().map(|v| v * v).sum::<f64>().sqrt();
    Ok(std::array::from_fn(|a| c[a] - b * mean_cos * d[a] / norm))
}

/// Runs `beamflow compare`.
pub fn run(a: CompareArgs) -> anyhow::Result<()> {
    let text =
        std::fs::read_to_string(&a.dataflow).with_context(|| a.dataflow.display().to_string())?;
    let base: Value = serde_yaml_ng::from_str(&text)?;
    let dir = std::path::absolute(a.dataflow.parent().unwrap_or(Path::new(".")))?;
    let out = std::path::absolute(&a.out)?;
    let plan_arg = a
        .plan
        .as_ref()
        .map(std::path::absolute)
        .transpose()?
        .map(|p| p.display().to_string());
    let mut probe = base.clone();
    relocate(&mut probe, None, &dir, &out);
    if let Some(p) = &plan_arg {
        params(&mut probe, "dose")?.insert("plan".into(), p.clone().into());
    }
    let plan_path = params(&mut probe, "dose")?
        .get("plan")
        .and_then(Value::as_str)
        .context("the dose node has no plan")?
        .to_owned();
    let plan = Plan::load(Path::new(&plan_path))?;
    let motion = params(&mut probe, "target")?
        .get("motion")
        .cloned()
        .context("target motion")?;
    let mean_m = mean_position(&motion)?;
    let exe = std::env::current_exe()?;
    let mut summaries = Vec::new();
    for (variant, what) in VARIANTS {
        let into = out.join(variant);
        std::fs::create_dir_all(&into)?;
        let flow = variant_flow(&base, variant, &dir, &into, &plan_arg, mean_m)?;
        let file = into.join("flow.yaml");
        std::fs::write(&file, serde_yaml_ng::to_string(&flow)?)?;
        println!("compare: {what}: beamflow run {}", file.display());
        let log = std::fs::File::create(into.join("run.log"))?;
        let status = std::process::Command::new(&exe)
            .args(["run", &file.display().to_string(), "--timeout", "1200s"])
            .stdout(log.try_clone()?)
            .stderr(log)
            .status()?;
        anyhow::ensure!(
            status.success(),
            "{variant}: the run failed ({status}); see {}",
            into.join("run.log").display()
        );
        summaries.push((variant, what, into));
    }
    let target_mm = plan.target_m.map(|v| v * 1000.0);
    let anatomy = Anatomy::default();
    let reference = read_nrrd(&summaries[0].2.join("dose.nrrd"), target_mm)?;
    let gtv = voxels(&reference, &anatomy, Structure::Gtv);
    let mut rows = Vec::new();
    for (variant, what, into) in &summaries {
        let dose = json(&into.join("dose-summary.json"))?;
        let record = json(&into.join("record.json"))?;
        let grid = read_nrrd(&into.join("dose.nrrd"), target_mm)?;
        let g = gamma(&reference, &grid, &gtv, 0.03, 1.0);
        let d = &dose["delivered"];
        let num = |v: &serde_json::Value| v.as_f64().unwrap_or(f64::NAN);
        rows.push(Row {
            variant: variant.to_string(),
            what: what.to_string(),
            gtv_d95_gy: num(&d["gtv"]["d95_gy"]),
            gtv_d95_of_rx: num(&dose["gtv_d95_of_rx"]),
            ptv_v100: num(&d["ptv"]["v100"]),
            normal_tissue_mean_gy: num(&d["normal_tissue"]["mean_gy"]),
            tcp: num(&d["tumour"]["tcp"]),
            log10_kill: num(&d["tumour"]["log10_kill"]),
            treatment_s: num(&record["total_s"]),
            beam_on_s: num(&record["beam_on_s"]),
            gamma_pass_gtv: g.pass_rate,
        });
    }
    let rx = plan.prescription.dose_gy / f64::from(plan.prescription.fractions.max(1));
    let amplitude = motion
        .get("amplitude_m")
        .and_then(Value::as_f64)
        .unwrap_or(0.0);
    let mut md = format!(
        "# Does tracking pay? Plan `{}`, {rx:.2} Gy per fraction × {}, {:.0} mm breathing\n\n\
         | run | GTV D95 (Gy) | GTV D95 / Rx | PTV V100 | ring mean (Gy) | TCP | log₁₀ cell kill | time (s) | beam on (s) | gamma 3%/1mm GTV |\n\
         |---|---|---|---|---|---|---|---|---|---|\n",
        plan.name,
        plan.prescription.fractions,
        amplitude * 1000.0
    );
    for r in &rows {
        md.push_str(&format!(
            "| {} | {:.2} | {:.1} % | {:.1} % | {:.2} | {:.3} | {:.1} | {:.1} | {:.1} | {:.1} % |\n",
            r.what,
            r.gtv_d95_gy,
            100.0 * r.gtv_d95_of_rx,
            100.0 * r.ptv_v100,
            r.normal_tissue_mean_gy,
            r.tcp,
            r.log10_kill,
            r.treatment_s,
            r.beam_on_s,
            100.0 * r.gamma_pass_gtv
        ));
    }
    md.push_str(&format!(
        "\nThe untracked run keeps the tracked plan's cones and MU. A static treatment would plan \
         on an ITV — the GTV swept by the motion, {:.0} mm along the breathing direction — plus \
         the set-up margin ({} mm here): a target of about {:.0} × {:.0} mm, larger cones and \
         more lung irradiated. Gamma is global, 3 % of the reference's maximum, 1 mm, over the \
         GTV of the no-motion dose. TCP and cell kill are the linear–quadratic model's over the \
         whole course (every fraction as this one; α 0.3 Gy⁻¹, α/β 10 Gy, 10⁷ clonogens/cm³). Every run's files are in its folder ({}/<run>/).\n",
        amplitude * 1000.0,
        anatomy.ptv_margin_mm,
        2.0 * anatomy.ptv_radius_mm() + amplitude * 1000.0,
        2.0 * anatomy.ptv_radius_mm(),
        out.display()
    ));
    std::fs::write(out.join("comparison.md"), &md)?;
    std::fs::write(
        out.join("comparison.json"),
        serde_json::to_string_pretty(&serde_json::json!({
            "plan": plan.name, "rx_gy": rx, "amplitude_m": amplitude, "rows": rows
        }))?,
    )?;
    print!("{md}");
    println!(
        "compare: wrote {} and comparison.json",
        out.join("comparison.md").display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mean_of_lujans_cos4_breathing_is_three_eighths_of_the_amplitude_in() {
        let m: Value = serde_yaml_ng::from_str(
            "{mode: breathing, center_m: [1, 0, 0], direction: [0, 2, 0], amplitude_m: 0.02, n: 2}",
        )
        .expect("yaml");
        let p = mean_position(&m).expect("mean");
        assert!(
            (p[1] + 0.02 * 3.0 / 8.0).abs() < 1e-15 && p[0] == 1.0,
            "{p:?}"
        );
    }

    #[test]
    fn each_variant_changes_only_what_it_says() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let text = std::fs::read_to_string(root.join("dataflows/treatment.yaml")).expect("read");
        let base: Value = serde_yaml_ng::from_str(&text).expect("yaml");
        let dir = root.join("dataflows");
        let into = Path::new("/tmp/x");
        let f = |v| variant_flow(&base, v, &dir, into, &None, [1.0, -0.0075, 0.0]).expect("flow");
        let mut shipped = f("tracked-gated");
        let p = params(&mut shipped, "dose").expect("dose");
        assert_eq!(p["summary_path"], Value::from("/tmp/x/dose-summary.json"));
        assert!(
            p["plan"]
                .as_str()
                .expect("plan")
                .ends_with("dataflows/../plans/cyberknife-example.yaml")
        );
        let mut still = f("no-motion");
        assert_eq!(
            params(&mut still, "target").expect("t")["motion"]["mode"],
            Value::from("static")
        );
        let mut open = f("tracked-ungated");
        assert_eq!(
            params(&mut open, "treatment").expect("t")["gate_mm"],
            Value::from(1000.0)
        );
        let mut blind = f("untracked");
        let aim = node(&mut blind, "aimpoint").expect("aimpoint").clone();
        assert_eq!(
            aim["params"]["motion"]["position_m"][1],
            Value::from(-0.0075)
        );
        let tracker = node(&mut blind, "tracker").expect("tracker");
        assert_eq!(
            tracker["inputs"]["target"],
            Value::from("aimpoint/observed")
        );
        assert_eq!(tracker["inputs"]["truth"], Value::from("target/truth"));
    }
}
