//! Reconstruction: frames of one frameset in, the carved hull out. Owns the
//! background model, one segmenter and silhouette buffer per camera (reused
//! every frameset) and the carver; segments the cameras in parallel (rayon)
//! and records how long each stage took.

use crate::carve::{CarveError, Carver, Hull};
use crate::silhouette::{BackgroundModel, Segmenter, Silhouette, SilhouetteError};
use rayon::prelude::*;
use std::time::Instant;
use voxcap_core::config::{CarveConfig, SilhouetteConfig, Volume};
use voxcap_core::rig::Rig;
use voxcap_core::session::{SessionError, SessionReader};

#[derive(Debug, thiserror::Error)]
pub enum ReconstructError {
    #[error(transparent)]
    Silhouette(#[from] SilhouetteError),
    #[error(transparent)]
    Carve(#[from] CarveError),
    #[error(transparent)]
    Session(#[from] SessionError),
    #[error("{0}")]
    Input(String),
    /// Too few cameras delivered a frame to carve (`carve.min_cameras`).
    #[error("frames from {present} cameras; carving needs {needed} (carve.min_cameras)")]
    TooFewCameras { present: usize, needed: usize },
}

/// Stage times of the last frameset, ms.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ReconstructTiming {
    pub silhouette_ms: f64,
    pub carve_ms: f64,
}

/// One camera's segmentation job: (index, ((segmenter, output), frame)).
type SegJob<'a, 'b> = (
    usize,
    (
        (&'a mut Segmenter, &'a mut Silhouette),
        &'b Option<&'b [u8]>,
    ),
);

/// Silhouettes and carving for a rig.
pub struct Reconstructor {
    cfg: SilhouetteConfig,
    background: BackgroundModel,
    segmenters: Vec<Segmenter>,
    silhouettes: Vec<Silhouette>,
    carver: Carver,
    min_cameras: usize,
    pub hull: Hull,
    pub timing: ReconstructTiming,
    /// Run segmentation and carving on the rayon pool (else on this thread).
    pub parallel: bool,
}

impl Reconstructor {
    pub fn new(
        rig: &Rig,
        volume: &Volume,
        sil: &SilhouetteConfig,
        carve: &CarveConfig,
        background: BackgroundModel,
    ) -> Result<Self, ReconstructError> {
        if background.cams.len() != rig.cameras.len() {
            return Err(ReconstructError::Input(format!(
                "background model has {} cameras, the rig {}",
                background.cams.len(),
                rig.cameras.len()
            )));
        }
        for (c, (b, cam)) in background.cams.iter().zip(&rig.cameras).enumerate() {
            if (b.width, b.height) != (cam.width() as usize, cam.height() as usize) {
                return Err(ReconstructError::Input(format!(
                    "camera {c} ({}): background is {}x{}, the camera {}x{}",
                    cam.id,
                    b.width,
                    b.height,
                    cam.width(),
                    cam.height()
                )));
            }
        }
        let carver = Carver::from_config(&rig.cameras, volume, carve)?;
        let silhouettes = background
            .cams
            .iter()
            .map(|b| Silhouette::new(b.width, b.height))
            .collect();
        Ok(Self {
            cfg: sil.clone(),
            segmenters: (0..rig.cameras.len()).map(|_| Segmenter::new()).collect(),
            silhouettes,
            background,
            carver,
            min_cameras: carve.min_cameras_of(rig.cameras.len()),
            hull: Hull::default(),
            timing: ReconstructTiming::default(),
            parallel: true,
        })
    }

    pub fn carver(&self) -> &Carver {
        &self.carver
    }

    /// Framesets with fewer cameras are not carved.
    pub fn set_min_cameras(&mut self, n: usize) {
        self.min_cameras = n.max(1);
    }

    /// Replaces the carver (another rule or volume for the same rig).
    pub fn set_carver(&mut self, carver: Carver) {
        self.carver = carver;
    }

    pub fn silhouettes(&self) -> &[Silhouette] {
        &self.silhouettes
    }

    /// Segments and carves one frameset; `frames[c]` is `None` for a missing camera.
    pub fn process(&mut self, frames: &[Option<&[u8]>]) -> Result<&Hull, ReconstructError> {
        if frames.len() != self.silhouettes.len() {
            return Err(ReconstructError::Input(format!(
                "{} frames for {} cameras",
                frames.len(),
                self.silhouettes.len()
            )));
        }
        let present = frames.iter().filter(|f| f.is_some()).count();
        if present < self.min_cameras {
            return Err(ReconstructError::TooFewCameras {
                present,
                needed: self.min_cameras,
            });
        }
        let t0 = Instant::now();
        let cfg = &self.cfg;
        let bg = &self.background;
        let work = |(c, ((seg, sil), f)): SegJob| -> Result<(), SilhouetteError> {
            match f {
                Some(px) => seg.segment(&bg.cams[c], px, cfg, c, sil),
                None => Ok(()),
            }
        };
        if self.parallel {
            self.segmenters
                .par_iter_mut()
                .zip(self.silhouettes.par_iter_mut())
                .zip(frames.par_iter())
                .enumerate()
                .try_for_each(work)?;
        } else {
            self.segmenters
                .iter_mut()
                .zip(self.silhouettes.iter_mut())
                .zip(frames.iter())
                .enumerate()
                .try_for_each(work)?;
        }
        let t1 = Instant::now();
        let refs: Vec<Option<&Silhouette>> = self
            .silhouettes
            .iter()
            .zip(frames)
            .map(|(s, f)| f.map(|_| s))
            .collect();
        if self.parallel {
            self.carver.carve(&refs, &mut self.hull)?;
        } else {
            self.carver.carve_serial(&refs, &mut self.hull)?;
        }
        let t2 = Instant::now();
        self.timing = ReconstructTiming {
            silhouette_ms: (t1 - t0).as_secs_f64() * 1e3,
            carve_ms: (t2 - t1).as_secs_f64() * 1e3,
        };
        Ok(&self.hull)
    }
}

/// Learns the background from a session's empty-room framesets (the first
/// `background_framesets`, at most `cfg.background_frames` of them).
pub fn background_from_session(
    r: &SessionReader,
    cfg: &SilhouetteConfig,
) -> Result<BackgroundModel, ReconstructError> {
    let k = (r.manifest().background_framesets as usize)
        .min(cfg.background_frames)
        .min(r.len());
    if k == 0 {
        return Err(ReconstructError::Input(format!(
            "{}: the session has no empty-room framesets (background_framesets = 0) to learn the background from",
            r.dir().display()
        )));
    }
    let rig = r.rig();
    let n = rig.cameras.len();
    let mut frames: Vec<Vec<Vec<u8>>> = vec![Vec::with_capacity(k); n];
    let mut scratch = Vec::new();
    for i in 0..k {
        for (c, f) in frames.iter_mut().enumerate() {
            let mut buf = Vec::new();
            if r.read_frame(i, c as u16, &mut scratch, &mut buf)? {
                f.push(buf);
            }
        }
    }
    let sizes: Vec<(usize, usize)> = rig
        .cameras
        .iter()
        .map(|c| (c.width() as usize, c.height() as usize))
        .collect();
    let refs: Vec<Vec<&[u8]>> = frames
        .iter()
        .map(|v| v.iter().map(|x| x.as_slice()).collect())
        .collect();
    Ok(BackgroundModel::learn(&sizes, &refs, cfg)?)
}
