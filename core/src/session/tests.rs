use super::*;
use crate::geometry::{Camera, Distortion, Intrinsics};
use crate::rig::{Rig, RigFile};
use crate::skeleton::JointPositions;
use glam::DVec3;
use proptest::prelude::*;
use std::path::Path;

fn rig(n: usize, w: u32, h: u32) -> Rig {
    let intr = Intrinsics {
        width: w,
        height: h,
        fx: 100.0,
        fy: 100.0,
        cx: w as f64 / 2.0,
        cy: h as f64 / 2.0,
        skew: 0.0,
        distortion: Distortion::NONE,
    };
    Rig {
        name: "t".into(),
        rate_hz: 30.0,
        cameras: (0..n)
            .map(|i| {
                let a = i as f64;
                Camera::look_at(
                    format!("c{i}"),
                    intr,
                    DVec3::new(3000.0 * a.cos(), 3000.0 * a.sin(), 2000.0),
                    DVec3::ZERO,
                )
            })
            .collect(),
    }
}

fn manifest(rig: &Rig, codec: Codec, truth: bool) -> Manifest {
    Manifest {
        format: FORMAT_NAME.into(),
        version: FORMAT_VERSION,
        created_unix_ms: 0,
        rig: RigFile::from_rig(rig),
        pixel_format: PixelFormat::Mono8,
        codec,
        background_framesets: 1,
        framesets: None,
        truth,
        masks: false,
        source: Source {
            kind: "synthetic".into(),
            detail: serde_json::json!({"test": true}),
        },
    }
}

fn image(seed: u64, w: u32, h: u32) -> Vec<u8> {
    let mut rng = crate::rng::Rng::new(seed);
    (0..w * h)
        .map(|i| ((i % w) as u8).wrapping_add((rng.next_u32() % 7) as u8))
        .collect()
}

/// Writes `n` framesets of 3 cameras (camera 2 missing in frameset 2).
fn write_session(dir: &Path, codec: Codec, n: u64) -> Vec<Vec<Vec<u8>>> {
    let r = rig(3, 32, 24);
    let mut w = SessionWriter::create(dir, manifest(&r, codec, true)).unwrap();
    let mut all = Vec::new();
    for p in 0..n {
        let imgs: Vec<Vec<u8>> = (0..3).map(|c| image(p * 10 + c, 32, 24)).collect();
        let frames: Vec<FrameRef> = imgs
            .iter()
            .enumerate()
            .filter(|(c, _)| !(p == 2 && *c == 2))
            .map(|(c, px)| FrameRef {
                camera: c as u16,
                frame_counter: p + 100,
                camera_timestamp_us: p as i64 * 33_333 + c as i64,
                arrival_us: p as i64 * 33_333 + 5000,
                width: 32,
                height: 24,
                pixels: px,
            })
            .collect();
        w.write_frameset(p + 1, p as i64 * 33_333, &frames).unwrap();
        w.write_truth(&TruthRecord {
            pulse: p + 1,
            joints: JointPositions::default().translated(DVec3::splat(p as f64)),
        })
        .unwrap();
        all.push(imgs);
    }
    w.finish().unwrap();
    all
}

#[test]
fn round_trip_raw_and_png() {
    for codec in [Codec::Raw, Codec::Png] {
        let dir = tempfile::tempdir().unwrap();
        let s = dir.path().join("s");
        let imgs = write_session(&s, codec, 4);
        let r = SessionReader::open(&s).unwrap();
        assert_eq!(r.len(), 4);
        assert_eq!(r.manifest().framesets, Some(4));
        assert!(r.truncation().is_none());
        let (mut scratch, mut out) = (Vec::new(), Vec::new());
        for (i, fs) in r.index().iter().enumerate() {
            assert_eq!(fs.pulse, i as u64 + 1);
            assert_eq!(fs.is_complete(), i != 2);
            assert_eq!(fs.is_background(), i == 0);
            for c in 0..3u16 {
                let present = r.read_frame(i, c, &mut scratch, &mut out).unwrap();
                assert_eq!(present, !(i == 2 && c == 2));
                if present {
                    assert_eq!(out, imgs[i][c as usize], "codec {codec:?} fs {i} cam {c}");
                }
            }
            assert_eq!(fs.frames[0].frame_counter, i as u64 + 100);
        }
        let truth = r.read_truth().unwrap();
        assert_eq!(truth.len(), 4);
        assert_eq!(
            truth[3].joints.get(crate::skeleton::Joint::Head),
            DVec3::splat(3.0)
        );
    }
}

#[test]
fn truncated_session_reads_back_to_last_complete_frameset() {
    let dir = tempfile::tempdir().unwrap();
    let s = dir.path().join("s");
    write_session(&s, Codec::Png, 5);
    let frames = std::fs::read(s.join(FRAMES_FILE)).unwrap();
    // Record boundaries.
    let full = SessionReader::open(&s).unwrap();
    let mut ends: Vec<u64> = full.index().iter().skip(1).map(|f| f.offset).collect();
    ends.push(frames.len() as u64);
    drop(full);
    // Simulate a crash: the manifest still says "framesets": null.
    let m = std::fs::read_to_string(s.join(MANIFEST_FILE))
        .unwrap()
        .replace("\"framesets\": 5", "\"framesets\": null");
    std::fs::write(s.join(MANIFEST_FILE), m).unwrap();
    for cut in [16usize, 17, 60, 200, frames.len() / 2, frames.len() - 1] {
        std::fs::write(s.join(FRAMES_FILE), &frames[..cut]).unwrap();
        let r = SessionReader::open(&s).unwrap();
        let expect = ends.iter().filter(|e| **e <= cut as u64).count();
        assert_eq!(r.len(), expect, "cut at {cut}");
        let at_boundary = cut == 16 || ends.contains(&(cut as u64));
        assert_eq!(r.truncation().is_some(), !at_boundary, "cut at {cut}");
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for i in 0..r.len() {
            r.read_frame(i, 0, &mut a, &mut b).unwrap();
        }
    }
}

#[test]
fn corruption_is_reported_with_offset() {
    let dir = tempfile::tempdir().unwrap();
    let s = dir.path().join("s");
    write_session(&s, Codec::Raw, 3);
    let mut frames = std::fs::read(s.join(FRAMES_FILE)).unwrap();
    let r = SessionReader::open(&s).unwrap();
    let second = r.index()[1].offset as usize;
    let payload = r.index()[1].frames[0].payload_offset as usize;
    drop(r);
    // A flipped pixel: found when the frame is read.
    frames[payload + 5] ^= 0xff;
    std::fs::write(s.join(FRAMES_FILE), &frames).unwrap();
    let r = SessionReader::open(&s).unwrap();
    let (mut a, mut b) = (Vec::new(), Vec::new());
    let e = r.read_frame(1, 0, &mut a, &mut b).unwrap_err();
    match e {
        SessionError::Corrupt { offset, .. } => assert_eq!(offset as usize, payload),
        other => panic!("{other}"),
    }
    frames[payload + 5] ^= 0xff;
    // A damaged header in the middle: an error at open, naming the record.
    frames[second + 9] ^= 0x01;
    std::fs::write(s.join(FRAMES_FILE), &frames).unwrap();
    let e = SessionReader::open(&s)
        .err()
        .expect("corrupt header must fail");
    let text = e.to_string();
    assert!(
        text.contains("frames.vxs") && text.contains(&format!("byte {second}")),
        "{text}"
    );
}

#[test]
fn bad_manifest_names_the_line() {
    let dir = tempfile::tempdir().unwrap();
    let s = dir.path().join("s");
    write_session(&s, Codec::Raw, 1);
    let m = std::fs::read_to_string(s.join(MANIFEST_FILE))
        .unwrap()
        .replace("\"version\": 1", "\"version\": \"one\"");
    std::fs::write(s.join(MANIFEST_FILE), m).unwrap();
    let e = SessionReader::open(&s).err().unwrap().to_string();
    assert!(e.contains("session.json") && e.contains("line"), "{e}");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, .. ProptestConfig::default() })]
    /// Arbitrary damage to a frame file never panics the reader.
    #[test]
    fn reader_survives_arbitrary_damage(edits in proptest::collection::vec((0usize..4000, any::<u8>()), 1..8), cut in 0usize..5000) {
        let dir = tempfile::tempdir().unwrap();
        let s = dir.path().join("s");
        write_session(&s, Codec::Png, 2);
        let mut frames = std::fs::read(s.join(FRAMES_FILE)).unwrap();
        for (pos, val) in edits {
            if pos < frames.len() { frames[pos] = val; }
        }
        frames.truncate(cut.min(frames.len()));
        std::fs::write(s.join(FRAMES_FILE), &frames).unwrap();
        let m = std::fs::read_to_string(s.join(MANIFEST_FILE)).unwrap().replace("\"framesets\": 2", "\"framesets\": null");
        std::fs::write(s.join(MANIFEST_FILE), m).unwrap();
        if let Ok(r) = SessionReader::open(&s) {
            let (mut a, mut b) = (Vec::new(), Vec::new());
            for i in 0..r.len() {
                for c in 0..3 {
                    let _ = r.read_frame(i, c, &mut a, &mut b);
                }
            }
        }
    }
}
