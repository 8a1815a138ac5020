//! Tracker start-up shared by `voxcap run` and `voxcap replay`: the first
//! hull that fits a T-pose starts the tracker (its body profile measured
//! from that fit unless one is given); [`Tracking`] then tracks every hull.

use crate::body::BodyProfile;
use crate::carve::Hull;
use crate::track::init::{fit_tpose, initial_state};
use crate::track::{TrackOutput, TrackParams, Tracker};
use serde::Serialize;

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
    /// Almost no one in the room (see [`Tracking::is_empty`]): no pose; the
    /// tracker keeps its state for when the person is back.
    Empty,
    /// The room stayed empty for the release time: the tracker let go of the
    /// person, and the next T-pose starts it again.
    Released,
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

/// The tracking half of a live run and of a replay: starts a tracker on
/// the first hull that shows a T-pose, then tracks every hull. Two ways back
/// from a lost person, beyond the tracker's own widened searches:
/// - **re-anchoring**: once the fit has collapsed for [`REANCHOR_AFTER_LOST`]
///   framesets in a row, each hull is also tried as a T-pose, and one that
///   fits restarts the fit there (same profile: it is the same person);
/// - **release**: a room that stays empty for `release_after` framesets (the
///   person walked out) ends the track; the next T-pose starts a new one,
///   with a newly measured profile unless one was given.
pub struct Tracking {
    pub tracker: Option<Tracker>,
    voxel_mm: f64,
    profile: Option<BodyProfile>,
    params: TrackParams,
    release_after: u32,
    /// Empty framesets in a row.
    empty: u32,
    /// Surface voxels of the hull the current track started on.
    start_voxels: usize,
    /// Tracks started (the first, and one after each release).
    pub starts: u64,
    pub releases: u64,
    /// Collapsed fits restarted from a T-pose.
    pub reanchors: u64,
    /// Framesets of an empty room while tracking.
    pub empty_framesets: u64,
    /// The searches of the tracks already released.
    ended: Recoveries,
    /// GM(1,1) fallbacks of the tracks already released.
    ended_fallbacks: u64,
}

/// Searches beyond the prediction, summed over every track so far.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Recoveries {
    /// Limb searches that fell back to all directions around the joint.
    pub limbs: u64,
    /// Two-bone chains (arm, leg) re-acquired as a whole.
    pub chains: u64,
    /// Fits taken from a second try started at the hull's middle.
    pub relocations: u64,
    /// Fits taken from a try turned half round about the spine.
    pub flips: u64,
    /// Collapsed fits restarted from a T-pose.
    pub reanchors: u64,
}

impl Recoveries {
    fn of(t: &Tracker) -> Self {
        Self {
            limbs: t.recoveries,
            chains: t.chain_recoveries,
            relocations: t.relocations,
            flips: t.flips,
            reanchors: 0,
        }
    }

    fn add(&mut self, o: &Self) {
        self.limbs += o.limbs;
        self.chains += o.chains;
        self.relocations += o.relocations;
        self.flips += o.flips;
        self.reanchors += o.reanchors;
    }
}

/// `[track] release_after_empty_s` in framesets at `rate_hz` (at least 1,
/// or 0 for never).
pub fn release_framesets(cfg: &voxcap_core::config::Config, rate_hz: f64) -> u32 {
    let s = cfg.raw.track.release_after_empty_s;
    if s <= 0.0 {
        0
    } else {
        ((s * rate_hz).round() as u32).max(1)
    }
}

/// Framesets in a row of a collapsed fit before each hull is also tried as
/// a T-pose (a third of a second at 30 Hz: a short loss is the tracker's to
/// recover, and the T-pose test costs a pass over the hull).
pub const REANCHOR_AFTER_LOST: u32 = 10;

/// A hull with fewer surface voxels than this fraction of the T-pose's the
/// track started on shows no one (a person crouching still shows about half).
pub const EMPTY_FRACTION: f64 = 0.1;

impl Tracking {
    /// `release_after`: empty framesets in a row that end a track (0: never).
    pub fn new(
        voxel_mm: f64,
        profile: Option<BodyProfile>,
        params: TrackParams,
        release_after: u32,
    ) -> Self {
        Self {
            tracker: None,
            voxel_mm,
            profile,
            params,
            release_after,
            empty: 0,
            start_voxels: 0,
            starts: 0,
            releases: 0,
            reanchors: 0,
            empty_framesets: 0,
            ended: Recoveries::default(),
            ended_fallbacks: 0,
        }
    }

    /// The searches beyond the prediction of every track so far (released
    /// ones and the current one) and the re-anchorings.
    pub fn recoveries(&self) -> Recoveries {
        let mut r = self.ended.clone();
        if let Some(t) = &self.tracker {
            r.add(&Recoveries::of(t));
        }
        r.reanchors = self.reanchors;
        r
    }

    /// GM(1,1) predictions that fell back (see [`Tracker::fallbacks`]) over
    /// every track so far.
    pub fn gm11_fallbacks(&self) -> u64 {
        self.ended_fallbacks + self.tracker.as_ref().map_or(0, |t| t.fallbacks())
    }

    /// Whether `hull` shows no one, next to the T-pose the track started on.
    pub fn is_empty(&self, hull: &Hull) -> bool {
        (hull.surface_count() as f64) < EMPTY_FRACTION * self.start_voxels as f64
    }

    /// Tracks one hull; also returns the time it took, ms.
    pub fn step(&mut self, hull: &Hull) -> (Step, f64) {
        let t0 = std::time::Instant::now();
        let step = self.step_inner(hull);
        (step, t0.elapsed().as_secs_f64() * 1e3)
    }

    fn step_inner(&mut self, hull: &Hull) -> Step {
        if self.tracker.is_none() {
            let Some(t) = start_tracker(hull, self.voxel_mm, self.profile.as_ref(), &self.params)
            else {
                return Step::WaitingForTPose;
            };
            self.tracker = Some(t);
            self.start_voxels = hull.surface_count();
            self.empty = 0;
            self.starts += 1;
            return Step::Started;
        }
        if self.is_empty(hull) {
            self.empty += 1;
            self.empty_framesets += 1;
            if self.release_after > 0 && self.empty >= self.release_after {
                if let Some(t) = self.tracker.take() {
                    self.ended.add(&Recoveries::of(&t));
                    self.ended_fallbacks += t.fallbacks();
                }
                self.releases += 1;
                return Step::Released;
            }
            return Step::Empty;
        }
        self.empty = 0;
        let t = self.tracker.as_mut().expect("checked above");
        if t.lost_frames() >= REANCHOR_AFTER_LOST
            && let Ok(fit) = fit_tpose(hull, self.voxel_mm)
        {
            t.reset(initial_state(&fit));
            self.reanchors += 1;
        }
        Step::Tracked(Box::new(t.track(hull)))
    }
}
