//! Measuring the tracker: accuracy against ground truth, the prediction
//! errors of the paper's Table I, and stage timings — the figures of
//! `voxcap replay --report`.

use glam::DVec3;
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
    /// Frames whose hull is tunnelled through the true torso (see
    /// [`torso_core_holes`]; over [`TUNNEL_FRACTION`] of its core empty): a
    /// reconstruction fault, not the tracker's.
    pub tunnelled_frames: usize,
    /// Of the lost frames, those with a tunnelled torso.
    pub lost_tunnelled: usize,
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
    /// Frames of the run whose hull is tunnelled through the true torso.
    pub tunnelled: usize,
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
    tunnelled: usize,
    lost_tunnelled: usize,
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

    /// Records the empty fraction of the true torso's core in the hull of
    /// the frame just added (`pulse`, as given to [`Self::add`]).
    pub fn add_torso_holes(&mut self, pulse: u64, empty_fraction: f64) {
        if empty_fraction <= TUNNEL_FRACTION {
            return;
        }
        self.tunnelled += 1;
        if let Some(span) = self.spans.last_mut().filter(|s| s.last_pulse == pulse) {
            span.tunnelled += 1;
            self.lost_tunnelled += 1;
        }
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
            tunnelled_frames: self.tunnelled,
            lost_tunnelled: self.lost_tunnelled,
        }
    }
}

/// A frame's hull counts as tunnelled through the torso when more than this
/// fraction of the true torso's core is empty.
pub const TUNNEL_FRACTION: f64 = 0.01;

/// The fraction of the true torso's core that `occupied` (a point in the
/// world, mm → whether the hull holds it) leaves empty: points every 10 mm
/// within 70 mm of the line from the root to the breast, from 0.3 to 0.95
/// of its length. Any adult chest and waist is deeper than that (the
/// simulated person's waist is 95 mm half-deep, its chest 105 mm), so a
/// visual hull, which contains the body, holds all of them; an empty one
/// lies in a tunnel carved by a silhouette's hole. In the CMU crouch
/// (131_01 through paper16) one camera's mask loses the dark underside of
/// the head against the floor, and the tunnel behind it fills the core of
/// the upper torso with surface voxels that the fit then avoids.
pub fn torso_core_holes(truth: &JointPositions, occupied: impl Fn(DVec3) -> bool) -> f64 {
    let root = truth.get(Joint::Root);
    let spine = truth.get(Joint::Breast) - root;
    let len = spine.length();
    let Some(up) = spine.try_normalize() else {
        return 0.0;
    };
    let (across, depth) = up.any_orthonormal_pair();
    let (mut n, mut empty) = (0u32, 0u32);
    let mut a = 0.3 * len;
    while a <= 0.95 * len {
        for x in (-70..=70).step_by(10) {
            for y in (-70..=70).step_by(10) {
                if x * x + y * y > 70 * 70 {
                    continue;
                }
                n += 1;
                let p = root + up * a + across * x as f64 + depth * y as f64;
                if !occupied(p) {
                    empty += 1;
                }
            }
        }
        a += 10.0;
    }
    empty as f64 / n.max(1) as f64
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
                    tunnelled: 0,
                },
                LostSpan {
                    first_pulse: 6,
                    last_pulse: 7,
                    joints: n(&[("l_foot", 2)]),
                    max_mm: 180.0,
                    tunnelled: 0,
                },
            ]
        );
    }

    fn upright() -> JointPositions {
        let mut t = JointPositions::default();
        t.set(Joint::Root, DVec3::new(0.0, 0.0, 1000.0));
        t.set(Joint::Breast, DVec3::new(0.0, 0.0, 1400.0));
        t
    }

    #[test]
    fn a_solid_torso_has_no_holes_and_a_tunnel_through_it_is_measured() {
        let t = upright();
        // A solid trunk 100 mm round: every core sample is inside.
        let solid = |p: DVec3| p.truncate().length() <= 100.0 && (900.0..1500.0).contains(&p.z);
        assert_eq!(torso_core_holes(&t, solid), 0.0);
        // The same trunk with a slab 100 mm thick carved through it: the
        // core is sampled at 27 heights (120, 130, …, 380 mm up the 400 mm
        // spine), 10 of them (200–290) inside the slab.
        let tunnelled = |p: DVec3| solid(p) && !(1200.0..1300.0).contains(&p.z);
        assert!((torso_core_holes(&t, tunnelled) - 10.0 / 27.0).abs() < 1e-12);
        // A body far from the truth's torso leaves all of it empty.
        assert_eq!(torso_core_holes(&t, |p| p.x > 500.0), 1.0);
        // A degenerate truth (root on the breast) reads no holes, not NaN.
        assert_eq!(torso_core_holes(&JointPositions::default(), |_| false), 0.0);
    }

    #[test]
    fn tunnelled_frames_are_counted_and_the_lost_ones_in_their_span() {
        let mut m = AccuracyMeter::default();
        let t = upright();
        let mut far = t;
        far.set(Joint::RHand, DVec3::new(400.0, 0.0, 1300.0));
        // pulse, estimate, empty fraction of the torso's core
        let frames = [
            (1, t, 0.0),
            (2, t, 0.2),               // tunnelled, tracked
            (3, far, 0.3),             // tunnelled, lost
            (4, far, TUNNEL_FRACTION), // lost, at the threshold: not tunnelled
            (5, t, 0.0),
            (6, far, 0.05), // tunnelled, lost: a span of its own
        ];
        for (pulse, est, holes) in frames {
            m.add(pulse, &est, &t);
            m.add_torso_holes(pulse, holes);
        }
        let r = m.result();
        assert_eq!(r.lost_frames, 3);
        assert_eq!(r.tunnelled_frames, 3);
        assert_eq!(r.lost_tunnelled, 2);
        let spans: Vec<_> = r
            .lost_spans
            .iter()
            .map(|s| (s.first_pulse, s.last_pulse, s.tunnelled))
            .collect();
        assert_eq!(spans, vec![(3, 4, 1), (6, 6, 1)]);
    }
}
