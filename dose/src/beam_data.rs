//! The CyberKnife's 6 MV beam through its fixed cones, in the ray-trace form of Accuray's
//! planning system: the dose per monitor unit at a point is
//!
//! ```text
//! D/MU = k · OF(c) · TPR(d_eff, c) / TPR(d_ref, 60 mm) · (SAD / z)² · OAR(c, r · SAD / z, d_eff)
//! ```
//!
//! with `c` the cone diameter at 800 mm, `d_eff` the radiological depth along the ray from the
//! source, `z` the source distance along the beam axis and `r` the point's distance from the
//! axis (Accuray MultiPlan physics essentials; the same form in AAPM TG-135, Dieterich et al.,
//! Med. Phys. 38(6), 2011, 2914–2936, section II.B). The calibration `k` is 1 cGy/MU at
//! SAD = 800 mm, 15 mm deep in water, 60 mm cone (TG-135, section III.A), so at the reference
//! point every factor is 1.
//!
//! The beam data are **an analytic fit, not one machine's commissioning data**:
//!
//! - **Output factor**, `OF(c) = f(c)/f(60)` with `f(c) = cⁿ/(lⁿ + cⁿ)`, the saturating form of
//!   Sauer & Wilbert (Med. Phys. 34(6), 2007, 1983–1988) reduced to its primary term, fitted
//!   to the small-cone total scatter factors of Kurup (6 MV CyberKnife, 5–40 mm cones: 0.67 at
//!   5 mm, 0.83 at 7.5 mm, 0.893 at 10 mm). The fit is within 3 % of those three points
//!   (`tests`); at 40 mm it gives 0.996 where Kurup gives 0.936 — that paper's large cones are
//!   not fitted, and their normalisation is not stated in its abstract.
//! - **Tissue–phantom ratio**, normalised at `dmax(c)`: beyond `dmax` an exponential
//!   `exp(−μ(c)(d − dmax))`; `μ` runs from the narrow-beam attenuation of water at 2 MeV, the
//!   mean energy of a 6 MV spectrum (0.04942 cm²/g, NIST XCOM) for the 5 mm cone, where almost
//!   no phantom scatter reaches the axis, to the 60 mm cone's `TPR20,10 = 0.63` (assumed, a
//!   typical 6 MV value), with a 15 mm scale in cone size. `dmax` runs linearly from 12.9 mm
//!   (5 mm cone) to 16.3 mm (40 mm cone and above) (Kurup). In the build-up region a quadratic
//!   from a surface value of 0.4 (assumed); no structure scored lies within 40 mm of the skin.
//! - **Off-axis ratio**: a disc of radius `c/2` at SAD blurred by a Gaussian edge,
//!   `½[erf((R − r)/√2σ) + erf((R + r)/√2σ)]`, normalised to 1 on the axis, with
//!   `σ = 1.1 mm + 0.01·min(d, 150 mm)` (an 80–20 % penumbra of 1.9 mm at the surface and 3.0 mm at 70 mm,
//!   assumed in the 2–4 mm range of measured cone penumbrae). Beyond `R + 5σ` it is exactly 0
//!   (the erf tail there is below 3·10⁻⁷): **no leakage or head scatter is modelled**.
//!
//! Error of the fit against a real machine: not known, as no commissioning data were at hand;
//! the output factors are within 3 % of Kurup's small cones, the TPR and penumbra are typical
//! values. Ray tracing itself overestimates dose in lung for small fields (no lateral electron
//! disequilibrium; Wilcox & Daskalov, Med. Phys. 34(6), 2007, 2227): stated, not corrected.

/// Reference source-to-axis distance, mm.
pub const SAD_MM: f64 = 800.0;
/// Reference depth of the calibration, mm.
pub const REF_DEPTH_MM: f64 = 15.0;
/// Dose per MU at the reference point, Gy.
pub const GY_PER_MU: f64 = 0.01;

/// Output-factor fit: `l` (mm) and `n` of `f(c) = cⁿ/(lⁿ + cⁿ)`.
const OF_L_MM: f64 = 3.7;
const OF_N: f64 = 2.3;
/// Narrow-beam attenuation of water at 2 MeV, 1/mm (NIST XCOM: 0.04942 cm²/g).
const MU_NARROW_PER_MM: f64 = 0.004942;
/// The 60 mm cone's effective attenuation, 1/mm, from TPR20,10 = 0.63.
fn mu_60_per_mm() -> f64 {
    -(0.63f64).ln() / 100.0
}
const MU_SCALE_MM: f64 = 15.0;
const SURFACE_TPR: f64 = 0.4;
const SIGMA0_MM: f64 = 1.1;
const SIGMA_PER_MM: f64 = 0.01;
/// The penumbra grows with depth up to here, mm (deeper than anything scored; it bounds the
/// beam's reach so the engine visits only voxels near the axis).
pub const SIGMA_DEPTH_MAX_MM: f64 = 150.0;
/// Where the off-axis ratio becomes exactly zero, in σ beyond the cone's edge.
pub const CUTOFF_SIGMAS: f64 = 5.0;

/// The beam model (the fit above; one value type so a commissioned table can replace it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BeamModel {
    /// Source-to-axis distance of the calibration, mm.
    pub sad_mm: f64,
}

impl Default for BeamModel {
    fn default() -> Self {
        Self { sad_mm: SAD_MM }
    }
}

fn of_f(c: f64) -> f64 {
    let cn = c.powf(OF_N);
    cn / (OF_L_MM.powf(OF_N) + cn)
}

impl BeamModel {
    /// Output factor of cone `c` (mm), relative to the 60 mm cone.
    pub fn output_factor(&self, cone_mm: f64) -> f64 {
        of_f(cone_mm) / of_f(60.0)
    }

    /// Depth of maximum dose, mm.
    pub fn dmax_mm(&self, cone_mm: f64) -> f64 {
        let c = cone_mm.clamp(5.0, 40.0);
        12.9 + (16.3 - 12.9) * (c - 5.0) / 35.0
    }

    /// Effective attenuation beyond `dmax`, 1/mm.
    pub fn mu_per_mm(&self, cone_mm: f64) -> f64 {
        let s = |c: f64| 1.0 - (-(c.max(5.0) - 5.0) / MU_SCALE_MM).exp();
        MU_NARROW_PER_MM - (MU_NARROW_PER_MM - mu_60_per_mm()) * s(cone_mm) / s(60.0)
    }

    /// Tissue–phantom ratio at radiological depth `d` (mm), normalised at `dmax`.
    pub fn tpr(&self, depth_mm: f64, cone_mm: f64) -> f64 {
        tpr_at(depth_mm, self.dmax_mm(cone_mm), self.mu_per_mm(cone_mm))
    }

    /// Penumbra σ at radiological depth `d`, mm (at SAD); its growth stops at
    /// [`SIGMA_DEPTH_MAX_MM`].
    pub fn sigma_mm(&self, depth_mm: f64) -> f64 {
        SIGMA0_MM + SIGMA_PER_MM * depth_mm.clamp(0.0, SIGMA_DEPTH_MAX_MM)
    }

    /// Radius (at SAD) beyond which the off-axis ratio is 0, mm.
    pub fn cutoff_mm(&self, cone_mm: f64, depth_mm: f64) -> f64 {
        cone_mm / 2.0 + CUTOFF_SIGMAS * self.sigma_mm(depth_mm)
    }

    /// Off-axis ratio at radius `r` (mm, projected to SAD) and radiological depth `d`.
    pub fn oar(&self, cone_mm: f64, r_mm: f64, depth_mm: f64) -> f64 {
        oar_at(r_mm, cone_mm / 2.0, self.sigma_mm(depth_mm))
    }

    /// Dose per MU (Gy) at a point of radiological depth `d` (mm), source distance along the
    /// axis `z` (mm) and distance from the axis `r` (mm, at that depth).
    pub fn dose_per_mu(&self, cone_mm: f64, depth_mm: f64, z_mm: f64, r_mm: f64) -> f64 {
        self.cone(cone_mm).dose_per_mu(depth_mm, z_mm, r_mm)
    }

    /// The factors of cone `c` that do not vary over the grid, for [`Cone::dose_per_mu`].
    pub fn cone(&self, cone_mm: f64) -> Cone {
        Cone {
            model: *self,
            radius_mm: cone_mm / 2.0,
            scale: GY_PER_MU * self.output_factor(cone_mm) / self.tpr(REF_DEPTH_MM, 60.0),
            dmax_mm: self.dmax_mm(cone_mm),
            mu_per_mm: self.mu_per_mm(cone_mm),
        }
    }
}

/// One cone's constant factors (the same values as [`BeamModel`]'s functions, computed once).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cone {
    model: BeamModel,
    radius_mm: f64,
    scale: f64,
    dmax_mm: f64,
    mu_per_mm: f64,
}

impl Cone {
    /// As [`BeamModel::dose_per_mu`].
    pub fn dose_per_mu(&self, depth_mm: f64, z_mm: f64, r_mm: f64) -> f64 {
        if z_mm <= 0.0 {
            return 0.0;
        }
        let m = &self.model;
        let oar = oar_at(r_mm * m.sad_mm / z_mm, self.radius_mm, m.sigma_mm(depth_mm));
        if oar == 0.0 {
            return 0.0;
        }
        let tpr = tpr_at(depth_mm, self.dmax_mm, self.mu_per_mm);
        let isf = (m.sad_mm / z_mm).powi(2);
        self.scale * tpr * isf * oar
    }
}

/// The TPR of a cone of build-up depth `dmax` and attenuation `mu` at depth `d` (mm).
fn tpr_at(depth_mm: f64, dmax_mm: f64, mu_per_mm: f64) -> f64 {
    let d = depth_mm.max(0.0);
    if d >= dmax_mm {
        (-mu_per_mm * (d - dmax_mm)).exp()
    } else {
        let u = 1.0 - d / dmax_mm;
        SURFACE_TPR + (1.0 - SURFACE_TPR) * (1.0 - u * u)
    }
}

/// The off-axis ratio at radius `r` (at SAD) of a disc of `radius` with a Gaussian edge of `σ`:
/// `½[erf((R − r)/√2σ) + erf((R + r)/√2σ)] / erf(R/√2σ)`, 0 beyond `R + 5σ`.
fn oar_at(r_mm: f64, radius_mm: f64, sigma_mm: f64) -> f64 {
    let r = r_mm.abs();
    if r > radius_mm + CUTOFF_SIGMAS * sigma_mm {
        return 0.0;
    }
    let s = std::f64::consts::SQRT_2 * sigma_mm;
    0.5 * (erf((radius_mm - r) / s) + erf((radius_mm + r) / s)) / erf(radius_mm / s)
}

/// The error function, to 1.2·10⁻⁷ (Numerical Recipes' `erfcc`, Chebyshev fit).
pub fn erf(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let erfc = t * poly.exp();
    if x >= 0.0 { 1.0 - erfc } else { erfc - 1.0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Some of the twelve cones (the list is `beamflow_treatment::CONES_MM`).
    const CONES: [f64; 6] = [5.0, 7.5, 12.5, 25.0, 40.0, 60.0];

    #[test]
    fn the_reference_point_gets_one_centigray_per_mu() {
        let m = BeamModel::default();
        let d = m.dose_per_mu(60.0, REF_DEPTH_MM, SAD_MM, 0.0);
        assert!((d - 0.01).abs() < 1e-12, "{d}");
    }

    #[test]
    fn output_factors_fit_kurups_small_cones_within_3_percent() {
        let m = BeamModel::default();
        for (c, of) in [(5.0, 0.67), (7.5, 0.83), (10.0, 0.893)] {
            let fit = m.output_factor(c);
            assert!(
                (fit / of - 1.0).abs() < 0.03,
                "{c} mm: fit {fit}, Kurup {of}"
            );
        }
        assert!((m.output_factor(60.0) - 1.0).abs() < 1e-12);
        let ofs: Vec<f64> = CONES.iter().map(|&c| m.output_factor(c)).collect();
        assert!(ofs.windows(2).all(|w| w[1] > w[0]), "{ofs:?}");
    }

    #[test]
    fn tpr_is_one_at_dmax_falls_beyond_and_the_60_mm_cone_has_its_quality_index() {
        let m = BeamModel::default();
        for c in CONES {
            assert!((m.tpr(m.dmax_mm(c), c) - 1.0).abs() < 1e-12);
            assert!(m.tpr(100.0, c) < m.tpr(50.0, c));
        }
        let q = m.tpr(200.0, 60.0) / m.tpr(100.0, 60.0);
        assert!((q - 0.63).abs() < 1e-9, "TPR20,10 {q}");
        // Less scatter in a narrow cone: it falls faster.
        assert!(m.tpr(100.0, 5.0) < m.tpr(100.0, 60.0));
    }

    #[test]
    fn the_off_axis_ratio_is_one_on_axis_half_at_the_edge_and_zero_beyond_the_cutoff() {
        let m = BeamModel::default();
        for c in [10.0, 30.0, 60.0] {
            assert!((m.oar(c, 0.0, 50.0) - 1.0).abs() < 1e-12);
            assert!((m.oar(c, c / 2.0, 50.0) - 0.5).abs() < 0.01, "{c}");
            assert_eq!(m.oar(c, m.cutoff_mm(c, 50.0) + 1e-9, 50.0), 0.0);
        }
        // 80–20 % penumbra at 70 mm: 1.683 σ.
        let c = 30.0;
        let find = |level: f64| {
            let mut r = 0.0;
            while m.oar(c, r, 70.0) > level {
                r += 0.001;
            }
            r
        };
        let p = find(0.2) - find(0.8);
        assert!((p - 1.683 * m.sigma_mm(70.0)).abs() < 0.02, "{p}");
    }

    #[test]
    fn the_cones_constant_factors_give_the_models_own_dose() {
        let m = BeamModel::default();
        for c in CONES {
            let cone = m.cone(c);
            for (d, z, r) in [
                (5.0, 790.0, 0.0),
                (60.0, 800.0, c / 2.0),
                (90.0, 830.0, 1.0),
            ] {
                let by_hand = GY_PER_MU * m.output_factor(c) * m.tpr(d, c)
                    / m.tpr(REF_DEPTH_MM, 60.0)
                    * (SAD_MM / z).powi(2)
                    * m.oar(c, r * SAD_MM / z, d);
                assert!((cone.dose_per_mu(d, z, r) - by_hand).abs() < 1e-12 * by_hand.max(1.0));
            }
        }
    }

    #[test]
    fn erf_matches_known_values() {
        for (x, e) in [
            (0.0, 0.0),
            (0.5, 0.520_499_877_8),
            (1.0, 0.842_700_792_9),
            (2.0, 0.995_322_265),
        ] {
            assert!((erf(x) - e).abs() < 2e-7, "{x}");
            assert!((erf(-x) + e).abs() < 2e-7, "{x}");
        }
    }
}
