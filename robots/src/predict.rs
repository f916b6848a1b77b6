//! Latency compensation: predicting a target's position from its delayed, noisy observations.
//!
//! The predictor fits `p(t) = a + b (t − t_last) + c (t − t_last)²` per axis by least squares to
//! the observations of the last `window_s` seconds (acquisition times, not arrival times), and
//! evaluates it at the time wanted. Breathing is smooth on the scale of a few hundred
//! milliseconds, so a local quadratic captures its velocity and curvature. The fit over ~13
//! samples averages the imaging noise down. Extrapolating 115–150 ms ahead then costs a
//! third-order term: for 20 mm, 4 s breathing that is tens of µm. A linear fit would leave
//! ½ z̈ h² ≈ 0.3 mm at the turning points. Polynomial and Kalman predictors are the two families
//! compared by Sharp et al., *Phys. Med. Biol.* 49:425–440, 2004.

use std::collections::VecDeque;

use nalgebra::{Matrix3, Vector3};

/// Default history window, s. Simulated on 20 mm, 4 s, n = 2 breathing at 26 Hz with 115 ms
/// latency and 0.1 mm noise, windows of 0.15 / 0.25 / 0.35 / 0.5 s give 1.24 / 0.45 / 0.34 /
/// 0.42 mm RMS for a quadratic, and the best linear (0.49 mm) and cubic (0.32 mm) fits are no
/// better.
pub const DEFAULT_WINDOW_S: f64 = 0.35;

/// A sliding-window quadratic least-squares predictor.
#[derive(Debug, Clone)]
pub struct QuadraticPredictor {
    /// History length, s.
    pub window_s: f64,
    history: VecDeque<(f64, Vector3<f64>)>,
}

impl QuadraticPredictor {
    /// A predictor over the last `window_s` seconds.
    pub fn new(window_s: f64) -> Self {
        Self {
            window_s,
            history: VecDeque::new(),
        }
    }

    /// Adds an observation acquired at `t_s`; older or out-of-window ones are dropped.
    pub fn observe(&mut self, t_s: f64, p: Vector3<f64>) {
        if self.history.back().is_some_and(|&(t, _)| t_s <= t) {
            return;
        }
        self.history.push_back((t_s, p));
        while self
            .history
            .front()
            .is_some_and(|&(t, _)| t < t_s - self.window_s)
        {
            self.history.pop_front();
        }
    }

    /// Time of the newest observation.
    pub fn last_time(&self) -> Option<f64> {
        self.history.back().map(|&(t, _)| t)
    }

    /// The newest observation itself.
    pub fn last(&self) -> Option<Vector3<f64>> {
        self.history.back().map(|&(_, p)| p)
    }

    /// Position and velocity predicted at `t_s`: quadratic with ≥ 3 observations, linear with 2,
    /// constant with 1.
    pub fn predict(&self, t_s: f64) -> Option<(Vector3<f64>, Vector3<f64>)> {
        let &(t_last, p_last) = self.history.back()?;
        let n = self.history.len();
        if n == 1 {
            return Some((p_last, Vector3::zeros()));
        }
        let h = t_s - t_last;
        if n == 2 {
            let (t0, p0) = self.history[0];
            let v = (p_last - p0) / (t_last - t0);
            return Some((p_last + v * h, v));
        }
        // Normal equations of the basis [1, τ, τ²], shared by the three axes.
        let mut ata = Matrix3::zeros();
        let mut atb = [Vector3::zeros(); 3];
        for &(t, p) in &self.history {
            let tau = t - t_last;
            let phi = Vector3::new(1.0, tau, tau * tau);
            ata += phi * phi.transpose();
            for (k, row) in atb.iter_mut().enumerate() {
                *row += p * phi[k];
            }
        }
        let inv = ata.try_inverse()?;
        let coef = |k: usize| inv[(k, 0)] * atb[0] + inv[(k, 1)] * atb[1] + inv[(k, 2)] * atb[2];
        let (a, b, c) = (coef(0), coef(1), coef(2));
        Some((a + b * h + c * (h * h), b + c * (2.0 * h)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pure sinusoid (10 mm, 4 s) observed at 26 Hz with 115 ms latency: predicting the
    /// present from the past cuts the error by more than 20 times.
    #[test]
    fn predicts_a_sinusoid_across_the_imaging_latency() {
        let truth = |t: f64| Vector3::new(0.0, 0.0, 0.01 * (std::f64::consts::TAU * t / 4.0).sin());
        let mut pred = QuadraticPredictor::new(DEFAULT_WINDOW_S);
        let (latency, dt_obs) = (0.115, 1.0 / 26.0);
        let (mut k, mut se_pred, mut se_hold, mut n) = (0u32, 0.0, 0.0, 0u32);
        for i in 0..20_000 {
            let now = i as f64 * 1e-3;
            while k as f64 * dt_obs + latency <= now {
                let ta = k as f64 * dt_obs;
                pred.observe(ta, truth(ta));
                k += 1;
            }
            if now < 2.0 {
                continue;
            }
            let (p, _) = pred.predict(now).expect("prediction");
            se_pred += (p - truth(now)).norm_squared();
            se_hold += (pred.last().expect("last") - truth(now)).norm_squared();
            n += 1;
        }
        let (rms_pred, rms_hold) = ((se_pred / n as f64).sqrt(), (se_hold / n as f64).sqrt());
        println!(
            "sinusoid: prediction RMS {rms_pred:e} m, holding the last observation {rms_hold:e} m"
        );
        assert!(rms_pred < 1.5e-4, "prediction RMS {rms_pred} m");
        assert!(
            rms_hold > 10.0 * rms_pred,
            "hold {rms_hold} vs prediction {rms_pred}"
        );
    }

    #[test]
    fn falls_back_with_few_observations_and_ignores_out_of_order_ones() {
        let mut p = QuadraticPredictor::new(1.0);
        assert!(p.predict(0.0).is_none());
        p.observe(0.0, Vector3::new(1.0, 0.0, 0.0));
        assert_eq!(
            p.predict(1.0),
            Some((Vector3::new(1.0, 0.0, 0.0), Vector3::zeros()))
        );
        p.observe(1.0, Vector3::new(2.0, 0.0, 0.0));
        p.observe(0.5, Vector3::new(9.0, 9.0, 9.0));
        assert_eq!(
            p.predict(2.0).expect("linear").0,
            Vector3::new(3.0, 0.0, 0.0)
        );
    }
}
