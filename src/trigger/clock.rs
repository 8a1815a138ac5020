//! The clock model: a least-squares line through recent clock samples
//! relating the triggerbox's pulse count to host time,
//! `host_us = gain_us × pulse + offset_us` (gain: µs per pulse; offset: the
//! host time of pulse 0), with the residuals that say how good it is. It maps
//! a frame's host timestamp to the pulse that exposed it, and a pulse to the
//! host time it fired.

use std::collections::VecDeque;

/// One clock observation: the device's time in pulses (`pulse + count/top`)
/// seen at host time `host_us` (the midpoint of the query's round trip).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClockSample {
    pub device_pulses: f64,
    pub host_us: f64,
}

/// The fitted line.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct ClockFit {
    /// Host µs per pulse.
    pub gain_us: f64,
    /// Host µs of pulse 0.
    pub offset_us: f64,
    /// RMS of the residuals, µs.
    pub residual_rms_us: f64,
    /// Largest absolute residual, µs.
    pub residual_max_us: f64,
    pub samples: usize,
}

impl ClockFit {
    /// The host time pulse `pulse` fired, µs.
    pub fn host_us_of(&self, pulse: f64) -> f64 {
        self.gain_us * pulse + self.offset_us
    }

    /// The pulse (fractional) at host time `host_us`.
    pub fn pulse_at(&self, host_us: f64) -> f64 {
        (host_us - self.offset_us) / self.gain_us
    }
}

/// A sliding window of samples and its fit.
#[derive(Clone, Debug)]
pub struct ClockModel {
    window: usize,
    samples: VecDeque<ClockSample>,
    fit: Option<ClockFit>,
}

impl ClockModel {
    pub fn new(window: usize) -> Self {
        Self {
            window: window.max(2),
            samples: VecDeque::new(),
            fit: None,
        }
    }

    /// Adds a sample and refits. Samples whose device time goes backwards
    /// (a device reset) must not be mixed in: call [`Self::clear`] first.
    pub fn add(&mut self, s: ClockSample) -> Option<ClockFit> {
        if self.samples.len() == self.window {
            self.samples.pop_front();
        }
        self.samples.push_back(s);
        self.fit = fit(self.samples.iter().copied());
        self.fit
    }

    pub fn clear(&mut self) {
        self.samples.clear();
        self.fit = None;
    }

    pub fn fit(&self) -> Option<ClockFit> {
        self.fit
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The most recent sample.
    pub fn last(&self) -> Option<ClockSample> {
        self.samples.back().copied()
    }
}

/// Least squares of host time on device time, centred for conditioning.
/// `None` with fewer than two samples or no spread in device time.
pub fn fit(samples: impl Iterator<Item = ClockSample> + Clone) -> Option<ClockFit> {
    let n = samples.clone().count();
    if n < 2 {
        return None;
    }
    let (sx, sy) = samples
        .clone()
        .fold((0.0, 0.0), |(a, b), s| (a + s.device_pulses, b + s.host_us));
    let (mx, my) = (sx / n as f64, sy / n as f64);
    let (mut sxx, mut sxy) = (0.0, 0.0);
    for s in samples.clone() {
        let dx = s.device_pulses - mx;
        sxx += dx * dx;
        sxy += dx * (s.host_us - my);
    }
    if sxx <= 1e-12 {
        return None;
    }
    let gain = sxy / sxx;
    let offset = my - gain * mx;
    let (mut ss, mut worst) = (0.0f64, 0.0f64);
    for s in samples {
        let r = s.host_us - (gain * s.device_pulses + offset);
        ss += r * r;
        worst = worst.max(r.abs());
    }
    Some(ClockFit {
        gain_us: gain,
        offset_us: offset,
        residual_rms_us: (ss / n as f64).sqrt(),
        residual_max_us: worst,
        samples: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_rate_and_offset_from_jittered_samples() {
        // A 30.0012 Hz device whose pulse 0 fired at host time 5 s, sampled
        // every 100 ms with ±0.5 ms of query jitter.
        let gain = 1e6 / 30.0012;
        let offset = 5e6;
        let mut m = ClockModel::new(100);
        let mut rng = voxcap_core::rng::Rng::new(3);
        for i in 0..150 {
            let device = i as f64 * 3.0 + 0.37;
            let jitter = (rng.next_f64() - 0.5) * 1000.0;
            m.add(ClockSample {
                device_pulses: device,
                host_us: gain * device + offset + jitter,
            });
        }
        let f = m.fit().unwrap();
        assert_eq!(f.samples, 100);
        assert!(
            (f.gain_us - gain).abs() < 0.5,
            "gain {} vs {gain}",
            f.gain_us
        );
        assert!((f.host_us_of(450.0) - (gain * 450.0 + offset)).abs() < 200.0);
        // Uniform ±500 µs jitter has an RMS of 1000/sqrt(12) = 289 µs; the
        // residuals are taken against the fitted line, which itself is off by
        // up to ~100 µs at the window's ends.
        assert!(
            (240.0..340.0).contains(&f.residual_rms_us),
            "rms {}",
            f.residual_rms_us
        );
        assert!(f.residual_max_us <= 650.0, "max {}", f.residual_max_us);
        assert!((f.pulse_at(f.host_us_of(321.0)) - 321.0).abs() < 1e-9);
    }

    #[test]
    fn degenerate_inputs_give_no_fit() {
        let mut m = ClockModel::new(10);
        assert!(
            m.add(ClockSample {
                device_pulses: 1.0,
                host_us: 10.0
            })
            .is_none()
        );
        assert!(
            m.add(ClockSample {
                device_pulses: 1.0,
                host_us: 20.0
            })
            .is_none(),
            "no spread in device time"
        );
        assert!(
            m.add(ClockSample {
                device_pulses: 2.0,
                host_us: 40.0
            })
            .is_some()
        );
        m.clear();
        assert!(m.fit().is_none() && m.is_empty());
    }
}
