//! Figures (PNG, plotters with a bundled font so they render the same on any machine).

use std::path::Path;

use anyhow::Context;
use beamflow_robots::arm::ArmModel;
use beamflow_robots::arm::circle::{CircleMethod, CircleRun};
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

/// DejaVu Sans Mono (free licence, `assets/fonts/DejaVu-LICENSE.txt`).
static FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSansMono.ttf");

fn ensure_font() -> anyhow::Result<()> {
    static ONCE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *ONCE.get_or_init(|| register_font("sans-serif", FontStyle::Normal, FONT).is_ok());
    anyhow::ensure!(ok, "the bundled font does not load");
    Ok(())
}

fn color(method: CircleMethod) -> RGBColor {
    match method {
        CircleMethod::OpenLoop => RGBColor(214, 39, 40),
        CircleMethod::ClosedLoop => RGBColor(31, 119, 180),
    }
}

fn label(method: CircleMethod) -> &'static str {
    match method {
        CircleMethod::OpenLoop => "open loop (report)",
        CircleMethod::ClosedLoop => "closed loop",
    }
}

fn span(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    // A flat series still gets a readable axis: at least 5 % of its magnitude, or 0.01.
    let pad = ((hi - lo) * 0.08)
        .max(0.05 * lo.abs().max(hi.abs()))
        .max(0.01);
    (lo - pad, hi + pad)
}

/// The report's figure, regenerated: the drawn circle in the XZ plane, the joint torques over
/// time, and the radius error of both methods.
pub fn circle_figure(path: &Path, model: &ArmModel, runs: &[CircleRun]) -> anyhow::Result<()> {
    ensure_font()?;
    let root = BitMapBackend::new(path, (1000, 1250)).into_drawing_area();
    root.fill(&WHITE)?;
    let (title, body) = root.split_vertically(50);
    title.titled(
        &format!(
            "{}: report circle (r = 100 mm, 5 s, XZ plane), static torques for its wrench",
            model.name
        ),
        ("sans-serif", 20),
    )?;
    let panels = body.split_evenly((4, 2));
    let run0 = runs.first().context("no run")?;
    let c = run0.circle;

    // Panel 0: the path in the XZ plane (mm).
    {
        let all = runs.iter().flat_map(|r| r.samples.iter());
        let (x0, x1) = span(all.clone().map(|s| s.tool_m.x * 1e3));
        let (z0, z1) = span(all.map(|s| s.tool_m.z * 1e3));
        let mut ch = ChartBuilder::on(&panels[0])
            .caption("drawn circle", ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(50)
            .build_cartesian_2d(x0..x1, z0..z1)?;
        ch.configure_mesh()
            .x_desc("x (mm)")
            .y_desc("z (mm)")
            .label_style(("sans-serif", 12))
            .draw()?;
        ch.draw_series(LineSeries::new(
            (0..=360).map(|d| {
                let a = (d as f64).to_radians();
                (
                    (c.center_m.x + c.radius_m * a.cos()) * 1e3,
                    (c.center_m.z + c.radius_m * a.sin()) * 1e3,
                )
            }),
            ShapeStyle::from(&RGBColor(160, 160, 160)).stroke_width(4),
        ))?
        .label("ideal")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], RGBColor(160, 160, 160)));
        for run in runs {
            let col = color(run.method);
            ch.draw_series(LineSeries::new(
                run.samples
                    .iter()
                    .map(|s| (s.tool_m.x * 1e3, s.tool_m.z * 1e3)),
                col,
            ))?
            .label(label(run.method))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], col));
        }
        ch.configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .label_font(("sans-serif", 12))
            .draw()?;
    }

    // Panels 1..=dof: torques.
    let dof = model.dof().min(6);
    for i in 0..dof {
        let all = runs.iter().flat_map(|r| r.samples.iter());
        let (lo, hi) = span(all.map(|s| s.tau_nm[i]));
        let mut ch = ChartBuilder::on(&panels[1 + i])
            .caption(
                format!("τ {} (N·m)", model.joints[i].name),
                ("sans-serif", 16),
            )
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..c.period_s, lo..hi)?;
        ch.configure_mesh()
            .x_desc("t (s)")
            .label_style(("sans-serif", 12))
            .draw()?;
        for run in runs {
            ch.draw_series(LineSeries::new(
                run.samples.iter().map(|s| (s.t_s, s.tau_nm[i])),
                color(run.method),
            ))?;
        }
    }

    // Last panel: radius error (mm).
    {
        let all = runs.iter().flat_map(|r| r.samples.iter());
        let (lo, hi) = span(all.map(|s| s.radius_error_m * 1e3));
        let mut ch = ChartBuilder::on(&panels[7])
            .caption("radius error (mm)", ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..c.period_s, lo..hi)?;
        ch.configure_mesh()
            .x_desc("t (s)")
            .label_style(("sans-serif", 12))
            .draw()?;
        for run in runs {
            let col = color(run.method);
            let rms = run.radius_error_rms_m() * 1e3;
            ch.draw_series(LineSeries::new(
                run.samples.iter().map(|s| (s.t_s, s.radius_error_m * 1e3)),
                col,
            ))?
            .label(format!("{}: RMS {rms:.4} mm", label(run.method)))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], col));
        }
        ch.configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .label_font(("sans-serif", 12))
            .draw()?;
    }
    root.present()?;
    Ok(())
}
