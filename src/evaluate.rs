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
    /// For each joint that was ever more than 150 mm off, in how many frames.
    pub lost_by_joint: BTreeMap<String, usize>,
    /// The lost frames as runs of consecutive pulses, in order.
    pub lost_spans: Vec<LostSpan>,
}

/// A run of consecutive lost frames.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct LostSpan {
    /// The first and last pulse of the run (both lost).
    pub first_pulse: u64,
    pub last_pulse: u64,
    /// Each joint more than 150 mm off somewhere in the run: in how many of
    /// its frames.
    pub joints: BTreeMap<String, usize>,
    /// The largest joint error in the run, mm.
    pub max_mm: f64,
}

/// Accumulates joint errors.
#[derive(Default)]
pub struct AccuracyMeter {
    errors: Vec<f64>,
    per_joint: Vec<Vec<f64>>,
    frame_mean: Vec<f64>,
    lost: usize,
    lost_by_joint: [usize; Joint::ALL.len()],
    spans: Vec<LostSpan>,
}

impl AccuracyMeter {
    /// Adds the frame of `pulse` (pulses come in increasing order) and
    /// returns its mean joint error, mm.
    pub fn add(&mut self, pulse: u64, est: &JointPositions, truth: &JointPositions) -> f64 {
        if self.per_joint.is_empty() {
            self.per_joint = vec![Vec::new(); Joint::ALL.len()];
        }
        let mut worst = 0.0f64;
        let mut sum = 0.0;
        let mut off = [false; Joint::ALL.len()];
        for j in Joint::ALL {
            let e = (est.get(j) - truth.get(j)).length();
            self.errors.push(e);
            self.per_joint[j.index()].push(e);
            worst = worst.max(e);
            sum += e;
            off[j.index()] = e > LOST_MM;
        }
        if worst > LOST_MM {
            self.lost += 1;
            let joins = self
                .spans
                .last()
                .is_some_and(|s| s.last_pulse.checked_add(1) == Some(pulse));
            if !joins {
                self.spans.push(LostSpan {
                    first_pulse: pulse,
                    ..LostSpan::default()
                });
            }
            let span = self.spans.last_mut().expect("a span was just pushed");
            span.last_pulse = pulse;
            span.max_mm = span.max_mm.max(worst);
            for j in Joint::ALL.into_iter().filter(|j| off[j.index()]) {
                self.lost_by_joint[j.index()] += 1;
                *span.joints.entry(j.name().to_string()).or_default() += 1;
            }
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
            lost_by_joint: Joint::ALL
                .iter()
                .filter(|j| self.lost_by_joint[j.index()] > 0)
                .map(|j| (j.name().to_string(), self.lost_by_joint[j.index()]))
                .collect(),
            lost_spans: self.spans.clone(),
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
        m.add(7, &t.translated(DVec3::new(10.0, 0.0, 0.0)), &t);
        let mut far = t;
        far.set(Joint::LHand, DVec3::new(200.0, 0.0, 0.0));
        m.add(8, &far, &t);
        let r = m.result();
        assert_eq!(r.frames, 2);
        assert_eq!(r.lost_frames, 1);
        assert!((r.max_mm - 200.0).abs() < 1e-9);
        assert!((r.per_joint_mm["l_hand"] - 105.0).abs() < 1e-9);
        assert!((r.mpjpe_mm - (10.0 * 18.0 + 200.0) / 36.0).abs() < 1e-9);
    }

    #[test]
    fn lost_frames_are_listed_as_runs_of_pulses_with_their_joints() {
        let mut m = AccuracyMeter::default();
        let t = JointPositions::default();
        let off = |joints: &[(Joint, f64)]| {
            let mut p = t;
            for (j, x) in joints {
                p.set(*j, DVec3::new(*x, 0.0, 0.0));
            }
            p
        };
        let frames = [
            (1, off(&[])),
            (2, off(&[(Joint::RHand, 160.0)])),
            (3, off(&[(Joint::RHand, 300.0), (Joint::RElbow, 151.0)])),
            (4, off(&[(Joint::RElbow, 149.0)])),
            // A gap in the pulses (a dropped frameset) ends a run too.
            (6, off(&[(Joint::LFoot, 170.0)])),
            (7, off(&[(Joint::LFoot, 180.0)])),
        ];
        for (pulse, est) in &frames {
            m.add(*pulse, est, &t);
        }
        let r = m.result();
        assert_eq!(r.lost_frames, 4);
        let n = |v: &[(&str, usize)]| -> BTreeMap<String, usize> {
            v.iter().map(|(k, c)| (k.to_string(), *c)).collect()
        };
        assert_eq!(
            r.lost_by_joint,
            n(&[("r_hand", 2), ("r_elbow", 1), ("l_foot", 2)])
        );
        assert_eq!(
            r.lost_spans,
            vec![
                LostSpan {
                    first_pulse: 2,
                    last_pulse: 3,
                    joints: n(&[("r_hand", 2), ("r_elbow", 1)]),
                    max_mm: 300.0,
                },
                LostSpan {
                    first_pulse: 6,
                    last_pulse: 7,
                    joints: n(&[("l_foot", 2)]),
                    max_mm: 180.0,
                },
            ]
        );
    }
}
