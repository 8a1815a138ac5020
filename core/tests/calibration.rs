//! Camera model and importers against OpenCV: every camera of every real
//! sample calibration, imported by voxcap, must project the fixture's points
//! to the pixels `cv2.projectPoints` gave, within 1e-3 px.

use glam::DVec3;
use serde::Deserialize;
use std::path::{Path, PathBuf};
use voxcap_core::geometry::import::{CalibrationFormat, ImportOptions, import};
use voxcap_core::geometry::{Camera, Distortion, Intrinsics, Isometry3, rotation_from_rodrigues};
use voxcap_core::rig::Rig;

#[derive(Deserialize)]
struct Entry {
    id: String,
    unit_mm: f64,
    rvec: [f64; 3],
    tvec: [f64; 3],
    #[serde(rename = "K")]
    k: [[f64; 3]; 3],
    dist: Vec<f64>,
    size: [u32; 2],
    points: Vec<[f64; 3]>,
    pixels: Vec<[f64; 2]>,
}

#[derive(Deserialize)]
struct Fixture {
    sets: std::collections::BTreeMap<String, Vec<Entry>>,
}

fn data() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data")
}

fn fixture() -> Fixture {
    serde_json::from_str(&std::fs::read_to_string(data().join("opencv/projections.json")).unwrap())
        .unwrap()
}

fn check(set: &str, cams: &[Camera], entries: &[Entry]) -> f64 {
    assert_eq!(cams.len(), entries.len(), "{set}: camera count");
    let mut worst = 0.0f64;
    for e in entries {
        let cam = cams
            .iter()
            .find(|c| c.id == e.id)
            .unwrap_or_else(|| panic!("{set}: camera {} not imported", e.id));
        assert_eq!([cam.width(), cam.height()], e.size, "{set}/{}", e.id);
        for (p, px) in e.points.iter().zip(&e.pixels) {
            let p_mm = DVec3::from_array(*p) * e.unit_mm;
            let got = cam
                .project(p_mm)
                .unwrap_or_else(|err| panic!("{set}/{}: {err:?}", e.id));
            let err = ((got.x - px[0]).powi(2) + (got.y - px[1]).powi(2)).sqrt();
            worst = worst.max(err);
            assert!(
                err < 1e-3,
                "{set}/{}: {p:?} -> {got} but OpenCV says {px:?} ({err:.2e} px)",
                e.id
            );
        }
    }
    worst
}

#[test]
fn importers_match_opencv_project_points() {
    let f = fixture();
    let calib = data().join("calib");
    let opts = ImportOptions::default();
    let cases: Vec<(&str, Vec<Camera>)> = vec![
        (
            "anipose",
            import(
                CalibrationFormat::Anipose,
                &calib.join("anipose/7cam.toml"),
                &opts,
            )
            .unwrap(),
        ),
        (
            "caliscope",
            import(
                CalibrationFormat::Caliscope,
                &calib.join("caliscope/camera_array.toml"),
                &opts,
            )
            .unwrap(),
        ),
        (
            "easymocap",
            import(
                CalibrationFormat::Easymocap,
                &calib.join("easymocap"),
                &ImportOptions {
                    image_size: Some((1280, 720)),
                    ..Default::default()
                },
            )
            .unwrap(),
        ),
        (
            "shelf",
            import(
                CalibrationFormat::Voxelpose,
                &calib.join("shelf_campus/calibration_shelf.json"),
                &ImportOptions {
                    image_size: Some((1032, 776)),
                    ..Default::default()
                },
            )
            .unwrap(),
        ),
        (
            "campus",
            import(
                CalibrationFormat::Voxelpose,
                &calib.join("shelf_campus/calibration_campus.json"),
                &ImportOptions {
                    image_size: Some((360, 288)),
                    ..Default::default()
                },
            )
            .unwrap(),
        ),
        (
            "paper16",
            Rig::load(&data().join("../../config/rigs/paper16.toml"))
                .unwrap()
                .cameras,
        ),
    ];
    for (name, cams) in &cases {
        let worst = check(name, cams, &f.sets[*name]);
        eprintln!("{name}: {} cameras, worst error {worst:.2e} px", cams.len());
    }
    // The strongly distorted camera, built from its parameters.
    let e = &f.sets["strong"][0];
    let intr = Intrinsics {
        width: e.size[0],
        height: e.size[1],
        fx: e.k[0][0],
        fy: e.k[1][1],
        cx: e.k[0][2],
        cy: e.k[1][2],
        skew: 0.0,
        distortion: Distortion::from_array(e.dist.clone().try_into().unwrap()),
    };
    let cam = Camera::new(
        &e.id,
        intr,
        Isometry3::new(
            rotation_from_rodrigues(DVec3::from_array(e.rvec)),
            DVec3::from_array(e.tvec),
        ),
    );
    check("strong", &[cam], &f.sets["strong"]);
}

#[test]
fn back_projection_inverts_the_fixture() {
    let f = fixture();
    let calib = data().join("calib");
    let cams = import(
        CalibrationFormat::Caliscope,
        &calib.join("caliscope/camera_array.toml"),
        &ImportOptions::default(),
    )
    .unwrap();
    for e in &f.sets["caliscope"] {
        let cam = cams.iter().find(|c| c.id == e.id).unwrap();
        for (p, px) in e.points.iter().zip(&e.pixels) {
            let p_mm = DVec3::from_array(*p) * e.unit_mm;
            let (o, d) = cam
                .pixel_ray_in_world(glam::DVec2::new(px[0], px[1]))
                .unwrap();
            let v = p_mm - o;
            let miss = (v - d * v.dot(d)).length();
            assert!(
                miss < 1e-3 * v.length() / cam.intrinsics.fx * 10.0,
                "{}: ray misses by {miss} mm",
                e.id
            );
        }
    }
}

#[test]
fn importer_errors_name_file_and_place() {
    let dir = tempfile::tempdir().unwrap();
    let calib = data().join("calib");
    // Anipose with a 2x3 matrix.
    let text = std::fs::read_to_string(calib.join("anipose/7cam.toml"))
        .unwrap()
        .replacen("matrix = [ [ 1852.4059883563652, 0.0, 719.5,], [ 0.0, 1852.4059883563652, 539.5,], [ 0.0, 0.0, 1.0,],]", "matrix = [ [ 1.0, 0.0, 2.0,], [ 0.0, 1.0, 2.0,],]", 1);
    let p = dir.path().join("calibration.toml");
    std::fs::write(&p, text).unwrap();
    let e = import(CalibrationFormat::Anipose, &p, &ImportOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("calibration.toml") && e.contains("cam_0") && e.contains("3x3"),
        "{e}"
    );
    // EasyMocap without an image size.
    let e = import(
        CalibrationFormat::Easymocap,
        &calib.join("easymocap"),
        &ImportOptions::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("intri.yml") && e.contains("image_size"), "{e}");
    // EasyMocap with a truncated extri.yml.
    let ed = dir.path().join("em");
    std::fs::create_dir(&ed).unwrap();
    std::fs::copy(calib.join("easymocap/intri.yml"), ed.join("intri.yml")).unwrap();
    let ex = std::fs::read_to_string(calib.join("easymocap/extri.yml")).unwrap();
    std::fs::write(ed.join("extri.yml"), &ex[..ex.len() / 2]).unwrap();
    let e = import(
        CalibrationFormat::Easymocap,
        &ed,
        &ImportOptions {
            image_size: Some((1280, 720)),
            ..Default::default()
        },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("extri.yml"), "{e}");
    // Caliscope with a non-rotation.
    let text = std::fs::read_to_string(calib.join("caliscope/camera_array.toml"))
        .unwrap()
        .replacen("0.028454458274723926", "1.5", 1);
    let p = dir.path().join("camera_array.toml");
    std::fs::write(&p, text).unwrap();
    let e = import(CalibrationFormat::Caliscope, &p, &ImportOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("cameras.0") && e.contains("orthonormal"), "{e}");
    // Voxelpose JSON with a syntax error reports line and column.
    let p = dir.path().join("c.json");
    std::fs::write(&p, "{\n \"0\": {\"R\": [1, 2,\n").unwrap();
    let e = import(
        CalibrationFormat::Voxelpose,
        &p,
        &ImportOptions {
            image_size: Some((10, 10)),
            ..Default::default()
        },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("c.json") && e.contains("line"), "{e}");
}
