//! The mapper's grid as an image in the map view, cropped to its known cells, and its pose
//! graph.

use beamflow_messages::{OccupancyGrid, PoseGraph};

use crate::draw::p2;
use crate::{Crop, MAP_MARGIN_CELLS, Mirror};

impl Mirror {
    /// The occupancy grid as an image in the map view, updated in place: map_saver's greys
    /// (unknown 205, free 254, occupied 0, shades between), north up, one pixel per cell.
    pub(crate) fn grid(&mut self, entity: &str, m: &OccupancyGrid) -> anyhow::Result<bool> {
        self.set_time(m.header.stamp_ns);
        let (w, h) = (m.width as usize, m.height as usize);
        // The known cells' bounding box, with a margin: the image is cropped to it, so that the
        // view (which fits its data) shows the map large, not the mapper's whole empty grid.
        let (mut c0, mut c1, mut r0, mut r1) = (usize::MAX, 0, usize::MAX, 0);
        let mut known = 0;
        for row in 0..h {
            for col in 0..w {
                if (m.data[row * w + col] as i8) >= 0 {
                    known += 1;
                    (c0, c1, r0, r1) = (c0.min(col), c1.max(col), r0.min(row), r1.max(row));
                }
            }
        }
        let crop = if known == 0 {
            Crop {
                col: 0,
                row: 0,
                width: w,
                height: h,
            }
        } else {
            let margin = MAP_MARGIN_CELLS;
            let (c0, r0) = (c0.saturating_sub(margin), r0.saturating_sub(margin));
            let (c1, r1) = ((c1 + margin).min(w - 1), (r1 + margin).min(h - 1));
            Crop {
                col: c0,
                row: r0,
                width: c1 - c0 + 1,
                height: r1 - r0 + 1,
            }
        };
        let mut img = vec![205u8; crop.width * crop.height];
        for j in 0..crop.height {
            // Image rows go north to south; grid rows south to north.
            let row = crop.row + crop.height - 1 - j;
            for i in 0..crop.width {
                let v = m.data[row * w + crop.col + i] as i8;
                if v >= 0 {
                    img[j * crop.width + i] = (254.0 - 2.54 * v as f64).round() as u8;
                }
            }
        }
        let res = m.resolution as f32;
        self.rec.log(
            format!("{entity}/image"),
            &[
                &rerun::Image::from_l8(img, [crop.width as u32, crop.height as u32])
                    .with_draw_order(-10.0) as &dyn rerun::AsComponents,
                &rerun::Transform3D::from_translation([
                    m.origin.x as f32 + crop.col as f32 * res,
                    -(m.origin.y as f32 + (crop.row + crop.height) as f32 * res),
                    0.0,
                ])
                .with_scale([res, res, 1.0]),
            ],
        )?;
        self.scalar(&format!("{entity}/known_cells"), known as f64)?;
        self.last_map = Some((m.width, m.height, known, crop));
        Ok(true)
    }

    /// The pose graph in the map view, as slam_toolbox draws its graph: the nodes (points) on
    /// the chain of sequential edges, and each loop closure as a line from the submap's node
    /// it is seen from to the node matched, green, or red when the optimiser switched it off. Each
    /// graph replaces the last (it is the whole graph, re-optimised).
    pub(crate) fn pose_graph(&mut self, entity: &str, g: &PoseGraph) -> anyhow::Result<bool> {
        self.set_time(g.header.stamp_ns);
        let pts: Vec<[f32; 2]> = g.x.iter().zip(&g.y).map(|(&x, &y)| p2(x, y)).collect();
        self.rec.log(
            format!("{entity}/nodes"),
            &rerun::Points2D::new(pts.iter().copied())
                .with_radii([0.035f32])
                .with_colors([rerun::Color::from_rgb(90, 90, 230)])
                .with_draw_order(26.0),
        )?;
        self.rec.log(
            format!("{entity}/edges"),
            &rerun::LineStrips2D::new([pts.clone()])
                .with_colors([rerun::Color::from_rgb(150, 150, 240)])
                .with_draw_order(24.0),
        )?;
        for (path, outlier, color) in [
            ("closures", false, rerun::Color::from_rgb(20, 200, 60)),
            ("closures_off", true, rerun::Color::from_rgb(230, 30, 30)),
        ] {
            let lines: Vec<[[f32; 2]; 2]> = g
                .closures
                .iter()
                .filter(|c| c.outlier == outlier)
                .map(|c| [pts[c.from as usize], pts[c.to as usize]])
                .collect();
            self.rec.log(
                format!("{entity}/{path}"),
                &rerun::LineStrips2D::new(lines.iter().copied())
                    .with_colors([color])
                    // In screen points: a closure is a few metres long in a map of tens.
                    .with_radii([rerun::components::Radius::new_ui_points(2.5)])
                    .with_draw_order(32.0),
            )?;
            self.scalar(&format!("{entity}/count/{path}"), lines.len() as f64)?;
        }
        Ok(true)
    }
}
