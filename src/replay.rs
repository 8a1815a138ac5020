//! `voxcap replay`: a recorded session through the whole pipeline —
//! background, silhouettes, carving, automatic initialisation from the
//! T-pose, tracking — paced in real time (framesets arrive at the session's
//! rate into a bounded queue that drops the oldest when compute falls
//! behind) or as fast as possible; poses to JSONL and a report with timings,
//! accuracy against the ground truth and the prediction errors of Table I.
//! Reading and reconstruction run on their own thread, a frameset ahead of
//! the tracker, as in the daemon.

use crate::carve::Hull;
use crate::evaluate::{AccuracyMeter, PredictionMeter, Quantiles, torso_core_holes};
use crate::pipeline::{Step, Tracking};
use crate::pose::Pose;
use crate::reconstruct::{Reconstructor, background_from_session};
use crate::track::TrackParams;
use crate::track::predict::PredictorKind;
use rayon::prelude::*;
use serde::Serialize;
use std::collections::{BTreeMap, VecDeque};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use voxcap_core::config::{Config, Predictor};
use voxcap_core::session::SessionReader;

/// Replay options.
#[derive(Clone, Debug, Default)]
pub struct ReplayOptions {
    /// As fast as possible (else real time).
    pub fast: bool,
    pub poses: Option<PathBuf>,
    pub report: Option<PathBuf>,
    /// Ground-truth frames within this many seconds after the first person
    /// frameset are the T-pose and its blend: not scored.
    pub skip_s: f64,
    /// Use this body profile instead of measuring one from the T-pose.
    pub profile: Option<crate::body::BodyProfile>,
    /// Publish every pose (and the hull for viewers) here.
    pub bus: Option<std::sync::Arc<crate::output::PoseBus>>,
    /// Pose files written as poses come (`[outputs] files`), opened when the
    /// tracker has measured the skeleton.
    pub files: Vec<voxcap_core::config::FileOutput>,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct StageMs {
    pub decode: Quantiles,
    pub silhouette: Quantiles,
    pub carve: Quantiles,
    pub track: Quantiles,
    pub total: Quantiles,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct PredictionReport {
    /// The predictor the tracker used.
    pub predictor: String,
    /// Table I form for the predictor used.
    pub relative_error: crate::evaluate::PredictionError,
    pub gm11: crate::evaluate::PredictionError,
    pub constant_velocity: crate::evaluate::PredictionError,
    /// GM(1,1) fits that degenerated and fell back to constant velocity.
    pub gm11_fallbacks: u64,
}

/// The report of a replay.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Report {
    pub session: String,
    pub framesets: usize,
    pub tracked: usize,
    /// Framesets processed per second of wall time.
    pub fps: f64,
    pub dropped_framesets: usize,
    /// Framesets with too few cameras to carve (`carve.min_cameras`).
    pub skipped_framesets: usize,
    pub voxels_mean: f64,
    pub stage_ms: StageMs,
    pub latency_ms: Quantiles,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub accuracy: Option<crate::evaluate::Accuracy>,
    pub prediction: PredictionReport,
    /// Frameset index where the T-pose was measured.
    pub init_frameset: Option<usize>,
    pub profile: Option<crate::body::BodyProfile>,
    /// Framesets on which the fit collapsed.
    pub tracker_lost: usize,
    /// How often the tracker searched beyond its prediction.
    pub recoveries: Recoveries,
    pub tracks: Tracks,
}

pub use crate::pipeline::Recoveries;

/// Tracks over the replay (see [`crate::pipeline::Tracking`]).
#[derive(Clone, Debug, Default, Serialize)]
pub struct Tracks {
    /// Tracks started from a T-pose.
    pub started: u64,
    /// Tracks ended by an empty room.
    pub released: u64,
    /// Framesets that showed no one while tracking (no pose).
    pub empty_framesets: u64,
}

pub fn track_params(cfg: &Config, voxel_mm: f64) -> TrackParams {
    TrackParams {
        predictor: match cfg.raw.track.predictor {
            Predictor::Gm11 => PredictorKind::Gm11,
            Predictor::ConstantVelocity => PredictorKind::ConstantVelocity,
        },
        window: cfg.raw.track.window,
        tolerance_mm: voxel_mm,
        bounds_mm: Some((cfg.volume.min_mm, cfg.volume.max_mm)),
        ..Default::default()
    }
}

/// Replays a session.
pub fn replay(dir: &Path, cfg: &Config, opts: &ReplayOptions) -> anyhow::Result<Report> {
    let r = SessionReader::open(dir)?;
    let rig = r.rig().clone();
    let volume = cfg.volume;
    let bg = background_from_session(&r, &cfg.raw.silhouette)?;
    let mut rec = Reconstructor::new(&rig, &volume, &cfg.raw.silhouette, &cfg.raw.carve, bg)?;
    let truth: BTreeMap<u64, voxcap_core::skeleton::JointPositions> = r
        .read_truth()?
        .into_iter()
        .map(|t| (t.pulse, t.joints))
        .collect();
    let first_truth_pulse = truth.keys().next().copied();
    let rate = rig.rate_hz;
    let start_index = (r.manifest().background_framesets as usize).min(r.len());
    let ids: Vec<String> = rig.cameras.iter().map(|c| c.id.clone()).collect();
    let mut poses_out = match &opts.poses {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?,
        )),
        None => None,
    };
    let params = track_params(cfg, volume.voxel_mm);
    let used_kind = params.predictor;
    let mut tracking = Tracking::new(
        volume.voxel_mm,
        opts.profile.clone(),
        params,
        crate::pipeline::release_framesets(cfg, rate),
    );
    let mut files: Vec<crate::export::PoseFile> = Vec::new();
    let mut report = Report {
        session: dir.display().to_string(),
        ..Default::default()
    };
    let (mut dec_ms, mut sil_ms, mut carve_ms, mut track_ms, mut total_ms, mut lat_ms) =
        (vec![], vec![], vec![], vec![], vec![], vec![]);
    let mut voxels = Vec::new();
    let mut acc = AccuracyMeter::default();
    let (mut pm_used, mut pm_gm, mut pm_cv) = (
        PredictionMeter::default(),
        PredictionMeter::default(),
        PredictionMeter::default(),
    );
    let wall = Instant::now();
    let total = r.len() - start_index;
    let mut processed = 0usize;
    // Two stages, as in the daemon: this thread tracks while a scoped thread
    // reads and reconstructs the next frameset into a pooled hull.
    let (dropped, skipped) = std::thread::scope(|scope| -> anyhow::Result<(usize, usize)> {
        let (carved_tx, carved_rx) = crossbeam_channel::bounded::<Carved>(1);
        let (free_tx, free_rx) = crate::pipeline::hull_pool();
        let source = FramesetSource {
            reader: &r,
            rec: &mut rec,
            start_index,
            total,
            rate,
            fast: opts.fast,
            depth: cfg.raw.sync.queue_depth,
            wall,
        };
        let producer = scope.spawn(move || source.run(carved_tx, free_rx));
        for c in carved_rx.iter() {
            let hull = &c.hull;
            voxels.push(hull.surface_count() as f64);
            let t2 = Instant::now();
            // Table I's two predictors, from the state before this step's search.
            let predictions = tracking.tracker.as_mut().map(|t| {
                let lengths = t.profile().lengths;
                (
                    t.predict_with(PredictorKind::Gm11).positions(&lengths),
                    t.predict_with(PredictorKind::ConstantVelocity)
                        .positions(&lengths),
                )
            });
            let reanchors = tracking.reanchors;
            let (step, _) = tracking.step(hull);
            // A fit restarted from a T-pose on this frameset has no
            // prediction of it (its grey series start over): Table I leaves
            // it out.
            let predictions = predictions.filter(|_| tracking.reanchors == reanchors);
            if let (Step::Started, Some(t), None) = (&step, &tracking.tracker, &report.profile) {
                // The files open at the first start, as in the daemon.
                let profile = t.profile().clone();
                report.init_frameset = Some(c.index);
                report.profile = Some(profile.clone());
                let header = crate::export::Header {
                    rate_hz: rate,
                    lengths: profile.lengths,
                    name: dir.display().to_string(),
                };
                for f in &opts.files {
                    files.push(crate::export::PoseFile::create(&f.path, f.format, &header)?);
                }
            }
            if let Step::Tracked(out) = step {
                let t3 = Instant::now();
                track_ms.push((t3 - t2).as_secs_f64() * 1e3);
                report.tracked += 1;
                report.tracker_lost += out.lost as usize;
                if let Some((gm, cv)) = predictions {
                    pm_used.add(&out.predicted, &out.joints, volume.min_mm);
                    pm_gm.add(&gm, &out.joints, volume.min_mm);
                    pm_cv.add(&cv, &out.joints, volume.min_mm);
                }
                let cams = crate::pipeline::camera_ids(&ids, c.cameras);
                let mut pose = Pose::from_track(c.pulse, c.t_us, &out, cams);
                let lat = if opts.fast {
                    (t3 - c.started).as_secs_f64() * 1e3
                } else {
                    (wall.elapsed().saturating_sub(c.arrival)).as_secs_f64() * 1e3
                };
                pose.latency_ms = Some(lat);
                lat_ms.push(lat);
                if let (Some(tp), Some(first)) = (truth.get(&c.pulse), first_truth_pulse) {
                    let after = (c.pulse - first) as f64 / rate;
                    if after >= opts.skip_s {
                        acc.add(c.pulse, &out.joints, tp);
                        let holes = torso_core_holes(tp, |p| hull.occupied_at(p));
                        acc.add_torso_holes(c.pulse, holes);
                    }
                }
                if let Some(w) = poses_out.as_mut() {
                    serde_json::to_writer(&mut *w, &pose)?;
                    w.write_all(b"\n")?;
                }
                for f in files.iter_mut() {
                    f.pose(&pose)?;
                }
                if let Some(bus) = &opts.bus {
                    bus.publish(pose, Some((&hull.surface_mm, volume.voxel_mm)));
                }
            }
            dec_ms.push(c.decode_ms);
            sil_ms.push(c.silhouette_ms);
            carve_ms.push(c.carve_ms);
            total_ms.push(c.started.elapsed().as_secs_f64() * 1e3);
            processed += 1;
            let _ = free_tx.try_send(c.hull);
        }
        producer
            .join()
            .map_err(|_| anyhow::anyhow!("replay reconstruction thread panicked"))?
    })?;
    report.dropped_framesets = dropped;
    report.skipped_framesets = skipped;
    if let Some(mut w) = poses_out {
        w.flush()?;
    }
    for f in files {
        f.finish()?;
    }
    let secs = wall.elapsed().as_secs_f64();
    report.framesets = processed;
    report.fps = processed as f64 / secs.max(1e-9);
    report.voxels_mean = voxels.iter().sum::<f64>() / voxels.len().max(1) as f64;
    report.stage_ms = StageMs {
        decode: Quantiles::of(&dec_ms),
        silhouette: Quantiles::of(&sil_ms),
        carve: Quantiles::of(&carve_ms),
        track: Quantiles::of(&track_ms),
        total: Quantiles::of(&total_ms),
    };
    report.latency_ms = Quantiles::of(&lat_ms);
    if !truth.is_empty() {
        report.accuracy = Some(acc.result());
    }
    report.prediction = PredictionReport {
        predictor: format!("{used_kind:?}"),
        relative_error: pm_used.result(),
        gm11: pm_gm.result(),
        constant_velocity: pm_cv.result(),
        gm11_fallbacks: tracking.gm11_fallbacks(),
    };
    report.recoveries = tracking.recoveries();
    report.tracks = Tracks {
        started: tracking.starts,
        released: tracking.releases,
        empty_framesets: tracking.empty_framesets,
    };
    if let Some(p) = &opts.report {
        std::fs::write(p, serde_json::to_string_pretty(&report)?)
            .map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
    }
    Ok(report)
}

/// A reconstructed frameset, handed from the reading thread to the tracker.
struct Carved {
    /// Frameset index in the session.
    index: usize,
    pulse: u64,
    t_us: i64,
    /// Bit c: camera c has a frame.
    cameras: u64,
    hull: Hull,
    decode_ms: f64,
    silhouette_ms: f64,
    carve_ms: f64,
    /// When reading it began.
    started: Instant,
    /// When it arrived, from the start of the replay (real-time pacing).
    arrival: Duration,
}

/// Reads framesets (paced in real time into a bounded drop-oldest queue,
/// or as fast as the tracker takes them) and reconstructs each into a free
/// hull from the pool.
struct FramesetSource<'a> {
    reader: &'a SessionReader,
    rec: &'a mut Reconstructor,
    start_index: usize,
    total: usize,
    rate: f64,
    fast: bool,
    depth: usize,
    wall: Instant,
}

impl FramesetSource<'_> {
    /// Returns the framesets dropped by the real-time queue and those with
    /// too few cameras to carve.
    fn run(
        self,
        carved: crossbeam_channel::Sender<Carved>,
        free: crossbeam_channel::Receiver<Hull>,
    ) -> anyhow::Result<(usize, usize)> {
        let n = self.reader.rig().cameras.len();
        let mut buffers: Vec<Vec<u8>> = vec![Vec::new(); n];
        let mut scratch: Vec<Vec<u8>> = vec![Vec::new(); n];
        let mut present = vec![false; n];
        let mut queue: VecDeque<usize> = VecDeque::new();
        let mut next_arrival = 0usize;
        let mut dropped = 0usize;
        let mut skipped = 0usize;
        let mut spare: Option<Hull> = None;
        loop {
            // A free hull first: in fast mode the tracker sets the pace.
            let mut hull = match spare.take() {
                Some(h) => h,
                None => match free.recv() {
                    Ok(h) => h,
                    Err(_) => break,
                },
            };
            let idx = if self.fast {
                if next_arrival >= self.total {
                    break;
                }
                next_arrival += 1;
                next_arrival - 1
            } else {
                // Frameset k arrives at k / rate; the queue drops the oldest.
                let picked = loop {
                    let elapsed = self.wall.elapsed().as_secs_f64();
                    let arrived = ((elapsed * self.rate).floor() as usize + 1).min(self.total);
                    while next_arrival < arrived {
                        queue.push_back(next_arrival);
                        next_arrival += 1;
                        if queue.len() > self.depth {
                            queue.pop_front();
                            dropped += 1;
                        }
                    }
                    match queue.pop_front() {
                        Some(i) => break Some(i),
                        None if next_arrival >= self.total => break None,
                        None => {
                            let due = next_arrival as f64 / self.rate;
                            std::thread::sleep(Duration::from_secs_f64((due - elapsed).max(0.0)));
                        }
                    }
                };
                match picked {
                    Some(i) => i,
                    None => break,
                }
            };
            let i = self.start_index + idx;
            let arrival = Duration::from_secs_f64(idx as f64 / self.rate);
            let started = Instant::now();
            let reader = self.reader;
            buffers
                .par_iter_mut()
                .zip(scratch.par_iter_mut())
                .zip(present.par_iter_mut())
                .enumerate()
                .try_for_each(|(c, ((b, s), p))| -> anyhow::Result<()> {
                    *p = reader.read_frame(i, c as u16, s, b)?;
                    Ok(())
                })?;
            let decode_ms = started.elapsed().as_secs_f64() * 1e3;
            let frames: Vec<Option<&[u8]>> = buffers
                .iter()
                .zip(&present)
                .map(|(b, p)| p.then_some(b.as_slice()))
                .collect();
            match self.rec.process(&frames) {
                Ok(_) => {}
                Err(crate::reconstruct::ReconstructError::TooFewCameras { .. }) => {
                    skipped += 1;
                    spare = Some(hull);
                    continue;
                }
                Err(e) => return Err(e.into()),
            }
            std::mem::swap(&mut hull, &mut self.rec.hull);
            let fs = self.reader.frameset(i);
            let cameras = present
                .iter()
                .enumerate()
                .fold(0u64, |m, (c, p)| m | ((*p as u64) << c));
            let msg = Carved {
                index: i,
                pulse: fs.pulse,
                t_us: fs.t_us,
                cameras,
                hull,
                decode_ms,
                silhouette_ms: self.rec.timing.silhouette_ms,
                carve_ms: self.rec.timing.carve_ms,
                started,
                arrival,
            };
            if carved.send(msg).is_err() {
                break;
            }
        }
        Ok((dropped, skipped))
    }
}
