//! The largest eigenvalue of a symmetric positive (semi-)definite matrix that changes a little
//! from one control tick to the next: power iteration started from the last tick's eigenvector
//! (Golub & Van Loan, *Matrix Computations*, 4th ed., §8.2.1), then **certified** — one or two
//! products and a Cholesky factorisation a tick, where a full decomposition (Householder
//! tridiagonalisation and QR) costs a microsecond, and the full one as the fallback.
//!
//! Power iteration alone can follow the wrong eigenvector: started on an eigenvector whose
//! eigenvalue has just been overtaken by another, it stays there and reports the second. So the
//! estimate is never taken on trust. The Rayleigh quotient ρ of the unit iterate never exceeds
//! the largest eigenvalue λ; μ = ρ (1 + [`CERT_MARGIN`]) is returned only when the caller
//! certifies μ ≥ λ (that `μ I − B` is positive semi-definite: a Cholesky factorisation succeeds,
//! Sylvester's law of inertia). Then λ ≤ μ ≤ λ (1 + [`CERT_MARGIN`]): an upper bound, tight to
//! a part in a million. Otherwise the caller's exact value is used, and the iterate restarts from its
//! eigenvector. Deterministic: the same matrices in the same order give the same values.

use nalgebra::{Matrix6, SVector};

use super::Jac;

/// Iteration stops when the Rayleigh quotient changes by at most this fraction of itself.
pub const REL_TOL: f64 = 1e-9;
/// At most this many products per call before the certificate is tried anyway. With the
/// margin below, 32 of 10 000 ticks of a 10 s sweep of the report arm fell back to the full
/// decomposition (`joint-pid`'s test of its stability scale); with 10⁻⁹, 592.
pub const MAX_ITER: usize = 12;
/// The returned bound is the Rayleigh quotient raised by this fraction, and certified.
pub const CERT_MARGIN: f64 = 1e-6;

/// The largest eigenvalue of a slowly changing symmetric positive semi-definite `N × N` matrix,
/// tracked from call to call (see the module doc).
#[derive(Debug, Clone, Default)]
pub struct TopEigen<const N: usize> {
    x: Option<SVector<f64, N>>,
    /// Calls answered by the exact fallback (the first one, a jump, a failed certificate).
    pub fallbacks: u64,
}

impl<const N: usize> TopEigen<N> {
    /// An upper bound within [`CERT_MARGIN`] of the largest eigenvalue of the matrix B that
    /// `apply` multiplies by (`x ↦ B x`), given `certify(μ)`: true only if B's eigenvalues are
    /// all ≤ μ. Falls back to `exact()` (B's largest eigenvalue and its eigenvector, by a full
    /// decomposition) when the estimate cannot be certified.
    pub fn largest(
        &mut self,
        apply: impl Fn(&SVector<f64, N>) -> SVector<f64, N>,
        certify: impl FnOnce(f64) -> bool,
        exact: impl FnOnce() -> (f64, SVector<f64, N>),
    ) -> f64 {
        if let Some(mut x) = self.x {
            let mut rho = f64::NAN;
            for _ in 0..MAX_ITER {
                let y = apply(&x);
                let r = x.dot(&y);
                let norm = y.norm();
                if !(norm.is_finite() && norm > 0.0 && r.is_finite()) {
                    rho = f64::NAN;
                    break;
                }
                x = y / norm;
                let settled = (r - rho).abs() <= REL_TOL * r.abs();
                rho = r;
                if settled {
                    break;
                }
            }
            let mu = rho * (1.0 + CERT_MARGIN);
            if rho.is_finite() && rho > 0.0 && certify(mu) {
                self.x = Some(x);
                return mu;
            }
        }
        self.fallbacks += 1;
        let (lambda, v) = exact();
        let norm = v.norm();
        self.x = (norm.is_finite() && norm > 0.0).then(|| v / norm);
        lambda
    }
}

/// The condition number σ_max / σ_min of a Jacobian, from the extreme eigenvalues of J Jᵀ
/// tracked tick to tick: the largest by [`TopEigen`] on J Jᵀ, the smallest by [`TopEigen`] on
/// (J Jᵀ)⁻¹ through its Cholesky factor, each certified (`μ I − J Jᵀ`, `J Jᵀ − I / μ` positive
/// definite). An upper bound, at most a part in a million above the exact value; the exact one
/// (∞ at a singularity) where J Jᵀ has no Cholesky factor or a certificate fails.
#[derive(Debug, Clone, Default)]
pub struct Conditioning {
    largest: TopEigen<6>,
    inverse_smallest: TopEigen<6>,
    smallest: f64,
}

impl Conditioning {
    /// The smallest eigenvalue of J Jᵀ at the last [`Conditioning::of`] (σ_min²), a lower
    /// bound at most a part in a million below it (0 at a singularity).
    pub fn smallest(&self) -> f64 {
        self.smallest
    }

    /// The condition number of `jac`.
    pub fn of(&mut self, jac: &Jac) -> f64 {
        let a = jac * jac.transpose();
        let Some(ch) = a.cholesky() else {
            self.smallest = a.symmetric_eigenvalues().min().max(0.0);
            return exact_condition(&a);
        };
        let eye = Matrix6::<f64>::identity();
        let pair = |largest: bool| {
            let e = a.symmetric_eigen();
            let i = if largest {
                e.eigenvalues.imax()
            } else {
                e.eigenvalues.imin()
            };
            let l = e.eigenvalues[i];
            let v = e.eigenvectors.column(i).into_owned();
            (if largest { l } else { 1.0 / l }, v)
        };
        let max = self.largest.largest(
            |x| a * x,
            |mu| (eye * mu - a).cholesky().is_some(),
            || pair(true),
        );
        let inv_min = self.inverse_smallest.largest(
            |x| ch.solve(x),
            |mu| (a - eye / mu).cholesky().is_some(),
            || pair(false),
        );
        self.smallest = 1.0 / inv_min;
        let cond = (max * inv_min).sqrt();
        if cond.is_finite() {
            cond
        } else {
            self.smallest = a.symmetric_eigenvalues().min().max(0.0);
            exact_condition(&a)
        }
    }
}

/// σ_max / σ_min from a full decomposition of J Jᵀ (∞ if it is singular).
pub fn exact_condition(a: &Matrix6<f64>) -> f64 {
    let ev = a.symmetric_eigenvalues();
    let (max, min) = (ev.max(), ev.min());
    if min <= 0.0 {
        f64::INFINITY
    } else {
        (max / min).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::SMatrix;

    fn exact(b: &SMatrix<f64, 4, 4>) -> (f64, SVector<f64, 4>) {
        let e = b.symmetric_eigen();
        let i = e.eigenvalues.imax();
        (e.eigenvalues[i], e.eigenvectors.column(i).into_owned())
    }

    fn certify(b: &SMatrix<f64, 4, 4>, mu: f64) -> bool {
        (SMatrix::<f64, 4, 4>::identity() * mu - b)
            .cholesky()
            .is_some()
    }

    /// A smooth path of SPD matrices whose top two eigenvalues cross at t = 0.5.
    fn path(t: f64) -> SMatrix<f64, 4, 4> {
        let d = SMatrix::<f64, 4, 4>::from_diagonal(&SVector::from([
            2.0 + t,
            3.0 - t,
            1.0,
            0.5 + 0.2 * t,
        ]));
        let (s, c) = (0.3 * t).sin_cos();
        let mut r = SMatrix::<f64, 4, 4>::identity();
        r[(0, 2)] = -s;
        r[(2, 0)] = s;
        r[(0, 0)] = c;
        r[(2, 2)] = c;
        r * d * r.transpose()
    }

    #[test]
    fn follows_the_largest_eigenvalue_along_a_path_through_a_crossing() {
        let mut top = TopEigen::<4>::default();
        let mut worst = 0.0_f64;
        for k in 0..=1000 {
            let b = path(k as f64 / 1000.0);
            let got = top.largest(|x| b * x, |mu| certify(&b, mu), || exact(&b));
            let want = exact(&b).0;
            // Never below the largest eigenvalue (past the crossing, the iterate sits on the
            // old top eigenvector: its certificate fails and the exact value is used).
            assert!(got >= want * (1.0 - 1e-14), "{got} < {want} at step {k}");
            worst = worst.max((got - want) / want);
        }
        assert!(worst < 2.0 * CERT_MARGIN, "worst relative error {worst:e}");
        assert!(top.fallbacks < 20, "{} fallbacks", top.fallbacks);
    }

    #[test]
    fn a_jump_or_a_bad_product_falls_back_to_the_exact_value() {
        let mut top = TopEigen::<4>::default();
        let b = path(0.1);
        let cert = |mu| certify(&b, mu);
        assert_eq!(top.largest(|x| b * x, cert, || exact(&b)), exact(&b).0);
        assert_eq!(top.fallbacks, 1, "a cold start is exact");
        let warm = top.largest(|x| b * x, cert, || exact(&b));
        assert_eq!(top.fallbacks, 1, "warm, the estimate is certified");
        assert!((warm - exact(&b).0).abs() <= 2.0 * CERT_MARGIN * warm);
        let e7 = || (7.0, SVector::from([1.0, 0.0, 0.0, 0.0]));
        assert_eq!(top.largest(|x| x * f64::NAN, |_| true, e7), 7.0);
        assert_eq!(top.fallbacks, 2, "a NaN product");
        assert_eq!(top.largest(|x| b * x, |_| false, e7), 7.0);
        assert_eq!(top.fallbacks, 3, "a refused certificate");
    }

    #[test]
    fn the_tracked_condition_number_bounds_the_exact_one_along_a_sweep() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/lbr-iiwa-report.yaml");
        let m = crate::arm::load_model(&path).expect("model");
        let mut c = Conditioning::default();
        let (mut worst, mut fallbacks, mut near) = (0.0_f64, 0, 0);
        for k in 0..5000 {
            let t = k as f64 * 1e-3;
            // The elbow straightens through its singularity (q3 = 0) at t ≈ 2.5 s.
            let q = m
                .jvec(&[
                    0.3 * t.sin(),
                    0.5,
                    1.0 - 0.4 * t,
                    0.2,
                    0.8 + 0.3 * t.cos(),
                    0.1,
                ])
                .expect("q");
            let jac = crate::arm::jacobian(&m, &q).0;
            let got = c.of(&jac);
            let want = exact_condition(&(jac * jac.transpose()));
            near += usize::from(want > 100.0);
            // Past 10⁶, λ_min is within rounding of zero (10⁻¹² of λ_max): neither way
            // resolves it, and both say "singular" (the tracker halts above 10²).
            if want < 1e6 {
                assert!(got >= want * (1.0 - 1e-12), "{got} < {want} at {k}");
                // And σ_min² for the IK: a lower bound within the margin.
                let min = (jac * jac.transpose()).symmetric_eigenvalues().min();
                let s = c.smallest();
                assert!(s <= min * (1.0 + 1e-12) && s >= min * (1.0 - 3.0 * CERT_MARGIN));
                worst = worst.max((got - want) / want);
            } else {
                assert!(got > 1e6, "{got} at {k}, where the exact value is {want}");
            }
            fallbacks = c.largest.fallbacks + c.inverse_smallest.fallbacks;
        }
        println!("worst {worst:e}, {fallbacks} fallbacks, {near} ticks at condition > 100");
        assert!(
            near > 10,
            "the sweep must pass near the singularity: {near}"
        );
        assert!(worst < 3.0 * CERT_MARGIN, "worst relative error {worst:e}");
        assert!(fallbacks < 100, "{fallbacks} fallbacks in 5000 ticks");
    }
}
