//! Target trajectories (tumour motion models).

use nalgebra::Vector3;

/// A point moving on a circle in the world XZ plane at constant speed.
///
/// This is the validation motion of the report (section 9, "Inverse Kinematics and Plotting the
/// Circle"): `x = r cos θ`, `z = r sin θ`, θ from π/2 to 5π/2 in 5 s, r = 100 mm, so
/// `ẋ = −r θ̇ sin θ`, `ż = r θ̇ cos θ` with `θ̇ = 2π / 5 s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Circle {
    /// Centre, m.
    pub center_m: Vector3<f64>,
    /// Radius, m.
    pub radius_m: f64,
    /// Period of one turn, s.
    pub period_s: f64,
    /// Angle θ at t = 0, rad (the report starts at π/2, the top of the circle).
    pub phase_rad: f64,
}

impl Circle {
    /// The report's circle (r = 100 mm, 5 s, starting at θ = π/2) around `center_m`.
    pub fn report(center_m: Vector3<f64>) -> Self {
        Self {
            center_m,
            radius_m: 0.1,
            period_s: 5.0,
            phase_rad: std::f64::consts::FRAC_PI_2,
        }
    }

    /// Angular rate θ̇, rad/s.
    pub fn rate_rad_s(&self) -> f64 {
        std::f64::consts::TAU / self.period_s
    }

    /// Position and velocity at time `t_s`.
    pub fn sample(&self, t_s: f64) -> (Vector3<f64>, Vector3<f64>) {
        let w = self.rate_rad_s();
        let (s, c) = (self.phase_rad + w * t_s).sin_cos();
        let r = self.radius_m;
        (
            self.center_m + Vector3::new(r * c, 0.0, r * s),
            Vector3::new(-r * w * s, 0.0, r * w * c),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stays_on_the_radius_and_velocity_is_the_derivative() {
        let c = Circle::report(Vector3::new(0.4, 0.1, 0.6));
        for i in 0..1000 {
            let t = i as f64 * 0.0123;
            let (p, v) = c.sample(t);
            let d = p - c.center_m;
            assert!((d.norm() - 0.1).abs() < 1e-12);
            assert_eq!(d.y, 0.0);
            let h = 1e-6;
            let fd = (c.sample(t + h).0 - c.sample(t - h).0) / (2.0 * h);
            assert!((fd - v).norm() < 1e-8, "{fd} vs {v}");
        }
    }

    #[test]
    fn starts_at_the_top_and_closes_after_one_period() {
        let c = Circle::report(Vector3::zeros());
        let (p0, _) = c.sample(0.0);
        assert!((p0 - Vector3::new(0.0, 0.0, 0.1)).norm() < 1e-15);
        let (p5, _) = c.sample(5.0);
        assert!((p5 - p0).norm() < 1e-12);
    }
}
