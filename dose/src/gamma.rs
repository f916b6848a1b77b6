//! The gamma index (Low, Harms, Mutic & Purdy, Med. Phys. 25(5), 1998, 656–661): for each
//! reference point, the least combined distance `√(Δr²/DTA² + ΔD²/ΔD_tol²)` to the evaluated
//! dose, searched on a sub-voxel lattice of the evaluated grid (trilinear, a tenth of the DTA
//! apart, out to twice the DTA, which bounds γ ≤ 2 correctly). Global: `ΔD_tol` is a fraction
//! of the reference's maximum. A point passes at γ ≤ 1.

use crate::grid::Grid;

/// The pass rate and the gamma of each point.
#[derive(Debug, Clone, PartialEq)]
pub struct Gamma {
    /// Fraction of points with γ ≤ 1.
    pub pass_rate: f64,
    /// γ per point (capped at 2, the search's reach).
    pub values: Vec<f64>,
}

/// Global gamma of `evaluated` against `reference` at the reference's voxels `points`, with a
/// dose tolerance of `dose_fraction` of the reference's maximum and a distance of `dta_mm`.
pub fn gamma(
    reference: &Grid,
    evaluated: &Grid,
    points: &[usize],
    dose_fraction: f64,
    dta_mm: f64,
) -> Gamma {
    let tol = dose_fraction * reference.max();
    let step = dta_mm / 10.0;
    let reach = 20i32;
    let mut offsets = Vec::new();
    for k in -reach..=reach {
        for j in -reach..=reach {
            for i in -reach..=reach {
                let o = nalgebra::Vector3::new(i as f64, j as f64, k as f64) * step;
                let r2 = o.norm_squared() / (dta_mm * dta_mm);
                if r2 <= 4.0 {
                    offsets.push((r2, o));
                }
            }
        }
    }
    offsets.sort_by(|a, b| a.0.total_cmp(&b.0));
    let values: Vec<f64> = points
        .iter()
        .map(|&n| {
            let p = reference.centre(n);
            let dr = reference.data[n];
            let mut best = 4.0f64;
            for (r2, o) in &offsets {
                if *r2 >= best {
                    break;
                }
                let de = evaluated.sample(&(p + o));
                let g2 = r2 + ((de - dr) / tol).powi(2);
                best = best.min(g2);
            }
            best.sqrt()
        })
        .collect();
    let pass = values.iter().filter(|&&g| g <= 1.0).count();
    Gamma {
        pass_rate: if values.is_empty() {
            0.0
        } else {
            pass as f64 / values.len() as f64
        },
        values,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(shift_mm: f64, scale: f64) -> Grid {
        let mut g = Grid::centred(21, 2.0);
        for n in 0..g.len() {
            let c = g.centre(n);
            g.data[n] = scale * (10.0 + 0.5 * (c.x - shift_mm));
        }
        g
    }

    #[test]
    fn identical_doses_pass_with_gamma_zero() {
        let a = ramp(0.0, 1.0);
        let points: Vec<usize> = (0..a.len()).step_by(37).collect();
        let g = gamma(&a, &a, &points, 0.03, 1.0);
        assert_eq!(g.pass_rate, 1.0);
        assert!(g.values.iter().all(|&v| v < 1e-9));
    }

    #[test]
    fn a_shift_within_the_distance_passes_and_a_dose_error_beyond_the_tolerance_fails() {
        let a = ramp(0.0, 1.0);
        let inner: Vec<usize> = (0..a.len()).filter(|&n| a.centre(n).norm() < 8.0).collect();
        // A 0.8 mm shift of a 0.5 Gy/mm gradient: within 1 mm.
        let shifted = ramp(0.8, 1.0);
        assert_eq!(gamma(&a, &shifted, &inner, 0.03, 1.0).pass_rate, 1.0);
        // 10 % more everywhere, max 20 Gy: 0.6–1.4 Gy off against 0.6 Gy, and the gradient
        // too shallow to make it up within 1 mm.
        let hot = ramp(0.0, 1.1);
        let g = gamma(&a, &hot, &inner, 0.03, 1.0);
        assert!(g.pass_rate < 0.5, "{}", g.pass_rate);
    }
}
