//! The patient model, in the tumour's frame (origin at the true target, the world's axes, mm):
//!
//! - **GTV**: a sphere of `gtv_radius_mm` (10 mm: the 20 mm tumour), density 1.0;
//! - **PTV**: the GTV grown by `ptv_margin_mm` (2 mm, the margin usually added for tracked
//!   CyberKnife lung treatments for the residual tracking error);
//! - **ring**: normal tissue from the PTV's surface out `ring_mm` (15 mm), the "ring structure"
//!   planners use to score the dose fall-off;
//! - **lung**: a sphere of `lung_radius_mm` around the tumour at `lung_density` (0.26 g/cm³,
//!   inflated lung, ICRU Report 44), the GTV inside it at unit density;
//! - **body**: a water-equivalent elliptic cylinder along y (the couch's long axis, the
//!   patient's superior–inferior), semi-axes 150 mm (lateral, x) by 110 mm (antero-posterior,
//!   z), its centre 40 mm below the tumour: the tumour lies 70 mm under the anterior skin.
//!
//! **Simplification (stated as the issue asks)**: the whole anatomy moves rigidly with the
//! true target — no deformation, no rotation, the skin moving with the tumour. The dose grid
//! lives in this frame, so a beam is placed in it by subtracting the true target from the
//! beam's world pose.
//!
//! [`Medium`] also holds the water phantom the engine is validated in.

use nalgebra::Vector3;

/// A point or vector, mm.
pub type V3 = Vector3<f64>;

/// The structures scored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Structure {
    /// Gross tumour volume.
    Gtv,
    /// Planning target volume (GTV + margin).
    Ptv,
    /// Normal tissue: the ring outside the PTV.
    Ring,
    /// Everything inside the body.
    Body,
}

/// The patient model (see the module's text for each default and its source).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anatomy {
    /// GTV radius, mm.
    pub gtv_radius_mm: f64,
    /// PTV margin, mm.
    pub ptv_margin_mm: f64,
    /// Normal-tissue ring width beyond the PTV, mm.
    pub ring_mm: f64,
    /// Lung sphere radius around the tumour, mm (0: no lung, all water).
    pub lung_radius_mm: f64,
    /// Lung density relative to water.
    pub lung_density: f64,
    /// Body cross-section centre (x, z) in the tumour frame, mm.
    pub body_centre_xz_mm: [f64; 2],
    /// Body semi-axes (x, z), mm.
    pub body_semi_axes_mm: [f64; 2],
}

impl Default for Anatomy {
    fn default() -> Self {
        Self {
            gtv_radius_mm: 10.0,
            ptv_margin_mm: 2.0,
            ring_mm: 15.0,
            lung_radius_mm: 40.0,
            lung_density: 0.26,
            body_centre_xz_mm: [0.0, -40.0],
            body_semi_axes_mm: [150.0, 110.0],
        }
    }
}

impl Anatomy {
    /// PTV radius, mm.
    pub fn ptv_radius_mm(&self) -> f64 {
        self.gtv_radius_mm + self.ptv_margin_mm
    }

    /// Whether `p` (mm, tumour frame) lies in `s`.
    pub fn contains(&self, s: Structure, p: &V3) -> bool {
        let r = p.norm();
        match s {
            Structure::Gtv => r <= self.gtv_radius_mm,
            Structure::Ptv => r <= self.ptv_radius_mm(),
            Structure::Ring => {
                r > self.ptv_radius_mm()
                    && r <= self.ptv_radius_mm() + self.ring_mm
                    && self.in_body(p)
            }
            Structure::Body => self.in_body(p),
        }
    }

    fn in_body(&self, p: &V3) -> bool {
        let [cx, cz] = self.body_centre_xz_mm;
        let [a, b] = self.body_semi_axes_mm;
        ((p.x - cx) / a).powi(2) + ((p.z - cz) / b).powi(2) <= 1.0
    }

    /// Density relative to water at `p`.
    pub fn density(&self, p: &V3) -> f64 {
        let r = p.norm();
        if !self.in_body(p) {
            0.0
        } else if r <= self.gtv_radius_mm || r > self.lung_radius_mm {
            1.0
        } else {
            self.lung_density
        }
    }

    /// Radiological (water-equivalent) depth of `p` along the ray from `src`, mm: the ray's
    /// path in the body, less what the lung saves, with the tumour at unit density. The
    /// shapes nest (GTV ⊂ lung ⊂ body, all convex), so it is three chord lengths.
    pub fn radiological_depth(&self, src: &V3, p: &V3) -> f64 {
        let [cx, cz] = self.body_centre_xz_mm;
        let [a, b] = self.body_semi_axes_mm;
        let body = ellipse_chord(src, p, cx, cz, a, b);
        if self.lung_radius_mm <= 0.0 {
            return body;
        }
        let lung = sphere_chord(src, p, self.lung_radius_mm);
        let gtv = sphere_chord(src, p, self.gtv_radius_mm.min(self.lung_radius_mm));
        body - (1.0 - self.lung_density) * (lung - gtv)
    }
}

/// Length of the segment `[s, p]` inside the sphere of radius `r` at the origin.
fn sphere_chord(s: &V3, p: &V3, r: f64) -> f64 {
    let d = p - s;
    let len = d.norm();
    if len == 0.0 {
        return 0.0;
    }
    let u = d / len;
    // |s + t u|² = r²
    let bq = s.dot(&u);
    let c = s.norm_squared() - r * r;
    interval_in(bq, c, len)
}

/// Length of `[s, p]` inside the elliptic cylinder ((x−cx)/a)² + ((z−cz)/b)² ≤ 1 (any y).
fn ellipse_chord(s: &V3, p: &V3, cx: f64, cz: f64, a: f64, b: f64) -> f64 {
    let d = p - s;
    let len = d.norm();
    if len == 0.0 {
        return 0.0;
    }
    // In scaled coordinates the cylinder is the unit circle; t runs over [0, 1] on the segment.
    let (sx, sz) = ((s.x - cx) / a, (s.z - cz) / b);
    let (dx, dz) = (d.x / a, d.z / b);
    let qa = dx * dx + dz * dz;
    if qa == 0.0 {
        // Along y only: all in or all out.
        return if sx * sx + sz * sz <= 1.0 { len } else { 0.0 };
    }
    let qb = (sx * dx + sz * dz) / qa;
    let qc = (sx * sx + sz * sz - 1.0) / qa;
    interval_in(qb, qc, 1.0) * len
}

/// For `t² + 2·bq·t + c ≤ 0`, the length of its solution interval within `[0, len]`.
fn interval_in(bq: f64, c: f64, len: f64) -> f64 {
    let disc = bq * bq - c;
    if disc <= 0.0 {
        return 0.0;
    }
    let root = disc.sqrt();
    let (t0, t1) = ((-bq - root).max(0.0), (-bq + root).min(len));
    (t1 - t0).max(0.0)
}

/// What the beam passes through.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Medium {
    /// A water phantom filling `z ≤ surface_z_mm` (the engine's validation).
    Water {
        /// The surface's height, mm.
        surface_z_mm: f64,
    },
    /// The patient model.
    Patient(Anatomy),
}

impl Medium {
    /// Radiological depth of `p` along the ray from `src`, mm.
    pub fn radiological_depth(&self, src: &V3, p: &V3) -> f64 {
        match self {
            Medium::Water { surface_z_mm } => {
                let h = *surface_z_mm;
                if p.z > h {
                    return 0.0;
                }
                let len = (p - src).norm();
                if src.z <= h {
                    return len;
                }
                len * (h - p.z) / (src.z - p.z)
            }
            Medium::Patient(a) => a.radiological_depth(src, p),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_vertical_ray_through_the_model_crosses_body_lung_and_tumour_as_drawn() {
        let a = Anatomy::default();
        let src = V3::new(0.0, 0.0, 800.0);
        // Skin at +70 mm, lung from +40 to the GTV at +10: 30 mm water, 30 mm lung, 10 mm GTV.
        let d = a.radiological_depth(&src, &V3::zeros());
        let want = 30.0 + 30.0 * 0.26 + 10.0;
        assert!((d - want).abs() < 1e-9, "{d} vs {want}");
        // Outside the body: none.
        assert_eq!(a.radiological_depth(&src, &V3::new(0.0, 0.0, 80.0)), 0.0);
        assert_eq!(a.density(&V3::new(0.0, 0.0, 80.0)), 0.0);
        assert_eq!(a.density(&V3::new(0.0, 0.0, 20.0)), 0.26);
        assert_eq!(a.density(&V3::zeros()), 1.0);
    }

    #[test]
    fn the_depth_matches_a_fine_numerical_integral_of_the_density_on_oblique_rays() {
        let a = Anatomy::default();
        for (src, p) in [
            (V3::new(300.0, 50.0, 700.0), V3::new(3.0, -4.0, 2.0)),
            (V3::new(-500.0, 0.0, 600.0), V3::new(-20.0, 10.0, -30.0)),
            (V3::new(100.0, -700.0, 300.0), V3::new(25.0, 0.0, 15.0)),
        ] {
            let n = 200_000;
            let step = (p - src) / n as f64;
            let numeric: f64 = (0..n)
                .map(|i| a.density(&(src + step * (i as f64 + 0.5))) * step.norm())
                .sum();
            let d = a.radiological_depth(&src, &p);
            assert!((d - numeric).abs() < 0.01, "{d} vs {numeric}");
        }
    }

    #[test]
    fn water_depth_is_the_path_below_the_surface() {
        let w = Medium::Water { surface_z_mm: 0.0 };
        let src = V3::new(0.0, 0.0, 800.0);
        assert!((w.radiological_depth(&src, &V3::new(0.0, 0.0, -50.0)) - 50.0).abs() < 1e-12);
        // An oblique ray: the slant path.
        let p = V3::new(80.0, 0.0, -60.0);
        let slant = (p - src).norm() * 60.0 / 860.0;
        assert!((w.radiological_depth(&src, &p) - slant).abs() < 1e-9);
        assert_eq!(w.radiological_depth(&src, &V3::new(0.0, 0.0, 5.0)), 0.0);
    }

    #[test]
    fn structures_nest() {
        let a = Anatomy::default();
        let p = V3::new(11.0, 0.0, 0.0);
        assert!(!a.contains(Structure::Gtv, &p) && a.contains(Structure::Ptv, &p));
        let q = V3::new(20.0, 0.0, 0.0);
        assert!(a.contains(Structure::Ring, &q) && !a.contains(Structure::Ptv, &q));
        assert!(!a.contains(Structure::Ring, &V3::new(40.0, 0.0, 0.0)));
    }
}
