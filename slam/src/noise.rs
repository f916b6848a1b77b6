//! An odometry-noise injector: a drifting odometry made from a trajectory, seeded, so that any
//! log (or world) can be scored with the same bad wheels.
//!
//! Each step `d = pᵢ₋₁⁻¹ pᵢ` of the given trajectory becomes `(dx·a, dy·a, dθ·b + β·|d|)` with
//! `a = 1 + N(0, σₜ)` and `b = 1 + N(0, σᵣ)` drawn per step, and `β` a heading bias per metre
//! travelled; the steps are composed again from the first pose. This is the model of the SLAM
//! issue's measurements (2 % / 2 % / 0.005 rad per m, and 3 % / 3 % / 0.01 rad per m), a
//! multiplicative form of the odometry motion model of Thrun, Burgard & Fox, *Probabilistic
//! Robotics* (2005), §5.4, with a systematic heading error as in Borenstein & Feng's UMBmark
//! ("Measurement and correction of systematic odometry errors in mobile robots", IEEE T-RA 1996).

use beamflow_robots::base::Pose2;
use rand::{Rng, SeedableRng};

/// The drift model.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct DriftModel {
    /// σ of the per-step scale of the translation (0.03: 3 %).
    pub translation: f64,
    /// σ of the per-step scale of the rotation.
    pub rotation: f64,
    /// Heading bias, rad per metre travelled.
    pub heading_bias_per_m: f64,
    /// Seed of the noise (ChaCha8).
    pub seed: u64,
}

impl DriftModel {
    /// The harder model of the SLAM issue: 3 % / 3 % / 0.01 rad per metre.
    pub fn three_percent(seed: u64) -> Self {
        Self {
            translation: 0.03,
            rotation: 0.03,
            heading_bias_per_m: 0.01,
            seed,
        }
    }

    /// Checks the model: finite, σ ≥ 0.
    pub fn check(&self) -> Result<(), String> {
        for (name, v) in [
            ("translation", self.translation),
            ("rotation", self.rotation),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(format!("{name} must be a finite σ ≥ 0, not {v}"));
            }
        }
        if !self.heading_bias_per_m.is_finite() {
            return Err("heading_bias_per_m must be finite".into());
        }
        Ok(())
    }
}

/// One standard normal draw (Box–Muller; Box & Muller, Ann. Math. Statist. 29, 1958).
fn normal(rng: &mut impl Rng) -> f64 {
    let u1: f64 = 1.0 - rng.r#gen::<f64>(); // (0, 1]
    let u2: f64 = rng.r#gen::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A drifting odometry, step by step: [`Drift::next`] takes each true (or logged) pose.
#[derive(Debug, Clone)]
pub struct Drift {
    model: DriftModel,
    rng: rand_chacha::ChaCha8Rng,
    last_in: Option<Pose2>,
    out: Pose2,
}

impl Drift {
    /// A drift with `model`.
    pub fn new(model: DriftModel) -> Self {
        Self {
            model,
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(model.seed),
            last_in: None,
            out: Pose2::default(),
        }
    }

    /// The drifting pose for the next pose of the trajectory (the first is passed through).
    pub fn next(&mut self, p: Pose2) -> Pose2 {
        let Some(last) = self.last_in.replace(p) else {
            self.out = p;
            return p;
        };
        let d = last.between(&p);
        let a = 1.0 + self.model.translation * normal(&mut self.rng);
        let b = 1.0 + self.model.rotation * normal(&mut self.rng);
        let len = d.x.hypot(d.y);
        let noisy = Pose2::new(
            d.x * a,
            d.y * a,
            d.theta * b + self.model.heading_bias_per_m * len,
        );
        self.out = self.out.compose(&noisy);
        self.out
    }
}

/// [`Drift`] over a whole trajectory.
pub fn drift(poses: &[Pose2], model: DriftModel) -> Vec<Pose2> {
    let mut d = Drift::new(model);
    poses.iter().map(|&p| d.next(p)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(n: usize) -> Vec<Pose2> {
        (0..n)
            .map(|k| {
                let side = (k / 10) % 4;
                let s = (k % 10) as f64 * 0.5;
                let th = side as f64 * std::f64::consts::FRAC_PI_2;
                let corner = [[0.0, 0.0], [5.0, 0.0], [5.0, 5.0], [0.0, 5.0]][side];
                Pose2::new(corner[0] + s * th.cos(), corner[1] + s * th.sin(), th)
            })
            .collect()
    }

    #[test]
    fn no_noise_gives_the_trajectory_back_and_a_seed_gives_the_same_drift_twice() {
        let p = square(40);
        let zero = DriftModel {
            translation: 0.0,
            rotation: 0.0,
            heading_bias_per_m: 0.0,
            seed: 1,
        };
        for (a, b) in drift(&p, zero).iter().zip(&p) {
            assert!((a.x - b.x).abs() < 1e-9 && (a.y - b.y).abs() < 1e-9);
        }
        let m = DriftModel::three_percent(5);
        assert_eq!(drift(&p, m), drift(&p, m));
        assert_ne!(drift(&p, m), drift(&p, DriftModel { seed: 6, ..m }));
    }

    #[test]
    fn the_heading_bias_turns_a_straight_line_by_its_rate_times_the_distance() {
        let line: Vec<Pose2> = (0..=100)
            .map(|k| Pose2::new(0.1 * k as f64, 0.0, 0.0))
            .collect();
        let m = DriftModel {
            translation: 0.0,
            rotation: 0.0,
            heading_bias_per_m: 0.01,
            seed: 0,
        };
        let d = drift(&line, m);
        // 10 m at 0.01 rad/m: 0.1 rad.
        assert!((d[100].theta - 0.1).abs() < 1e-9, "{}", d[100].theta);
        // The translation scale has σ as given: the spread of 2000 steps' lengths.
        let m = DriftModel {
            translation: 0.03,
            rotation: 0.0,
            heading_bias_per_m: 0.0,
            seed: 3,
        };
        let long: Vec<Pose2> = (0..=2000).map(|k| Pose2::new(k as f64, 0.0, 0.0)).collect();
        let d = drift(&long, m);
        let steps: Vec<f64> = d.windows(2).map(|w| w[0].between(&w[1]).x).collect();
        let mean = steps.iter().sum::<f64>() / steps.len() as f64;
        let sd =
            (steps.iter().map(|s| (s - mean).powi(2)).sum::<f64>() / steps.len() as f64).sqrt();
        assert!((mean - 1.0).abs() < 0.003, "{mean}");
        assert!((sd - 0.03).abs() < 0.003, "{sd}");
    }
}
