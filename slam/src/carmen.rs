//! CARMEN logs (Montemerlo, Roy & Thrun, CARMEN, `carmen/src/logger/writelog.c`, whose header
//! lists the formats; the Radish data sets use them). Three line types are read:
//!
//! - `FLASER n r1 … rn x y theta odom_x odom_y odom_theta ipc_timestamp ipc_hostname
//!   logger_timestamp`: beams evenly spread over 180° from the robot's right to its left, so
//!   `angle_min = -π/2` and `angle_increment = π / n` (as GMapping's CARMEN reader and the SLAM
//!   benchmark of Kümmerle et al., "On measuring the accuracy of SLAM algorithms", 2009, read
//!   them); `x y theta` is the laser pose (in a corrected log such as ACES, the corrected pose).
//! - `ROBOTLASER1 laser_type start_angle field_of_view angular_resolution maximum_range
//!   accuracy remission_mode num_readings [range_readings] num_remissions [remission values]
//!   laser_pose_x laser_pose_y laser_pose_theta robot_pose_x robot_pose_y robot_pose_theta
//!   laser_tv laser_rv forward_safety_dist side_safty_dist turn_axis ipc_timestamp
//!   ipc_hostname logger_timestamp`: the angles as given.
//! - `ODOM x y theta tv rv accel ipc_timestamp ipc_hostname logger_timestamp`.
//!
//! Other lines (PARAM, SYNC, NEFF, comments, ...) are counted and skipped. Each line carries two
//! stamps: the IPC one (when the message was sent) and the logger's (when it was written). Some
//! logs write them with six significant digits, so that many scans share one; [`read_log`]
//! takes, per log, the clock with more distinct scan stamps, and then never gives two scans one
//! stamp: a run of scans stamped alike (or behind the scan before) is spread evenly up to the
//! next later stamp. Every oddity is one warning, with its first line number and a count.

use std::io::{BufRead, Read};
use std::path::Path;

use beamflow_messages::{Header, LaserScan};

use crate::mapper::MapperConfig;
use serde::Serialize;

/// The SLAM's front end for a CARMEN log, as `dataflows/slam-carmen.yaml` has it: the log
/// gives the laser's pose (no offset), beams up to 20 m (the SICK's long returns graze walls;
/// GMapping's `maxUrange`), every scan integrated (the logs' scans are far apart), wall lines
/// fitted in 5 × 5 blocks. `dataflows/replay-carmen.yaml`, the mapper alone on the log's
/// corrected poses, keeps the 3 × 3 blocks: there its steps are closer to the poses (RPE over
/// 1 m 0.037 m against 0.045 m), but the graph finds half the closures with them.
pub fn front_end() -> MapperConfig {
    MapperConfig {
        laser_pose: [0.0; 3],
        max_range_m: 20.0,
        initial_size_m: 40.0,
        update_min_m: 0.0,
        update_min_rad: 0.0,
        // The SICK's 1° beams at several metres leave a wall's hits 5-10 cm apart: 5 × 5
        // blocks for its lines (on ACES with drift, 45-56 closures kept instead of 14-28, ATE
        // 0.07-0.10 m instead of 0.15-0.30 m: the README's table).
        line_cells: 2,
        ..Default::default()
    }
}

/// One laser record: a FLASER or a ROBOTLASER1 line.
#[derive(Debug, Clone, PartialEq)]
pub struct LaserRecord {
    /// Ranges, m.
    pub ranges: Vec<f32>,
    /// Angle of the first beam, rad (REP-103: counter-clockwise from the laser's x).
    pub angle_min: f64,
    /// Angle between beams, rad.
    pub angle_increment: f64,
    /// The laser's maximum range, m, where the line says it (ROBOTLASER1).
    pub range_max: Option<f64>,
    /// Laser pose x, y, θ.
    pub pose: [f64; 3],
    /// The robot's odometry x, y, θ (FLASER's `odom_*`, ROBOTLASER1's `robot_pose_*`).
    pub odom: [f64; 3],
    /// The stamp to publish, s: set by [`read_log`] (the IPC stamp after [`parse_line`]).
    pub t: f64,
    /// The IPC stamp, s.
    pub t_ipc: f64,
    /// The logger's stamp, s, if the line has one.
    pub t_logger: Option<f64>,
    /// Line number in the log, from 1 (0 from [`parse_line`]).
    pub line: usize,
}

/// One ODOM record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdomRecord {
    /// x, y, θ.
    pub pose: [f64; 3],
    /// Translational and rotational velocity, m/s and rad/s.
    pub velocity: [f64; 2],
    /// The stamp used, s (set by [`read_log`], as for the scans).
    pub t: f64,
    /// The IPC stamp, s.
    pub t_ipc: f64,
    /// The logger's stamp, s.
    pub t_logger: Option<f64>,
}

/// A line of a type this reader reads.
#[derive(Debug, Clone, PartialEq)]
pub enum Record {
    /// FLASER or ROBOTLASER1.
    Laser(LaserRecord),
    /// ODOM.
    Odom(OdomRecord),
}

/// What reading a log found (in the replay's summary).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct LogReport {
    /// Lines read.
    pub lines: usize,
    /// FLASER lines.
    pub flaser: usize,
    /// ROBOTLASER1 lines.
    pub robotlaser1: usize,
    /// ODOM lines.
    pub odom: usize,
    /// Lines of other types, skipped.
    pub other: usize,
    /// Broken lines of a type read (too few fields, not a number), skipped.
    pub broken: usize,
    /// The clock the stamps come from: `ipc` or `logger`.
    pub clock: String,
    /// Scans stamped like the scan before them, spread up to the next later stamp.
    pub stamps_spread: usize,
    /// Scans stamped before the scan before them (replayed after it).
    pub stamps_backwards: usize,
    /// The warnings given, one per kind of oddity.
    pub warnings: Vec<String>,
}

/// A log: its scans (stamps strictly increasing), its ODOM records and the report.
#[derive(Debug, Clone, PartialEq)]
pub struct Log {
    /// The laser records, in the log's order.
    pub scans: Vec<LaserRecord>,
    /// The ODOM records, in the log's order (stamps non-decreasing).
    pub odoms: Vec<OdomRecord>,
    /// What reading it found.
    pub report: LogReport,
}

fn number(s: &str) -> Result<f64, String> {
    s.parse::<f64>()
        .map_err(|_| format!("{s:?} is not a number"))
}

/// A number that must be finite: a pose, a stamp, a header field (Rust reads `inf` and `nan`
/// as numbers; a range may be either, REP-117, but a stamp of `inf` has no place in time).
fn finite(s: &str) -> Result<f64, String> {
    number(s).and_then(|v| {
        v.is_finite()
            .then_some(v)
            .ok_or_else(|| format!("{s:?} is not a finite number"))
    })
}

fn count(s: Option<&&str>, what: &str) -> Result<usize, String> {
    s.ok_or(format!("no {what}"))?
        .parse::<usize>()
        .map_err(|_| format!("bad {what}"))
}

/// The stamps after the data: `ipc_timestamp [host logger_timestamp]`.
fn stamps(rest: &[&str]) -> Result<(f64, Option<f64>), String> {
    let ipc = finite(rest.first().ok_or("no timestamp")?)?;
    let logger = match rest.get(2) {
        Some(s) => Some(finite(s)?),
        None => None,
    };
    Ok((ipc, logger))
}

fn need(f: &[&str], n: usize, what: &str) -> Result<(), String> {
    if f.len() < n {
        return Err(format!("{} fields for {what}, need {n}", f.len()));
    }
    Ok(())
}

fn flaser(f: &[&str]) -> Result<Record, String> {
    let n = count(f.first(), "beam count")?;
    need(f, 1 + n + 7, &format!("{n} beams"))?;
    let ranges = f[1..=n]
        .iter()
        .map(|s| number(s).map(|v| v as f32))
        .collect::<Result<Vec<_>, _>>()?;
    let angles = (
        -std::f64::consts::FRAC_PI_2,
        std::f64::consts::PI / n.max(1) as f64,
        None,
    );
    laser_record(ranges, angles, &f[1 + n..], 6)
}

/// A laser record from its ranges, (first angle, increment, maximum range), and the fields
/// after its readings: the laser pose, the robot's pose, and from `stamp_at` the stamps (the
/// caller has checked there are that many).
fn laser_record(
    ranges: Vec<f32>,
    (angle_min, angle_increment, range_max): (f64, f64, Option<f64>),
    after: &[&str],
    stamp_at: usize,
) -> Result<Record, String> {
    let v = |i: usize| finite(after[i]);
    let (t_ipc, t_logger) = stamps(&after[stamp_at..])?;
    Ok(Record::Laser(LaserRecord {
        angle_min,
        angle_increment,
        range_max,
        ranges,
        pose: [v(0)?, v(1)?, v(2)?],
        odom: [v(3)?, v(4)?, v(5)?],
        t: t_ipc,
        t_ipc,
        t_logger,
        line: 0,
    }))
}

fn robotlaser1(f: &[&str]) -> Result<Record, String> {
    need(f, 8, "the header")?;
    let head = f[1..5]
        .iter()
        .map(|s| finite(s))
        .collect::<Result<Vec<_>, _>>()?;
    let (start, fov, res, max_range) = (head[0], head[1], head[2], head[3]);
    let n = count(f.get(7), "reading count")?;
    need(f, 8 + n + 1, &format!("{n} readings"))?;
    let ranges = f[8..8 + n]
        .iter()
        .map(|s| number(s).map(|v| v as f32))
        .collect::<Result<Vec<_>, _>>()?;
    let m = count(f.get(8 + n), "remission count")?;
    let at = 8 + n + 1 + m;
    need(
        f,
        at + 6 + 5 + 1,
        &format!("{n} readings and {m} remissions"),
    )?;
    let increment = if res > 0.0 {
        res
    } else {
        fov / (n.max(2) - 1) as f64
    };
    let angles = (start, increment, (max_range > 0.0).then_some(max_range));
    laser_record(ranges, angles, &f[at..], 11)
}

fn odom(f: &[&str]) -> Result<Record, String> {
    need(f, 7, "ODOM")?;
    let v = |i: usize| finite(f[i]);
    let (t_ipc, t_logger) = stamps(&f[6..])?;
    Ok(Record::Odom(OdomRecord {
        pose: [v(0)?, v(1)?, v(2)?],
        velocity: [v(3)?, v(4)?],
        t: t_ipc,
        t_ipc,
        t_logger,
    }))
}

/// Parses one line: `None` for a type this reader skips, `Err` for a broken line of a type it
/// reads.
pub fn parse_line(line: &str) -> Option<Result<Record, String>> {
    let mut it = line.split_whitespace();
    let kind = it.next()?;
    let f: Vec<&str> = it.collect();
    match kind {
        "FLASER" => Some(flaser(&f)),
        "ROBOTLASER1" => Some(robotlaser1(&f)),
        "ODOM" => Some(odom(&f)),
        _ => None,
    }
}

/// Stamps made strictly increasing by [`increasing`].
#[derive(Debug, Clone, PartialEq)]
struct Increasing {
    /// The stamps.
    t: Vec<f64>,
    /// How many were behind the running maximum, and the index of the first.
    backwards: (usize, Option<usize>),
    /// How many the spreading moved, and the index of the first.
    spread: (usize, Option<usize>),
}

/// Stamps strictly increasing from `raw` (in order): each behind the running maximum is moved
/// up to it, then each run of equal stamps is spread evenly up to the next later one (the
/// last run by the median step, or 0.1 s); both counted, with the first index of each.
fn increasing(raw: &[f64]) -> Increasing {
    let mut m: Vec<f64> = Vec::with_capacity(raw.len());
    let mut backwards = (0, None);
    for (k, &t) in raw.iter().enumerate() {
        match m.last().copied() {
            Some(p) if t < p => {
                backwards.0 += 1;
                backwards.1.get_or_insert(k);
                m.push(p);
            }
            _ => m.push(t),
        }
    }
    let mut steps: Vec<f64> = m
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| *d > 0.0)
        .collect();
    steps.sort_by(f64::total_cmp);
    let step = steps.get(steps.len() / 2).copied().unwrap_or(0.1);
    let mut out = m.clone();
    let mut spread = (0, None);
    let mut i = 0;
    while i < m.len() {
        let mut j = i + 1;
        while j < m.len() && m[j] == m[i] {
            j += 1;
        }
        let k = j - i;
        if k > 1 {
            let next = m.get(j).copied().unwrap_or(m[i] + k as f64 * step);
            for r in 1..k {
                out[i + r] = m[i] + r as f64 * (next - m[i]) / k as f64;
            }
            spread.0 += k - 1;
            spread.1.get_or_insert(i + 1);
        }
        i = j;
    }
    Increasing {
        t: out,
        backwards,
        spread,
    }
}

/// Reads a log (gzip recognised by its magic bytes): its laser and ODOM records, stamps from
/// the better clock, scan stamps strictly increasing; each kind of oddity warned about once.
pub fn read_log(path: &Path) -> anyhow::Result<Log> {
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
    let name = path.display().to_string();
    let mut report = LogReport::default();
    let (mut scans, mut odoms) = (Vec::new(), Vec::new());
    let mut first_broken = None;
    for (i, line) in text.split(b'\n').enumerate() {
        let line = line.map_err(|e| anyhow::anyhow!("{name}: line {}: {e}", i + 1))?;
        let line = String::from_utf8_lossy(&line);
        report.lines += 1;
        match parse_line(&line) {
            Some(Ok(Record::Laser(mut r))) => {
                if line.trim_start().starts_with("FLASER") {
                    report.flaser += 1;
                } else {
                    report.robotlaser1 += 1;
                }
                r.line = i + 1;
                scans.push(r);
            }
            Some(Ok(Record::Odom(o))) => {
                report.odom += 1;
                odoms.push(o);
            }
            Some(Err(e)) => {
                report.broken += 1;
                first_broken.get_or_insert(format!("line {}: {e}", i + 1));
            }
            None => report.other += 1,
        }
    }
    anyhow::ensure!(!scans.is_empty(), "{name}: no FLASER or ROBOTLASER1 line");
    let mut warnings = Vec::new();
    let mut warn = |w: String| {
        tracing::warn!("{w}");
        warnings.push(w);
    };
    if let Some(first) = first_broken {
        warn(format!(
            "{name}: {} broken line(s) skipped (the first, {first})",
            report.broken
        ));
    }
    // The clock: the logger's where it tells more scans apart than the IPC one.
    let distinct = |v: Vec<f64>| {
        let mut v = v;
        v.sort_by(f64::total_cmp);
        v.dedup();
        v.len()
    };
    let logger: Option<Vec<f64>> = scans.iter().map(|s| s.t_logger).collect();
    let ipc_n = distinct(scans.iter().map(|s| s.t_ipc).collect());
    let use_logger = logger.is_some_and(|l| distinct(l) > ipc_n);
    let clock = if use_logger { "logger" } else { "ipc" };
    let pick = |ipc: f64, logger: Option<f64>| match (use_logger, logger) {
        (true, Some(l)) => l,
        _ => ipc,
    };
    let raw: Vec<f64> = scans.iter().map(|s| pick(s.t_ipc, s.t_logger)).collect();
    let Increasing {
        t,
        backwards: (backwards, first_back),
        spread: (spread, first_spread),
    } = increasing(&raw);
    let line = |k: Option<usize>| k.map_or(0, |k| scans[k].line);
    if backwards > 0 {
        let l = line(first_back);
        warn(format!(
            "{name}: {backwards} scan(s) stamped before the scan before them (the first at line \
             {l}): replayed after it"
        ));
    }
    if spread > 0 {
        let l = line(first_spread);
        warn(format!(
            "{name}: {spread} scan(s) stamped like the scan before them (the first at line {l}): \
             spread evenly up to the next stamp, so no two scans share one"
        ));
    }
    report.clock = clock.into();
    report.stamps_backwards = backwards;
    report.stamps_spread = spread;
    report.warnings = warnings;
    for (s, t) in scans.iter_mut().zip(t) {
        s.t = t;
    }
    let mut last = f64::MIN;
    for o in &mut odoms {
        o.t = pick(o.t_ipc, o.t_logger).max(last);
        last = o.t;
    }
    Ok(Log {
        scans,
        odoms,
        report,
    })
}

/// The odometry at `t` from ODOM records (stamps non-decreasing): interpolated between the
/// two around it (θ along the shorter way), the nearest one outside them; `None` without any.
pub fn odom_at(odoms: &[OdomRecord], t: f64) -> Option<[f64; 3]> {
    let i = odoms.partition_point(|o| o.t <= t);
    match (i.checked_sub(1).map(|k| &odoms[k]), odoms.get(i)) {
        (Some(a), Some(b)) if b.t > a.t => {
            let w = (t - a.t) / (b.t - a.t);
            let dth = (b.pose[2] - a.pose[2] + std::f64::consts::PI)
                .rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            Some([
                a.pose[0] + w * (b.pose[0] - a.pose[0]),
                a.pose[1] + w * (b.pose[1] - a.pose[1]),
                a.pose[2] + w * dth,
            ])
        }
        (Some(a), _) => Some(a.pose),
        (None, Some(b)) => Some(b.pose),
        (None, None) => None,
    }
}

/// The LaserScan of a record; `range_max` where the line does not say its own.
pub fn scan_of(r: &LaserRecord, stamp_ns: u64, range_max: f64) -> LaserScan {
    LaserScan {
        next_ns: None,
        header: Header::new(stamp_ns, "laser"),
        angle_min: r.angle_min,
        angle_increment: r.angle_increment,
        time_increment: 0.0,
        scan_time: 0.0,
        range_min: 0.0,
        range_max: r.range_max.unwrap_or(range_max),
        ranges: r.ranges.clone(),
        intensities: Vec::new(),
    }
}

#[cfg(test)]
mod tests;
