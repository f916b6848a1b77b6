//! A regular voxel grid of doses (Gy) in the tumour's frame, and its file: NRRD (Teem's
//! format, read by 3D Slicer, ITK, `pynrrd`), with the geometry in the header — the voxel
//! centres' origin and spacing in millimetres — so a user loads it where it lies.

use std::io::Write;
use std::path::Path;

use crate::anatomy::V3;

/// A dose grid: voxel `(i, j, k)` is centred at `origin + spacing·(i, j, k)` (mm); values in Gy,
/// x fastest.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    /// Centre of voxel (0, 0, 0), mm.
    pub origin_mm: [f64; 3],
    /// Voxel size, mm (cubic).
    pub spacing_mm: f64,
    /// Voxels along x, y, z.
    pub dims: [usize; 3],
    /// Dose, Gy.
    pub data: Vec<f64>,
}

impl Grid {
    /// A zero grid of `n` voxels a side of `spacing_mm`, centred on the origin.
    pub fn centred(n: usize, spacing_mm: f64) -> Self {
        let half = (n as f64 - 1.0) / 2.0 * spacing_mm;
        Self {
            origin_mm: [-half; 3],
            spacing_mm,
            dims: [n; 3],
            data: vec![0.0; n * n * n],
        }
    }

    /// The grid the dose node and the planner use: 51³ voxels of 2 mm, ±50 mm about the target
    /// (the issue asks for ≤ 2 mm; the 50 % isodose of the shipped plan lies inside).
    pub fn shipped() -> Self {
        Self::centred(51, 2.0)
    }

    /// A zero grid of the same geometry.
    pub fn zeros_like(&self) -> Self {
        Self {
            data: vec![0.0; self.data.len()],
            ..self.clone()
        }
    }

    /// Voxels.
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// Whether the grid has no voxel.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Voxel volume, cm³.
    pub fn voxel_cc(&self) -> f64 {
        (self.spacing_mm / 10.0).powi(3)
    }

    /// The flat index of voxel `(i, j, k)`.
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    /// Centre of the voxel at flat index `n`, mm.
    pub fn centre(&self, n: usize) -> V3 {
        let i = n % self.dims[0];
        let j = (n / self.dims[0]) % self.dims[1];
        let k = n / (self.dims[0] * self.dims[1]);
        V3::new(
            self.origin_mm[0] + self.spacing_mm * i as f64,
            self.origin_mm[1] + self.spacing_mm * j as f64,
            self.origin_mm[2] + self.spacing_mm * k as f64,
        )
    }

    /// Trilinear interpolation at `p` (mm); 0 outside the grid's centres.
    pub fn sample(&self, p: &V3) -> f64 {
        let mut base = [0usize; 3];
        let mut frac = [0.0; 3];
        for a in 0..3 {
            let u = (p[a] - self.origin_mm[a]) / self.spacing_mm;
            if !(u >= 0.0 && u <= (self.dims[a] - 1) as f64) {
                return 0.0;
            }
            let b = (u.floor() as usize).min(self.dims[a].saturating_sub(2));
            base[a] = b;
            frac[a] = u - b as f64;
        }
        let mut v = 0.0;
        for (dk, wk) in [(0, 1.0 - frac[2]), (1, frac[2])] {
            for (dj, wj) in [(0, 1.0 - frac[1]), (1, frac[1])] {
                for (di, wi) in [(0, 1.0 - frac[0]), (1, frac[0])] {
                    let w = wi * wj * wk;
                    if w != 0.0 {
                        v += w * self.data[self.index(base[0] + di, base[1] + dj, base[2] + dk)];
                    }
                }
            }
        }
        v
    }

    /// The largest dose, Gy.
    pub fn max(&self) -> f64 {
        self.data.iter().copied().fold(0.0, f64::max)
    }

    /// Writes the grid as NRRD (raw little-endian f32, Gy). `origin_world_mm` places the
    /// tumour frame's origin in the world (the planned target), so the file's space is the
    /// robot's world frame in mm.
    pub fn write_nrrd(&self, path: &Path, origin_world_mm: [f64; 3]) -> std::io::Result<()> {
        let o = [
            self.origin_mm[0] + origin_world_mm[0],
            self.origin_mm[1] + origin_world_mm[1],
            self.origin_mm[2] + origin_world_mm[2],
        ];
        let s = self.spacing_mm;
        let header = format!(
            "NRRD0004\n# beamflow dose, Gy; space: the robot's world frame (REP-103), mm\n\
             type: float\ndimension: 3\nspace dimension: 3\nsizes: {} {} {}\n\
             space directions: ({s},0,0) (0,{s},0) (0,0,{s})\nkinds: domain domain domain\n\
             endian: little\nencoding: raw\nspace origin: ({},{},{})\nspace units: \"mm\" \"mm\" \"mm\"\n\
             content: dose (Gy)\n\n",
            self.dims[0], self.dims[1], self.dims[2], o[0], o[1], o[2]
        );
        let mut bytes = header.into_bytes();
        bytes.reserve(self.data.len() * 4);
        for v in &self.data {
            bytes.extend_from_slice(&(*v as f32).to_le_bytes());
        }
        let mut f = std::fs::File::create(path)?;
        f.write_all(&bytes)
    }
}

/// Reads a grid written by [`Grid::write_nrrd`]; `origin_world_mm` is subtracted from its space
/// origin (the tumour frame's origin in the world, as given when it was written).
pub fn read_nrrd(path: &Path, origin_world_mm: [f64; 3]) -> std::io::Result<Grid> {
    let bad = |why: &str| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("{}: {why}", path.display()),
        )
    };
    let bytes = std::fs::read(path)?;
    let split = bytes
        .windows(2)
        .position(|w| w == b"\n\n")
        .ok_or_else(|| bad("no end of header"))?
        + 2;
    let header = String::from_utf8_lossy(&bytes[..split]);
    let field = |name: &str| {
        header
            .lines()
            .find_map(|l| l.strip_prefix(name).map(str::trim))
            .ok_or_else(|| bad(&format!("no `{name}`")))
    };
    if field("type:")? != "float" || field("encoding:")? != "raw" {
        return Err(bad("only raw float grids are read"));
    }
    let dims: Vec<usize> = field("sizes:")?
        .split_whitespace()
        .map(|v| v.parse().map_err(|_| bad("sizes")))
        .collect::<Result<_, _>>()?;
    let numbers = |s: &str| -> Vec<f64> {
        s.split(|c: char| !(c.is_ascii_digit() || c == '.' || c == '-' || c == 'e' || c == '+'))
            .filter(|t| !t.is_empty())
            .filter_map(|t| t.parse().ok())
            .collect()
    };
    let dirs = numbers(field("space directions:")?);
    let origin = numbers(field("space origin:")?);
    let [nx, ny, nz] = <[usize; 3]>::try_from(dims).map_err(|_| bad("three sizes"))?;
    if dirs.len() != 9 || origin.len() != 3 {
        return Err(bad("space directions or origin"));
    }
    let data: Vec<f64> = bytes[split..]
        .chunks_exact(4)
        .map(|c| f64::from(f32::from_le_bytes([c[0], c[1], c[2], c[3]])))
        .collect();
    if data.len() != nx * ny * nz {
        return Err(bad("voxel count"));
    }
    Ok(Grid {
        origin_mm: std::array::from_fn(|a| origin[a] - origin_world_mm[a]),
        spacing_mm: dirs[0],
        dims: [nx, ny, nz],
        data,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centres_and_interpolation_agree_with_the_geometry() {
        let mut g = Grid::centred(5, 2.0);
        assert_eq!(g.centre(0), V3::new(-4.0, -4.0, -4.0));
        assert_eq!(g.centre(g.index(2, 2, 2)), V3::zeros());
        // A linear field is interpolated exactly.
        for n in 0..g.len() {
            let c = g.centre(n);
            g.data[n] = 1.0 + 0.1 * c.x - 0.2 * c.y + 0.3 * c.z;
        }
        let p = V3::new(0.7, -1.3, 2.9);
        assert!((g.sample(&p) - (1.0 + 0.07 + 0.26 + 0.87)).abs() < 1e-12);
        assert_eq!(g.sample(&V3::new(4.5, 0.0, 0.0)), 0.0);
    }

    #[test]
    fn an_nrrd_file_holds_its_header_and_every_voxel() {
        let mut g = Grid::centred(3, 2.0);
        g.data[13] = 2.5;
        let dir = std::env::temp_dir().join(format!("beamflow-dose-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("d.nrrd");
        g.write_nrrd(&path, [1000.0, 0.0, -40.0]).expect("write");
        let bytes = std::fs::read(&path).expect("read");
        let split = bytes
            .windows(2)
            .position(|w| w == b"\n\n")
            .expect("blank line")
            + 2;
        let header = String::from_utf8_lossy(&bytes[..split]);
        assert!(header.contains("sizes: 3 3 3") && header.contains("space origin: (998,-2,-42)"));
        assert_eq!(bytes.len() - split, 27 * 4);
        let v = f32::from_le_bytes(bytes[split + 52..split + 56].try_into().expect("4"));
        assert_eq!(v, 2.5);
        let back = read_nrrd(&path, [1000.0, 0.0, -40.0]).expect("read back");
        assert_eq!(back, g);
        std::fs::remove_dir_all(&dir).ok();
    }
}
