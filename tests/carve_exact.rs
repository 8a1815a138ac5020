//! The coarse-to-fine carver returns exactly the dense reference's voxels:
//! random rigs (with lens distortion), random shapes, noisy and missing
//! silhouettes, tolerances and top-cell sizes.

use glam::{DVec2, DVec3};
use proptest::prelude::*;
use voxcap::carve::projection::CamProjector;
use voxcap::carve::reference::carve_dense;
use voxcap::carve::{CarveRule, Carver, Hull};
use voxcap::silhouette::Silhouette;
use voxcap_core::config::Volume;
use voxcap_core::geometry::{Camera, Distortion, Intrinsics};
use voxcap_core::rng::Rng;

fn scene(seed: u64) -> (Vec<Camera>, Volume, Vec<Silhouette>) {
    let mut rng = Rng::new(seed);
    let voxel = rng.range(6.0, 15.0);
    let dims = [
        (10 + rng.below(25)) as f64,
        (10 + rng.below(25)) as f64,
        (10 + rng.below(20)) as f64,
    ];
    let min = DVec3::new(rng.range(-200.0, 0.0), rng.range(-200.0, 0.0), 0.0);
    let volume = Volume {
        min_mm: min,
        max_mm: min + DVec3::from_array(dims) * voxel,
        voxel_mm: voxel,
    };
    let centre = volume.centre_mm();
    let size = (volume.max_mm - volume.min_mm).length();
    let n = 2 + rng.below(5) as usize;
    let cams: Vec<Camera> = (0..n)
        .map(|i| {
            let dir = DVec3::new(rng.normal(), rng.normal(), rng.normal().abs() + 0.2).normalize();
            let eye = centre + dir * size * rng.range(1.5, 3.0);
            let (w, h) = (60 + rng.below(100) as u32, 50 + rng.below(80) as u32);
            let intr = Intrinsics {
                width: w,
                height: h,
                fx: rng.range(0.6, 1.6) * w as f64,
                fy: rng.range(0.6, 1.6) * w as f64,
                cx: w as f64 / 2.0 + rng.range(-5.0, 5.0),
                cy: h as f64 / 2.0 + rng.range(-5.0, 5.0),
                skew: 0.0,
                distortion: Distortion::from_array([
                    rng.range(-0.25, 0.1),
                    rng.range(-0.02, 0.05),
                    rng.range(-0.003, 0.003),
                    rng.range(-0.003, 0.003),
                    0.0,
                ]),
            };
            let target = centre + DVec3::new(rng.normal(), rng.normal(), rng.normal()) * size * 0.1;
            Camera::look_at(format!("c{i}"), intr, eye, target)
        })
        .collect();
    let spheres: Vec<(DVec3, f64)> = (0..1 + rng.below(4))
        .map(|_| {
            let c = volume.min_mm
                + (volume.max_mm - volume.min_mm)
                    * DVec3::new(rng.next_f64(), rng.next_f64(), rng.next_f64());
            (c, size * rng.range(0.05, 0.2))
        })
        .collect();
    let flip = rng.range(0.0, 0.02);
    let sils = cams
        .iter()
        .map(|cam| {
            let (w, h) = (cam.width() as usize, cam.height() as usize);
            let mut m = vec![0u8; w * h];
            for v in 0..h {
                for u in 0..w {
                    let Some((o, d)) = cam.pixel_ray_in_world(DVec2::new(u as f64, v as f64))
                    else {
                        continue;
                    };
                    let hit = spheres.iter().any(|(c, r)| {
                        let oc = o - *c;
                        let b = oc.dot(d);
                        b * b - (oc.length_squared() - r * r) >= 0.0
                    });
                    let noise = rng.next_f64() < flip;
                    m[v * w + u] = (hit ^ noise) as u8;
                }
            }
            Silhouette::from_mask(w, h, &m)
        })
        .collect();
    (cams, volume, sils)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, .. ProptestConfig::default() })]
    #[test]
    fn coarse_to_fine_equals_dense(seed in any::<u64>(), top_log in 1u32..7, k in 0u32..2, drop_mask in any::<u8>(), rule_pick in 0u32..3) {
        let (cams, volume, sils) = scene(seed);
        let top = 1usize << top_log;
        let rule = match rule_pick { 0 => CarveRule::Centre, m => CarveRule::Footprint { margin_px: (m - 1) as f32 * 0.7 } };
        let Ok(mut carver) = Carver::with_rule(&cams, &volume, top, k, rule) else { return Ok(()) };
        let mut present: Vec<Option<&Silhouette>> = sils.iter().map(Some).collect();
        // Drop some cameras, but keep at least one.
        for (i, p) in present.iter_mut().enumerate() {
            if drop_mask & (1 << i) != 0 && i > 0 {
                *p = None;
            }
        }
        let mut hull = Hull::default();
        carver.carve_serial(&present, &mut hull).unwrap();
        let projectors: Vec<CamProjector> = cams.iter().map(CamProjector::new).collect();
        let dense = carve_dense(&carver.grid, &projectors, &present, k, rule, top);
        let [nx, ny, _] = carver.grid.dims;
        let mut expect: Vec<[usize; 3]> = dense.iter().enumerate().filter(|(_, o)| **o).map(|(i, _)| [i % nx, (i / nx) % ny, i / (nx * ny)]).collect();
        let mut got = hull.occupied_voxels();
        expect.sort();
        got.sort();
        prop_assert_eq!(got.len(), expect.len(), "voxel count: top {} k {}", top, k);
        prop_assert!(got == expect, "voxel sets differ");
        // Parallel carve agrees with serial.
        let mut hull2 = Hull::default();
        carver.carve(&present, &mut hull2).unwrap();
        let mut got2 = hull2.occupied_voxels();
        got2.sort();
        prop_assert!(got2 == got);
        // Surface voxels are occupied voxels with an empty 6-neighbour.
        for v in hull.surface_idx.iter().take(500) {
            let v = [v[0] as usize, v[1] as usize, v[2] as usize];
            prop_assert!(hull.is_occupied(v));
            let ns = [[1i64, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]];
            let empty = ns.iter().any(|d| {
                let q = [v[0] as i64 + d[0], v[1] as i64 + d[1], v[2] as i64 + d[2]];
                q.iter().any(|x| *x < 0) || !hull.is_occupied([q[0] as usize, q[1] as usize, q[2] as usize])
            });
            prop_assert!(empty);
        }
        let surf_count = got.iter().filter(|v| {
            let ns = [[1i64, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]];
            ns.iter().any(|d| {
                let q = [v[0] as i64 + d[0], v[1] as i64 + d[1], v[2] as i64 + d[2]];
                q.iter().any(|x| *x < 0) || !hull.is_occupied([q[0] as usize, q[1] as usize, q[2] as usize])
            })
        }).count();
        prop_assert_eq!(surf_count, hull.surface_count());
    }
}

#[test]
fn bad_inputs_are_errors() {
    let (cams, volume, sils) = scene(1);
    let mut carver = Carver::new(&cams, &volume, 8, 0).unwrap();
    let mut hull = Hull::default();
    // Wrong count.
    let e = carver.carve(&[Some(&sils[0])], &mut hull).unwrap_err();
    assert!(e.to_string().contains("silhouettes for a rig of"), "{e}");
    // Wrong size.
    let small = Silhouette::new(3, 3);
    let mut v: Vec<Option<&Silhouette>> = sils.iter().map(Some).collect();
    v[0] = Some(&small);
    let e = carver.carve(&v, &mut hull).unwrap_err();
    assert!(e.to_string().contains("silhouette is 3x3"), "{e}");
    // All missing.
    let none: Vec<Option<&Silhouette>> = vec![None; cams.len()];
    assert!(carver.carve(&none, &mut hull).is_err());
    // A camera looking away from the volume.
    let mut cams2 = cams.clone();
    let c0 = &cams[0];
    let away = 2.0 * c0.centre_in_world() - volume.centre_mm();
    cams2[0] = Camera::look_at("away", c0.intrinsics, c0.centre_in_world(), away);
    let e = Carver::new(&cams2, &volume, 8, 0)
        .err()
        .expect("blind camera");
    assert!(
        e.to_string().contains("away") && e.to_string().contains("does not see"),
        "{e}"
    );
    // An empty hull is not an error: it is empty.
    let empty: Vec<Silhouette> = cams
        .iter()
        .map(|c| Silhouette::new(c.width() as usize, c.height() as usize))
        .collect();
    let refs: Vec<Option<&Silhouette>> = empty.iter().map(Some).collect();
    carver.carve(&refs, &mut hull).unwrap();
    assert_eq!(hull.occupied, 0);
    assert_eq!(hull.surface_count(), 0);
}

/// `s` moved by `(du, dv)` pixels (what leaves the image is lost).
fn shifted(s: &Silhouette, du: usize, dv: usize) -> Silhouette {
    let (w, h) = (s.width, s.height);
    let mut m = vec![0u8; w * h];
    for v in dv..h {
        for u in du..w {
            m[v * w + u] = s.mask[(v - dv) * w + (u - du)];
        }
    }
    Silhouette::from_mask(w, h, &m)
}

/// Everything a carve returns, in an order that does not depend on the
/// block index: occupied voxels, surface voxels with their centres' bits,
/// and the occupied count.
type HullContents = (Vec<[usize; 3]>, Vec<([u16; 3], [u32; 3])>, u64);

fn hull_contents(h: &Hull) -> HullContents {
    let mut occ = h.occupied_voxels();
    occ.sort();
    let mut surf: Vec<([u16; 3], [u32; 3])> = h
        .surface_idx
        .iter()
        .zip(&h.surface_mm)
        .map(|(i, p)| (*i, [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()]))
        .collect();
    surf.sort();
    (occ, surf, h.occupied)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 16, .. ProptestConfig::default() })]
    /// The carver and hull keep scratch from frame to frame (the top cells'
    /// rows, the tile masks, the surface arrays) and clear only what the last
    /// frame wrote: a sequence of different framesets, an empty one among
    /// them, gives what fresh ones give.
    #[test]
    fn a_reused_carver_and_hull_equal_fresh_ones(seed in any::<u64>(), top_log in 1u32..7, du in 0usize..15, dv in 0usize..9) {
        let (cams, volume, sils) = scene(seed);
        let top = 1usize << top_log;
        let rule = CarveRule::Footprint { margin_px: 0.5 };
        let Ok(mut carver) = Carver::with_rule(&cams, &volume, top, 0, rule) else { return Ok(()) };
        let moved: Vec<Silhouette> = sils.iter().map(|s| shifted(s, du, dv)).collect();
        let empty: Vec<Silhouette> = sils.iter().map(|s| Silhouette::from_mask(s.width, s.height, &vec![0; s.width * s.height])).collect();
        let mut hull = Hull::default();
        for frame in [&sils, &moved, &empty, &sils, &moved, &sils] {
            let refs: Vec<Option<&Silhouette>> = frame.iter().map(Some).collect();
            carver.carve_serial(&refs, &mut hull).unwrap();
            let mut fresh = Carver::with_rule(&cams, &volume, top, 0, rule).unwrap();
            let mut fresh_hull = Hull::default();
            fresh.carve_serial(&refs, &mut fresh_hull).unwrap();
            prop_assert!(hull_contents(&hull) == hull_contents(&fresh_hull), "reused carve differs from a fresh one");
        }
    }
}
