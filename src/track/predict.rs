//! Prediction of each state parameter from its recent values: the paper's
//! GM(1,1) grey model (its ref. \[13\]), and a constant-velocity predictor to
//! compare it against.
//!
//! GM(1,1) on a window `x⁰(1..n)` (all positive):
//! 1. accumulate: `x¹(k) = Σ_{i≤k} x⁰(i)`;
//! 2. background values `z¹(k) = (x¹(k) + x¹(k−1)) / 2`, k = 2..n;
//! 3. least squares for the development coefficient `a` and grey input `b`
//!    in `x⁰(k) + a z¹(k) = b`;
//! 4. the time response `x̂¹(k+1) = (x⁰(1) − b/a) e^(−a k) + b/a`;
//! 5. inverse accumulation: `x̂⁰(k+1) = x̂¹(k+1) − x̂¹(k)`.
//!
//! Series that reach zero or below are shifted positive first; angle series
//! (ψ) are unwrapped so they do not jump at 2π; a fit that degenerates
//! (singular normal equations, `a ≈ 0`, non-finite or wild output) falls back
//! to constant velocity.

use std::collections::VecDeque;
use std::f64::consts::TAU;

/// A GM(1,1) fit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gm11 {
    /// Development coefficient.
    pub a: f64,
    /// Grey input.
    pub b: f64,
    x0_first: f64,
    n: usize,
}

impl Gm11 {
    /// Fits a positive series of at least 3 values.
    pub fn fit(x0: &[f64]) -> Option<Gm11> {
        let n = x0.len();
        if n < 3 || x0.iter().any(|v| !(*v > 0.0) || !v.is_finite()) {
            return None;
        }
        // Normal equations of [−z¹(k) 1] [a b]ᵀ = x⁰(k).
        let (mut szz, mut sz, mut szy, mut sy) = (0.0, 0.0, 0.0, 0.0);
        let mut x1 = x0[0];
        for &v in &x0[1..] {
            let z = x1 + 0.5 * v; // (x¹(k−1) + x¹(k)) / 2 with x¹(k) = x¹(k−1) + v
            x1 += v;
            szz += z * z;
            sz += z;
            szy += z * v;
            sy += v;
        }
        let m = (n - 1) as f64;
        // BᵀB = [[Σz², −Σz], [−Σz, m]], BᵀY = [−Σzy, Σy].
        let det = szz * m - sz * sz;
        if det.abs() < 1e-12 * szz.max(1.0) * m {
            return None;
        }
        let a = (-szy * m + sz * sy) / det;
        let b = (szz * sy - sz * szy) / det;
        if !a.is_finite() || !b.is_finite() || a.abs() < 1e-12 {
            return None;
        }
        Some(Gm11 {
            a,
            b,
            x0_first: x0[0],
            n,
        })
    }

    /// `x̂¹(k)` for k = 1, 2, … (k = 1 is the first sample).
    pub fn x1_hat(&self, k: usize) -> f64 {
        (self.x0_first - self.b / self.a) * (-self.a * (k as f64 - 1.0)).exp() + self.b / self.a
    }

    /// `x̂⁰(k)`: the model's value at sample k (k = n + 1 is the next one).
    pub fn x0_hat(&self, k: usize) -> f64 {
        if k <= 1 {
            return self.x0_first;
        }
        self.x1_hat(k) - self.x1_hat(k - 1)
    }

    /// The next value after the window.
    pub fn next(&self) -> f64 {
        self.x0_hat(self.n + 1)
    }
}

/// Which predictor a tracker uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PredictorKind {
    Gm11,
    ConstantVelocity,
}

/// Whether a parameter is a plain value or an angle that wraps at 2π.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SeriesKind {
    Linear,
    Angle,
}

/// The sliding window of one state parameter.
#[derive(Clone, Debug)]
pub struct Series {
    kind: SeriesKind,
    window: usize,
    /// Unwrapped values (angles continue past 2π), oldest first.
    values: VecDeque<f64>,
    /// GM(1,1) fits that fell back to constant velocity.
    pub fallbacks: u64,
}

impl Series {
    pub fn new(kind: SeriesKind, window: usize) -> Self {
        Self {
            kind,
            window: window.max(3),
            values: VecDeque::with_capacity(window.max(3) + 1),
            fallbacks: 0,
        }
    }

    pub fn clear(&mut self) {
        self.values.clear();
    }

    pub fn len(&self) -> usize {
        self.values.len()
    }

    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    pub fn last(&self) -> Option<f64> {
        self.values.back().map(|v| self.wrap(*v))
    }

    fn wrap(&self, v: f64) -> f64 {
        match self.kind {
            SeriesKind::Linear => v,
            SeriesKind::Angle => v.rem_euclid(TAU),
        }
    }

    /// Step 5 of the paper's loop: append the new estimate.
    pub fn push(&mut self, v: f64) {
        let v = match (self.kind, self.values.back()) {
            (SeriesKind::Angle, Some(&last)) => {
                // Unwrap: the representative of v closest to the last value.
                last + (v - last + TAU / 2.0).rem_euclid(TAU) - TAU / 2.0
            }
            _ => v,
        };
        if self.values.len() == self.window {
            self.values.pop_front();
        }
        self.values.push_back(v);
    }

    /// Constant-velocity prediction (unwrapped).
    fn cv_raw(&self) -> Option<f64> {
        let n = self.values.len();
        match n {
            0 => None,
            1 => Some(self.values[0]),
            _ => Some(2.0 * self.values[n - 1] - self.values[n - 2]),
        }
    }

    /// GM(1,1) prediction (unwrapped), with the positive shift and fallbacks.
    fn gm_raw(&mut self) -> Option<f64> {
        if self.values.len() < 3 {
            return self.cv_raw();
        }
        let (lo, hi) = self
            .values
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
        let range = hi - lo;
        // Shift so the smallest value is at least max(1, range): GM(1,1) needs positive data.
        let shift = if lo >= range.max(1.0) {
            0.0
        } else {
            range.max(1.0) - lo
        };
        let shifted: Vec<f64> = self.values.iter().map(|v| v + shift).collect();
        let last = *self.values.back().expect("non-empty");
        let pred = Gm11::fit(&shifted).map(|g| g.next() - shift);
        match pred {
            // A prediction further from the last value than the window ever moved is a degenerate fit.
            Some(p) if p.is_finite() && (p - last).abs() <= 2.0 * range.max(1e-9) + 1e-9 => Some(p),
            _ => {
                self.fallbacks += 1;
                self.cv_raw()
            }
        }
    }

    /// The predicted next value (wrapped to [0, 2π) for angles).
    pub fn predict(&mut self, kind: PredictorKind) -> Option<f64> {
        let raw = match kind {
            PredictorKind::Gm11 => self.gm_raw(),
            PredictorKind::ConstantVelocity => self.cv_raw(),
        };
        raw.map(|v| self.wrap(v))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A worked example, by hand (numpy's lstsq agrees):
    /// x⁰ = (2, 3, 4, 5) → x¹ = (2, 5, 9, 14), z¹ = (3.5, 7, 11.5), y = (3, 4, 5).
    /// Normal equations: Σz² = 193.5, Σz = 22, Σzy = 3.5·3 + 7·4 + 11.5·5 = 96,
    /// Σy = 12, m = 3; det = 193.5·3 − 22² = 96.5;
    /// a = (−96·3 + 22·12)/96.5 = −24/96.5 = −0.248705;
    /// b = (193.5·12 − 22·96)/96.5 = 210/96.5 = 2.176166.
    /// Fitted x̂⁰(2..4) = 3.0354, 3.8925, 4.9916 and the prediction
    /// x̂⁰(5) = (1 − e^a)(x⁰(1) − b/a) e^(−4a) = 6.4010 (GM(1,1) is an
    /// exponential model: on a straight line it overshoots the 6 a line gives).
    #[test]
    fn worked_example() {
        let g = Gm11::fit(&[2.0, 3.0, 4.0, 5.0]).unwrap();
        assert!((g.a - (-24.0 / 96.5)).abs() < 1e-12, "{}", g.a);
        assert!((g.b - 210.0 / 96.5).abs() < 1e-12, "{}", g.b);
        let expect = (1.0 - g.a.exp()) * (2.0 - g.b / g.a) * (-4.0 * g.a).exp();
        assert!((g.next() - expect).abs() < 1e-12);
        assert!((g.next() - 6.4010294).abs() < 1e-6, "{}", g.next());
        assert_eq!(g.x0_hat(1), 2.0);
        for (k, v) in [(2, 3.0354049), (3, 3.8924917), (4, 4.9915883)] {
            assert!((g.x0_hat(k) - v).abs() < 1e-6, "k={k}: {}", g.x0_hat(k));
        }
    }

    #[test]
    fn exponential_series_is_predicted_well() {
        let x: Vec<f64> = (0..6).map(|k| 10.0 * (0.2 * k as f64).exp()).collect();
        let g = Gm11::fit(&x).unwrap();
        let truth = 10.0 * (0.2 * 6.0f64).exp();
        assert!(
            (g.next() - truth).abs() / truth < 0.01,
            "{} vs {truth}",
            g.next()
        );
        assert!((g.a + 0.2).abs() < 0.01, "a = {}", g.a);
    }

    #[test]
    fn degenerate_fits_fall_back() {
        assert!(
            Gm11::fit(&[1.0, 1.0, 1.0, 1.0]).is_none(),
            "constant: a = 0"
        );
        assert!(Gm11::fit(&[1.0, -1.0, 2.0]).is_none(), "non-positive");
        let mut s = Series::new(SeriesKind::Linear, 5);
        for v in [5.0, 5.0, 5.0, 5.0] {
            s.push(v);
        }
        assert_eq!(s.predict(PredictorKind::Gm11), Some(5.0));
        assert_eq!(s.fallbacks, 1);
    }

    #[test]
    fn shift_makes_negative_series_predictable() {
        let mut s = Series::new(SeriesKind::Linear, 5);
        for v in [-400.0, -390.0, -380.0, -370.0, -360.0] {
            s.push(v);
        }
        let p = s.predict(PredictorKind::Gm11).unwrap();
        assert!((p + 350.0).abs() < 5.0, "{p}");
        assert_eq!(s.predict(PredictorKind::ConstantVelocity), Some(-350.0));
    }

    #[test]
    fn angles_wrap_around() {
        let mut s = Series::new(SeriesKind::Angle, 5);
        for v in [6.0, 6.1, 6.2, 0.02, 0.12] {
            s.push(v);
        }
        let p = s.predict(PredictorKind::ConstantVelocity).unwrap();
        assert!((p - 0.22).abs() < 1e-9, "{p}");
        let g = s.predict(PredictorKind::Gm11).unwrap();
        assert!((0.1..0.4).contains(&g), "{g}");
        assert_eq!(s.last().map(|v| (v * 100.0).round() / 100.0), Some(0.12));
    }
}
