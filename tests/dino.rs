//! Carving real images none of us made: the Middlebury "dinoSparseRing"
//! (16 views, 640×480, P = K[R|t], a matte dinosaur on a black background).
//! Silhouettes follow the dataset's own recipe (threshold at 0.19, dilate
//! 10 px, erode 7 px); the hull is carved from the views the dataset calls
//! good for silhouettes, and its reprojection must match every view's
//! silhouette with IoU ≥ 0.9.

use glam::{DMat3, DVec2, DVec3};
use std::path::{Path, PathBuf};
use voxcap::carve::{CarveRule, Carver, Hull};
use voxcap::silhouette::{Silhouette, iou};
use voxcap_core::config::Volume;
use voxcap_core::geometry::{Camera, Distortion, Intrinsics, Isometry3};

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/multiview/dino")
}

fn cameras() -> Vec<(String, Camera)> {
    let text = std::fs::read_to_string(dir().join("dinoSR_par.txt")).unwrap();
    let mut lines = text.lines();
    let n: usize = lines.next().unwrap().trim().parse().unwrap();
    let cams: Vec<(String, Camera)> = lines
        .take(n)
        .map(|l| {
            let t: Vec<&str> = l.split_whitespace().collect();
            let v: Vec<f64> = t[1..].iter().map(|x| x.parse().unwrap()).collect();
            assert_eq!(v.len(), 21);
            let k = &v[0..9];
            let r = DMat3::from_cols_array(&[
                v[9], v[12], v[15], v[10], v[13], v[16], v[11], v[14], v[17],
            ]);
            // Metres to millimetres.
            let trans = DVec3::new(v[18], v[19], v[20]) * 1000.0;
            let intr = Intrinsics {
                width: 640,
                height: 480,
                fx: k[0],
                fy: k[4],
                cx: k[2],
                cy: k[5],
                skew: k[1],
                distortion: Distortion::NONE,
            };
            (
                t[0].to_string(),
                Camera::new(
                    t[0],
                    intr,
                    Isometry3::new(voxcap_core::geometry::nearest_rotation(r), trans),
                ),
            )
        })
        .collect();
    assert_eq!(cams.len(), 16);
    cams
}

/// max(R, G, B) > 0.19, then the square dilation by 10 px and erosion by 7 px.
fn silhouette(name: &str) -> Vec<u8> {
    let f = std::fs::File::open(dir().join(name)).unwrap();
    let mut dec = png::Decoder::new(std::io::BufReader::new(f));
    dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut r = dec.read_info().unwrap();
    let mut buf = vec![0u8; r.output_buffer_size().unwrap()];
    let info = r.next_frame(&mut buf).unwrap();
    let (w, h) = (info.width as usize, info.height as usize);
    assert_eq!((w, h), (640, 480));
    let ch = info.color_type.samples();
    let thr = (0.19f64 * 255.0).ceil() as u8;
    let mask: Vec<u8> = (0..w * h)
        .map(|i| {
            (buf[i * ch..i * ch + ch.min(3)]
                .iter()
                .copied()
                .max()
                .unwrap()
                >= thr) as u8
        })
        .collect();
    let dilated = morph(&mask, w, h, 10, true);
    morph(&dilated, w, h, 7, false)
}

/// Square (Chebyshev) dilation or erosion by `r` pixels, separable.
fn morph(m: &[u8], w: usize, h: usize, r: usize, dilate: bool) -> Vec<u8> {
    let pick = |a: u8, b: u8| if dilate { a.max(b) } else { a.min(b) };
    let mut tmp = vec![0u8; w * h];
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (x.saturating_sub(r), (x + r).min(w - 1));
            tmp[y * w + x] = m[y * w + a..=y * w + b]
                .iter()
                .copied()
                .reduce(pick)
                .unwrap();
        }
    }
    let mut out = vec![0u8; w * h];
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (y.saturating_sub(r), (y + r).min(h - 1));
            out[y * w + x] = (a..=b).map(|yy| tmp[yy * w + x]).reduce(pick).unwrap();
        }
    }
    out
}

/// Andrew's monotone chain.
fn convex_hull(mut p: Vec<DVec2>) -> Vec<DVec2> {
    p.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    let cross = |o: DVec2, a: DVec2, b: DVec2| (a - o).perp_dot(b - o);
    let mut hull: Vec<DVec2> = Vec::new();
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &DVec2>> = if pass == 0 {
            Box::new(p.iter())
        } else {
            Box::new(p.iter().rev())
        };
        for q in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], *q) <= 0.0
            {
                hull.pop();
            }
            hull.push(*q);
        }
        hull.pop();
    }
    hull
}

/// Renders the occupied voxels of `hull` into a camera: each surface voxel's
/// projected cube (the convex hull of its 8 corners) is filled.
fn reproject(cam: &Camera, hull: &Hull, voxel: f64) -> Vec<u8> {
    let (w, h) = (cam.width() as usize, cam.height() as usize);
    let mut out = vec![0u8; w * h];
    for p in &hull.surface_mm {
        let c = p.as_dvec3();
        let corners: Vec<DVec2> = (0..8)
            .map(|k| {
                let d = DVec3::new(
                    if k & 1 == 0 { -0.5 } else { 0.5 },
                    if k & 2 == 0 { -0.5 } else { 0.5 },
                    if k & 4 == 0 { -0.5 } else { 0.5 },
                ) * voxel;
                cam.project(c + d).unwrap()
            })
            .collect();
        let poly = convex_hull(corners);
        let (mut u0, mut u1, mut v0, mut v1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for q in &poly {
            u0 = u0.min(q.x);
            u1 = u1.max(q.x);
            v0 = v0.min(q.y);
            v1 = v1.max(q.y);
        }
        for v in (v0.ceil().max(0.0) as usize)..=(v1.floor().min(h as f64 - 1.0) as usize) {
            for u in (u0.ceil().max(0.0) as usize)..=(u1.floor().min(w as f64 - 1.0) as usize) {
                let q = DVec2::new(u as f64, v as f64);
                let inside = (0..poly.len())
                    .all(|i| (poly[(i + 1) % poly.len()] - poly[i]).perp_dot(q - poly[i]) >= 0.0);
                if inside {
                    out[v * w + u] = 1;
                }
            }
        }
    }
    out
}

#[test]
fn middlebury_dino_hull_reprojects_onto_its_silhouettes() {
    let cams = cameras();
    let good: Vec<String> =
        std::fs::read_to_string(dir().join("dinoSR_good_silhouette_images.txt"))
            .unwrap()
            .lines()
            .map(|l| l.trim().to_string())
            .filter(|l| !l.is_empty())
            .collect();
    assert_eq!(good.len(), 15);
    let masks: Vec<Vec<u8>> = cams.iter().map(|(n, _)| silhouette(n)).collect();
    // The dataset's bounding box (metres) in mm, with 3 mm to spare.
    let volume = Volume {
        min_mm: DVec3::new(-61.897, -18.874, -57.845) - DVec3::splat(3.0),
        max_mm: DVec3::new(10.897, 68.227, 15.495) + DVec3::splat(3.0),
        voxel_mm: 0.5,
    };
    let used: Vec<usize> = (0..cams.len())
        .filter(|i| good.contains(&cams[*i].0))
        .collect();
    let rig: Vec<Camera> = used.iter().map(|i| cams[*i].1.clone()).collect();
    let sils: Vec<Silhouette> = used
        .iter()
        .map(|i| Silhouette::from_mask(640, 480, &masks[*i]))
        .collect();
    let refs: Vec<Option<&Silhouette>> = sils.iter().map(Some).collect();
    // Here a 0.5 mm voxel spans ~2.8 px: the footprint rule fattens the hull by
    // about that, so it is checked without the extra margin of sub-pixel rigs.
    for rule in [CarveRule::Centre, CarveRule::Footprint { margin_px: 0.0 }] {
        let mut carver = Carver::with_rule(&rig, &volume, 32, 0, rule).unwrap();
        let mut hull = Hull::default();
        carver.carve(&refs, &mut hull).unwrap();
        assert!(hull.occupied > 10_000, "{rule:?}: {} voxels", hull.occupied);
        let mut ious = Vec::new();
        for (i, (name, cam)) in cams.iter().enumerate() {
            let re = reproject(cam, &hull, volume.voxel_mm);
            let v = iou(&re, &masks[i]);
            ious.push(v);
            eprintln!(
                "{rule:?} {name}: IoU {v:.4}{}",
                if used.contains(&i) {
                    ""
                } else {
                    " (not carved from)"
                }
            );
        }
        let worst = ious.iter().cloned().fold(1.0, f64::min);
        let mean = ious.iter().sum::<f64>() / ious.len() as f64;
        eprintln!(
            "{rule:?}: {} occupied, {} surface voxels; IoU mean {mean:.4}, worst {worst:.4}",
            hull.occupied,
            hull.surface_count()
        );
        assert!(worst >= 0.9, "{rule:?}: worst view IoU {worst:.4}");
    }
}
