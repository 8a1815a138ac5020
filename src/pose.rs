//! The pose message: what the tracker publishes for each frameset, in the
//! JSON form used by the poses JSONL file and the live streams.

use crate::body::Cylinder;
use crate::track::TrackOutput;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use voxcap_core::skeleton::{Joint, JointPositions};

/// One pose.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Trigger pulse of the frameset.
    pub pulse: u64,
    /// Exposure time of the pulse, µs.
    pub t_us: i64,
    /// The 18 joints, mm, world frame.
    pub joints: JointPositions,
    /// θ and ψ (radians) of every joint but the root (eq 4).
    pub angles: BTreeMap<String, [f64; 2]>,
    /// Eq 8 per cylinder and for the head sphere (surface voxels inside).
    pub fitness: BTreeMap<String, u32>,
    /// Cameras whose frames went into the hull.
    pub cameras: Vec<String>,
    /// The fit collapsed on this frameset.
    #[serde(default)]
    pub lost: bool,
    /// Time from exposure to publication, ms (when measured).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub latency_ms: Option<f64>,
}

impl Pose {
    pub fn from_track(pulse: u64, t_us: i64, out: &TrackOutput, cameras: Vec<String>) -> Self {
        let angles = Joint::ALL
            .iter()
            .skip(1)
            .map(|j| {
                (
                    j.name().to_string(),
                    [out.state.theta[j.index()], out.state.psi[j.index()]],
                )
            })
            .collect();
        let mut fitness: BTreeMap<String, u32> = Cylinder::ALL
            .iter()
            .map(|c| (c.name().to_string(), out.fitness[c.index()]))
            .collect();
        fitness.insert("head".into(), out.head_fitness);
        Self {
            pulse,
            t_us,
            joints: out.joints,
            angles,
            fitness,
            cameras,
            lost: out.lost,
            latency_ms: None,
        }
    }
}
