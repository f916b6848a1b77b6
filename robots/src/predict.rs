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

use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

/// Default history window, s. Simulated on 20 mm, 4 s, n = 2 breathing at 26 Hz with 115 ms
/// latency and 0.1 mm noise, windows of 0.15 / 0.25 / 0.35 / 0.5 s give 1.24 / 0.45 / 0.34 /
/// 0.42 mm RMS for a quadratic, and the best linear (0.49 mm) and cubic (0.32 mm) fits are no
/// better.
pub const DEFAULT_WINDOW_S: f64 = 0.35;

/// Below this span of history the predictor holds the mean of what it has, s.
pub const MIN_LINEAR_SPAN_S: f64 = 0.1;

/// An observation this far from the prediction restarts the history (breathing moves a
/// tumour 5–20 mm per cycle, never 20 mm between two 38 ms frames).
pub const JUMP_M: f64 = 0.02;

/// How much the principal axis's variance must exceed the others' for
/// [`PrincipalAxisPredictor`] to use it: 100, a spread across the axis under a tenth of the
/// spread along it. (At 10, a 72° arc of a circle, ratio ~35, passed for a line, and the
/// across-axis line fit then missed the curve by 16–40 mm.)
pub const DOMINANCE: f64 = 100.0;
/// Default spread below which a target is still, m: 5× the 0.1 mm imaging noise of the issue's
/// breathing case, and well below any breathing motion (a 2 s window of the 20 mm Lujan cycle
/// spreads ≥ 1.5 mm even across the end-exhale plateau).
pub const DEFAULT_STILL_M: f64 = 0.0005;
/// Observations needed before a target can be called still (~0.2 s at 26 Hz).
pub const STILL_MIN_SAMPLES: usize = 5;

/// A sliding-window quadratic least-squares predictor.
///
/// The fit is made once per observation (26 Hz), not once per prediction (1 kHz): a
/// prediction only evaluates the fitted polynomials at the time wanted.
#[derive(Debug, Clone)]
pub struct QuadraticPredictor {
    window_s: f64,
    history: VecDeque<(f64, Vector3<f64>)>,
    fit: Option<QuadFit>,
}

/// What [`QuadraticPredictor`] fitted to its history.
#[derive(Debug, Clone, Copy)]
enum QuadFit {
    /// One observation, or too short a span: this position, at rest.
    Hold(Vector3<f64>),
    /// A line per axis, in `h = t − t_last`.
    Lines { t_last: f64, axes: [Poly; 3] },
    /// The quadratic `a + b h + c h²`, shared basis for the three axes.
    Quad {
        t_last: f64,
        a: Vector3<f64>,
        b: Vector3<f64>,
        c: Vector3<f64>,
    },
}

impl QuadraticPredictor {
    /// A predictor over the last `window_s` seconds.
    pub fn new(window_s: f64) -> Self {
        Self {
            window_s,
            history: VecDeque::new(),
            fit: None,
        }
    }

    /// History length, s.
    pub fn window_s(&self) -> f64 {
        self.window_s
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
        self.fit = self.fit_history();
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
        match self.fit? {
            QuadFit::Hold(p) => Some((p, Vector3::zeros())),
            QuadFit::Lines { t_last, axes } => {
                let h = t_s - t_last;
                let mut p = Vector3::zeros();
                let mut v = Vector3::zeros();
                for (axis, poly) in axes.iter().enumerate() {
                    (p[axis], v[axis]) = poly.eval(h);
                }
                Some((p, v))
            }
            QuadFit::Quad { t_last, a, b, c } => {
                let h = t_s - t_last;
                Some((a + b * h + c * (h * h), b + c * (2.0 * h)))
            }
        }
    }

    /// The fit to the history as it is.
    fn fit_history(&self) -> Option<QuadFit> {
        let &(t_last, p_last) = self.history.back()?;
        let n = self.history.len();
        if n == 1 {
            return Some(QuadFit::Hold(p_last));
        }
        let span = t_last - self.history[0].0;
        // A short history (just after start or a jump) extrapolates noise: below 0.1 s of
        // span, hold the mean; below half the window, fit a line.
        if span < MIN_LINEAR_SPAN_S {
            let mean = self
                .history
                .iter()
                .fold(Vector3::zeros(), |a, (_, p)| a + p)
                / n as f64;
            return Some(QuadFit::Hold(mean));
        }
        if n == 2 || span < 0.5 * self.window_s {
            let mut axes = [Poly::Const(0.0); 3];
            for (axis, poly) in axes.iter_mut().enumerate() {
                let series: Vec<(f64, f64)> =
                    self.history.iter().map(|(t, q)| (*t, q[axis])).collect();
                *poly = poly_fit(&series, 1)?.1;
            }
            return Some(QuadFit::Lines { t_last, axes });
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
        Some(QuadFit::Quad {
            t_last,
            a: coef(0),
            b: coef(1),
            c: coef(2),
        })
    }
}

/// A polynomial fitted by [`poly_fit`], in `h = t − t_last`.
#[derive(Debug, Clone, Copy)]
enum Poly {
    Quad([f64; 3]),
    Line([f64; 2]),
    Const(f64),
}

impl Poly {
    /// Value and derivative at `h`.
    fn eval(self, h: f64) -> (f64, f64) {
        match self {
            Poly::Quad(c) => (c[0] + c[1] * h + c[2] * h * h, c[1] + 2.0 * c[2] * h),
            Poly::Line(c) => (c[0] + c[1] * h, c[1]),
            Poly::Const(y) => (y, 0.0),
        }
    }
}

/// Least-squares polynomial (order 1 or 2) through `(t, y)`, in `h = t − t_last` (the last
/// point's time, returned with it). `None` with no points or a singular fit.
fn poly_fit(points: &[(f64, f64)], order: usize) -> Option<(f64, Poly)> {
    let &(t_last, _) = points.last()?;
    if order >= 2 && points.len() >= 3 {
        let mut ata = Matrix3::zeros();
        let mut atb = Vector3::zeros();
        for &(t, y) in points {
            let tau = t - t_last;
            let phi = Vector3::new(1.0, tau, tau * tau);
            ata += phi * phi.transpose();
            atb += phi * y;
        }
        let c = ata.try_inverse()? * atb;
        return Some((t_last, Poly::Quad([c[0], c[1], c[2]])));
    }
    if points.len() >= 2 {
        let mut ata = Matrix2::zeros();
        let mut atb = Vector2::zeros();
        for &(t, y) in points {
            let phi = Vector2::new(1.0, t - t_last);
            ata += phi * phi.transpose();
            atb += phi * y;
        }
        let c = ata.try_inverse()? * atb;
        return Some((t_last, Poly::Line([c[0], c[1]])));
    }
    Some((t_last, Poly::Const(points[0].1)))
}

/// A predictor for motion that is mostly along one direction, as breathing is (mostly
/// superior–inferior; Seppenwoolde et al. 2002). The principal axis of the last `axis_window_s`
/// of observations is found from their covariance. Along it, a quadratic over `window_s`
/// follows the breathing, as [`QuadraticPredictor`] does. Across it, a line over
/// `axis_window_s` follows slow drift and hysteresis with ~6× less noise than the quadratic
/// would let through on axes that barely move. With too little history, or motion that is not
/// dominated by one axis (a circle, a still target), it falls back to the plain quadratic.
#[derive(Debug, Clone)]
pub struct PrincipalAxisPredictor {
    /// Short window (along the principal axis), s.
    window_s: f64,
    /// Long window (principal axis, across-axis fit), s.
    axis_window_s: f64,
    /// A target whose observations over the long window spread less than this (RMS distance
    /// from their mean, m) is still: its mean is the prediction.
    still_m: f64,
    history: VecDeque<(f64, Vector3<f64>)>,
    quadratic: QuadraticPredictor,
    /// The fit to the history, made once per observation.
    fit: Option<AxisFit>,
}

/// What [`PrincipalAxisPredictor`] fitted to its history.
#[derive(Debug, Clone, Copy)]
enum AxisFit {
    /// A still target: its mean.
    Still(Vector3<f64>),
    /// Not one dominant axis, or too little history: the plain quadratic's prediction.
    Quadratic,
    /// Along the principal axis and the two across it, a polynomial each in `h = t − t_last`.
    Axes {
        t_last: f64,
        mean: Vector3<f64>,
        basis: [Vector3<f64>; 3],
        polys: [Poly; 3],
    },
}

impl PrincipalAxisPredictor {
    /// A predictor with a short and a long window.
    pub fn new(window_s: f64, axis_window_s: f64) -> Self {
        Self {
            window_s,
            axis_window_s,
            still_m: DEFAULT_STILL_M,
            history: VecDeque::new(),
            quadratic: QuadraticPredictor::new(window_s),
            fit: None,
        }
    }

    /// The same with `still_m` as the spread below which a target is still (0 turns it off).
    pub fn with_still(mut self, still_m: f64) -> Self {
        self.still_m = still_m;
        self.fit = self.fit_history();
        self
    }

    /// The short window (along the principal axis), s.
    pub fn window_s(&self) -> f64 {
        self.window_s
    }

    /// The long window (principal axis, across-axis fit), s.
    pub fn axis_window_s(&self) -> f64 {
        self.axis_window_s
    }

    /// The spread below which a target is still, m.
    pub fn still_m(&self) -> f64 {
        self.still_m
    }

    /// Adds an observation acquired at `t_s`. One that lands [`JUMP_M`] or more from the local
    /// quadratic's prediction is a jump (the target was moved, or re-registered): the history restarts
    /// from it, so no fit is made across the jump.
    pub fn observe(&mut self, t_s: f64, p: Vector3<f64>) {
        if self.history.back().is_some_and(|&(t, _)| t_s <= t) {
            return;
        }
        if self
            .quadratic
            .predict(t_s)
            .is_some_and(|(q, _)| (q - p).norm() >= JUMP_M)
        {
            self.history.clear();
            self.quadratic = QuadraticPredictor::new(self.window_s);
        }
        self.quadratic.observe(t_s, p);
        self.history.push_back((t_s, p));
        while self
            .history
            .front()
            .is_some_and(|&(t, _)| t < t_s - self.axis_window_s)
        {
            self.history.pop_front();
        }
        self.fit = self.fit_history();
    }

    /// The newest observation.
    pub fn last(&self) -> Option<Vector3<f64>> {
        self.quadratic.last()
    }

    /// Position and velocity predicted at `t_s`.
    pub fn predict(&self, t_s: f64) -> Option<(Vector3<f64>, Vector3<f64>)> {
        match self.fit? {
            AxisFit::Still(mean) => Some((mean, Vector3::zeros())),
            AxisFit::Quadratic => self.quadratic.predict(t_s),
            AxisFit::Axes {
                t_last,
                mean,
                basis,
                polys,
            } => {
                let h = t_s - t_last;
                let mut p = mean;
                let mut v = Vector3::zeros();
                for (e, poly) in basis.iter().zip(polys) {
                    let (value, rate) = poly.eval(h);
                    p += e * value;
                    v += e * rate;
                }
                Some((p, v))
            }
        }
    }

    /// The fit to the history as it is (`None`: no history, or a singular fit).
    fn fit_history(&self) -> Option<AxisFit> {
        let (&(t_first, _), &(t_last, _)) = (self.history.front()?, self.history.back()?);
        let n = self.history.len() as f64;
        let mean = self
            .history
            .iter()
            .fold(Vector3::zeros(), |a, (_, p)| a + p)
            / n;
        let cov = self.history.iter().fold(Matrix3::zeros(), |a, (_, p)| {
            let d = p - mean;
            a + d * d.transpose()
        }) / n;
        // A still target: any fit would only extrapolate the imaging noise (a quadratic
        // 115 ms ahead of 0.35 s of 26 Hz samples multiplies it ~5×); hold the mean.
        if self.history.len() >= STILL_MIN_SAMPLES && cov.trace().sqrt() < self.still_m {
            return Some(AxisFit::Still(mean));
        }
        if t_last - t_first < 0.5 * self.axis_window_s || self.history.len() < 8 {
            return Some(AxisFit::Quadratic);
        }
        let eig = cov.symmetric_eigen();
        let (k, top) = eig
            .eigenvalues
            .iter()
            .enumerate()
            .fold((0, f64::MIN), |b, (i, &v)| if v > b.1 { (i, v) } else { b });
        // Only for motion that really is along one axis (variance ≥ DOMINANCE× any other's): a
        // circle falls back to the plain quadratic.
        let second = eig
            .eigenvalues
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != k)
            .map(|(_, &v)| v)
            .fold(0.0, f64::max);
        if top < DOMINANCE * second {
            return Some(AxisFit::Quadratic);
        }
        let u = eig.eigenvectors.column(k).into_owned();
        let basis = [
            u,
            eig.eigenvectors.column((k + 1) % 3).into_owned(),
            eig.eigenvectors.column((k + 2) % 3).into_owned(),
        ];
        let mut polys = [Poly::Const(0.0); 3];
        for (axis, e) in basis.iter().enumerate() {
            let series: Vec<(f64, f64)> = self
                .history
                .iter()
                .filter(|(t, _)| axis > 0 || *t >= t_last - self.window_s)
                .map(|(t, q)| (*t, (q - mean).dot(e)))
                .collect();
            let order = if axis == 0 { 2 } else { 1 };
            let (t_end, poly) = poly_fit(&series, order)?;
            debug_assert_eq!(t_end, t_last);
            polys[axis] = poly;
        }
        Some(AxisFit::Axes {
            t_last,
            mean,
            basis,
            polys,
        })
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

    /// Breathing along one axis with 0.1 mm noise on all three: projecting on the principal
    /// axis keeps the noise of the still axes out of the prediction.
    #[test]
    fn principal_axis_prediction_beats_the_plain_quadratic_on_3d_noise() {
        use rand::SeedableRng;
        let b = crate::motion::Breathing::new(
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::y(),
            0.02,
            4.0,
            2,
            0.0,
            Vector3::zeros(),
            0.0,
            Vector3::x(),
            None,
        );
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let (mut plain, mut axis) = (
            QuadraticPredictor::new(DEFAULT_WINDOW_S),
            PrincipalAxisPredictor::new(DEFAULT_WINDOW_S, 2.0),
        );
        let (latency, dt_obs) = (0.115, 1.0 / 26.0);
        let (mut k, mut se_plain, mut se_axis, mut n) = (0u32, 0.0, 0.0, 0u32);
        for i in 0..40_000 {
            let now = i as f64 * 1e-3;
            while k as f64 * dt_obs + latency <= now {
                let ta = k as f64 * dt_obs;
                let noise = Vector3::from_fn(|_, _| 1e-4 * crate::motion::gaussian(&mut rng));
                let p = b.sample(ta).0 + noise;
                plain.observe(ta, p);
                axis.observe(ta, p);
                k += 1;
            }
            if now < 4.0 {
                continue;
            }
            let truth = b.sample(now).0;
            se_plain += (plain.predict(now).expect("p").0 - truth).norm_squared();
            se_axis += (axis.predict(now).expect("p").0 - truth).norm_squared();
            n += 1;
        }
        let (rp, ra) = ((se_plain / n as f64).sqrt(), (se_axis / n as f64).sqrt());
        println!(
            "3-D breathing: plain quadratic RMS {:.3} mm, principal axis {:.3} mm",
            rp * 1e3,
            ra * 1e3
        );
        assert!(ra < 0.8 * rp, "{ra} vs {rp}");
    }

    #[test]
    fn a_jump_restarts_the_history_instead_of_being_fitted_through() {
        let mut p = PrincipalAxisPredictor::new(DEFAULT_WINDOW_S, 2.0);
        for k in 0..100 {
            p.observe(k as f64 / 26.0, Vector3::zeros());
        }
        let after = Vector3::new(0.0, 0.2, 0.0);
        p.observe(100.0 / 26.0, after);
        // One sample after the jump: the prediction is the new position, not an extrapolated
        // 200 mm-per-frame ramp.
        let (q, v) = p.predict(100.0 / 26.0 + 0.15).expect("p");
        assert!(
            (q - after).norm() < 1e-12 && v.norm() < 1e-12,
            "{q:?} {v:?}"
        );
    }

    #[test]
    fn planar_motion_falls_back_to_the_quadratic() {
        let c = crate::motion::Circle::report(Vector3::zeros());
        let (mut plain, mut axis) = (
            QuadraticPredictor::new(DEFAULT_WINDOW_S),
            PrincipalAxisPredictor::new(DEFAULT_WINDOW_S, 2.0),
        );
        for k in 0..200 {
            let t = k as f64 / 26.0;
            plain.observe(t, c.sample(t).0);
            axis.observe(t, c.sample(t).0);
        }
        let t = 199.0 / 26.0 + 0.12;
        assert_eq!(plain.predict(t), axis.predict(t));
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
