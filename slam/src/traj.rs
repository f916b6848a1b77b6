//! Trajectory errors in the ecosystem's terms, computed here with our own code (the tests
//! check them against `evo`, Grupp 2017, on the same TUM files):
//!
//! - **ATE** (absolute trajectory error; Sturm et al., "A benchmark for the evaluation of
//!   RGB-D SLAM systems", IROS 2012): the RMS of the position errors after the rigid planar
//!   motion that best aligns the estimate to the reference (Umeyama, "Least-squares estimation
//!   of transformation parameters between two point patterns", IEEE PAMI 1991, without scale:
//!   `evo_ape tum ref est --align`);
//! - **RPE** over a distance (the relative error, Kümmerle et al., "On measuring the accuracy of
//!   SLAM algorithms", Auton. Robots 2009; `evo_rpe tum ref est --delta 1 --delta_unit m`):
//!   evo's pairs: a chain of poses, each the first whose reference path from the one before it
//!   is at least `delta` long, and each pair (i, j) two neighbours of the chain (evo's
//!   default; not its `--all_pairs`); the error is the translation of
//!   `(refᵢ⁻¹ refⱼ)⁻¹ (estᵢ⁻¹ estⱼ)`. The RMS over the pairs is reported.

use beamflow_robots::base::Pose2;

/// ATE, RPE and the alignment.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct TrajectoryError {
    /// Poses compared.
    pub poses: usize,
    /// ATE RMS, m.
    pub ate_rms_m: f64,
    /// ATE maximum, m.
    pub ate_max_m: f64,
    /// RPE over `rpe_delta_m`: RMS of the translation errors, m.
    pub rpe_rms_m: f64,
    /// RPE: RMS of the rotation errors, rad.
    pub rpe_rms_rad: f64,
    /// The distance of the RPE pairs, m.
    pub rpe_delta_m: f64,
    /// RPE pairs.
    pub rpe_pairs: usize,
}

/// The rigid planar motion `T` minimising `Σ |T estᵢ − refᵢ|²` (Umeyama 1991, 2-D, no scale).
pub fn align(est: &[Pose2], reference: &[Pose2]) -> Pose2 {
    let n = est.len().min(reference.len());
    if n == 0 {
        return Pose2::default();
    }
    let mean = |p: &[Pose2]| {
        let (sx, sy) = p[..n]
            .iter()
            .fold((0.0, 0.0), |(a, b), q| (a + q.x, b + q.y));
        (sx / n as f64, sy / n as f64)
    };
    let (ex, ey) = mean(est);
    let (rx, ry) = mean(reference);
    // Cross-covariance terms: the rotation is atan2(Σ e×r, Σ e·r) of the centred points.
    let (mut dot, mut cross) = (0.0, 0.0);
    for (e, r) in est[..n].iter().zip(&reference[..n]) {
        let (ax, ay) = (e.x - ex, e.y - ey);
        let (bx, by) = (r.x - rx, r.y - ry);
        dot += ax * bx + ay * by;
        cross += ax * by - ay * bx;
    }
    let th = cross.atan2(dot);
    let (s, c) = th.sin_cos();
    Pose2::new(rx - (c * ex - s * ey), ry - (s * ex + c * ey), th)
}

/// ATE and RPE of `est` against `reference`, pose by pose (same length, same stamps).
pub fn trajectory_error(est: &[Pose2], reference: &[Pose2], rpe_delta_m: f64) -> TrajectoryError {
    let n = est.len().min(reference.len());
    let t = align(est, reference);
    let (mut sq, mut max) = (0.0, 0.0f64);
    for (e, r) in est[..n].iter().zip(&reference[..n]) {
        let a = t.compose(e);
        let d = (a.x - r.x).hypot(a.y - r.y);
        sq += d * d;
        max = max.max(d);
    }
    // evo's pairs (`filter_pairs_by_path`, `all_pairs` off, the default of `evo_rpe`): a
    // chain of poses each at least `delta` of reference path after the one before it, the
    // path counted again from zero at each; each pair is two neighbours of the chain.
    let mut chain = vec![0usize];
    let mut path = 0.0;
    for i in 1..n {
        let (a, b) = (&reference[i - 1], &reference[i]);
        path += (b.x - a.x).hypot(b.y - a.y);
        if path >= rpe_delta_m {
            chain.push(i);
            path = 0.0;
        }
    }
    let (mut rsq, mut asq, mut pairs) = (0.0, 0.0, 0usize);
    for w in chain.windows(2) {
        let (i, j) = (w[0], w[1]);
        let dr = reference[i].between(&reference[j]);
        let de = est[i].between(&est[j]);
        let e = dr.between(&de);
        rsq += e.x * e.x + e.y * e.y;
        asq += e.theta * e.theta;
        pairs += 1;
    }
    let rms = |s: f64, k: usize| if k == 0 { 0.0 } else { (s / k as f64).sqrt() };
    TrajectoryError {
        poses: n,
        ate_rms_m: rms(sq, n),
        ate_max_m: max,
        rpe_rms_m: rms(rsq, pairs),
        rpe_rms_rad: rms(asq, pairs),
        rpe_delta_m,
        rpe_pairs: pairs,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn path() -> Vec<Pose2> {
        (0..50)
            .map(|k| {
                let a = k as f64 * 0.1;
                Pose2::new(3.0 * a.cos(), 2.0 * a.sin(), a + 1.0)
            })
            .collect()
    }

    #[test]
    fn a_rigidly_moved_copy_has_no_error_and_a_bent_one_has_the_bend() {
        let r = path();
        let t = Pose2::new(4.0, -2.0, 0.7);
        let moved: Vec<Pose2> = r.iter().map(|p| t.compose(p)).collect();
        let e = trajectory_error(&moved, &r, 1.0);
        assert!(e.ate_rms_m < 1e-9 && e.rpe_rms_m < 1e-9, "{e:?}");
        assert!(e.rpe_pairs > 10);
        // A 0.1 m offset on every other pose: ATE near 0.05 m RMS (the alignment takes half).
        let bent: Vec<Pose2> = r
            .iter()
            .enumerate()
            .map(|(k, p)| {
                if k % 2 == 0 {
                    Pose2::new(p.x + 0.1, p.y, p.theta)
                } else {
                    *p
                }
            })
            .collect();
        let e = trajectory_error(&bent, &r, 1.0);
        assert!((e.ate_rms_m - 0.05).abs() < 0.005, "{e:?}");
        assert!(e.rpe_rms_m > 0.05, "{e:?}");
    }
}
