//! Measuring the tracker: accuracy against ground truth, the prediction
//! errors of the paper's Table I, and stage timings — the figures of
//! `voxcap replay --report`.

use serde::Serialize;
use std::collections::BTreeMap;
use voxcap_core::skeleton::{Joint, JointPositions};

/// Joint errors over 150 mm make a frame "lost".
pub const LOST_MM: f64 = 150.0;

/// p50 and p99 of a series of milliseconds.
#[derive(Clone, Copy, Debug, Default, Serialize, PartialEq)]
pub struct Quantiles {
    pub p50: f64,
    pub p99: f64,
}

pub fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * q).round() as usize]
}

impl Quantiles {
    pub fn of(v: &[f64]) -> Self {
        Self {
            p50: quantile(v, 0.5),
            p99: quantile(v, 0.99),
        }
    }
}

/// Accuracy against ground truth.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct Accuracy {
    pub frames: usize,
    /// Mean per-joint position error over all frames and joints, mm.
    pub mpjpe_mm: f64,
    pub p95_mm: f64,
    pub max_mm: f64,
    /// Frames with any joint more than 150 mm off.
    pub lost_frames: usize,
    pub per_joint_mm: BTreeMap<String, f64>,
}

/// Accumulates joint errors.
#[derive(Default)]
pub struct AccuracyMeter {
    errors: Vec<f64>,
    per_joint: Vec<Vec<f64>>,
    frame_mean: Vec<f64>,
    lost: usize,
}

impl AccuracyMeter {
    pub fn add(&mut self, est: &JointPositions, truth: &JointPositions) -> f64 {
        if self.per_joint.is_empty() {
            self.per_joint = vec![Vec::new(); Joint::ALL.len()];
        }
        let mut worst = 0.0f64;
        let mut sum = 0.0;
        for j in Joint::ALL {
            let e = (est.get(j) - truth.get(j)).length();
            self.errors.push(e);
            self.per_joint[j.index()].push(e);
            worst = worst.max(e);
            sum += e;
        }
        if worst > LOST_MM {
            self.lost += 1;
        }
        let mean = sum / Joint::ALL.len() as f64;
        self.frame_mean.push(mean);
        mean
    }

    pub fn result(&self) -> Accuracy {
        let n = self.errors.len().max(1) as f64;
        Accuracy {
            frames: self.frame_mean.len(),
            mpjpe_mm: self.errors.iter().sum::<f64>() / n,
            p95_mm: quantile(&self.errors, 0.95),
            max_mm: self.errors.iter().cloned().fold(0.0, f64::max),
            lost_frames: self.lost,
            per_joint_mm: Joint::ALL
                .iter()
                .zip(&self.per_joint)
                .map(|(j, v)| {
                    (
                        j.name().to_string(),
                        v.iter().sum::<f64>() / v.len().max(1) as f64,
                    )
                })
                .collect(),
        }
    }
}

/// The joints the paper's Table I lists.
pub const TABLE1_JOINTS: [Joint; 6] = [
    Joint::Breast,
    Joint::Neck,
    Joint::LShoulder,
    Joint::LElbow,
    Joint::LHip,
    Joint::LKnee,
];

/// Relative prediction errors in the form of Table I: |prediction − actual| /
/// |actual| per x and y coordinate, with coordinates measured from the
/// capture volume's minimum corner (as from a corner of the room, so they
/// are positive and the ratio means something), and absolute errors in mm.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct PredictionError {
    pub mean: f64,
    pub max: f64,
    pub mean_abs_mm: f64,
    /// Per Table I joint: mean relative error of x and of y.
    pub per_joint: BTreeMap<String, [f64; 2]>,
}

#[derive(Default)]
pub struct PredictionMeter {
    rel: Vec<f64>,
    abs: Vec<f64>,
    per: BTreeMap<String, (Vec<f64>, Vec<f64>)>,
}

impl PredictionMeter {
    pub fn add(
        &mut self,
        predicted: &JointPositions,
        actual: &JointPositions,
        origin: glam::DVec3,
    ) {
        for j in TABLE1_JOINTS {
            let p = predicted.get(j) - origin;
            let a = actual.get(j) - origin;
            let e = self.per.entry(j.name().to_string()).or_default();
            for (k, list) in [(0usize, &mut e.0), (1, &mut e.1)] {
                let r = (p[k] - a[k]).abs() / a[k].abs().max(1.0);
                list.push(r);
                self.rel.push(r);
            }
            self.abs.push((predicted.get(j) - actual.get(j)).length());
        }
    }

    pub fn result(&self) -> PredictionError {
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        PredictionError {
            mean: mean(&self.rel),
            max: self.rel.iter().cloned().fold(0.0, f64::max),
            mean_abs_mm: mean(&self.abs),
            per_joint: self
                .per
                .iter()
                .map(|(k, (x, y))| (k.clone(), [mean(x), mean(y)]))
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    #[test]
    fn accuracy_counts_lost_frames() {
        let mut m = AccuracyMeter::default();
        let t = JointPositions::default();
        m.add(&t.translated(DVec3::new(10.0, 0.0, 0.0)), &t);
        let mut far = t;
        far.set(Joint::LHand, DVec3::new(200.0, 0.0, 0.0));
        m.add(&far, &t);
        let r = m.result();
        assert_eq!(r.frames, 2);
        assert_eq!(r.lost_frames, 1);
        assert!((r.max_mm - 200.0).abs() < 1e-9);
        assert!((r.per_joint_mm["l_hand"] - 105.0).abs() < 1e-9);
        assert!((r.mpjpe_mm - (10.0 * 18.0 + 200.0) / 36.0).abs() < 1e-9);
    }
}
