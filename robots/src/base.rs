//! The TurtleBot3 Burger differential-drive base: limits, exact unicycle integration, wall
//! collision, and wheel odometry with seeded slip noise.
//!
//! Constants (ROBOTIS TurtleBot3 e-Manual, "Specifications", and `turtlebot3_burger.urdf` /
//! OpenCR firmware `turtlebot3_burger.h`): wheel radius 0.033 m, wheel separation 0.160 m,
//! maximum linear velocity 0.22 m/s, maximum angular velocity 2.84 rad/s; the footprint fits in
//! a circle of radius 0.105 m (`robot_radius: 0.105` in `turtlebot3_navigation`'s
//! `costmap_common_params_burger.yaml`). Acceleration limits 2.5 m/s² and 3.2 rad/s² are the
//! `acc_lim_x` / `acc_lim_theta` of `turtlebot3_navigation`'s `dwa_local_planner_params_burger.yaml`.
//! The firmware clamps v and ω separately (`constrain` in `turtlebot3_core`), and so does
//! [`Burger::limit`].

use rand::Rng;
use serde::Deserialize;

use crate::motion::gaussian;
use crate::world::World;

/// A planar pose: x, y (m), yaw θ (rad).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Pose2 {
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// Yaw, rad.
    pub theta: f64,
}

/// Wraps an angle to (-π, π].
pub fn wrap(a: f64) -> f64 {
    let mut a = a % std::f64::consts::TAU;
    if a > std::f64::consts::PI {
        a -= std::f64::consts::TAU;
    } else if a <= -std::f64::consts::PI {
        a += std::f64::consts::TAU;
    }
    a
}

impl Pose2 {
    /// A pose.
    pub fn new(x: f64, y: f64, theta: f64) -> Self {
        Self { x, y, theta }
    }

    /// `self ⊕ b`: `b` expressed in `self`'s frame, taken to the parent frame.
    pub fn compose(&self, b: &Pose2) -> Pose2 {
        let (s, c) = self.theta.sin_cos();
        Pose2 {
            x: self.x + c * b.x - s * b.y,
            y: self.y + s * b.x + c * b.y,
            theta: wrap(self.theta + b.theta),
        }
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Pose2 {
        let (s, c) = self.theta.sin_cos();
        Pose2 {
            x: -c * self.x - s * self.y,
            y: s * self.x - c * self.y,
            theta: wrap(-self.theta),
        }
    }

    /// `self⁻¹ ⊕ b`: `b` seen from `self`.
    pub fn between(&self, b: &Pose2) -> Pose2 {
        self.inverse().compose(b)
    }

    /// A point of this frame in the parent frame.
    pub fn apply(&self, p: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.theta.sin_cos();
        [self.x + c * p[0] - s * p[1], self.y + s * p[0] + c * p[1]]
    }

    /// The pose as `[x, y, θ]`.
    pub fn to_array(&self) -> [f64; 3] {
        [self.x, self.y, self.theta]
    }

    /// From `[x, y, θ]`.
    pub fn from_array(a: [f64; 3]) -> Self {
        Self::new(a[0], a[1], a[2])
    }

    /// Quaternion (qx, qy, qz, qw) of the yaw, for TUM files.
    pub fn quaternion(&self) -> [f64; 4] {
        let (s, c) = (0.5 * self.theta).sin_cos();
        [0.0, 0.0, s, c]
    }
}

/// One line of a TUM trajectory file: `t x y z qx qy qz qw` (Sturm et al., "A benchmark for
/// the evaluation of RGB-D SLAM systems", IROS 2012; read by `evo`).
pub fn tum_line(t_s: f64, p: &Pose2) -> String {
    let q = p.quaternion();
    format!(
        "{t_s:.6} {:.6} {:.6} 0 {:.9} {:.9} {:.9} {:.9}",
        p.x, p.y, q[0], q[1], q[2], q[3]
    )
}

/// Parses a TUM trajectory into (t, pose) pairs (yaw from the quaternion).
pub fn parse_tum(text: &str) -> Result<Vec<(f64, Pose2)>, String> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|t| t.parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| format!("line {}: {e}", i + 1))?;
        if v.len() != 8 {
            return Err(format!("line {}: {} fields, expected 8", i + 1, v.len()));
        }
        let yaw = 2.0 * v[6].atan2(v[7]);
        out.push((v[0], Pose2::new(v[1], v[2], wrap(yaw))));
    }
    Ok(out)
}

/// The Burger's geometry and limits.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Burger {
    /// Wheel radius, m.
    pub wheel_radius_m: f64,
    /// Distance between the wheels, m.
    pub wheel_separation_m: f64,
    /// Maximum forward speed, m/s.
    pub max_v: f64,
    /// Maximum yaw rate, rad/s.
    pub max_omega: f64,
    /// Linear acceleration limit, m/s².
    pub max_accel: f64,
    /// Angular acceleration limit, rad/s².
    pub max_alpha: f64,
    /// Radius of the footprint circle, m.
    pub radius_m: f64,
}

impl Default for Burger {
    fn default() -> Self {
        Self {
            wheel_radius_m: 0.033,
            wheel_separation_m: 0.160,
            max_v: 0.22,
            max_omega: 2.84,
            max_accel: 2.5,
            max_alpha: 3.2,
            radius_m: 0.105,
        }
    }
}

impl Burger {
    /// Clamps a command to the velocity limits (NaN → 0).
    pub fn limit(&self, v: f64, omega: f64) -> (f64, f64) {
        let c = |x: f64, m: f64| if x.is_finite() { x.clamp(-m, m) } else { 0.0 };
        (c(v, self.max_v), c(omega, self.max_omega))
    }
}

/// Seeded wheel-slip noise for the odometry: each wheel's travel per tick is scaled by
/// `1 + bias + σ·N(0, 1)`. A bias that differs between the wheels makes the heading drift the
/// way a real base's does (unequal wheel radii, Borenstein & Feng, "Measurement and correction of
/// systematic odometry errors in mobile robots", IEEE T-RA 1996).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct SlipNoise {
    /// Standard deviation of the per-tick scale of each wheel's travel.
    pub sigma: f64,
    /// Constant scale error of the left wheel.
    pub left_bias: f64,
    /// Constant scale error of the right wheel.
    pub right_bias: f64,
}

/// The base's state and integrator.
#[derive(Debug, Clone)]
pub struct BaseSim {
    /// Geometry and limits.
    pub burger: Burger,
    /// True pose in the world.
    pub truth: Pose2,
    /// Odometry pose (starts at zero in `odom`).
    pub odom: Pose2,
    /// Current forward speed, m/s.
    pub v: f64,
    /// Current yaw rate, rad/s.
    pub omega: f64,
    /// Ticks in which a wall stopped the base.
    pub contacts: u64,
    /// Odometry noise.
    pub noise: SlipNoise,
}

impl BaseSim {
    /// A base at rest at `start`.
    pub fn new(burger: Burger, start: Pose2, noise: SlipNoise) -> Self {
        Self {
            burger,
            truth: start,
            odom: Pose2::default(),
            v: 0.0,
            omega: 0.0,
            contacts: 0,
            noise,
        }
    }

    /// Advances `dt` seconds under command (`v_cmd`, `w_cmd`): limits, acceleration limits,
    /// exact arc integration, and a stop at the first contact with the world.
    pub fn step(&mut self, v_cmd: f64, w_cmd: f64, dt: f64, world: &World, rng: &mut impl Rng) {
        let b = self.burger;
        let (v_cmd, w_cmd) = b.limit(v_cmd, w_cmd);
        let dv = (v_cmd - self.v).clamp(-b.max_accel * dt, b.max_accel * dt);
        let dw = (w_cmd - self.omega).clamp(-b.max_alpha * dt, b.max_alpha * dt);
        self.v += dv;
        self.omega += dw;
        let next = arc(&self.truth, self.v, self.omega, dt);
        let moved = if world.clearance([next.x, next.y]) >= b.radius_m {
            self.truth = next;
            1.0
        } else {
            // Stop at contact: the largest fraction of the step that stays clear (bisection),
            // keeping the turn (a round base can always turn in place).
            let (mut lo, mut hi) = (0.0, 1.0);
            for _ in 0..30 {
                let mid = 0.5 * (lo + hi);
                let p = arc(&self.truth, self.v * mid, self.omega, dt);
                if world.clearance([p.x, p.y]) >= b.radius_m {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            self.truth = arc(&self.truth, self.v * lo, self.omega, dt);
            self.contacts += 1;
            self.v = 0.0;
            lo
        };
        // Odometry from the wheels' travel (they turned as commanded up to the contact).
        let half = 0.5 * b.wheel_separation_m;
        let ds = self.v * dt * moved;
        let dth = self.omega * dt;
        let (mut dl, mut dr) = (ds - half * dth, ds + half * dth);
        let n = self.noise;
        if n.sigma > 0.0 || n.left_bias != 0.0 || n.right_bias != 0.0 {
            dl *= 1.0 + n.left_bias + n.sigma * gaussian(rng);
            dr *= 1.0 + n.right_bias + n.sigma * gaussian(rng);
        }
        let ds_o = 0.5 * (dl + dr);
        let dth_o = (dr - dl) / b.wheel_separation_m;
        self.odom = arc(&self.odom, ds_o / dt, dth_o / dt, dt);
    }
}

/// Exact integration of a unicycle at constant (v, ω) for `dt`.
pub fn arc(p: &Pose2, v: f64, omega: f64, dt: f64) -> Pose2 {
    let th1 = p.theta + omega * dt;
    let (x, y) = if omega.abs() < 1e-12 {
        let m = 0.5 * (p.theta + th1);
        (p.x + v * dt * m.cos(), p.y + v * dt * m.sin())
    } else {
        let r = v / omega;
        (
            p.x + r * (th1.sin() - p.theta.sin()),
            p.y - r * (th1.cos() - p.theta.cos()),
        )
    };
    Pose2::new(x, y, wrap(th1))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn open() -> World {
        World::default()
    }

    #[test]
    fn a_commanded_arc_has_radius_v_over_omega() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut b = BaseSim::new(Burger::default(), Pose2::default(), SlipNoise::default());
        let (v, w) = (0.2, 0.5);
        let mut pts = Vec::new();
        for k in 0..2000 {
            b.step(v, w, 0.01, &open(), &mut rng);
            if k > 50 {
                pts.push((b.truth.x, b.truth.y));
            }
        }
        // Once at speed the path is a circle of radius v/ω; its centre is fixed by the
        // acceleration phase, so fit it from three points and check every point's distance.
        let (a, c, e) = (pts[0], pts[pts.len() / 3], pts[2 * pts.len() / 3]);
        let d = 2.0 * (a.0 * (c.1 - e.1) + c.0 * (e.1 - a.1) + e.0 * (a.1 - c.1));
        let sq = |p: (f64, f64)| p.0 * p.0 + p.1 * p.1;
        let ux = (sq(a) * (c.1 - e.1) + sq(c) * (e.1 - a.1) + sq(e) * (a.1 - c.1)) / d;
        let uy = (sq(a) * (e.0 - c.0) + sq(c) * (a.0 - e.0) + sq(e) * (c.0 - a.0)) / d;
        for p in &pts {
            let r = (p.0 - ux).hypot(p.1 - uy);
            assert!((r - v / w).abs() < 1e-6, "radius {r}");
        }
        // Noise-free odometry equals the truth from the origin.
        assert!((b.odom.x - b.truth.x).abs() < 1e-9 && (b.odom.y - b.truth.y).abs() < 1e-9);
    }

    #[test]
    fn it_stops_at_a_wall_and_never_passes() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let world = World::from_walls("w".into(), [0.0; 3], &[vec![[1.0, -5.0], [1.0, 5.0]]], &[])
            .expect("world");
        let mut b = BaseSim::new(Burger::default(), Pose2::default(), SlipNoise::default());
        for _ in 0..2000 {
            b.step(0.22, 0.0, 0.01, &world, &mut rng);
            assert!(b.truth.x <= 1.0 - 0.105 + 1e-9, "{}", b.truth.x);
        }
        assert!((b.truth.x - (1.0 - 0.105)).abs() < 1e-4, "{}", b.truth.x);
        assert!(b.contacts > 0);
        // Backing away works.
        for _ in 0..100 {
            b.step(-0.1, 0.0, 0.01, &world, &mut rng);
        }
        assert!(b.truth.x < 0.85);
    }

    #[test]
    fn limits_and_slip_drift() {
        let burger = Burger::default();
        assert_eq!(burger.limit(1.0, -9.0), (0.22, -2.84));
        assert_eq!(burger.limit(f64::NAN, 1.0), (0.0, 1.0));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let noise = SlipNoise {
            sigma: 0.02,
            left_bias: 0.01,
            right_bias: -0.01,
        };
        let mut b = BaseSim::new(burger, Pose2::default(), noise);
        for _ in 0..3000 {
            b.step(0.2, 0.0, 0.01, &open(), &mut rng);
        }
        let err = (b.odom.x - b.truth.x).hypot(b.odom.y - b.truth.y);
        assert!(err > 0.05, "odometry drifts: {err}");
    }

    #[test]
    fn poses_compose_and_tum_round_trips() {
        let a = Pose2::new(1.0, 2.0, 0.7);
        let b = Pose2::new(-0.3, 0.4, -2.0);
        let ab = a.compose(&b);
        let back = a.between(&ab);
        assert!((back.x - b.x).abs() < 1e-12 && (back.y - b.y).abs() < 1e-12);
        assert!((back.theta - b.theta).abs() < 1e-12);
        let line = tum_line(1.5, &ab);
        let parsed = parse_tum(&line).expect("tum");
        assert!((parsed[0].1.theta - ab.theta).abs() < 1e-8);
        assert!(wrap(3.5 * std::f64::consts::PI).abs() - std::f64::consts::PI < 1e-12);
    }
}
