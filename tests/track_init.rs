//! Automatic initialisation: the T-pose at the start of rendered sessions is
//! measured into a body profile and a first pose close to the truth.

mod common;

use std::path::Path;
use voxcap::reconstruct::{Reconstructor, background_from_session};
use voxcap::track::init::fit_tpose;
use voxcap_core::config::Config;
use voxcap_core::rig::Rig;
use voxcap_core::session::SessionReader;
use voxcap_core::skeleton::Joint;

fn tpose_errors(rig: &str, motion: &str) -> (Vec<(Joint, f64)>, voxcap::track::init::TPoseFit) {
    let dir = tempfile::tempdir().unwrap();
    let rig = Rig::load(
        &Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config/rigs")
            .join(rig),
    )
    .unwrap();
    let cfg = Config::embedded();
    let s = dir.path().join("s");
    common::render(&rig, motion, 3, cfg.volume, &s);
    let r = SessionReader::open(&s).unwrap();
    let bg = background_from_session(&r, &cfg.raw.silhouette).unwrap();
    let mut rec =
        Reconstructor::new(&rig, &cfg.volume, &cfg.raw.silhouette, &cfg.raw.carve, bg).unwrap();
    let (mut scratch, mut bufs) = (Vec::new(), vec![Vec::new(); rig.cameras.len()]);
    for (c, b) in bufs.iter_mut().enumerate() {
        r.read_frame(10, c as u16, &mut scratch, b).unwrap();
    }
    let frames: Vec<Option<&[u8]>> = bufs.iter().map(|b| Some(b.as_slice())).collect();
    rec.process(&frames).unwrap();
    let fit = fit_tpose(&rec.hull, cfg.volume.voxel_mm).unwrap();
    let truth = &r.read_truth().unwrap()[0].joints;
    let errs = Joint::ALL
        .iter()
        .map(|j| (*j, (fit.joints.get(*j) - truth.get(*j)).length()))
        .collect();
    (errs, fit)
}

#[test]
fn tpose_is_measured_within_centimetres() {
    for (rig, motion) in [
        ("paper16.toml", "builtin:walk"),
        ("paper16.toml", "tests/data/motions/131_03.bvh"),
    ] {
        let motion = if motion.starts_with("tests/") {
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join(motion)
                .display()
                .to_string()
        } else {
            motion.to_string()
        };
        let (errs, fit) = tpose_errors(rig, &motion);
        let mean = errs.iter().map(|e| e.1).sum::<f64>() / errs.len() as f64;
        eprintln!("{motion}: mean {mean:.1} mm, stature {:.0}", fit.stature_mm);
        for (j, e) in &errs {
            eprintln!("  {:<11} {e:6.1}", j.name());
        }
        assert!(mean < 12.0, "{motion}: mean T-pose error {mean:.1} mm");
        // The hips' height comes from where the lower body narrows to the
        // waist; the widest bin alone put the walk's root 53 mm low.
        let root = errs.iter().find(|e| e.0 == Joint::Root).unwrap().1;
        assert!(root < 15.0, "{motion}: root {root:.1} mm off");
    }
}
