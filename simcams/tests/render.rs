//! The renderer and the session writer together: determinism, masks that
//! agree with the ground truth geometry, and the command line.

use glam::DVec2;
use simcams::render::RenderSettings;
use simcams::session::{RenderJob, render_session};
use std::path::Path;
use std::process::Command;
use voxcap_core::config::{RawVolume, Volume};
use voxcap_core::rig::Rig;
use voxcap_core::session::{Codec, SessionReader};
use voxcap_core::skeleton::Joint;

fn volume() -> Volume {
    Volume::validate(&RawVolume::default(), Path::new("-")).unwrap()
}

fn lab8() -> Rig {
    Rig::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/rigs/lab8.toml")).unwrap()
}

fn job(seed: u64) -> RenderJob {
    RenderJob {
        motion: "builtin:arms".into(),
        frames: 6,
        background_frames: 2,
        masks: true,
        codec: Codec::Png,
        settings: RenderSettings {
            seed,
            ..Default::default()
        },
        volume: volume(),
    }
}

#[test]
fn same_seed_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let rig = lab8();
    for (name, seed) in [("a", 7), ("b", 7), ("c", 8)] {
        render_session(&rig, &job(seed), &dir.path().join(name)).unwrap();
    }
    let read = |n: &str, f: &str| std::fs::read(dir.path().join(n).join(f)).unwrap();
    for f in ["frames.vxs", "masks.vxs", "truth.jsonl"] {
        assert!(
            read("a", f) == read("b", f),
            "{f} differs for the same seed"
        );
    }
    assert!(
        read("a", "frames.vxs") != read("c", "frames.vxs"),
        "another seed must change the noise"
    );
    assert!(
        read("a", "masks.vxs") == read("c", "masks.vxs"),
        "the true silhouettes do not depend on the noise"
    );
}

#[test]
fn masks_cover_every_joint_and_background_frames_are_empty() {
    let dir = tempfile::tempdir().unwrap();
    let rig = lab8();
    let s = dir.path().join("s");
    render_session(&rig, &job(1), &s).unwrap();
    let r = SessionReader::open(&s).unwrap();
    assert_eq!(r.len(), 8);
    let truth = r.read_truth().unwrap();
    assert_eq!(truth.len(), 6);
    let (mut a, mut m) = (Vec::new(), Vec::new());
    // Background framesets: empty masks.
    for pulse in [1, 2] {
        for c in 0..rig.cameras.len() as u16 {
            assert!(r.read_mask(pulse, c, &mut a, &mut m).unwrap());
            assert!(m.iter().all(|v| *v == 0), "pulse {pulse} cam {c}");
        }
    }
    // Person framesets: every joint projects inside the silhouette (or onto a pixel next to it).
    for t in &truth {
        for (c, cam) in rig.cameras.iter().enumerate() {
            assert!(r.read_mask(t.pulse, c as u16, &mut a, &mut m).unwrap());
            let w = cam.width() as i64;
            let area = m.iter().filter(|v| **v != 0).count();
            assert!(area > 500, "cam {c}: silhouette of {area} px");
            for j in Joint::ALL {
                let px: DVec2 = cam.project(t.joints.get(j)).unwrap();
                let (u, v) = (px.x.round() as i64, px.y.round() as i64);
                let near =
                    (-1..=1).any(|dv| (-1..=1).any(|du| m[((v + dv) * w + u + du) as usize] != 0));
                assert!(
                    near,
                    "pulse {} cam {c}: {j:?} at {px} is outside the silhouette",
                    t.pulse
                );
            }
        }
    }
}

#[test]
fn command_line_rig_and_render() {
    let dir = tempfile::tempdir().unwrap();
    let exe = env!("CARGO_BIN_EXE_simcams");
    let rig = dir.path().join("ring4.toml");
    let out = Command::new(exe)
        .args([
            "rig",
            "--cameras",
            "4",
            "--width",
            "320",
            "--height",
            "240",
            "--out",
        ])
        .arg(&rig)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let loaded = Rig::load(&rig).unwrap();
    assert_eq!(loaded.cameras.len(), 4);
    assert_eq!(loaded.cameras[0].width(), 320);
    let s = dir.path().join("s");
    let out = Command::new(exe)
        .args([
            "render",
            "--motion",
            "builtin:walk",
            "--frames",
            "3",
            "--background-frames",
            "2",
            "--codec",
            "raw",
            "--rig",
        ])
        .arg(&rig)
        .arg("--out")
        .arg(&s)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r = SessionReader::open(&s).unwrap();
    assert_eq!(r.len(), 5);
    assert_eq!(r.manifest().background_framesets, 2);
    // Bad input is an error with exit code 2, not a panic.
    let out = Command::new(exe)
        .args([
            "render",
            "--motion",
            "builtin:dance",
            "--frames",
            "3",
            "--rig",
        ])
        .arg(&rig)
        .arg("--out")
        .arg(dir.path().join("x"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("builtin:") || err.contains("dance"), "{err}");
    let out = Command::new(exe)
        .args([
            "render",
            "--motion",
            "builtin:walk",
            "--frames",
            "3",
            "--rig",
            "/nonexistent.toml",
            "--out",
        ])
        .arg(dir.path().join("y"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent.toml"));
}
