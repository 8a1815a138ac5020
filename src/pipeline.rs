//! Tracker start-up shared by `voxcap run` and `voxcap replay`: the first
//! hull that fits a T-pose starts the tracker (its body profile measured
//! from that fit unless one is given); [`Tracking`] then tracks every hull.

use crate::body::BodyProfile;
use crate::carve::Hull;
use crate::track::init::{fit_tpose, initial_state};
use crate::track::{TrackOutput, TrackParams, Tracker};

/// Starts a tracker on `hull` if it shows a T-pose; the body profile is
/// `profile` or the one measured from the fit.
pub fn start_tracker(
    hull: &Hull,
    voxel_mm: f64,
    profile: Option<&BodyProfile>,
    params: &TrackParams,
) -> Option<Tracker> {
    let fit = fit_tpose(hull, voxel_mm).ok()?;
    let profile = profile.cloned().unwrap_or_else(|| fit.profile.clone());
    Some(Tracker::new(profile, initial_state(&fit), params.clone()))
}

/// What one frameset gave.
pub enum Step {
    /// No tracker yet and the hull is not a T-pose.
    WaitingForTPose,
    /// The tracker started on this frameset (its profile is measured).
    Started,
    Tracked(Box<TrackOutput>),
}

/// Hulls in flight between reconstruction and tracking (`voxcap run` and
/// `voxcap replay`): one being tracked, one waiting. Reconstruction carves
/// into a free one, so when tracking is behind it waits for a hull (and the
/// frameset queue before it drops the oldest, counted); memory stays fixed.
pub const HULLS_IN_FLIGHT: usize = 2;

/// The hull pool: tracking returns hulls on the sender, reconstruction takes
/// them from the receiver; it starts with [`HULLS_IN_FLIGHT`] empty hulls.
pub fn hull_pool() -> (
    crossbeam_channel::Sender<Hull>,
    crossbeam_channel::Receiver<Hull>,
) {
    let (tx, rx) = crossbeam_channel::bounded(HULLS_IN_FLIGHT);
    for _ in 0..HULLS_IN_FLIGHT {
        let _ = tx.send(Hull::default());
    }
    (tx, rx)
}

/// The ids of the cameras whose bit is set in `mask` (bit c: camera c).
pub fn camera_ids(ids: &[String], mask: u64) -> Vec<String> {
    ids.iter()
        .enumerate()
        .filter(|(c, _)| mask >> c & 1 == 1)
        .map(|(_, id)| id.clone())
        .collect()
}

/// The tracking half of a live run: starts a tracker on the first hull
/// that shows a T-pose, then tracks every hull.
pub struct Tracking {
    pub tracker: Option<Tracker>,
    voxel_mm: f64,
    profile: Option<BodyProfile>,
    params: TrackParams,
}

impl Tracking {
    pub fn new(voxel_mm: f64, profile: Option<BodyProfile>, params: TrackParams) -> Self {
        Self {
            tracker: None,
            voxel_mm,
            profile,
            params,
        }
    }

    /// Tracks one hull; also returns the time it took, ms.
    pub fn step(&mut self, hull: &Hull) -> (Step, f64) {
        let t0 = std::time::Instant::now();
        let step = match self.tracker.as_mut() {
            None => match start_tracker(hull, self.voxel_mm, self.profile.as_ref(), &self.params) {
                Some(t) => {
                    self.tracker = Some(t);
                    Step::Started
                }
                None => Step::WaitingForTPose,
            },
            Some(t) => Step::Tracked(Box::new(t.track(hull))),
        };
        (step, t0.elapsed().as_secs_f64() * 1e3)
    }
}
