//! The end of a run: the dose from the bins, scored against the prescription and against the
//! planned dose (no motion, every beam aimed exactly), and written where a physicist opens it:
//! the summary (JSON), the grid (NRRD, with its geometry) and the DVH (PNG).

use std::path::Path;

use beamflow_dose::gamma::gamma;
use beamflow_dose::summary::{DoseFigures, Scoring, doses, figures, voxels};
use beamflow_dose::{Anatomy, Grid, Medium, Structure};
use beamflow_messages::{DoseGrid, DvhCurve, Header};
use beamflow_treatment::Plan;
use beamflow_treatment::dose_plan::planned_dose;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};
use serde::Serialize;

/// Gamma criteria: 3 % of the reference maximum, 1 mm (the issue's).
pub const GAMMA_DOSE: f64 = 0.03;
/// Gamma distance, mm.
pub const GAMMA_DTA_MM: f64 = 1.0;

/// Scores the bins.
pub struct Reporter {
    /// The plan (its target places the grid in the world; its prescription scores it).
    pub plan: Plan,
    /// The patient model.
    pub anatomy: Anatomy,
    /// Scoring.
    pub scoring: Scoring,
    /// The planned dose.
    pub planned: Grid,
}

/// A run's dose and its scores.
#[derive(Debug, Clone)]
pub struct DoseResult {
    /// The dose delivered.
    pub grid: Grid,
    /// Its figures.
    pub figures: DoseFigures,
    /// The planned dose's figures.
    pub planned: DoseFigures,
    /// GTV gamma pass rate against the planned dose.
    pub gamma_pass_gtv: f64,
    /// Seconds the scoring took at the end (figures and gamma).
    pub compute_s: f64,
}

/// The DVH dose levels: 0 to 1.5 × the prescription in 1 % steps of it.
fn levels(rx: f64) -> Vec<f64> {
    (0..=150).map(|i| rx * i as f64 / 100.0).collect()
}

impl Reporter {
    /// A reporter for `plan` on `anatomy` (the planned dose computed now).
    pub fn new(plan: Plan, anatomy: Anatomy, scoring: Scoring) -> Self {
        let planned = planned_dose(&plan, &Grid::shipped(), &Medium::Patient(anatomy));
        Self {
            plan,
            anatomy,
            scoring,
            planned,
        }
    }

    /// A zero grid of the shipped geometry.
    pub fn empty_grid(&self) -> Grid {
        self.planned.zeros_like()
    }

    /// What the beam passes through.
    pub fn medium(&self) -> Medium {
        Medium::Patient(self.anatomy)
    }

    /// The delivered dose `grid`, scored.
    pub fn score(&self, grid: Grid) -> DoseResult {
        let t = std::time::Instant::now();
        let gtv = voxels(&self.planned, &self.anatomy, Structure::Gtv);
        let g = gamma(&self.planned, &grid, &gtv, GAMMA_DOSE, GAMMA_DTA_MM);
        DoseResult {
            figures: figures(&grid, &self.anatomy, &self.scoring),
            planned: figures(&self.planned, &self.anatomy, &self.scoring),
            gamma_pass_gtv: g.pass_rate,
            grid,
            compute_s: t.elapsed().as_secs_f64(),
        }
    }

    fn curves(&self, grid: &Grid) -> Vec<DvhCurve> {
        let rx = self.scoring.rx_gy;
        let lv = levels(rx);
        [
            ("GTV", Structure::Gtv),
            ("PTV", Structure::Ptv),
            ("ring", Structure::Ring),
        ]
        .into_iter()
        .map(|(name, s)| DvhCurve {
            structure: name.into(),
            volume: doses(grid, &self.anatomy, s).dvh(&lv),
            dose_gy: lv.clone(),
        })
        .collect()
    }

    /// The grid as the message the mirror draws (placed at the plan's target in the world).
    pub fn message(&self, r: &DoseResult, mu: f64, stamp_ns: u64) -> DoseGrid {
        let g = &r.grid;
        DoseGrid {
            header: Header::new(stamp_ns, "world"),
            origin_m: std::array::from_fn(|a| self.plan.target_m[a] + g.origin_mm[a] / 1000.0),
            spacing_m: g.spacing_mm / 1000.0,
            dims: g.dims.map(|d| d as u32),
            dose_gy: g.data.iter().map(|&d| d as f32).collect(),
            rx_gy: self.scoring.rx_gy,
            mu,
            dvh: self.curves(g),
        }
    }

    /// The grid (NRRD), placed in the world (mm) at the plan's target.
    pub fn write_grid(&self, grid: &Grid, path: &Path) -> std::io::Result<()> {
        grid.write_nrrd(path, self.plan.target_m.map(|v| v * 1000.0))
    }

    /// The DVH figure (PNG): GTV, PTV and ring, delivered (solid) and planned (dashed).
    pub fn write_dvh(&self, r: &DoseResult, path: &Path) -> anyhow::Result<()> {
        ensure_font()?;
        let rx = self.scoring.rx_gy;
        let root = BitMapBackend::new(path, (900, 600)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut ch = ChartBuilder::on(&root)
            .caption(
                format!(
                    "DVH — plan `{}`, {:.2} Gy per fraction (GTV D95 {:.1} %, gamma 3%/1mm {:.1} %)",
                    self.plan.name,
                    rx,
                    100.0 * r.figures.gtv.d95_gy / rx,
                    100.0 * r.gamma_pass_gtv
                ),
                ("sans-serif", 18),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..1.5 * rx, 0.0..101.0)?;
        ch.configure_mesh()
            .x_desc("dose (Gy per fraction)")
            .y_desc("volume (%)")
            .label_style(("sans-serif", 13))
            .draw()?;
        let colours = [
            RGBColor(214, 39, 40),
            RGBColor(31, 119, 180),
            RGBColor(44, 160, 44),
        ];
        let lv = levels(rx);
        for ((curve, planned), col) in self
            .curves(&r.grid)
            .iter()
            .zip(self.curves(&self.planned))
            .zip(colours)
        {
            ch.draw_series(LineSeries::new(
                lv.iter().zip(&curve.volume).map(|(&d, &v)| (d, 100.0 * v)),
                ShapeStyle::from(&col).stroke_width(2),
            ))?
            .label(format!("{} delivered", curve.structure))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], col));
            ch.draw_series(DashedLineSeries::new(
                lv.iter()
                    .zip(&planned.volume)
                    .map(|(&d, &v)| (d, 100.0 * v)),
                6,
                4,
                ShapeStyle::from(&col.mix(0.6)).stroke_width(1),
            ))?
            .label(format!("{} planned", curve.structure))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], col.mix(0.6)));
        }
        ch.draw_series(std::iter::once(PathElement::new(
            vec![(rx, 0.0), (rx, 101.0)],
            ShapeStyle::from(&BLACK.mix(0.4)),
        )))?;
        ch.configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .label_font(("sans-serif", 13))
            .position(SeriesLabelPosition::LowerLeft)
            .draw()?;
        root.present()?;
        Ok(())
    }
}

/// DejaVu Sans Mono, the binary's bundled font (`assets/fonts/DejaVu-LICENSE.txt`).
static FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSansMono.ttf");

fn ensure_font() -> anyhow::Result<()> {
    static ONCE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *ONCE.get_or_init(|| register_font("sans-serif", FontStyle::Normal, FONT).is_ok());
    anyhow::ensure!(ok, "the bundled font does not load");
    Ok(())
}

/// The summary file.
#[derive(Debug, Clone, Serialize)]
pub struct DoseSummary<'a> {
    /// Plan name.
    pub plan: &'a str,
    /// Prescription per fraction, Gy, and fractions.
    pub scoring: Scoring,
    /// The delivered dose's figures.
    pub delivered: &'a DoseFigures,
    /// The planned dose's figures (no motion, exact aim).
    pub planned: &'a DoseFigures,
    /// GTV D95 delivered over the prescription.
    pub gtv_d95_of_rx: f64,
    /// Gamma 3 %/1 mm of the delivered dose against the planned, over the GTV.
    pub gamma_pass_gtv: f64,
    /// The counts of the beam log.
    pub counts: &'a crate::core::DoseCounts,
    /// Grid geometry.
    pub grid: GridInfo,
    /// Where the grid and the DVH were written, if anywhere.
    pub files: Vec<String>,
    /// Seconds the scoring took at the end.
    pub compute_s: f64,
}

/// The grid's geometry, for the summary.
#[derive(Debug, Clone, Serialize)]
pub struct GridInfo {
    /// Voxels a side.
    pub dims: [usize; 3],
    /// Voxel size, mm.
    pub spacing_mm: f64,
    /// Voxel (0, 0, 0) centre in the world, mm.
    pub origin_world_mm: [f64; 3],
}
