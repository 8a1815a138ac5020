//! Rendering a whole session to disk: background framesets, then the person
//! (T-pose, blend, motion), frames and optional true masks, and `truth.jsonl`.

use crate::motion::{self, timeline};
use crate::render::{RenderSettings, Renderer};
use std::path::Path;
use std::time::{Instant, SystemTime, UNIX_EPOCH};
use voxcap_core::config::Volume;
use voxcap_core::rig::{Rig, RigFile};
use voxcap_core::session::{
    Codec, FORMAT_NAME, FORMAT_VERSION, FrameRef, Manifest, PixelFormat, SessionWriter, Source,
    TruthRecord,
};
use voxcap_core::skeleton::JointPositions;

/// What to render.
#[derive(Clone, Debug)]
pub struct RenderJob {
    /// `builtin:NAME` or a BVH path.
    pub motion: String,
    /// Person framesets (after the background ones).
    pub frames: usize,
    /// Empty-room framesets at the start.
    pub background_frames: usize,
    pub masks: bool,
    pub codec: Codec,
    pub settings: RenderSettings,
    pub volume: Volume,
}

/// What was rendered.
#[derive(Clone, Debug)]
pub struct RenderSummary {
    pub framesets: u64,
    pub bytes: u64,
    pub seconds: f64,
    pub placement: timeline::Placement,
}

/// The person's pose at each person frameset of a job.
pub fn job_poses(
    job: &RenderJob,
    rate_hz: f64,
) -> anyhow::Result<(Vec<JointPositions>, timeline::Placement)> {
    let seconds = job.frames as f64 / rate_hz + 1.0;
    let m = motion::load(&job.motion, rate_hz, seconds)?;
    let (poses, placement) =
        timeline::person_frames(&m, &job.volume, job.frames).map_err(anyhow::Error::msg)?;
    Ok((poses, placement))
}

/// Renders a job into a new session directory.
pub fn render_session(rig: &Rig, job: &RenderJob, out: &Path) -> anyhow::Result<RenderSummary> {
    let start = Instant::now();
    let (poses, placement) = job_poses(job, rig.rate_hz)?;
    let manifest = Manifest {
        format: FORMAT_NAME.into(),
        version: FORMAT_VERSION,
        created_unix_ms: SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_millis() as u64)
            .unwrap_or(0),
        rig: RigFile::from_rig(rig),
        pixel_format: PixelFormat::Mono8,
        codec: job.codec,
        background_framesets: job.background_frames as u64,
        framesets: None,
        truth: true,
        masks: job.masks,
        source: Source {
            kind: "synthetic".into(),
            detail: serde_json::json!({
                "motion": job.motion,
                "seed": job.settings.seed,
                "noise_sigma": job.settings.noise_sigma,
                "shadow": job.settings.shadow,
                "placement": {
                    "rotation_deg": placement.rotation_deg,
                    "travel_scale": placement.travel_scale,
                    "ground_shift_mm": placement.ground_shift_mm,
                    "held_frames": placement.held_frames,
                },
                "renderer": concat!("simcams ", env!("CARGO_PKG_VERSION")),
            }),
        },
    };
    let mut writer = SessionWriter::create(out, manifest)?;
    let mut renderer = Renderer::new(rig, job.settings.clone());
    let n_cams = rig.cameras.len();
    let mut images: Vec<Vec<u8>> = rig
        .cameras
        .iter()
        .map(|c| vec![0u8; (c.width() * c.height()) as usize])
        .collect();
    let mut masks: Vec<Vec<u8>> = if job.masks {
        images.clone()
    } else {
        Vec::new()
    };
    let period_us = 1e6 / rig.rate_hz;
    let total = job.background_frames + job.frames;
    for k in 0..total {
        let pulse = k as u64 + 1;
        let t_us = (k as f64 * period_us).round() as i64;
        let pose = k.checked_sub(job.background_frames).map(|i| poses[i]);
        renderer.set_pose(pose.as_ref());
        for c in 0..n_cams {
            let mask = if job.masks {
                Some(masks[c].as_mut_slice())
            } else {
                None
            };
            renderer.render(c, pulse, &mut images[c], mask);
        }
        let frames: Vec<FrameRef> = rig
            .cameras
            .iter()
            .enumerate()
            .map(|(c, cam)| FrameRef {
                camera: c as u16,
                frame_counter: k as u64,
                camera_timestamp_us: t_us,
                arrival_us: t_us,
                width: cam.width(),
                height: cam.height(),
                pixels: &images[c],
            })
            .collect();
        writer.write_frameset(pulse, t_us, &frames)?;
        if job.masks {
            let mframes: Vec<FrameRef> = frames
                .iter()
                .zip(&masks)
                .map(|(f, m)| FrameRef { pixels: m, ..*f })
                .collect();
            writer.write_masks(pulse, t_us, &mframes)?;
        }
        if let Some(p) = pose {
            writer.write_truth(&TruthRecord { pulse, joints: p })?;
        }
    }
    let stats = writer.finish()?;
    Ok(RenderSummary {
        framesets: stats.framesets,
        bytes: stats.bytes,
        seconds: start.elapsed().as_secs_f64(),
        placement,
    })
}
