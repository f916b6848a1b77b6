//! The dose node's grid: isodose bands on the three planes through the tumour (in the treatment
//! room's 3-D view, where the dose lies in the world) and the DVH of each structure (a 2-D view:
//! dose in % of the prescription across, volume in % up).

use beamflow_messages::DoseGrid;

use crate::Mirror;

/// A voxel's (i, j, k).
type Voxel = (usize, usize, usize);

/// Isodose bands, as fractions of the prescription, lowest first, and their colours.
const BANDS: [(f64, [u8; 3]); 4] = [
    (0.5, [60, 90, 220]),
    (0.8, [40, 170, 80]),
    (1.0, [240, 200, 30]),
    (1.1, [220, 40, 40]),
];

fn band(fraction: f64) -> Option<[u8; 3]> {
    BANDS
        .iter()
        .rev()
        .find(|(level, _)| fraction >= *level)
        .map(|(_, c)| *c)
}

impl Mirror {
    /// `…/isodose/{xy,xz,yz}` (points at the voxel centres of each central plane at ≥ 50 % of
    /// the prescription, coloured by band), `…/dvh/{GTV,PTV,ring}` and `…/dvh/axes`, a line in
    /// `…/log`.
    pub(crate) fn dose_grid(&mut self, entity: &str, m: &DoseGrid) -> anyhow::Result<bool> {
        self.set_time(m.header.stamp_ns);
        let [nx, ny, nz] = m.dims.map(|d| d as usize);
        let h = m.spacing_m;
        let at = |i: usize, j: usize, k: usize| f64::from(m.dose_gy[i + nx * (j + ny * k)]);
        let centre = |i: usize, j: usize, k: usize| {
            [
                (m.origin_m[0] + h * i as f64) as f32,
                (m.origin_m[1] + h * j as f64) as f32,
                (m.origin_m[2] + h * k as f64) as f32,
            ]
        };
        let (cx, cy, cz) = (nx / 2, ny / 2, nz / 2);
        let planes: [(&str, Vec<Voxel>); 3] = [
            (
                "xy",
                (0..ny)
                    .flat_map(|j| (0..nx).map(move |i| (i, j, cz)))
                    .collect(),
            ),
            (
                "xz",
                (0..nz)
                    .flat_map(|k| (0..nx).map(move |i| (i, cy, k)))
                    .collect(),
            ),
            (
                "yz",
                (0..nz)
                    .flat_map(|k| (0..ny).map(move |j| (cx, j, k)))
                    .collect(),
            ),
        ];
        for (name, voxels) in planes {
            let mut points = Vec::new();
            let mut colours = Vec::new();
            for (i, j, k) in voxels {
                if let Some(c) = band(at(i, j, k) / m.rx_gy) {
                    points.push(centre(i, j, k));
                    colours.push(rerun::Color::from_rgb(c[0], c[1], c[2]));
                }
            }
            self.rec.log(
                format!("{entity}/isodose/{name}"),
                &rerun::Points3D::new(points)
                    .with_colors(colours)
                    .with_radii([(h * 0.5) as f32]),
            )?;
        }
        // The DVH in its own 2-D space: x = dose (% of Rx), y = 100 − volume (%) so that up is
        // more volume in a 2-D view (whose y points down).
        let colours = [[214, 39, 40], [31, 119, 180], [44, 160, 44]];
        for (c, curve) in m.dvh.iter().enumerate() {
            let line: Vec<[f32; 2]> = curve
                .dose_gy
                .iter()
                .zip(&curve.volume)
                .map(|(d, v)| [(100.0 * d / m.rx_gy) as f32, (100.0 - 100.0 * v) as f32])
                .collect();
            let [r, g, b] = colours[c % colours.len()];
            self.rec.log(
                format!("{entity}/dvh/{}", curve.structure),
                &rerun::LineStrips2D::new([line])
                    .with_colors([rerun::Color::from_rgb(r, g, b)])
                    .with_labels([curve.structure.clone()])
                    .with_radii([0.4f32]),
            )?;
        }
        self.rec.log(
            format!("{entity}/dvh/axes"),
            &rerun::LineStrips2D::new([
                vec![[0.0f32, 0.0], [0.0, 100.0], [150.0, 100.0]],
                vec![[100.0, 0.0], [100.0, 100.0]],
            ])
            .with_colors([rerun::Color::from_rgb(150, 150, 150)])
            .with_labels(["", "Rx"])
            .with_radii([0.2f32]),
        )?;
        let max = m.dose_gy.iter().copied().fold(0.0f32, f32::max);
        self.text(
            &format!("{entity}/log"),
            format!(
                "dose: {:.1} MU on {}×{}×{} voxels of {:.1} mm, max {max:.2} Gy ({:.0} % of {:.2} Gy)",
                m.mu,
                nx,
                ny,
                nz,
                h * 1e3,
                100.0 * f64::from(max) / m.rx_gy,
                m.rx_gy
            ),
            "INFO",
        )?;
        Ok(true)
    }
}
