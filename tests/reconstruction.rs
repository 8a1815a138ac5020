//! Reconstruction on rendered sessions: silhouettes against the renderer's
//! true masks, and the carved hull against the true body surface.

mod common;

use glam::Vec3;
use simcams::render::RenderSettings;
use simcams::render::body::{BodyShape, Part, Shape, body_parts};
use simcams::session::{RenderJob, render_session};
use std::path::Path;
use voxcap::carve::{CarveRule, Carver};
use voxcap::reconstruct::{ReconstructError, Reconstructor, background_from_session};
use voxcap::silhouette::iou;
use voxcap_core::config::{Config, SilhouetteConfig};
use voxcap_core::rig::Rig;
use voxcap_core::session::{Codec, SessionReader};

fn rig(name: &str) -> Rig {
    Rig::load(
        &Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config/rigs")
            .join(name),
    )
    .unwrap()
}

/// Points on the surfaces of the body parts, about every 8 mm.
fn surface_samples(parts: &[Part]) -> Vec<Vec3> {
    let mut out = Vec::new();
    for p in parts {
        let scale = p
            .linear
            .x_axis
            .length()
            .max(p.linear.y_axis.length())
            .max(p.linear.z_axis.length());
        let n = ((scale / 8.0).ceil() as usize).clamp(6, 60);
        match p.shape {
            Shape::Ellipsoid => {
                for a in 0..n {
                    let th = std::f32::consts::PI * (a as f32 + 0.5) / n as f32;
                    for b in 0..2 * n {
                        let ph = std::f32::consts::PI * b as f32 / n as f32;
                        let q = Vec3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos());
                        out.push(p.linear * q + p.origin);
                    }
                }
            }
            Shape::Cone { k } => {
                for a in 0..=n {
                    let z = a as f32 / n as f32;
                    for b in 0..2 * n {
                        let ph = std::f32::consts::PI * b as f32 / n as f32;
                        let r = 1.0 + k * z;
                        out.push(p.linear * Vec3::new(r * ph.cos(), r * ph.sin(), z) + p.origin);
                    }
                }
            }
        }
    }
    out
}

struct Outcome {
    mean_iou: f64,
    min_iou: f64,
    inside: f64,
    surface_voxels: f64,
}

fn run(
    rig_name: &str,
    motion: &str,
    frames: usize,
    settings: RenderSettings,
    sil_cfg: SilhouetteConfig,
    rule: CarveRule,
) -> Outcome {
    let dir = tempfile::tempdir().unwrap();
    let rig = rig(rig_name);
    let volume = Config::embedded().volume;
    let job = RenderJob {
        motion: motion.into(),
        frames,
        background_frames: 10,
        masks: true,
        codec: Codec::Raw,
        settings,
        volume,
    };
    let s = dir.path().join("s");
    render_session(&rig, &job, &s).unwrap();
    let r = SessionReader::open(&s).unwrap();
    let n = rig.cameras.len();
    let bg = background_from_session(&r, &sil_cfg).unwrap();
    let carve_cfg = voxcap_core::config::CarveConfig::default();
    let mut rec = Reconstructor::new(&rig, &volume, &sil_cfg, &carve_cfg, bg).unwrap();
    // The rule under test, not the config default.
    rec.set_carver(Carver::with_rule(&rig.cameras, &volume, 32, 0, rule).unwrap());
    let (mut scratch, mut buf) = (Vec::new(), Vec::new());
    let mut frames: Vec<Vec<u8>> = vec![Vec::new(); n];
    let truth = r.read_truth().unwrap();
    let (mut ious, mut inside, mut total, mut surf) = (Vec::new(), 0usize, 0usize, 0usize);
    let mut parts = Vec::new();
    for t in &truth {
        let i = r.index().iter().position(|f| f.pulse == t.pulse).unwrap();
        for (c, f) in frames.iter_mut().enumerate() {
            r.read_frame(i, c as u16, &mut scratch, f).unwrap();
        }
        let refs: Vec<Option<&[u8]>> = frames.iter().map(|f| Some(f.as_slice())).collect();
        rec.process(&refs).unwrap();
        for (c, sil) in rec.silhouettes().iter().enumerate() {
            r.read_mask(t.pulse, c as u16, &mut scratch, &mut buf)
                .unwrap();
            ious.push(iou(&sil.mask, &buf));
        }
        let hull = &rec.hull;
        surf += hull.surface_count();
        body_parts(&t.joints, &BodyShape::default(), &mut parts);
        for p in surface_samples(&parts) {
            let p = p.as_dvec3();
            if p.z < 3.0 {
                continue; // the soles touch the floor, the volume starts there
            }
            let Some(v) = rec.carver().grid.voxel_of(p) else {
                continue;
            };
            total += 1;
            inside += hull.is_occupied(v) as usize;
        }
    }
    Outcome {
        mean_iou: ious.iter().sum::<f64>() / ious.len() as f64,
        min_iou: ious.iter().cloned().fold(1.0, f64::min),
        inside: inside as f64 / total as f64,
        surface_voxels: surf as f64 / truth.len() as f64,
    }
}

#[test]
fn paper16_silhouettes_and_hull() {
    for motion in ["builtin:arms", "builtin:walk"] {
        let o = run(
            "paper16.toml",
            motion,
            24,
            RenderSettings::default(),
            SilhouetteConfig::default(),
            CarveRule::Footprint { margin_px: 0.5 },
        );
        eprintln!(
            "paper16 {motion}: silhouette IoU mean {:.4} min {:.4}; body surface in hull {:.4}; {:.0} surface voxels",
            o.mean_iou, o.min_iou, o.inside, o.surface_voxels
        );
        assert!(o.mean_iou >= 0.97, "{motion}: mean IoU {:.4}", o.mean_iou);
        assert!(
            o.inside >= 0.995,
            "{motion}: only {:.4} of the body surface is inside the hull",
            o.inside
        );
    }
}

#[test]
fn shadows_need_suppression() {
    let shadow = RenderSettings {
        shadow: true,
        ..Default::default()
    };
    let plain = run(
        "lab8.toml",
        "builtin:walk",
        20,
        shadow.clone(),
        SilhouetteConfig::default(),
        CarveRule::Centre,
    );
    let suppressed = run(
        "lab8.toml",
        "builtin:walk",
        20,
        shadow,
        SilhouetteConfig {
            shadow_suppression: true,
            ..Default::default()
        },
        CarveRule::Centre,
    );
    eprintln!(
        "lab8 with a cast shadow: IoU {:.4} plain, {:.4} with suppression",
        plain.mean_iou, suppressed.mean_iou
    );
    assert!(suppressed.mean_iou > plain.mean_iou + 0.02);
    assert!(suppressed.mean_iou >= 0.95);
}

/// A frameset with frames from fewer cameras than `carve.min_cameras`
/// (default three quarters of the rig) is refused with a clear error rather
/// than carved into a hull of mostly phantom volume.
#[test]
fn too_few_cameras_are_not_carved() {
    let dir = tempfile::tempdir().unwrap();
    let rig = rig("lab8.toml");
    let mut volume = Config::embedded().volume;
    volume.voxel_mm = 20.0;
    let s = dir.path().join("s");
    common::render(&rig, "builtin:walk", 2, volume, &s);
    let r = SessionReader::open(&s).unwrap();
    let sil_cfg = SilhouetteConfig::default();
    let bg = background_from_session(&r, &sil_cfg).unwrap();
    let mut carve_cfg = voxcap_core::config::CarveConfig::default();
    assert_eq!(carve_cfg.min_cameras_of(8), 6);
    let mut rec = Reconstructor::new(&rig, &volume, &sil_cfg, &carve_cfg, bg.clone()).unwrap();
    let scratch = &mut Vec::new();
    let frames: Vec<Vec<u8>> = (0..8)
        .map(|c| {
            let mut f = Vec::new();
            r.read_frame(r.len() - 1, c, scratch, &mut f).unwrap();
            f
        })
        .collect();
    let with = |k: usize| -> Vec<Option<&[u8]>> {
        frames
            .iter()
            .enumerate()
            .map(|(c, f)| (c < k).then_some(f.as_slice()))
            .collect()
    };
    match rec.process(&with(5)) {
        Err(ReconstructError::TooFewCameras { present, needed }) => {
            assert_eq!((present, needed), (5, 6));
        }
        other => panic!(
            "5 of 8 cameras carved: {:?}",
            other.map(|h| h.surface_count())
        ),
    }
    assert!(rec.process(&with(6)).unwrap().surface_count() > 100);
    carve_cfg.min_cameras = Some(8);
    let mut rec = Reconstructor::new(&rig, &volume, &sil_cfg, &carve_cfg, bg).unwrap();
    let e = rec.process(&with(7)).unwrap_err();
    assert!(e.to_string().contains("carve.min_cameras"), "{e}");
}

/// The CMU crouch through paper16: the shaded underside of the head
/// against the dark floor falls under the threshold in a camera looking
/// down on it (camera 9 at pulse 140), and the hole carves a tunnel through
/// the torso. The hysteresis keeps it (see `silhouette.hysteresis`): the
/// masks come nearer the true ones and more of the body's surface stays
/// inside the hull.
#[test]
fn hysteresis_keeps_the_low_contrast_head_in_the_silhouettes() {
    let motion = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/motions/131_01.bvh");
    let outcome = |hysteresis: f32| {
        run(
            "paper16.toml",
            motion,
            170,
            RenderSettings::default(),
            SilhouetteConfig {
                hysteresis,
                ..Default::default()
            },
            CarveRule::Footprint { margin_px: 0.5 },
        )
    };
    let (plain, kept) = (outcome(0.0), outcome(0.8));
    eprintln!(
        "CMU 131_01 through paper16, 170 framesets: silhouette IoU mean {:.5} → {:.5}, \
         min {:.5} → {:.5}; body surface in the hull {:.5} → {:.5}; {:.0} → {:.0} surface voxels",
        plain.mean_iou,
        kept.mean_iou,
        plain.min_iou,
        kept.min_iou,
        plain.inside,
        kept.inside,
        plain.surface_voxels,
        kept.surface_voxels
    );
    assert!(kept.mean_iou > plain.mean_iou, "IoU fell");
    assert!(kept.min_iou > plain.min_iou, "the worst mask got worse");
    assert!(
        kept.inside > plain.inside,
        "less of the body is inside the hull"
    );
    assert!(
        kept.inside >= 0.997,
        "{:.5} of the body inside",
        kept.inside
    );
}
