//! The camera simulator: renders the synthetic person into each camera of a
//! rig as a mono8 sensor image — a textured static room (floor tiles, walls),
//! Lambertian shading, an optional cast shadow on the floor, Gaussian read
//! noise — and optionally the true silhouette. Deterministic for a seed.
//!
//! Speed comes from doing per frame only what changes: the background, the
//! per-pixel rays (through the lens distortion) and a table of noise are
//! computed once per camera; a frame is a copy, the body parts ray-cast in
//! their own screen rectangles with a depth buffer (eight pixels at a time
//! on AVX2, `avx2.rs`, byte for byte the scalar loop's result), and the read
//! noise added in the copy and as body pixels are shaded. All the renderers
//! of a process with the same seed share one noise table.

#[cfg(target_arch = "x86_64")]
mod avx2;
pub mod background;
pub mod body;

use body::{BodyShape, Part, Shape};
use glam::{DVec2, Mat3, Vec3};
use voxcap_core::geometry::Camera;
use voxcap_core::rig::Rig;
use voxcap_core::rng::{Rng, mix};
use voxcap_core::skeleton::JointPositions;

/// Renderer settings.
#[derive(Clone, Debug)]
pub struct RenderSettings {
    /// Seed of the noise and the room texture.
    pub seed: u64,
    /// Standard deviation of the sensor's read noise, grey levels.
    pub noise_sigma: f32,
    /// Cast the body's shadow on the floor.
    pub shadow: bool,
    /// Fraction of light that is ambient (the rest comes from the key light).
    pub ambient: f32,
}

impl Default for RenderSettings {
    fn default() -> Self {
        Self {
            seed: 1,
            noise_sigma: 2.0,
            shadow: false,
            ambient: 0.6,
        }
    }
}

/// The key light's direction (towards the light), world frame.
pub fn light_dir() -> Vec3 {
    Vec3::new(0.35, -0.45, 1.0).normalize()
}

const NOISE_LEN: usize = 1 << 20;

struct CameraState {
    width: usize,
    height: usize,
    /// Per pixel, the undistorted normalised ray (x/z, y/z); NaN outside the lens model.
    rays: Vec<[f32; 2]>,
    /// Per pixel, where the ray meets the floor (x, y mm), NaN if it does not.
    floor_xy: Vec<[f32; 2]>,
    background: Vec<u8>,
    depth: Vec<f32>,
    stamp: Vec<u32>,
    frame_stamp: u32,
    /// This frame's noise-table offset for each row.
    noise_rows: Vec<usize>,
    camera: Camera,
    rot: Mat3,
    trans: Vec3,
    light_cam: Vec3,
}

/// A body part in one camera's frame, ready to intersect.
struct CamPart {
    shape: Shape,
    /// local_from_camera linear map columns applied to (x, y, 1).
    d0: Vec3,
    d1: Vec3,
    d2: Vec3,
    /// The camera centre in local coordinates.
    o: Vec3,
    /// Inverse-transpose for normals (camera_from_local^-T).
    normal_m: Mat3,
    albedo: f32,
    rect: [usize; 4],
}

/// Renders a rig.
pub struct Renderer {
    settings: RenderSettings,
    cams: Vec<CameraState>,
    /// The read-noise table (each pixel adds one entry, saturating), shared
    /// by every renderer of the same seed and noise level.
    noise: std::sync::Arc<[i8]>,
    shape: BodyShape,
    parts: Vec<Part>,
    cam_parts: Vec<CamPart>,
    shadow: background::ShadowMap,
    /// Raster eight pixels at a time (AVX2; the same bytes as the scalar loop).
    vectorised: bool,
    /// Add the noise in the background pass and as body pixels are shaded
    /// (off: a pass of its own at the end, as with a shadow; the same bytes).
    fuse_noise: bool,
}

/// The read-noise table of `settings`: one per seed and noise level in the
/// process (a live room's sixteen virtual cameras share one 1 MiB table, so
/// it stays in cache), made on first use.
fn noise_table(settings: &RenderSettings) -> std::sync::Arc<[i8]> {
    use std::sync::{Arc, Mutex, Weak};
    type Key = (u64, u32);
    static TABLES: Mutex<Vec<(Key, Weak<[i8]>)>> = Mutex::new(Vec::new());
    let key = (settings.seed, settings.noise_sigma.to_bits());
    let mut tables = TABLES.lock().unwrap_or_else(|e| e.into_inner());
    tables.retain(|(_, t)| t.strong_count() > 0);
    if let Some(t) = tables
        .iter()
        .find(|(k, _)| *k == key)
        .and_then(|(_, t)| t.upgrade())
    {
        return t;
    }
    let mut rng = Rng::new(mix(&[settings.seed, 0x004E_015E]));
    let table: Arc<[i8]> = (0..NOISE_LEN + 4096)
        .map(|_| {
            let v = rng.normal() as f32 * settings.noise_sigma + (rng.next_f64() as f32 - 0.5);
            v.round().clamp(-127.0, 127.0) as i8
        })
        .collect();
    tables.push((key, Arc::downgrade(&table)));
    table
}

/// The CPU has AVX2 and `VOXCAP_NO_AVX2` is not set.
fn avx2_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        static AVX2: std::sync::LazyLock<bool> = std::sync::LazyLock::new(|| {
            std::env::var_os("VOXCAP_NO_AVX2").is_none() && std::is_x86_feature_detected!("avx2")
        });
        *AVX2
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

impl Renderer {
    pub fn new(rig: &Rig, settings: RenderSettings) -> Self {
        let noise = noise_table(&settings);
        let cams = rig
            .cameras
            .iter()
            .enumerate()
            .map(|(i, cam)| CameraState::new(cam, &settings, i as u64))
            .collect();
        Self {
            settings,
            cams,
            noise,
            shape: BodyShape::default(),
            parts: Vec::new(),
            cam_parts: Vec::new(),
            shadow: background::ShadowMap::default(),
            vectorised: avx2_available(),
            fuse_noise: true,
        }
    }

    /// Rasters with the AVX2 loop (when the CPU has it) or the scalar one;
    /// both give the same frames. For tests and benches.
    pub fn set_vectorised(&mut self, on: bool) {
        self.vectorised = on && avx2_available();
    }

    /// A renderer of camera `index` of `rig` alone (its own texture and
    /// noise, as in a whole-rig renderer): render it as camera 0. A live
    /// virtual camera owns one.
    pub fn for_camera(rig: &Rig, index: usize, settings: RenderSettings) -> Self {
        let mut r = Self::new(
            &Rig {
                name: rig.name.clone(),
                rate_hz: rig.rate_hz,
                cameras: Vec::new(),
            },
            settings,
        );
        r.cams = vec![CameraState::new(
            &rig.cameras[index],
            &r.settings,
            index as u64,
        )];
        r
    }

    pub fn camera_count(&self) -> usize {
        self.cams.len()
    }

    /// Sets the pose for the following [`Self::render`] calls (`None`: empty room).
    pub fn set_pose(&mut self, pose: Option<&JointPositions>) {
        match pose {
            Some(p) => body::body_parts(p, &self.shape, &mut self.parts),
            None => self.parts.clear(),
        }
        if self.settings.shadow {
            self.shadow.build(&self.parts, light_dir());
        } else {
            self.shadow.clear();
        }
    }

    /// Renders camera `cam` at frame number `frame` into `out` (w×h mono8);
    /// writes the true silhouette (0/255) into `mask` when given.
    pub fn render(&mut self, cam: usize, frame: u64, out: &mut [u8], mask: Option<&mut [u8]>) {
        let seed = self.settings.seed;
        let ambient = self.settings.ambient;
        let st = &mut self.cams[cam];
        let (w, h) = (st.width, st.height);
        assert_eq!(out.len(), w * h, "output buffer size");
        // Read noise: one random window of the noise table per row.
        let mut state = mix(&[seed, cam as u64, frame]);
        st.noise_rows.clear();
        st.noise_rows.extend(
            (0..h).map(|_| (voxcap_core::rng::splitmix64(&mut state) as usize) & (NOISE_LEN - 1)),
        );
        let table = &self.noise[..];
        // Without a shadow, the room and its noise are one pass and each
        // body pixel adds its noise as it is shaded: the same bytes as
        // adding the noise last, with one pass over the frame fewer.
        let fused = self.fuse_noise && self.shadow.is_empty();
        if fused {
            for ((line, bg), &off) in out
                .chunks_exact_mut(w)
                .zip(st.background.chunks_exact(w))
                .zip(&st.noise_rows)
            {
                for ((p, b), d) in line.iter_mut().zip(bg).zip(&table[off..off + w]) {
                    *p = b.saturating_add_signed(*d);
                }
            }
        } else {
            out.copy_from_slice(&st.background);
            self.shadow.darken(&st.camera, &st.floor_xy, w, out);
        }
        st.frame_stamp = st.frame_stamp.wrapping_add(1);
        if st.frame_stamp == 0 {
            st.stamp.iter_mut().for_each(|s| *s = 0);
            st.frame_stamp = 1;
        }
        let cur = st.frame_stamp;
        st.prepare_parts(&self.parts, &mut self.cam_parts);
        let body_noise = fused.then_some(table);
        for part in &self.cam_parts {
            st.raster(part, cur, ambient, out, self.vectorised, body_noise);
        }
        if !fused {
            for (line, &off) in out.chunks_exact_mut(w).zip(&st.noise_rows) {
                for (p, d) in line.iter_mut().zip(&table[off..off + w]) {
                    *p = p.saturating_add_signed(*d);
                }
            }
        }
        if let Some(m) = mask {
            assert_eq!(m.len(), w * h, "mask buffer size");
            for (m, s) in m.iter_mut().zip(&st.stamp) {
                *m = if *s == cur { 255 } else { 0 };
            }
        }
    }
}

impl CameraState {
    fn new(cam: &Camera, settings: &RenderSettings, index: u64) -> Self {
        let (w, h) = (cam.width() as usize, cam.height() as usize);
        let mut rays = vec![[f32::NAN; 2]; w * h];
        for v in 0..h {
            for u in 0..w {
                if let Some(d) = cam.pixel_ray_in_camera(DVec2::new(u as f64, v as f64)) {
                    // Reject pixels whose ray would not project back (outside the lens model).
                    let n = DVec2::new(d.x / d.z, d.y / d.z);
                    if n.length_squared() <= cam.max_normalised_r2() {
                        rays[v * w + u] = [n.x as f32, n.y as f32];
                    }
                }
            }
        }
        let r = cam.camera_from_world.rotation;
        let rot = r.as_mat3();
        let trans = cam.camera_from_world.translation.as_vec3();
        let (background, floor_xy) = background::render_room(cam, &rays, settings.seed, index);
        Self {
            width: w,
            height: h,
            rays,
            floor_xy,
            background,
            depth: vec![f32::INFINITY; w * h],
            stamp: vec![0; w * h],
            frame_stamp: 0,
            noise_rows: Vec::with_capacity(h),
            camera: cam.clone(),
            rot,
            trans,
            light_cam: rot * light_dir(),
        }
    }

    /// Transforms the parts into this camera and finds their screen rectangles.
    fn prepare_parts(&self, parts: &[Part], out: &mut Vec<CamPart>) {
        out.clear();
        let (w, h) = (self.width as f32, self.height as f32);
        for p in parts {
            let c = self.rot * p.bound_centre + self.trans;
            let r = p.bound_radius;
            if c.z - r < 50.0 {
                continue; // too close to (or behind) the camera to be a sensible frame
            }
            // Normalised-coordinate bounds of the bounding sphere.
            let bound = |a: f32, z: f32| {
                let d = (a * a + z * z).sqrt();
                let ang = a.atan2(z);
                let half = (r / d).clamp(-1.0, 1.0).asin();
                ((ang - half).tan(), (ang + half).tan())
            };
            let (x0, x1) = bound(c.x, c.z);
            let (y0, y1) = bound(c.y, c.z);
            if !(x0.is_finite() && x1.is_finite() && y0.is_finite() && y1.is_finite()) {
                continue;
            }
            let mut umin = f32::MAX;
            let mut umax = f32::MIN;
            let mut vmin = f32::MAX;
            let mut vmax = f32::MIN;
            for k in 0..=4 {
                let t = k as f32 / 4.0;
                for (x, y) in [
                    (x0 + (x1 - x0) * t, y0),
                    (x0 + (x1 - x0) * t, y1),
                    (x0, y0 + (y1 - y0) * t),
                    (x1, y0 + (y1 - y0) * t),
                ] {
                    let i = &self.camera.intrinsics;
                    let d = i.distortion.apply(DVec2::new(x as f64, y as f64));
                    let px = i.to_pixel(d);
                    umin = umin.min(px.x as f32);
                    umax = umax.max(px.x as f32);
                    vmin = vmin.min(px.y as f32);
                    vmax = vmax.max(px.y as f32);
                }
            }
            let pad = 2.0;
            let u0 = (umin - pad).floor().max(0.0);
            let u1 = (umax + pad).ceil().min(w - 1.0);
            let v0 = (vmin - pad).floor().max(0.0);
            let v1 = (vmax + pad).ceil().min(h - 1.0);
            if u0 > u1 || v0 > v1 {
                continue;
            }
            // camera_from_local = rot * linear, t = rot * origin + trans.
            let m = self.rot * p.linear;
            let t = self.rot * p.origin + self.trans;
            let inv = m.inverse();
            out.push(CamPart {
                shape: p.shape,
                d0: inv.x_axis,
                d1: inv.y_axis,
                d2: inv.z_axis,
                o: -(inv * t),
                normal_m: inv.transpose(),
                albedo: p.albedo,
                rect: [u0 as usize, u1 as usize, v0 as usize, v1 as usize],
            });
        }
    }

    /// Rasters one part. With `noise` (the noise table), each pixel written
    /// also gets its row's noise added.
    fn raster(
        &mut self,
        part: &CamPart,
        cur: u32,
        ambient: f32,
        out: &mut [u8],
        vectorised: bool,
        noise: Option<&[i8]>,
    ) {
        let [u0, u1, v0, v1] = part.rect;
        let w = self.width;
        for v in v0..=v1 {
            let row = v * w;
            let row_noise = noise.map(|t| &t[self.noise_rows[v]..][..w]);
            let mut u = u0;
            #[cfg(target_arch = "x86_64")]
            if vectorised {
                let span_noise = row_noise.map(|n| &n[u0..]);
                // SAFETY: `vectorised` is set only when the CPU has AVX2.
                u += unsafe {
                    avx2::raster_span(
                        self,
                        part,
                        cur,
                        ambient,
                        out,
                        row + u0,
                        u1 + 1 - u0,
                        span_noise,
                    )
                };
            }
            #[cfg(not(target_arch = "x86_64"))]
            let _ = vectorised;
            for u in u..=u1 {
                let n = row_noise.map_or(0, |n| n[u]);
                self.raster_pixel(part, row + u, cur, ambient, out, n);
            }
        }
    }

    /// One pixel of [`Self::raster`]; `noise` is added to what it writes.
    #[inline]
    fn raster_pixel(
        &mut self,
        part: &CamPart,
        i: usize,
        cur: u32,
        ambient: f32,
        out: &mut [u8],
        noise: i8,
    ) {
        let o = part.o;
        let [xn, yn] = self.rays[i];
        let d = part.d0 * xn + part.d1 * yn + part.d2;
        let hit = match part.shape {
            Shape::Ellipsoid => hit_sphere(o, d),
            Shape::Cone { k } => hit_cone(o, d, k),
        };
        let Some((t, n_local)) = hit else { return };
        let nearer = self.stamp[i] != cur || t < self.depth[i];
        if !nearer {
            return;
        }
        self.stamp[i] = cur;
        self.depth[i] = t;
        let mut n = (part.normal_m * n_local).normalize_or(Vec3::Z);
        let ray = Vec3::new(xn, yn, 1.0);
        if n.dot(ray) > 0.0 {
            n = -n;
        }
        let diffuse = n.dot(self.light_cam).max(0.0);
        let shade = part.albedo * (ambient + (1.0 - ambient) * diffuse);
        out[i] = (shade.clamp(0.0, 255.0) as u8).saturating_add_signed(noise);
    }
}

/// Ray `o + t d` against the unit sphere: nearest positive hit and its local normal.
#[inline]
fn hit_sphere(o: Vec3, d: Vec3) -> Option<(f32, Vec3)> {
    let a = d.dot(d);
    let b = o.dot(d);
    let c = o.dot(o) - 1.0;
    let disc = b * b - a * c;
    if disc < 0.0 {
        return None;
    }
    let t = (-b - disc.sqrt()) / a;
    if !(t > 0.0) {
        return None;
    }
    Some((t, o + d * t))
}

/// Ray against the tapered cone `x² + y² = (1 + k z)²`, `z ∈ [0, 1]`, with caps.
#[inline]
fn hit_cone(o: Vec3, d: Vec3, k: f32) -> Option<(f32, Vec3)> {
    let rz = 1.0 + k * o.z;
    let a = d.x * d.x + d.y * d.y - k * k * d.z * d.z;
    let b = o.x * d.x + o.y * d.y - k * d.z * rz;
    let c = o.x * o.x + o.y * o.y - rz * rz;
    let mut best = f32::INFINITY;
    let mut normal = Vec3::Z;
    let disc = b * b - a * c;
    if disc >= 0.0 && a.abs() > 1e-12 {
        let s = disc.sqrt();
        for t in [(-b - s) / a, (-b + s) / a] {
            if t > 0.0 && t < best {
                let p = o + d * t;
                if (0.0..=1.0).contains(&p.z) {
                    best = t;
                    normal = Vec3::new(p.x, p.y, -k * (1.0 + k * p.z));
                }
            }
        }
    }
    if d.z.abs() > 1e-12 {
        for (zc, nz) in [(0.0f32, -1.0f32), (1.0, 1.0)] {
            let t = (zc - o.z) / d.z;
            if t > 0.0 && t < best {
                let p = o + d * t;
                let r = 1.0 + k * zc;
                if p.x * p.x + p.y * p.y <= r * r {
                    best = t;
                    normal = Vec3::new(0.0, 0.0, nz);
                }
            }
        }
    }
    (best.is_finite()).then_some((best, normal))
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::rig::tests::volume;

    #[test]
    fn renderers_of_one_seed_share_the_noise_table() {
        let rig = crate::rig::RingRig::lab8().build(&volume());
        let a = Renderer::for_camera(&rig, 0, RenderSettings::default());
        let b = Renderer::for_camera(&rig, 1, RenderSettings::default());
        let other = RenderSettings {
            seed: 2,
            ..Default::default()
        };
        let c = Renderer::for_camera(&rig, 1, other);
        assert!(std::sync::Arc::ptr_eq(&a.noise, &b.noise));
        assert!(!std::sync::Arc::ptr_eq(&a.noise, &c.noise));
        assert_ne!(
            a.noise[..4096],
            c.noise[..4096],
            "another seed, other noise"
        );
    }

    /// The AVX2 raster with the noise fused into it writes the same bytes
    /// (frames, masks) as the scalar loop with the noise added last, on
    /// every camera of both built-in rigs, over motions that put parts
    /// edge-on, overlapping, near the frame's border and off it.
    #[test]
    fn vectorised_raster_is_byte_identical() {
        if !avx2_available() {
            eprintln!("no AVX2 on this CPU: only the noise fusion is compared");
        }
        let volume = volume();
        let mut pixels = 0usize;
        for rig in [crate::rig::RingRig::paper16(), crate::rig::RingRig::lab8()] {
            let rig = rig.build(&volume);
            for motion in ["builtin:walk", "builtin:jacks", "builtin:arms"] {
                let job = crate::session::RenderJob {
                    motion: motion.into(),
                    frames: 40,
                    background_frames: 0,
                    masks: true,
                    codec: voxcap_core::session::Codec::Raw,
                    settings: RenderSettings::default(),
                    volume,
                };
                let (poses, _) = crate::session::job_poses(&job, rig.rate_hz).unwrap();
                let mut fast = Renderer::new(&rig, RenderSettings::default());
                let mut slow = Renderer::new(&rig, RenderSettings::default());
                slow.set_vectorised(false);
                // The reference adds the noise last, in a pass of its own.
                slow.fuse_noise = false;
                for (f, pose) in poses.iter().enumerate().step_by(3) {
                    fast.set_pose(Some(pose));
                    slow.set_pose(Some(pose));
                    for c in 0..rig.cameras.len() {
                        let n = (rig.cameras[c].width() * rig.cameras[c].height()) as usize;
                        let (mut a, mut b) = (vec![0u8; n], vec![0u8; n]);
                        let (mut ma, mut mb) = (vec![0u8; n], vec![0u8; n]);
                        fast.render(c, f as u64, &mut a, Some(&mut ma));
                        slow.render(c, f as u64, &mut b, Some(&mut mb));
                        let first = a.iter().zip(&b).position(|(x, y)| x != y);
                        assert_eq!(first, None, "{motion} frame {f} camera {c}: pixel differs");
                        assert!(ma == mb, "{motion} frame {f} camera {c}: mask differs");
                        pixels += ma.iter().filter(|m| **m != 0).count();
                    }
                }
            }
        }
        // The person covers a good part of the frames compared.
        assert!(pixels > 1_000_000, "{pixels} person pixels compared");
    }

    #[test]
    fn sphere_and_cone_hits() {
        let (t, n) = hit_sphere(Vec3::new(0.0, 0.0, -5.0), Vec3::Z).unwrap();
        assert!((t - 4.0).abs() < 1e-5);
        assert!((n - Vec3::new(0.0, 0.0, -1.0)).length() < 1e-5);
        assert!(hit_sphere(Vec3::new(2.0, 0.0, -5.0), Vec3::Z).is_none());
        // A cylinder (k = 0) hit from the side.
        let (t, _) = hit_cone(Vec3::new(-5.0, 0.0, 0.5), Vec3::X, 0.0).unwrap();
        assert!((t - 4.0).abs() < 1e-5);
        // Along the axis: the cap.
        let (t, n) = hit_cone(Vec3::new(0.0, 0.0, -3.0), Vec3::Z, 0.0).unwrap();
        assert!((t - 3.0).abs() < 1e-5 && n.z < 0.0);
        // Beyond the end of the limb.
        assert!(hit_cone(Vec3::new(-5.0, 0.0, 1.5), Vec3::X, 0.0).is_none());
        // A taper: radius 2 at z = 1.
        let (t, _) = hit_cone(Vec3::new(-5.0, 0.0, 1.0 - 1e-4), Vec3::X, 1.0).unwrap();
        assert!((t - 3.0).abs() < 1e-3, "{t}");
    }
}
