//! `voxcap replay`: a recorded session through the whole pipeline —
//! background, silhouettes, carving, automatic initialisation from the
//! T-pose, tracking — paced in real time (framesets arrive at the session's
//! rate into a bounded queue that drops the oldest when compute falls
//! behind) or as fast as possible; poses to JSONL and a report with timings,
//! accuracy against the ground truth and the prediction errors of Table I.

use crate::evaluate::{AccuracyMeter, PredictionMeter, Quantiles};
use crate::pose::Pose;
use crate::reconstruct::{Reconstructor, background_from_session};
use crate::track::predict::PredictorKind;
use crate::track::{TrackParams, Tracker};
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
    let n = rig.cameras.len();
    let ids: Vec<String> = rig.cameras.iter().map(|c| c.id.clone()).collect();
    let mut poses_out = match &opts.poses {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?,
        )),
        None => None,
    };
    let mut buffers: Vec<Vec<u8>> = vec![Vec::new(); n];
    let mut scratch: Vec<Vec<u8>> = vec![Vec::new(); n];
    let mut present = vec![false; n];
    let mut tracker: Option<Tracker> = None;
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
    let params = track_params(cfg, volume.voxel_mm);
    let used_kind = params.predictor;
    let wall = Instant::now();
    let total = r.len() - start_index;
    // Real time: frameset k arrives at k / rate; a bounded queue drops the oldest.
    let depth = cfg.raw.sync.queue_depth;
    let mut queue: VecDeque<usize> = VecDeque::new();
    let mut next_arrival = 0usize;
    let mut processed = 0usize;
    loop {
        let idx = if opts.fast {
            if next_arrival >= total {
                break;
            }
            next_arrival += 1;
            next_arrival - 1
        } else {
            let elapsed = wall.elapsed().as_secs_f64();
            let arrived = ((elapsed * rate).floor() as usize + 1).min(total);
            while next_arrival < arrived {
                queue.push_back(next_arrival);
                next_arrival += 1;
                if queue.len() > depth {
                    queue.pop_front();
                    report.dropped_framesets += 1;
                }
            }
            match queue.pop_front() {
                Some(i) => i,
                None if next_arrival >= total => break,
                None => {
                    let due = next_arrival as f64 / rate;
                    std::thread::sleep(Duration::from_secs_f64((due - elapsed).max(0.0)));
                    continue;
                }
            }
        };
        let i = start_index + idx;
        let arrival = Duration::from_secs_f64(idx as f64 / rate);
        let t0 = Instant::now();
        buffers
            .par_iter_mut()
            .zip(scratch.par_iter_mut())
            .zip(present.par_iter_mut())
            .enumerate()
            .try_for_each(|(c, ((b, s), p))| -> anyhow::Result<()> {
                *p = r.read_frame(i, c as u16, s, b)?;
                Ok(())
            })?;
        let t1 = Instant::now();
        let frames: Vec<Option<&[u8]>> = buffers
            .iter()
            .zip(&present)
            .map(|(b, p)| p.then_some(b.as_slice()))
            .collect();
        rec.process(&frames)?;
        let fs = r.frameset(i);
        let hull = &rec.hull;
        voxels.push(hull.surface_count() as f64);
        let t2 = Instant::now();
        if tracker.is_none() {
            tracker = crate::pipeline::start_tracker(
                hull,
                volume.voxel_mm,
                opts.profile.as_ref(),
                &params,
            );
            if let Some(t) = &tracker {
                let profile = t.profile().clone();
                report.init_frameset = Some(i);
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
        } else if let Some(t) = tracker.as_mut() {
            let gm = t
                .predict_with(PredictorKind::Gm11)
                .positions(&t.profile().lengths);
            let cv = t
                .predict_with(PredictorKind::ConstantVelocity)
                .positions(&t.profile().lengths);
            let out = t.track(hull);
            let t3 = Instant::now();
            track_ms.push((t3 - t2).as_secs_f64() * 1e3);
            report.tracked += 1;
            report.tracker_lost += out.lost as usize;
            let _ = used_kind;
            pm_used.add(&out.predicted, &out.joints, volume.min_mm);
            pm_gm.add(&gm, &out.joints, volume.min_mm);
            pm_cv.add(&cv, &out.joints, volume.min_mm);
            let cams: Vec<String> = present
                .iter()
                .zip(&ids)
                .filter(|(p, _)| **p)
                .map(|(_, id)| id.clone())
                .collect();
            let mut pose = Pose::from_track(fs.pulse, fs.t_us, &out, cams);
            let lat = if opts.fast {
                (t3 - t0).as_secs_f64() * 1e3
            } else {
                (wall.elapsed().saturating_sub(arrival)).as_secs_f64() * 1e3
            };
            pose.latency_ms = Some(lat);
            lat_ms.push(lat);
            if let (Some(tp), Some(first)) = (truth.get(&fs.pulse), first_truth_pulse) {
                let after = (fs.pulse - first) as f64 / rate;
                if after >= opts.skip_s {
                    acc.add(&out.joints, tp);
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
        let tend = Instant::now();
        dec_ms.push((t1 - t0).as_secs_f64() * 1e3);
        sil_ms.push(rec.timing.silhouette_ms);
        carve_ms.push(rec.timing.carve_ms);
        total_ms.push((tend - t0).as_secs_f64() * 1e3);
        processed += 1;
    }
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
        gm11_fallbacks: tracker.as_ref().map(|t| t.fallbacks()).unwrap_or(0),
    };
    if let Some(p) = &opts.report {
        std::fs::write(p, serde_json::to_string_pretty(&report)?)
            .map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
    }
    Ok(report)
}
