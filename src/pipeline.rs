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
