//! CARMEN logs (Montemerlo, Roy & Thrun, CARMEN, `carmen/src/logger`; the Radish data sets use
//! the format): `FLASER n r1 … rn x y theta odom_x odom_y odom_theta timestamp host
//! logger_timestamp`. Beams are evenly spread over 180° from the robot's right to its left, so
//! `angle_min = -π/2` and `angle_increment = π / n` (as GMapping's CARMEN reader and the SLAM
//! benchmark of Kümmerle et al., "On measuring the accuracy of SLAM algorithms", 2009, read
//! them). `x y theta` is the laser pose (in a corrected log such as ACES, the corrected pose).
//! Other lines (ODOM, PARAM, ...) are skipped.

use std::io::{BufRead, Read};
use std::path::Path;

use beamflow_messages::{Header, LaserScan};

/// One FLASER record.
#[derive(Debug, Clone, PartialEq)]
pub struct Flaser {
    /// Ranges, m.
    pub ranges: Vec<f32>,
    /// Laser pose x, y, θ.
    pub pose: [f64; 3],
    /// Odometry x, y, θ.
    pub odom: [f64; 3],
    /// Timestamp, s.
    pub t: f64,
}

/// Parses one FLASER line (`None` for other lines; `Err` for a broken FLASER line).
pub fn parse_flaser(line: &str) -> Option<Result<Flaser, String>> {
    let mut it = line.split_whitespace();
    if it.next() != Some("FLASER") {
        return None;
    }
    let f: Vec<&str> = it.collect();
    let parse = |s: &str| {
        s.parse::<f64>()
            .map_err(|_| format!("{s:?} is not a number"))
    };
    Some((|| {
        let n = f
            .first()
            .ok_or("no beam count")?
            .parse::<usize>()
            .map_err(|_| "bad beam count")?;
        if f.len() < 1 + n + 7 {
            return Err(format!(
                "{} fields for {n} beams, need {}",
                f.len(),
                1 + n + 7
            ));
        }
        let ranges = f[1..=n]
            .iter()
            .map(|s| parse(s).map(|v| v as f32))
            .collect::<Result<Vec<_>, _>>()?;
        let v = |i: usize| parse(f[1 + n + i]);
        Ok(Flaser {
            ranges,
            pose: [v(0)?, v(1)?, v(2)?],
            odom: [v(3)?, v(4)?, v(5)?],
            t: v(6)?,
        })
    })())
}

/// Reads every FLASER record of a log (gzip recognised by its magic bytes).
pub fn read_log(path: &Path) -> anyhow::Result<(Vec<Flaser>, usize)> {
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let text: Box<dyn BufRead> = if bytes.starts_with(&[0x1f, 0x8b]) {
        Box::new(std::io::BufReader::new(flate2::read::MultiGzDecoder::new(
            &bytes[..],
        )))
    } else {
        Box::new(std::io::Cursor::new(bytes))
    };
    let mut out = Vec::new();
    let mut bad = 0;
    for (i, line) in text.lines().enumerate() {
        let line = line.map_err(|e| anyhow::anyhow!("{}: line {}: {e}", path.display(), i + 1))?;
        match parse_flaser(&line) {
            Some(Ok(r)) => out.push(r),
            Some(Err(e)) => {
                bad += 1;
                tracing::warn!(
                    "{}: line {}: broken FLASER line skipped: {e}",
                    path.display(),
                    i + 1
                );
            }
            None => {}
        }
    }
    anyhow::ensure!(!out.is_empty(), "{}: no FLASER line", path.display());
    Ok((out, bad))
}

/// The LaserScan of a record.
pub fn scan_of(r: &Flaser, stamp_ns: u64, range_max: f64) -> LaserScan {
    let n = r.ranges.len().max(1) as f64;
    LaserScan {
        header: Header::new(stamp_ns, "laser"),
        angle_min: -std::f64::consts::FRAC_PI_2,
        angle_increment: std::f64::consts::PI / n,
        time_increment: 0.0,
        scan_time: 0.0,
        range_min: 0.0,
        range_max,
        ranges: r.ranges.clone(),
        intensities: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_flaser_line_gives_its_ranges_poses_and_time() {
        let r = parse_flaser("FLASER 3 1.5 2.0 50.0 1 2 0.5 10 20 0.25 1234.5 host 1234.6")
            .expect("a FLASER line")
            .expect("parses");
        assert_eq!(r.ranges, vec![1.5, 2.0, 50.0]);
        assert_eq!(r.pose, [1.0, 2.0, 0.5]);
        assert_eq!(r.odom, [10.0, 20.0, 0.25]);
        assert_eq!(r.t, 1234.5);
        // Three beams over 180° from the right: -90°, -30°, +30° (the last ends at +90°).
        let scan = scan_of(&r, 7, 50.0);
        assert_eq!(scan.angle_min, -std::f64::consts::FRAC_PI_2);
        assert!((scan.angle_increment - std::f64::consts::PI / 3.0).abs() < 1e-15);
        assert_eq!(scan.header.stamp_ns, 7);
        assert_eq!(scan.range_max, 50.0);
    }

    #[test]
    fn other_lines_are_skipped_and_broken_ones_are_errors() {
        assert!(parse_flaser("ODOM 1 2 3 0 0 0 1.0 host 1.0").is_none());
        assert!(parse_flaser("").is_none());
        let short = parse_flaser("FLASER 3 1.5 2.0").expect("a FLASER line");
        assert!(short.expect_err("too few fields").contains("need 11"));
        let not_a_number =
            parse_flaser("FLASER 1 x 1 2 0.5 10 20 0.25 1.0 host 1.0").expect("FLASER");
        assert!(not_a_number.expect_err("not a number").contains("\"x\""));
    }

    #[test]
    fn the_aces_log_has_440_scans_of_180_beams() {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/carmen/aces-corrected.log.gz");
        let (records, bad) = read_log(&path).expect("the ACES log");
        assert_eq!((records.len(), bad), (440, 0));
        assert!(records.iter().all(|r| r.ranges.len() == 180));
        assert!(
            records.windows(2).all(|w| w[1].t >= w[0].t),
            "time runs forward"
        );
    }
}
