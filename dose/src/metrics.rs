//! What a medical physicist reads off a dose: dose–volume figures, conformity, and the tumour's
//! response.
//!
//! - `Dx`: the least dose received by the hottest `x` % of a structure's volume (D95: 95 % of
//!   the volume gets at least this); `Vx`: the fraction of the volume at or above `x` % of the
//!   prescription (ICRU Report 83 notation).
//! - Paddick conformity index `CI = TV_PIV² / (TV · PIV)` (Paddick, J. Neurosurg. 93 suppl. 3,
//!   2000, 219–222), with TV the PTV and PIV the volume inside the prescription isodose;
//!   gradient index `GI = PIV₅₀ / PIV` (Paddick & Lippitz, J. Neurosurg. 105 suppl., 2006,
//!   194–201).
//! - Cell survival, linear–quadratic over `n` equal fractions of dose `d` each:
//!   `S = exp(−n(αd + βd²))` (Fowler, Br. J. Radiol. 62, 1989, 679–694); the default
//!   α = 0.3 Gy⁻¹ and α/β = 10 Gy are the issue's, typical of tumours.
//! - Tumour control probability, Poisson over the voxels: `TCP = Π exp(−ρ·v·Sᵢ)` with `ρ` the
//!   clonogen density (Webb & Nahum, Phys. Med. Biol. 38, 1993, 653–666, who take 10⁷ cm⁻³).
//!   One simulated run is one fraction: its dose per voxel is `d`.

use serde::Serialize;

/// The doses of one structure's voxels (Gy), sorted from hottest.
#[derive(Debug, Clone, PartialEq)]
pub struct Doses {
    sorted: Vec<f64>,
    voxel_cc: f64,
}

impl Doses {
    /// From the voxel doses and the voxel volume (cm³).
    pub fn new(mut doses: Vec<f64>, voxel_cc: f64) -> Self {
        doses.sort_by(|a, b| b.total_cmp(a));
        Self {
            sorted: doses,
            voxel_cc,
        }
    }

    /// Voxels.
    pub fn len(&self) -> usize {
        self.sorted.len()
    }

    /// Whether there is no voxel.
    pub fn is_empty(&self) -> bool {
        self.sorted.is_empty()
    }

    /// Volume, cm³.
    pub fn volume_cc(&self) -> f64 {
        self.sorted.len() as f64 * self.voxel_cc
    }

    /// `Dx`: the least dose of the hottest `pct` % of the volume, Gy.
    pub fn d(&self, pct: f64) -> f64 {
        if self.sorted.is_empty() {
            return 0.0;
        }
        let n = self.sorted.len();
        let k = ((pct / 100.0 * n as f64).ceil() as usize).clamp(1, n);
        self.sorted[k - 1]
    }

    /// The fraction of the volume at or above `gy`.
    pub fn v(&self, gy: f64) -> f64 {
        if self.sorted.is_empty() {
            return 0.0;
        }
        let k = self.sorted.partition_point(|&d| d >= gy);
        k as f64 / self.sorted.len() as f64
    }

    /// Mean dose, Gy.
    pub fn mean(&self) -> f64 {
        if self.sorted.is_empty() {
            return 0.0;
        }
        self.sorted.iter().sum::<f64>() / self.sorted.len() as f64
    }

    /// The cumulative DVH at `levels` (Gy): volume fraction at or above each.
    pub fn dvh(&self, levels: &[f64]) -> Vec<f64> {
        levels.iter().map(|&l| self.v(l)).collect()
    }

    /// The voxel doses, hottest first.
    pub fn sorted(&self) -> &[f64] {
        &self.sorted
    }
}

/// The figures of a target structure, in Gy (and fractions of its volume).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct TargetFigures {
    /// D98, Gy.
    pub d98_gy: f64,
    /// D95, Gy.
    pub d95_gy: f64,
    /// D50, Gy.
    pub d50_gy: f64,
    /// D2, Gy.
    pub d2_gy: f64,
    /// V100: fraction of the volume at ≥ 100 % of the prescription.
    pub v100: f64,
    /// Mean dose, Gy.
    pub mean_gy: f64,
    /// Volume, cm³.
    pub volume_cc: f64,
}

impl TargetFigures {
    /// From the doses and the prescription per fraction (Gy).
    pub fn of(d: &Doses, rx_gy: f64) -> Self {
        Self {
            d98_gy: d.d(98.0),
            d95_gy: d.d(95.0),
            d50_gy: d.d(50.0),
            d2_gy: d.d(2.0),
            v100: d.v(rx_gy),
            mean_gy: d.mean(),
            volume_cc: d.volume_cc(),
        }
    }
}

/// Paddick's conformity index from the target's doses and the whole grid's.
pub fn paddick_ci(target: &Doses, all: &Doses, rx_gy: f64) -> f64 {
    let tv = target.len() as f64;
    let piv = (all.v(rx_gy) * all.len() as f64).round();
    let tv_piv = (target.v(rx_gy) * tv).round();
    if tv == 0.0 || piv == 0.0 {
        return 0.0;
    }
    tv_piv * tv_piv / (tv * piv)
}

/// Paddick's gradient index: the volume inside half the prescription over that inside it.
pub fn gradient_index(all: &Doses, rx_gy: f64) -> f64 {
    let piv = all.v(rx_gy);
    if piv == 0.0 {
        return f64::INFINITY;
    }
    all.v(0.5 * rx_gy) / piv
}

/// Linear–quadratic parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Lq {
    /// α, 1/Gy.
    pub alpha_per_gy: f64,
    /// α/β, Gy.
    pub alpha_beta_gy: f64,
}

impl Default for Lq {
    fn default() -> Self {
        Self {
            alpha_per_gy: 0.3,
            alpha_beta_gy: 10.0,
        }
    }
}

impl Lq {
    /// ln of the surviving fraction after `n` fractions of `d` Gy.
    pub fn ln_survival(&self, d_gy: f64, fractions: u32) -> f64 {
        let beta = self.alpha_per_gy / self.alpha_beta_gy;
        -(fractions as f64) * (self.alpha_per_gy * d_gy + beta * d_gy * d_gy)
    }
}

/// The tumour's response.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Response {
    /// Clonogens at the start.
    pub clonogens: f64,
    /// Expected clonogens surviving the whole course.
    pub surviving: f64,
    /// Mean surviving fraction over the voxels.
    pub mean_survival: f64,
    /// log₁₀ cell kill of the whole tumour (clonogens over survivors).
    pub log10_kill: f64,
    /// Poisson tumour control probability.
    pub tcp: f64,
}

/// The response of a tumour of voxel doses `per_fraction` (Gy) to `fractions` fractions.
pub fn response(per_fraction: &Doses, fractions: u32, lq: &Lq, clonogens_per_cc: f64) -> Response {
    let per_voxel = clonogens_per_cc * per_fraction.voxel_cc;
    let mut surviving = 0.0;
    let mut sum_s = 0.0;
    for &d in per_fraction.sorted() {
        let s = lq.ln_survival(d, fractions).exp();
        sum_s += s;
        surviving += per_voxel * s;
    }
    let n = per_fraction.len().max(1) as f64;
    let clonogens = per_voxel * per_fraction.len() as f64;
    Response {
        clonogens,
        surviving,
        mean_survival: sum_s / n,
        log10_kill: if surviving > 0.0 {
            (clonogens / surviving).log10()
        } else {
            f64::INFINITY
        },
        tcp: (-surviving).exp(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dose_volume_figures_of_a_known_set() {
        // 100 voxels of 1..=100 Gy.
        let d = Doses::new((1..=100).map(f64::from).collect(), 0.008);
        assert_eq!(d.d(95.0), 6.0);
        assert_eq!(d.d(2.0), 99.0);
        assert_eq!(d.d(50.0), 51.0);
        assert_eq!(d.v(91.0), 0.10);
        assert!((d.mean() - 50.5).abs() < 1e-12);
        assert!((d.volume_cc() - 0.8).abs() < 1e-12);
    }

    #[test]
    fn a_uniform_dose_has_the_tcp_of_its_survivors() {
        let lq = Lq::default();
        // 8 Gy × 5: ln S = −5 (2.4 + 1.92) = −21.6.
        assert!((lq.ln_survival(8.0, 5) + 21.6).abs() < 1e-12);
        let d = Doses::new(vec![8.0; 500], 0.008);
        let r = response(&d, 5, &lq, 1e7);
        let want_surv = 500.0 * 0.008 * 1e7 * (-21.6f64).exp();
        assert!((r.surviving / want_surv - 1.0).abs() < 1e-12);
        assert!((r.tcp - (-want_surv).exp()).abs() < 1e-12);
        // A cold spot costs control: one voxel at half dose.
        let mut cold = vec![8.0; 499];
        cold.push(4.0);
        let rc = response(&Doses::new(cold, 0.008), 5, &lq, 1e7);
        assert!(rc.tcp < 0.01 && r.tcp > 0.9, "{} {}", rc.tcp, r.tcp);
    }

    #[test]
    fn conformity_of_a_perfect_and_a_spilled_isodose() {
        let target = Doses::new(vec![10.0; 100], 1.0);
        let all = Doses::new([vec![10.0; 100], vec![0.0; 900]].concat(), 1.0);
        assert!((paddick_ci(&target, &all, 10.0) - 1.0).abs() < 1e-12);
        let spilled = Doses::new(
            [vec![10.0; 200], vec![6.0; 100], vec![0.0; 700]].concat(),
            1.0,
        );
        assert!((paddick_ci(&target, &spilled, 10.0) - 0.5).abs() < 1e-12);
        assert!((gradient_index(&spilled, 10.0) - 1.5).abs() < 1e-12);
    }
}
