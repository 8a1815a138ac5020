//! The compute half shared by `voxcap run` and `voxcap replay`: a frameset's
//! frames → silhouettes and hull ([`Reconstructor`]) → the tracker (started
//! from the first hull that fits a T-pose) → a [`Pose`].

use crate::body::BodyProfile;
use crate::carve::Hull;
use crate::reconstruct::Reconstructor;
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

/// Per-stage times of one frameset, ms.
#[derive(Clone, Copy, Debug, Default)]
pub struct StageTimes {
    pub silhouette_ms: f64,
    pub carve_ms: f64,
    pub track_ms: f64,
}

/// What one frameset gave.
pub enum Step {
    /// No tracker yet and the hull is not a T-pose.
    WaitingForTPose,
    /// The tracker started on this frameset (its profile is measured).
    Started,
    Tracked(Box<TrackOutput>),
}

/// Reconstruction and tracking for a live run.
pub struct Pipeline {
    pub rec: Reconstructor,
    pub tracker: Option<Tracker>,
    voxel_mm: f64,
    profile: Option<BodyProfile>,
    params: TrackParams,
}

impl Pipeline {
    pub fn new(
        rec: Reconstructor,
        voxel_mm: f64,
        profile: Option<BodyProfile>,
        params: TrackParams,
    ) -> Self {
        Self {
            rec,
            tracker: None,
            voxel_mm,
            profile,
            params,
        }
    }

    /// Runs one frameset (`frames[c]`: camera c's pixels, `None` when missing).
    pub fn step(
        &mut self,
        frames: &[Option<&[u8]>],
    ) -> Result<(Step, StageTimes), crate::reconstruct::ReconstructError> {
        self.rec.process(frames)?;
        let mut times = StageTimes {
            silhouette_ms: self.rec.timing.silhouette_ms,
            carve_ms: self.rec.timing.carve_ms,
            track_ms: 0.0,
        };
        let hull = &self.rec.hull;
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
        times.track_ms = t0.elapsed().as_secs_f64() * 1e3;
        Ok((step, times))
    }
}
