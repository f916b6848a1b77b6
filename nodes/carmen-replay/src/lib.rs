//! `carmen-replay`: replays a CARMEN log (plain or gzipped) as `LaserScan` and `Odometry`.
//!
//! CARMEN log format (Montemerlo, Roy & Thrun, CARMEN, `carmen/src/logger`; the Radish data
//! sets use it): `FLASER n r1 … rn x y theta odom_x odom_y odom_theta timestamp host
//! logger_timestamp`. Beams are evenly spread over 180° from the robot's right to its left,
//! so `angle_min = -π/2` and `angle_increment = π / n` (as GMapping's CARMEN reader and the SLAM
//! benchmark of Kümmerle et al., "On measuring the accuracy of SLAM algorithms", 2009, read
//! them). Readings at or beyond `range_max_m` (the logs use their maximum, e.g. 50 m or 81.9 m)
//! are no return. `x y theta` is the laser pose (in a corrected log such as ACES, the
//! corrected pose); the odometry published is `odom_x odom_y odom_theta`, stamped like the scan,
//! one per FLASER line. Other lines (ODOM, PARAM, ...) are skipped.
//!
//! Pacing: `speed` × recorded time; `speed: 0` publishes as fast as the mapper answers — each
//! scan waits for the `pose` stamped with it (lockstep, the run does not depend on machine
//! load). At the end of the log it tells the launcher it is done.

use std::io::{BufRead, Read};
use std::path::Path;
use std::time::Duration;

use beamflow_kit::{KindSpec, Node, ParamError, PortSpec, parse_params};
use beamflow_messages::{Header, LaserScan, Message, Odometry, Pose2D};
use serde::Deserialize;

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

/// Parameters.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// The log (relative to the dataflow folder).
    pub log: String,
    /// Replay speed × recorded time; 0: as fast as the mapper answers.
    #[serde(default = "default_speed")]
    pub speed: f64,
    /// Readings at or beyond this are no return, m.
    #[serde(default = "default_range_max")]
    pub range_max_m: f64,
    /// Lockstep: wall time to wait for the mapper's answer to a scan, s.
    #[serde(default = "default_answer")]
    pub answer_timeout_s: f64,
    /// Lockstep: wall time to wait for the answer to the first scan, which is offered again
    /// every 100 ms until then (the mapper may still be starting), s.
    #[serde(default = "default_startup")]
    pub startup_timeout_s: f64,
    /// Tell the launcher when the log is over.
    #[serde(default = "default_true")]
    pub announce_done: bool,
}

fn default_speed() -> f64 {
    1.0
}
fn default_range_max() -> f64 {
    50.0
}
fn default_answer() -> f64 {
    5.0
}
fn default_startup() -> f64 {
    30.0
}
fn default_true() -> bool {
    true
}

impl Params {
    /// Parses and range-checks.
    pub fn parse(value: &serde_json::Value) -> Result<Self, ParamError> {
        let p: Params = parse_params(value)?;
        if !(p.speed >= 0.0 && p.speed.is_finite()) {
            return Err(ParamError::at("speed", "must be ≥ 0"));
        }
        for (name, v) in [
            ("answer_timeout_s", p.answer_timeout_s),
            ("startup_timeout_s", p.startup_timeout_s),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(ParamError::at(name, "must be > 0"));
            }
        }
        if !(p.range_max_m > 0.0) {
            return Err(ParamError::at("range_max_m", "must be > 0"));
        }
        Ok(p)
    }
}

/// The kind.
pub static SPEC: KindSpec = KindSpec {
    kind: "carmen-replay",
    summary: "replays a CARMEN log (FLASER) as LaserScan + Odometry, recorded-speed or lockstep",
    inputs: &[PortSpec {
        name: "pose",
        schema: Pose2D::SCHEMA,
        required: false,
        doc: "the mapper's pose (speed 0: each scan waits for its answer)",
    }],
    outputs: &[
        PortSpec {
            name: "scan",
            schema: LaserScan::SCHEMA,
            required: false,
            doc: "the log's front laser",
        },
        PortSpec {
            name: "odom",
            schema: Odometry::SCHEMA,
            required: false,
            doc: "the log's odometry, one per scan",
        },
    ],
    clock: None,
    recorder: false,
    terminal: false,
    check_params,
    run,
};

beamflow_kit::kind_entry_points!(Params, run_node);

async fn run_node(node: Node) -> anyhow::Result<()> {
    let p = Params::parse(&node.env().params).map_err(|e| anyhow::anyhow!("{e}"))?;
    let path = node.env().resolve_path(&p.log);
    let (records, bad) = read_log(&path)?;
    println!(
        "carmen-replay: {} scans from {} ({bad} broken lines skipped)",
        records.len(),
        path.display()
    );
    let mut pose_in = node.input_opt::<Pose2D>("pose").await?;
    let mut scan_out = node.output::<LaserScan>("scan").await?;
    let mut odom_out = node.output::<Odometry>("odom").await?;
    let stop = node.shutdown().clone();
    let t0 = records[0].t;
    let started = tokio::time::Instant::now();
    let lockstep = p.speed == 0.0 && pose_in.is_some();
    // Give the subscribers a moment to appear before the first sample (in lockstep the first
    // scan is also offered again until it is answered).
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut sent = 0usize;
    let mut missed = 0usize;
    for r in &records {
        if stop.is_set() {
            break;
        }
        let stamp_ns = ((r.t - t0).max(0.0) * 1e9).round() as u64;
        if p.speed > 0.0 {
            let due = started + Duration::from_secs_f64((r.t - t0).max(0.0) / p.speed);
            tokio::select! {
                _ = stop.wait() => break,
                _ = tokio::time::sleep_until(due) => {}
            }
        }
        let mut odom = Odometry {
            header: Header::new(stamp_ns, "odom"),
            x: r.odom[0],
            y: r.odom[1],
            theta: r.odom[2],
            v: 0.0,
            omega: 0.0,
        };
        let mut scan = scan_of(r, stamp_ns, p.range_max_m);
        odom_out.publish(&mut odom).await?;
        scan_out.publish(&mut scan).await?;
        let first = sent == 0;
        sent += 1;
        if lockstep && let Some(input) = pose_in.as_mut() {
            let limit = if first {
                p.startup_timeout_s
            } else {
                p.answer_timeout_s
            };
            let deadline = tokio::time::Instant::now() + Duration::from_secs_f64(limit);
            let mut reoffer = tokio::time::Instant::now() + Duration::from_millis(100);
            loop {
                tokio::select! {
                    _ = stop.wait() => break,
                    m = input.recv() => match m {
                        Some(m) if m.header.stamp_ns >= stamp_ns => break,
                        Some(_) => {}
                        None => break,
                    },
                    _ = tokio::time::sleep_until(deadline) => { missed += 1; break; }
                    _ = tokio::time::sleep_until(reoffer), if first => {
                        // A subscriber that was not routed yet missed it: offer it again (the
                        // mapper drops a scan whose stamp it has seen).
                        odom_out.publish(&mut odom).await?;
                        scan_out.publish(&mut scan).await?;
                        reoffer = tokio::time::Instant::now() + Duration::from_millis(100);
                    }
                }
            }
        }
    }
    let msg = format!(
        "replayed {sent} of {} scans ({missed} unanswered)",
        records.len()
    );
    println!("carmen-replay: {msg}");
    if p.announce_done {
        node.announce_done(&msg).await;
    }
    stop.wait().await;
    Ok(())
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
    fn timeouts_must_be_positive() {
        let ok = serde_json::json!({ "log": "a.log" });
        let p = Params::parse(&ok).expect("defaults");
        assert_eq!((p.answer_timeout_s, p.startup_timeout_s), (5.0, 30.0));
        for (key, v) in [
            ("startup_timeout_s", 0.0),
            ("answer_timeout_s", -1.0),
            ("speed", -1.0),
        ] {
            let mut bad = ok.clone();
            bad[key] = serde_json::json!(v);
            let e = Params::parse(&bad).expect_err(key);
            assert_eq!(e.path, key, "{}", e.message);
        }
    }

    #[test]
    fn the_aces_log_has_440_scans_of_180_beams() {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/carmen/aces-corrected.log.gz");
        let (records, bad) = read_log(&path).expect("the ACES log");
        assert_eq!((records.len(), bad), (440, 0));
        assert!(records.iter().all(|r| r.ranges.len() == 180));
        assert!(
            records.windows(2).all(|w| w[1].t >= w[0].t),
            "time runs forward"
        );
    }
}
