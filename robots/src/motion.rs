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

/// Breathing motion after Lujan et al., *Med. Phys.* 26(5):715–720, 1999:
/// `z(t) = z0 − b cos²ⁿ(πt/τ − φ)` along `direction`, with extensions seen in real patients:
/// a per-cycle variation of amplitude and period (drawn from a seeded generator, so a run is
/// reproducible), a baseline drift, and an inhale/exhale hysteresis loop (Seppenwoolde et al.,
/// *IJROBP* 53(4):822–834, 2002, report 1–5 mm loops).
///
/// Cycles start and end at the exhale rest (`cos = 0`), where position and velocity are the
/// same whatever the cycle's amplitude, so the motion stays smooth across cycles. With no
/// variation the formula holds with φ = π/2 − π·phase_s/τ.
#[derive(Debug, Clone, PartialEq)]
pub struct Breathing {
    /// Position at exhale rest (z0), m.
    pub center_m: Vector3<f64>,
    /// Unit direction of the motion (superior–inferior, typically).
    pub direction: Vector3<f64>,
    /// Peak-to-peak amplitude b, m.
    pub amplitude_m: f64,
    /// Period τ, s.
    pub period_s: f64,
    /// Shape exponent n (1: sinusoid-like; 2–3: longer exhale rest).
    pub n: u32,
    /// Time shift, s.
    pub phase_s: f64,
    /// Baseline drift, m/s.
    pub drift_m_s: Vector3<f64>,
    /// Inhale/exhale path separation, m, along `hysteresis_direction`.
    pub hysteresis_m: f64,
    /// Unit direction of the hysteresis offset.
    pub hysteresis_direction: Vector3<f64>,
    /// Cycle start times, periods and amplitudes.
    cycles: Vec<(f64, f64, f64)>,
}

/// Per-cycle variation of a [`Breathing`] motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleVariation {
    /// Relative standard deviation of each cycle's amplitude.
    pub amplitude_rel: f64,
    /// Relative standard deviation of each cycle's period.
    pub period_rel: f64,
    /// Seed of the generator.
    pub seed: u64,
    /// Cycles are drawn up to this time, s (the last one repeats after).
    pub horizon_s: f64,
}

/// A standard normal draw (Box–Muller), from a seeded generator.
pub fn gaussian(rng: &mut impl rand::Rng) -> f64 {
    let u1: f64 = rng.r#gen::<f64>().max(f64::MIN_POSITIVE);
    let u2: f64 = rng.r#gen::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

impl Breathing {
    /// A breathing motion; cycles are drawn from `variation` (none: every cycle identical).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        center_m: Vector3<f64>,
        direction: Vector3<f64>,
        amplitude_m: f64,
        period_s: f64,
        n: u32,
        phase_s: f64,
        drift_m_s: Vector3<f64>,
        hysteresis_m: f64,
        hysteresis_direction: Vector3<f64>,
        variation: Option<CycleVariation>,
    ) -> Self {
        use rand::SeedableRng;
        let mut cycles = Vec::new();
        match variation {
            None => cycles.push((0.0, period_s, amplitude_m)),
            Some(v) => {
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(v.seed);
                let mut t = 0.0;
                while t <= v.horizon_s {
                    // Clamp the draws: a cycle keeps at least a fifth of the nominal values.
                    let tau =
                        (period_s * (1.0 + v.period_rel * gaussian(&mut rng))).max(0.2 * period_s);
                    let b = (amplitude_m * (1.0 + v.amplitude_rel * gaussian(&mut rng)))
                        .max(0.2 * amplitude_m);
                    cycles.push((t, tau, b));
                    t += tau;
                }
            }
        }
        Self {
            center_m,
            direction: direction.normalize(),
            amplitude_m,
            period_s,
            n: n.max(1),
            phase_s,
            drift_m_s,
            hysteresis_m,
            hysteresis_direction: hysteresis_direction
                .try_normalize(1e-12)
                .unwrap_or_else(Vector3::zeros),
            cycles,
        }
    }

    /// Position and velocity at `t_s`.
    pub fn sample(&self, t_s: f64) -> (Vector3<f64>, Vector3<f64>) {
        let t = t_s + self.phase_s;
        // The cycle containing t (identical cycles repeat from the only one).
        let (start, tau, b) = if self.cycles.len() == 1 {
            let (_, tau, b) = self.cycles[0];
            ((t / tau).floor() * tau, tau, b)
        } else {
            let k = self.cycles.partition_point(|c| c.0 <= t).saturating_sub(1);
            self.cycles[k]
        };
        let u = (t - start) / tau;
        let theta = std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * u;
        let (sin, cos) = theta.sin_cos();
        let n2 = 2 * self.n as i32;
        let w = std::f64::consts::PI / tau;
        let s = -b * cos.powi(n2);
        let ds = b * n2 as f64 * cos.powi(n2 - 1) * sin * w;
        let (s2, c2) = (2.0 * theta).sin_cos();
        let p = self.center_m
            + self.direction * s
            + self.drift_m_s * t_s
            + self.hysteresis_direction * (0.5 * self.hysteresis_m * s2);
        let v = self.direction * ds
            + self.drift_m_s
            + self.hysteresis_direction * (self.hysteresis_m * c2 * w);
        (p, v)
    }
}

/// A recorded motion: times and positions, linearly interpolated.
#[derive(Debug, Clone, PartialEq)]
pub struct Trace {
    t_s: Vec<f64>,
    p_m: Vec<Vector3<f64>>,
    /// Whether the trace repeats after its end (else it holds its last point).
    pub looped: bool,
}

/// A trace file that does not parse: the file, the line and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}:{line}: {reason}")]
pub struct TraceError {
    /// The file.
    pub file: String,
    /// 1-based line number (0: the file as a whole).
    pub line: usize,
    /// What is wrong.
    pub reason: String,
}

impl Trace {
    /// Parses a CSV of `t_s, x_mm, y_mm, z_mm` (`#` comments skipped, the first other line may
    /// be a header);
    /// times must increase strictly.
    pub fn parse_csv(text: &str, file: &str, looped: bool) -> Result<Trace, TraceError> {
        let err = |line: usize, reason: String| TraceError {
            file: file.to_owned(),
            line,
            reason,
        };
        let (mut t_s, mut p_m) = (Vec::new(), Vec::new());
        let mut header_allowed = true;
        for (i, raw) in text.lines().enumerate() {
            let line = raw.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            let nums: Result<Vec<f64>, _> = fields.iter().map(|f| f.parse::<f64>()).collect();
            // The first non-comment line may be a header.
            let nums = match (nums, std::mem::take(&mut header_allowed)) {
                (Ok(n), _) => n,
                (Err(_), true) => continue,
                (Err(_), false) => {
                    return Err(err(
                        i + 1,
                        format!("`{line}` is not four numbers t_s,x_mm,y_mm,z_mm"),
                    ));
                }
            };
            if nums.len() != 4 {
                return Err(err(
                    i + 1,
                    format!("{} fields, expected 4 (t_s,x_mm,y_mm,z_mm)", nums.len()),
                ));
            }
            if nums.iter().any(|v| !v.is_finite()) {
                return Err(err(i + 1, "a value is not finite".into()));
            }
            if let Some(&last) = t_s.last()
                && nums[0] <= last
            {
                return Err(err(
                    i + 1,
                    format!("time {} s does not increase (previous {last} s)", nums[0]),
                ));
            }
            t_s.push(nums[0]);
            p_m.push(Vector3::new(nums[1], nums[2], nums[3]) * 1e-3);
        }
        if t_s.len() < 2 {
            return Err(err(0, "a trace needs at least two samples".into()));
        }
        Ok(Trace { t_s, p_m, looped })
    }

    /// Duration, s.
    pub fn duration_s(&self) -> f64 {
        self.t_s[self.t_s.len() - 1] - self.t_s[0]
    }

    /// Position and velocity at `t_s` (time relative to the trace's first sample).
    pub fn sample(&self, t_s: f64) -> (Vector3<f64>, Vector3<f64>) {
        let d = self.duration_s();
        let t0 = self.t_s[0];
        let t = if self.looped {
            t0 + t_s.rem_euclid(d)
        } else {
            (t0 + t_s).clamp(t0, t0 + d)
        };
        let k = self
            .t_s
            .partition_point(|&x| x <= t)
            .clamp(1, self.t_s.len() - 1);
        let (ta, tb) = (self.t_s[k - 1], self.t_s[k]);
        let (pa, pb) = (self.p_m[k - 1], self.p_m[k]);
        let v = (pb - pa) / (tb - ta);
        let at_end = !self.looped && t_s >= d;
        (pa + v * (t - ta), if at_end { Vector3::zeros() } else { v })
    }
}

#[cfg(test)]
mod breathing_tests {
    use super::*;

    fn lujan() -> Breathing {
        Breathing::new(
            Vector3::new(0.5, 0.0, 0.3),
            Vector3::z(),
            0.02,
            4.0,
            2,
            0.0,
            Vector3::zeros(),
            0.0,
            Vector3::x(),
            None,
        )
    }

    #[test]
    fn lujan_generator_equals_its_formula_and_velocity_is_its_derivative() {
        let b = lujan();
        for i in 0..4000 {
            let t = i as f64 * 0.00731;
            let (p, v) = b.sample(t);
            // z(t) = z0 − b cos⁴(πt/τ − φ), φ = π/2 for phase_s = 0.
            let z = 0.3
                - 0.02
                    * (std::f64::consts::PI * t / 4.0 - std::f64::consts::FRAC_PI_2)
                        .cos()
                        .powi(4);
            assert!((p.z - z).abs() < 1e-12, "t = {t}");
            assert_eq!((p.x, p.y), (0.5, 0.0));
            let h = 1e-6;
            let fd = (b.sample(t + h).0 - b.sample(t - h).0) / (2.0 * h);
            assert!((fd - v).norm() < 1e-7);
        }
    }

    #[test]
    fn per_cycle_variation_is_seeded_smooth_and_hysteresis_opens_a_loop() {
        let var = CycleVariation {
            amplitude_rel: 0.1,
            period_rel: 0.1,
            seed: 42,
            horizon_s: 120.0,
        };
        let mk = |seed| {
            Breathing::new(
                Vector3::zeros(),
                Vector3::z(),
                0.02,
                4.0,
                2,
                0.0,
                Vector3::zeros(),
                0.002,
                Vector3::x(),
                Some(CycleVariation { seed, ..var }),
            )
        };
        let (a, b, c) = (mk(42), mk(42), mk(7));
        let mut differs = false;
        let mut prev = a.sample(0.0).0;
        let (mut xmin, mut xmax) = (0.0f64, 0.0f64);
        for i in 1..60_000 {
            let t = i as f64 * 1e-3;
            let (pa, _) = a.sample(t);
            assert_eq!(pa, b.sample(t).0, "same seed, same motion");
            differs |= (pa - c.sample(t).0).norm() > 1e-4;
            // No jumps at cycle boundaries: a 1 ms step moves less than 0.1 mm.
            assert!((pa - prev).norm() < 1e-4, "jump at t = {t}");
            prev = pa;
            xmin = xmin.min(pa.x);
            xmax = xmax.max(pa.x);
        }
        assert!(differs, "another seed gives another motion");
        assert!(
            (xmax - xmin - 0.002).abs() < 1e-6,
            "hysteresis loop width {}",
            xmax - xmin
        );
    }

    #[test]
    fn trace_interpolates_and_reports_bad_rows_by_line() {
        let t = Trace::parse_csv(
            "t_s,x_mm,y_mm,z_mm\n0,0,0,0\n1,10,0,-10\n2,10,10,0\n",
            "m.csv",
            false,
        )
        .expect("ok");
        let (p, v) = t.sample(0.5);
        assert!((p - Vector3::new(0.005, 0.0, -0.005)).norm() < 1e-15);
        assert!((v - Vector3::new(0.01, 0.0, -0.01)).norm() < 1e-15);
        assert_eq!(t.sample(5.0).0, Vector3::new(0.01, 0.01, 0.0));
        let e = Trace::parse_csv("t_s,x_mm,y_mm,z_mm\n0,0,0,0\n1,2,x,4\n", "m.csv", false)
            .expect_err("bad");
        assert_eq!((e.line, e.file.as_str()), (3, "m.csv"));
        let e = Trace::parse_csv("0,0,0,0\n0,1,1,1\n", "m.csv", false).expect_err("time");
        assert_eq!(e.line, 2);
        assert!(
            e.to_string()
                .starts_with("m.csv:2: time 0 s does not increase")
        );
    }
}
