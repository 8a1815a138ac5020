//! BVH import on the real CMU files shipped in tests/data/motions, and on
//! the common (Mixamo-style) naming through its built-in map and a map file.

use simcams::motion::{self, BvhOptions, builtin, timeline};
use std::path::{Path, PathBuf};
use voxcap_core::config::{RawVolume, Volume};
use voxcap_core::skeleton::Joint;

fn data(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/data")
        .join(p)
}

fn volume() -> Volume {
    Volume::validate(&RawVolume::default(), Path::new("-")).unwrap()
}

#[test]
fn cmu_files_import_with_constant_bones_and_grounded_feet() {
    for name in ["131_01.bvh", "131_03.bvh"] {
        let imp = motion::load_bvh(
            &data(&format!("motions/{name}")),
            30.0,
            &BvhOptions::default(),
        )
        .unwrap();
        assert_eq!(imp.map_name, "cmu-cgspeed", "{name}");
        assert_eq!(
            imp.unit_mm, 56.444,
            "{name}: unit guessed from the leg length"
        );
        let m = &imp.motion;
        // 994 / 1102 frames at 120 fps resampled to 30 fps.
        let expect = if name == "131_01.bvh" { 249 } else { 276 };
        assert_eq!(m.frames.len(), expect, "{name}");
        // Bones that are one rigid BVH segment keep their length from the raw FK, within 1 mm.
        for j in [
            Joint::LKnee,
            Joint::LAnkle,
            Joint::LFoot,
            Joint::RKnee,
            Joint::RAnkle,
            Joint::RFoot,
            Joint::LElbow,
            Joint::LHand,
            Joint::RElbow,
            Joint::RHand,
            Joint::LHip,
            Joint::RHip,
            Joint::LShoulder,
            Joint::RShoulder,
        ] {
            let ls: Vec<f64> = imp.raw.iter().map(|p| p.bone_length(j)).collect();
            let (lo, hi) = ls
                .iter()
                .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
            assert!(
                hi - lo < 1.0,
                "{name}: raw {j:?} length varies {lo:.2}..{hi:.2} mm"
            );
        }
        // After retargeting to the paper's skeleton every bone is fixed.
        for p in &m.frames {
            for j in Joint::ALL.into_iter().skip(1) {
                assert!((p.bone_length(j) - m.lengths.get(j)).abs() < 1e-6);
            }
        }
        // ... and joints moved little (only the spine and neck chains flex).
        // The spine (root → breast) flexes by up to 45 mm in these clips, which the paper's
        // one-piece torso cannot express: the retargeted upper body moves by less than that.
        assert!(
            imp.retarget_max_mm < 50.0,
            "{name}: retargeting moved a joint {:.1} mm",
            imp.retarget_max_mm
        );
        // Plausible human: thigh 350-500 mm, shank 350-500 mm, upper arm 230-350 mm.
        let l = m.lengths;
        assert!(
            (350.0..500.0).contains(&l.get(Joint::LKnee)),
            "thigh {}",
            l.get(Joint::LKnee)
        );
        assert!(
            (350.0..500.0).contains(&l.get(Joint::LAnkle)),
            "shank {}",
            l.get(Joint::LAnkle)
        );
        assert!(
            (230.0..350.0).contains(&l.get(Joint::LElbow)),
            "upper arm {}",
            l.get(Joint::LElbow)
        );
        // Placed in the volume: feet on the floor during the motion.
        let (frames, placement) = timeline::person_frames(m, &volume(), 300).unwrap();
        let mut grounded = 0;
        for p in &frames {
            let lowest = [
                p.get(Joint::LFoot).z - builtin::FOOT_BALL_Z_MM,
                p.get(Joint::RFoot).z - builtin::FOOT_BALL_Z_MM,
                p.get(Joint::LAnkle).z - 85.0,
                p.get(Joint::RAnkle).z - 85.0,
            ]
            .into_iter()
            .fold(f64::MAX, f64::min);
            assert!(
                lowest > -40.0,
                "{name}: a foot sinks {lowest:.0} mm into the floor"
            );
            if lowest < 50.0 {
                grounded += 1;
            }
            for q in &p.0 {
                assert!(
                    q.x > -1000.0 && q.x < 1000.0 && q.y > -1000.0 && q.y < 1000.0,
                    "{name}: leaves the volume"
                );
            }
        }
        let hop = name == "131_03.bvh";
        let need = if hop { 0.85 } else { 0.98 };
        assert!(
            grounded as f64 >= need * frames.len() as f64,
            "{name}: only {grounded}/{} frames touch the floor",
            frames.len()
        );
        eprintln!(
            "{name}: {} frames, retarget max {:.1} mm, travel scale {:.2}, rotation {:.0}°",
            m.frames.len(),
            imp.retarget_max_mm,
            placement.travel_scale,
            placement.rotation_deg
        );
    }
}

const COMMON: &str = "HIERARCHY
ROOT Hips
{
  OFFSET 0 95 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT LeftUpLeg
  {
    OFFSET 9 -2 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT LeftLeg { OFFSET 0 -42 0 CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT LeftFoot { OFFSET 0 -41 0 CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT LeftToeBase { OFFSET 0 -5 13 CHANNELS 3 Zrotation Xrotation Yrotation End Site { OFFSET 0 0 5 } } } }
  }
  JOINT RightUpLeg
  {
    OFFSET -9 -2 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT RightLeg { OFFSET 0 -42 0 CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT RightFoot { OFFSET 0 -41 0 CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT RightToeBase { OFFSET 0 -5 13 CHANNELS 3 Zrotation Xrotation Yrotation End Site { OFFSET 0 0 5 } } } }
  }
  JOINT Spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Spine1 { OFFSET 0 38 0 CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT Neck { OFFSET 0 8 0 CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT Head { OFFSET 0 10 0 CHANNELS 3 Zrotation Xrotation Yrotation End Site { OFFSET 0 18 0 } } }
      JOINT LeftShoulder { OFFSET 4 6 0 CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT LeftArm { OFFSET 14 0 0 CHANNELS 3 Zrotation Xrotation Yrotation
          JOINT LeftForeArm { OFFSET 29 0 0 CHANNELS 3 Zrotation Xrotation Yrotation
            JOINT LeftHand { OFFSET 25 0 0 CHANNELS 3 Zrotation Xrotation Yrotation End Site { OFFSET 8 0 0 } } } } }
      JOINT RightShoulder { OFFSET -4 6 0 CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT RightArm { OFFSET -14 0 0 CHANNELS 3 Zrotation Xrotation Yrotation
          JOINT RightForeArm { OFFSET -29 0 0 CHANNELS 3 Zrotation Xrotation Yrotation
            JOINT RightHand { OFFSET -25 0 0 CHANNELS 3 Zrotation Xrotation Yrotation End Site { OFFSET -8 0 0 } } } } }
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
";

fn common_bvh() -> String {
    // 6 root channels + 20 joints with 3 rotations each.
    let n_channels = 6 + 3 * 20;
    let mut s = COMMON.to_string();
    for f in 0..3 {
        let mut vals = vec![0.0f64; n_channels];
        vals[2] = f as f64 * 5.0; // walk forward along +Z
        vals[6 + 3 * 13] = 30.0 * f as f64; // LeftArm (13th joint): raise about Z
        s.push_str(
            &vals
                .iter()
                .map(|v| format!("{v}"))
                .collect::<Vec<_>>()
                .join(" "),
        );
        s.push('\n');
    }
    s
}

#[test]
fn common_naming_is_detected_and_map_files_work() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("common.bvh");
    std::fs::write(&p, common_bvh()).unwrap();
    let imp = motion::load_bvh(&p, 30.0, &BvhOptions::default()).unwrap();
    assert_eq!(imp.map_name, "common");
    assert_eq!(imp.unit_mm, 10.0, "centimetres guessed from an 83 cm leg");
    let f0 = imp.motion.frames[0];
    // Y-up cm file → Z-up mm: the head is above the root, the left hip on +X.
    assert!(f0.get(Joint::Head).z > f0.get(Joint::Root).z + 500.0);
    assert!((f0.get(Joint::LHip).x - 90.0).abs() < 1e-6);
    assert!(
        (f0.get(Joint::Root).z - 930.0).abs() < 1e-6,
        "{}",
        f0.get(Joint::Root)
    );
    // The same through an explicit map file.
    let map = dir.path().join("map.toml");
    let mut text = String::from("name = \"mine\"\n[joints]\n");
    for (j, src) in simcams::motion::map::BUILTIN[2].1 {
        let v = if let Some((a, b)) = src.split_once('+') {
            format!("{{ mid = [\"{a}\", \"{b}\"] }}")
        } else if let Some((a, b)) = src.split_once('>') {
            format!(
                "{{ lerp = [\"{a}\", \"{}\", 0.5] }}",
                b.split('|').nth(1).unwrap_or(b)
            )
        } else {
            format!("\"{src}\"")
        };
        text.push_str(&format!("{j} = {v}\n"));
    }
    std::fs::write(&map, &text).unwrap();
    let m = simcams::motion::map::JointMap::from_toml(&map).unwrap();
    let imp2 = motion::load_bvh(
        &p,
        30.0,
        &BvhOptions {
            map: Some(m),
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(imp2.map_name, "mine");
    assert_eq!(imp2.motion.frames[2], imp.motion.frames[2]);
    // A map file with a typo names the key.
    std::fs::write(&map, text.replace("l_knee =", "l_kne =")).unwrap();
    let e = simcams::motion::map::JointMap::from_toml(&map).unwrap_err();
    assert!(e.contains("l_knee"), "{e}");
}

#[test]
fn bad_bvh_reports_the_line_and_never_panics() {
    let text = std::fs::read_to_string(data("motions/131_01.bvh")).unwrap();
    let bad = text.replacen(
        "OFFSET 2.49329 -6.85026 0.00000",
        "OFFSET 2.49329 x 0.00000",
        1,
    );
    let e = simcams::motion::bvh::Bvh::parse(&bad, "131_01.bvh").unwrap_err();
    assert_eq!(e.line, 16);
    // Every prefix of the file is either valid or a clean error.
    for cut in (0..text.len().min(8000)).step_by(37) {
        let _ = simcams::motion::bvh::Bvh::parse(&text[..cut], "cut");
    }
}
