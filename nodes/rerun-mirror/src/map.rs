//! The mapper's grid as an image in the map view, cropped to its known cells.

use beamflow_messages::OccupancyGrid;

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
}
