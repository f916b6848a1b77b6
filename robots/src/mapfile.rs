//! map_server map files: a P5 PGM image plus a YAML description, as ROS `map_server` loads and
//! `map_saver` writes them (<http://wiki.ros.org/map_server>, "YAML format" and "Value
//! Interpretation").
//!
//! - YAML keys: `image` (relative to the YAML file), `resolution` (m/cell), `origin` `[x, y,
//!   yaw]` of the lower-left pixel, `negate` (0/1), `occupied_thresh`, `free_thresh`, and the
//!   optional `mode` (`trinary`, the default, or `scale`).
//! - A pixel `v` (0..=maxval) means occupancy `p = (maxval - v) / maxval` (`negate: 0`) or
//!   `v / maxval` (`negate: 1`); `p > occupied_thresh` is occupied (100), `p < free_thresh` is
//!   free (0), anything else unknown (-1). `scale` mode keeps `p` in between as 0..100.
//! - The image's top row is the map's highest y: rows are flipped against the grid's row-major
//!   order from the origin cell (`nav_msgs/OccupancyGrid`).
//!
//! `map_saver` writes 0 for occupied, 254 for free and 205 for unknown with `occupied_thresh:
//! 0.65` and `free_thresh: 0.196`; [`save_map`] does the same, so a saved map loads back to the
//! same trinary grid.

use std::path::{Path, PathBuf};

use serde::Deserialize;

/// A map file that could not be read.
#[derive(Debug, thiserror::Error)]
pub enum MapFileError {
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The YAML is not a map description.
    #[error("{path}: not a map_server YAML: {reason}")]
    Yaml {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The image is not a PGM this loader reads.
    #[error("{path}: not a valid PGM image: {reason}")]
    Pgm {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

/// The YAML half of a map.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapYaml {
    /// Image file, relative to the YAML's folder.
    pub image: String,
    /// Cell edge, m.
    pub resolution: f64,
    /// Pose of the lower-left pixel's corner: x, y (m), yaw (rad).
    pub origin: [f64; 3],
    /// 1: white is occupied.
    #[serde(default)]
    pub negate: u8,
    /// Occupancy above this is occupied.
    pub occupied_thresh: f64,
    /// Occupancy below this is free.
    pub free_thresh: f64,
    /// `trinary` (default) or `scale`.
    #[serde(default)]
    pub mode: Option<String>,
}

/// A map as a grid of ROS occupancy values, row 0 at the origin (lowest y).
#[derive(Debug, Clone, PartialEq)]
pub struct MapGrid {
    /// Cell edge, m.
    pub resolution: f64,
    /// Origin x, y (m), yaw (rad).
    pub origin: [f64; 3],
    /// Cells along x.
    pub width: usize,
    /// Cells along y.
    pub height: usize,
    /// Row-major cells: -1 unknown, 0..=100 occupied percent.
    pub data: Vec<i8>,
}

impl MapGrid {
    /// The value at (`col`, `row`).
    pub fn at(&self, col: usize, row: usize) -> i8 {
        self.data[row * self.width + col]
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> MapFileError + '_ {
    move |source| MapFileError::Io {
        path: path.to_owned(),
        source,
    }
}

/// Parses a binary (P5) or plain (P2) PGM: width, height, maxval, pixels top row first.
pub fn parse_pgm(bytes: &[u8]) -> Result<(usize, usize, u16, Vec<u16>), String> {
    let mut pos = 0;
    let mut token = || -> Result<String, String> {
        loop {
            while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
                pos += 1;
            }
            if pos < bytes.len() && bytes[pos] == b'#' {
                while pos < bytes.len() && bytes[pos] != b'\n' {
                    pos += 1;
                }
                continue;
            }
            break;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() && bytes[pos] != b'#' {
            pos += 1;
        }
        if start == pos {
            return Err("the header ends early".into());
        }
        Ok(String::from_utf8_lossy(&bytes[start..pos]).into_owned())
    };
    let magic = token()?;
    if magic != "P5" && magic != "P2" {
        return Err(format!("magic {magic:?}, expected P5 (or P2)"));
    }
    let num = |t: Result<String, String>, what: &str| -> Result<usize, String> {
        let t = t?;
        t.parse::<usize>()
            .map_err(|_| format!("{what} {t:?} is not a number"))
    };
    let width = num(token(), "width")?;
    let height = num(token(), "height")?;
    let maxval = num(token(), "maxval")?;
    if width == 0 || height == 0 {
        return Err(format!("size {width}×{height} is empty"));
    }
    if !(1..=65535).contains(&maxval) {
        return Err(format!("maxval {maxval} is outside 1..=65535"));
    }
    let n = width
        .checked_mul(height)
        .filter(|n| *n <= 1 << 28)
        .ok_or_else(|| format!("size {width}×{height} is too large"))?;
    let mut pixels = Vec::with_capacity(n);
    if magic == "P5" {
        // Exactly one whitespace byte after maxval, then the raster.
        let start = pos + 1;
        let wide = maxval > 255;
        let need = n * if wide { 2 } else { 1 };
        let raster = bytes.get(start..start + need).ok_or_else(|| {
            format!(
                "the raster has {} bytes, {width}×{height} needs {need}",
                bytes.len().saturating_sub(start)
            )
        })?;
        if wide {
            pixels.extend(raster.chunks(2).map(|c| u16::from_be_bytes([c[0], c[1]])));
        } else {
            pixels.extend(raster.iter().map(|&b| b as u16));
        }
    } else {
        for i in 0..n {
            let v = num(token(), &format!("pixel {i}"))?;
            pixels.push(v as u16);
        }
    }
    if let Some(i) = pixels.iter().position(|&v| v as usize > maxval) {
        return Err(format!("pixel {i} is {} > maxval {maxval}", pixels[i]));
    }
    Ok((width, height, maxval as u16, pixels))
}

/// Loads a map_server map from its YAML file.
pub fn load_map(yaml_path: &Path) -> Result<MapGrid, MapFileError> {
    let text = std::fs::read_to_string(yaml_path).map_err(io(yaml_path))?;
    let meta: MapYaml = serde_yaml_ng::from_str(&text).map_err(|e| MapFileError::Yaml {
        path: yaml_path.to_owned(),
        reason: e.to_string(),
    })?;
    let bad = |reason: String| MapFileError::Yaml {
        path: yaml_path.to_owned(),
        reason,
    };
    if !(meta.resolution.is_finite() && meta.resolution > 0.0) {
        return Err(bad(format!(
            "resolution {} must be positive",
            meta.resolution
        )));
    }
    if !meta.origin.iter().all(|v| v.is_finite()) {
        return Err(bad("origin must be finite".into()));
    }
    if !(0.0..=1.0).contains(&meta.free_thresh)
        || !(0.0..=1.0).contains(&meta.occupied_thresh)
        || meta.free_thresh > meta.occupied_thresh
    {
        return Err(bad(format!(
            "thresholds free {} / occupied {} must satisfy 0 ≤ free ≤ occupied ≤ 1",
            meta.free_thresh, meta.occupied_thresh
        )));
    }
    let scale = match meta.mode.as_deref() {
        None | Some("trinary") => false,
        Some("scale") => true,
        Some(m) => return Err(bad(format!("mode {m:?}: expected trinary or scale"))),
    };
    let image = yaml_path
        .parent()
        .unwrap_or(Path::new("."))
        .join(&meta.image);
    let bytes = std::fs::read(&image).map_err(io(&image))?;
    let (width, height, maxval, pixels) =
        parse_pgm(&bytes).map_err(|reason| MapFileError::Pgm {
            path: image.clone(),
            reason,
        })?;
    let mut data = vec![-1i8; width * height];
    for row in 0..height {
        // Image row 0 is the top (highest y).
        let src = (height - 1 - row) * width;
        for col in 0..width {
            let v = pixels[src + col] as f64 / maxval as f64;
            let p = if meta.negate != 0 { v } else { 1.0 - v };
            data[row * width + col] = if p > meta.occupied_thresh {
                100
            } else if p < meta.free_thresh {
                0
            } else if scale {
                (99.0 * (p - meta.free_thresh) / (meta.occupied_thresh - meta.free_thresh)).round()
                    as i8
            } else {
                -1
            };
        }
    }
    Ok(MapGrid {
        resolution: meta.resolution,
        origin: meta.origin,
        width,
        height,
        data,
    })
}

/// `map_saver`'s classification of a 0..=100 cell: occupied at 65 and above, free at 19 and
/// below (under `free_thresh` 0.196), unknown otherwise.
pub fn trinary(value: i8) -> i8 {
    if value < 0 {
        -1
    } else if value >= 65 {
        100
    } else if value <= 19 {
        0
    } else {
        -1
    }
}

/// Saves `map` as `<stem>.pgm` and `<stem>.yaml` the way `map_saver` does; returns the YAML's
/// path. Cells are classified with [`trinary`].
pub fn save_map(map: &MapGrid, stem: &Path) -> Result<PathBuf, MapFileError> {
    let pgm_path = stem.with_extension("pgm");
    let yaml_path = stem.with_extension("yaml");
    if let Some(dir) = stem.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
    }
    let mut bytes = format!(
        "P5\n# CREATOR: beamflow grid-mapper {:.3} m/pix\n{} {}\n255\n",
        map.resolution, map.width, map.height
    )
    .into_bytes();
    for row in (0..map.height).rev() {
        for col in 0..map.width {
            bytes.push(match trinary(map.at(col, row)) {
                100 => 0,
                0 => 254,
                _ => 205,
            });
        }
    }
    std::fs::write(&pgm_path, bytes).map_err(io(&pgm_path))?;
    let image = pgm_path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let yaml = format!(
        "image: {image}\nresolution: {}\norigin: [{}, {}, {}]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n",
        map.resolution, map.origin[0], map.origin[1], map.origin[2]
    );
    std::fs::write(&yaml_path, yaml).map_err(io(&yaml_path))?;
    Ok(yaml_path)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> MapGrid {
        let (width, height) = (7, 4);
        let data = (0..width * height)
            .map(|i| match i % 5 {
                0 => -1,
                1 => 0,
                2 => 100,
                3 => 70,
                _ => 10,
            })
            .collect();
        MapGrid {
            resolution: 0.05,
            origin: [-1.5, 2.25, 0.0],
            width,
            height,
            data,
        }
    }

    #[test]
    fn a_saved_map_loads_back_to_the_same_trinary_grid() {
        let dir = std::env::temp_dir().join(format!("beamflow-mapfile-{}", std::process::id()));
        let map = sample();
        let yaml = save_map(&map, &dir.join("m")).expect("save");
        let back = load_map(&yaml).expect("load");
        assert_eq!(back.width, map.width);
        assert_eq!(back.height, map.height);
        assert_eq!(back.origin, map.origin);
        assert_eq!(back.resolution, map.resolution);
        let want: Vec<i8> = map.data.iter().map(|&v| trinary(v)).collect();
        assert_eq!(back.data, want);
        // Row 0 is the origin row: the PGM's last line.
        let bytes = std::fs::read(dir.join("m.pgm")).expect("pgm");
        let raster = &bytes[bytes.len() - map.width * map.height..];
        let last_line = &raster[(map.height - 1) * map.width..];
        assert_eq!(last_line[1], 254);
        assert_eq!(last_line[2], 0);
        assert_eq!(last_line[0], 205);
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn broken_files_give_clear_errors() {
        let dir = std::env::temp_dir().join(format!("beamflow-mapbad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let yaml = dir.join("m.yaml");
        let write_yaml = |extra: &str| {
            std::fs::write(
                &yaml,
                format!("image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n{extra}"),
            )
            .expect("write");
        };
        write_yaml("");
        std::fs::write(dir.join("m.pgm"), b"P5\n4 4\n255\n\x00\x00").expect("pgm");
        let e = load_map(&yaml).expect_err("short raster").to_string();
        assert!(
            e.contains("raster has 2 bytes") && e.contains("needs 16"),
            "{e}"
        );
        std::fs::write(dir.join("m.pgm"), b"P6\n4 4\n255\n").expect("pgm");
        let e = load_map(&yaml).expect_err("magic").to_string();
        assert!(e.contains("magic \"P6\""), "{e}");
        std::fs::write(dir.join("m.pgm"), b"P5\n4 x\n255\n").expect("pgm");
        let e = load_map(&yaml).expect_err("height").to_string();
        assert!(e.contains("height \"x\""), "{e}");
        std::fs::write(&yaml, "image: m.pgm\nresolution: 0.05\n").expect("write");
        let e = load_map(&yaml).expect_err("yaml").to_string();
        assert!(
            e.contains("not a map_server YAML") && e.contains("origin"),
            "{e}"
        );
        write_yaml("mode: raw\n");
        let e = load_map(&yaml).expect_err("mode").to_string();
        assert!(e.contains("mode \"raw\""), "{e}");
        std::fs::remove_file(dir.join("m.pgm")).expect("rm");
        write_yaml("");
        let e = load_map(&yaml).expect_err("missing image").to_string();
        assert!(e.contains("m.pgm"), "{e}");
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn plain_pgm_with_comments_parses() {
        let (w, h, max, px) =
            parse_pgm(b"P2\n# a comment\n2 2 # size\n15\n0 15\n7 3\n").expect("p2");
        assert_eq!((w, h, max), (2, 2, 15));
        assert_eq!(px, vec![0, 15, 7, 3]);
    }
}
