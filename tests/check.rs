//! `voxcap check` and `voxcap info` run as a user would: the real binary in a
//! temp dir, on good and bad configs and sessions.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn voxcap(args: &[&str], cwd: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_voxcap"))
        .args(args)
        .current_dir(cwd)
        .output()
        .unwrap()
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A temp dir holding a copy of config/ (so relative rig paths resolve).
fn config_dir() -> tempfile::TempDir {
    let d = tempfile::tempdir().unwrap();
    std::fs::create_dir(d.path().join("rigs")).unwrap();
    for r in ["paper16.toml", "lab8.toml"] {
        std::fs::copy(
            repo().join("config/rigs").join(r),
            d.path().join("rigs").join(r),
        )
        .unwrap();
    }
    std::fs::copy(
        repo().join("config/voxcap.toml"),
        d.path().join("voxcap.toml"),
    )
    .unwrap();
    d
}

#[test]
fn example_config_checks_ok() {
    let d = config_dir();
    let o = voxcap(&["check", "--config", "voxcap.toml"], d.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("16 cameras at 30 Hz") && out.contains("400×400×440 voxels"),
        "{out}"
    );
    // No --config: the embedded default.
    let o = voxcap(&["check"], d.path());
    assert!(o.status.success(), "{}", stderr(&o));
}

fn check_bad(edit: impl Fn(&str) -> String, expect: &[&str]) {
    let d = config_dir();
    let text = std::fs::read_to_string(d.path().join("voxcap.toml")).unwrap();
    std::fs::write(d.path().join("voxcap.toml"), edit(&text)).unwrap();
    let o = voxcap(&["check", "--config", "voxcap.toml"], d.path());
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    for x in expect {
        assert!(e.contains(x), "expected {x:?} in: {e}");
    }
    assert!(!e.contains("panicked"), "{e}");
}

#[test]
fn bad_configs_name_file_key_and_value() {
    check_bad(
        |t| t.replace("voxel_mm = 5.0", "voxel_mm = -5.0"),
        &["voxcap.toml", "volume.voxel_mm", "-5"],
    );
    check_bad(
        |t| t.replace("voxel_mm = 5.0", "voxl_mm = 5.0"),
        &["voxcap.toml", "volume.voxl_mm", "did you mean `voxel_mm`"],
    );
    check_bad(
        |t| t.replace("mode = \"triggerbox\"", "mode = \"hardware\""),
        &["trigger.mode", "hardware"],
    );
    check_bad(
        |t| t.replace("mode = \"triggerbox\"", "mode = \"software\""),
        &["voxcap.toml", "simulate.triggerbox", "trigger.mode"],
    );
    check_bad(
        |t| {
            t.replace(
                "min_mm = [-1000.0, -1000.0, 0.0]",
                "min_mm = [-1000.0, -1000.0, 0.0, 7.0]",
            )
        },
        &["volume.min_mm", "4"],
    );
    check_bad(
        |t| t.replace("rigs/paper16.toml", "rigs/missing.toml"),
        &["voxcap.toml", "rig.file", "missing.toml"],
    );
    check_bad(
        |t| format!("{t}\n[[acquisition.camera]]\nid = \"cam99\"\n"),
        &["acquisition.camera[0].id", "cam99"],
    );
    check_bad(
        |t| t.replace("[volume]", "[volume\n"),
        &["voxcap.toml:", "not valid TOML"],
    );
    check_bad(
        |t| t.replace("backend = \"sim\"", "backend = \"replay\""),
        &["voxcap.toml", "acquisition.replay", "session directory"],
    );
    // An error inside the rig file names the rig file and the camera.
    let d = config_dir();
    let rig = std::fs::read_to_string(d.path().join("rigs/paper16.toml")).unwrap();
    std::fs::write(
        d.path().join("rigs/paper16.toml"),
        rig.replacen("fx = 531.0", "fx = -531.0", 2),
    )
    .unwrap();
    let o = voxcap(&["check", "--config", "voxcap.toml"], d.path());
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(
        e.contains("paper16.toml") && e.contains("camera[0].fx") && e.contains("-531"),
        "{e}"
    );
}

#[test]
fn config_with_an_imported_calibration() {
    let d = tempfile::tempdir().unwrap();
    let calib = repo().join("tests/data/calib/anipose/7cam.toml");
    let text = format!(
        "[rig]\ncalibration = {{ format = \"anipose\", file = \"{}\" }}\nrate_hz = 60.0\n[volume]\nmin_mm = [-300.0, -300.0, -300.0]\nmax_mm = [300.0, 300.0, 300.0]\nvoxel_mm = 2.0\n",
        calib.display()
    );
    std::fs::write(d.path().join("c.toml"), &text).unwrap();
    let o = voxcap(&["check", "--config", "c.toml"], d.path());
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("7 cameras at 60 Hz"));
    std::fs::write(
        d.path().join("c.toml"),
        text.replace("rate_hz = 60.0\n", ""),
    )
    .unwrap();
    let o = voxcap(&["check", "--config", "c.toml"], d.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("rig.rate_hz"), "{}", stderr(&o));
}

#[test]
fn session_check_and_info_on_good_truncated_and_corrupt_sessions() {
    let d = tempfile::tempdir().unwrap();
    let rig = voxcap_core::rig::Rig::load(&repo().join("config/rigs/lab8.toml")).unwrap();
    let job = simcams::session::RenderJob {
        motion: "builtin:walk".into(),
        frames: 4,
        background_frames: 2,
        masks: false,
        codec: voxcap_core::session::Codec::Raw,
        settings: Default::default(),
        volume: voxcap_core::config::Config::embedded().volume,
    };
    let s = d.path().join("s");
    simcams::session::render_session(&rig, &job, &s).unwrap();
    let o = voxcap(&["check", "s"], d.path());
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        String::from_utf8_lossy(&o.stdout)
            .contains("framesets  6 (6 complete, 0 incomplete, 2 background)")
    );
    let o = voxcap(&["info", "s", "--json"], d.path());
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["framesets"], 6);
    assert_eq!(j["pulse_first"], 1);
    assert_eq!(j["pulse_last"], 6);
    assert_eq!(j["cameras"].as_array().unwrap().len(), 8);
    // Cut off mid-write: reads back to the last complete frameset.
    let f = s.join("frames.vxs");
    let bytes = std::fs::read(&f).unwrap();
    std::fs::write(&f, &bytes[..bytes.len() - 1000]).unwrap();
    let m = std::fs::read_to_string(s.join("session.json"))
        .unwrap()
        .replace("\"framesets\": 6", "\"framesets\": null");
    std::fs::write(s.join("session.json"), m).unwrap();
    let o = voxcap(&["info", "s"], d.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("framesets  5 ") && out.contains("truncated"),
        "{out}"
    );
    // A flipped byte inside a frame: check fails naming the file and offset.
    let mut bytes = std::fs::read(&f).unwrap();
    bytes[16 + 40 + 8 * 40 + 4 + 100] ^= 0x55;
    std::fs::write(&f, &bytes).unwrap();
    let o = voxcap(&["check", "s"], d.path());
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(e.contains("frames.vxs") && e.contains("byte"), "{e}");
}
