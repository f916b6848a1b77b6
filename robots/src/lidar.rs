//! The ROBOTIS LDS-01 (HLS-LFCD2) 360° lidar: 360 beams at 1°, 0.12–3.5 m, 5 Hz, beams
//! counter-clockwise from the front (`sensor_msgs/LaserScan`), no return outside
//! `[range_min, range_max]` (+inf, REP-117).
//!
//! Noise models:
//! - `gazebo`: Gaussian σ = 0.01 m, the `<noise>` of the TurtleBot3 Burger's Gazebo sensor
//!   (`turtlebot3_description/urdf/turtlebot3_burger.gazebo.xacro`).
//! - `datasheet`: the LDS-01 datasheet's accuracy, ±15 mm for 0.12–0.499 m and ±5 % for
//!   0.5–3.5 m, read as a 2σ (95 %) bound of a Gaussian: σ = 7.5 mm, then σ = 2.5 % of range.
//!
//! Mount: the `base_scan` joint of `turtlebot3_burger.urdf` puts the lidar at x = -0.032 m,
//! z = 0.172 m in `base_link`, not rotated.

use rand::Rng;
use serde::Deserialize;

use crate::base::Pose2;
use crate::motion::gaussian;
use crate::world::World;

/// Range noise model.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum RangeNoise {
    /// No noise.
    None,
    /// Gaussian σ = `sigma_m` (0.01 m: TurtleBot3 Gazebo model).
    #[default]
    Gazebo,
    /// Datasheet accuracy as 2σ.
    Datasheet,
}

/// The lidar's parameters.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Lds01 {
    /// Number of beams per revolution.
    pub beams: usize,
    /// Minimum range, m.
    pub range_min: f64,
    /// Maximum range, m.
    pub range_max: f64,
    /// Revolutions per second.
    pub rate_hz: f64,
    /// Noise model.
    pub noise: RangeNoise,
    /// σ of the `gazebo` model, m.
    pub sigma_m: f64,
    /// Mount in the base frame: x, y (m), yaw (rad).
    pub mount: [f64; 3],
}

impl Default for Lds01 {
    fn default() -> Self {
        Self {
            beams: 360,
            range_min: 0.12,
            range_max: 3.5,
            rate_hz: 5.0,
            noise: RangeNoise::Gazebo,
            sigma_m: 0.01,
            mount: [-0.032, 0.0, 0.0],
        }
    }
}

impl Lds01 {
    /// Angle between beams, rad.
    pub fn increment(&self) -> f64 {
        std::f64::consts::TAU / self.beams as f64
    }

    /// σ of the range noise at true range `r`, m.
    pub fn sigma(&self, r: f64) -> f64 {
        match self.noise {
            RangeNoise::None => 0.0,
            RangeNoise::Gazebo => self.sigma_m,
            RangeNoise::Datasheet => {
                if r < 0.5 {
                    0.0075
                } else {
                    0.025 * r
                }
            }
        }
    }

    /// One scan from the base at `base` (world frame): ranges in beam order, +inf for no
    /// return. All beams are cast from the pose at the scan's first beam (the base moves at most
    /// 4 cm during a 0.2 s revolution; the motion within a revolution is not modelled).
    pub fn scan(&self, world: &World, base: &Pose2, rng: &mut impl Rng) -> Vec<f32> {
        let laser = base.compose(&Pose2::from_array(self.mount));
        let inc = self.increment();
        (0..self.beams)
            .map(|i| {
                let a = laser.theta + i as f64 * inc;
                match world.cast([laser.x, laser.y], a, self.range_max * 1.2) {
                    Some(r) => {
                        let noisy = r + self.sigma(r) * gaussian(rng);
                        if (self.range_min..=self.range_max).contains(&noisy) {
                            noisy as f32
                        } else {
                            f32::INFINITY
                        }
                    }
                    None => f32::INFINITY,
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn room() -> World {
        World::from_walls(
            "room".into(),
            [0.0; 3],
            &[vec![
                [-1.0, -1.5],
                [2.0, -1.5],
                [2.0, 1.5],
                [-1.0, 1.5],
                [-1.0, -1.5],
            ]],
            &[],
        )
        .expect("world")
    }

    #[test]
    fn beams_run_counter_clockwise_from_the_front() {
        let lidar = Lds01 {
            noise: RangeNoise::None,
            mount: [0.0; 3],
            ..Default::default()
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let r = lidar.scan(&room(), &Pose2::default(), &mut rng);
        assert_eq!(r.len(), 360);
        assert!((r[0] - 2.0).abs() < 1e-6, "front {}", r[0]);
        assert!((r[90] - 1.5).abs() < 1e-6, "left {}", r[90]);
        assert!((r[180] - 1.0).abs() < 1e-6, "back {}", r[180]);
        assert!((r[270] - 1.5).abs() < 1e-6, "right {}", r[270]);
        // The mount offset moves the origin 3.2 cm back.
        let mounted = Lds01 {
            noise: RangeNoise::None,
            ..Default::default()
        };
        let r = mounted.scan(&room(), &Pose2::default(), &mut rng);
        assert!((r[0] - 2.032).abs() < 1e-6 && (r[180] - 0.968).abs() < 1e-6);
    }

    #[test]
    fn out_of_range_is_no_return() {
        let lidar = Lds01 {
            noise: RangeNoise::None,
            mount: [0.0; 3],
            ..Default::default()
        };
        let big = World::from_walls(
            "big".into(),
            [0.0; 3],
            &[vec![[5.0, -9.0], [5.0, 9.0]]],
            &[],
        )
        .expect("w");
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let r = lidar.scan(&big, &Pose2::default(), &mut rng);
        assert!(r.iter().all(|v| v.is_infinite()));
    }

    fn stats(lidar: &Lds01, truth: f64) -> (f64, f64) {
        let wall = World::from_walls(
            "w".into(),
            [0.0; 3],
            &[vec![[truth, -50.0], [truth, 50.0]]],
            &[],
        )
        .expect("w");
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(42);
        let mut s = Vec::new();
        while s.len() < 10_000 {
            let r = lidar.scan(&wall, &Pose2::default(), &mut rng);
            s.push(r[0] as f64 - truth);
        }
        let n = s.len() as f64;
        let mean = s.iter().sum::<f64>() / n;
        let sd = (s.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        (mean, sd)
    }

    #[test]
    fn noise_statistics_match_the_models() {
        let base = Lds01 {
            mount: [0.0; 3],
            beams: 360,
            ..Default::default()
        };
        // 10 000 samples: the sample σ is within 3 % of the model (its own standard error is
        // 0.7 %), the mean within 4 standard errors of zero.
        let (mean, sd) = stats(&base, 2.0);
        assert!((sd - 0.01).abs() < 0.0003, "gazebo σ {sd}");
        assert!(mean.abs() < 4.0 * 0.01 / 100.0, "gazebo mean {mean}");
        let ds = Lds01 {
            noise: RangeNoise::Datasheet,
            ..base
        };
        let (mean, sd) = stats(&ds, 3.0);
        assert!((sd - 0.075).abs() < 0.075 * 0.03, "datasheet σ at 3 m {sd}");
        assert!(mean.abs() < 4.0 * 0.075 / 100.0, "datasheet mean {mean}");
        let (_, sd) = stats(&ds, 0.3);
        assert!(
            (sd - 0.0075).abs() < 0.0075 * 0.03,
            "datasheet σ at 0.3 m {sd}"
        );
    }
}
