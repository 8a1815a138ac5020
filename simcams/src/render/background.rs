//! The static room each camera sees — a 7 × 7 m box, dark textured walls, a
//! tiled floor — and the body's cast shadow on the floor.

use super::body::{Part, Shape};
use glam::{DVec3, Vec2, Vec3};
use voxcap_core::geometry::Camera;
use voxcap_core::rng::mix;

/// Half the room's side, mm.
pub const ROOM_HALF_MM: f64 = 3500.0;
/// Ceiling height, mm.
pub const CEILING_MM: f64 = 3000.0;

/// Smooth value noise in [0, 1) on a grid of `cell` mm.
fn value_noise(seed: u64, x: f64, y: f64, cell: f64) -> f64 {
    let (gx, gy) = (x / cell, y / cell);
    let (ix, iy) = (gx.floor(), gy.floor());
    let (fx, fy) = (gx - ix, gy - iy);
    let h = |a: f64, b: f64| {
        (mix(&[seed, a as i64 as u64, b as i64 as u64]) >> 11) as f64 / (1u64 << 53) as f64
    };
    let s = |t: f64| t * t * (3.0 - 2.0 * t);
    let (sx, sy) = (s(fx), s(fy));
    let top = h(ix, iy) * (1.0 - sx) + h(ix + 1.0, iy) * sx;
    let bot = h(ix, iy + 1.0) * (1.0 - sx) + h(ix + 1.0, iy + 1.0) * sx;
    top * (1.0 - sy) + bot * sy
}

/// Renders the empty room for a camera; also returns each pixel's floor point.
pub fn render_room(
    cam: &Camera,
    rays: &[[f32; 2]],
    seed: u64,
    index: u64,
) -> (Vec<u8>, Vec<[f32; 2]>) {
    let (w, h) = (cam.width() as usize, cam.height() as usize);
    let wfc = cam.world_from_camera();
    let eye = wfc.translation;
    let gain = 0.92 + 0.16 * ((mix(&[seed, index, 77]) >> 11) as f64 / (1u64 << 53) as f64);
    let mut bg = vec![0u8; w * h];
    let mut floor = vec![[f32::NAN; 2]; w * h];
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            let [xn, yn] = rays[i];
            if !xn.is_finite() {
                bg[i] = 0;
                continue;
            }
            let d = wfc
                .transform_vector(DVec3::new(xn as f64, yn as f64, 1.0))
                .normalize();
            // Nearest exit through the room's faces.
            let mut t_best = f64::INFINITY;
            let mut face = 0;
            let faces = [
                (2usize, 0.0, 0),
                (2, CEILING_MM, 1),
                (0, ROOM_HALF_MM, 2),
                (0, -ROOM_HALF_MM, 2),
                (1, ROOM_HALF_MM, 3),
                (1, -ROOM_HALF_MM, 3),
            ];
            for (axis, plane, kind) in faces {
                let dc = d[axis];
                if dc.abs() < 1e-9 {
                    continue;
                }
                let t = (plane - eye[axis]) / dc;
                if t > 1.0 && t < t_best {
                    t_best = t;
                    face = kind;
                }
            }
            let p = eye + d * t_best;
            let val = match face {
                0 => {
                    floor[i] = [p.x as f32, p.y as f32];
                    // 600 mm tiles with grout, mottled.
                    let gx = (p.x + 10_000.0).rem_euclid(600.0);
                    let gy = (p.y + 10_000.0).rem_euclid(600.0);
                    let grout = gx < 12.0 || gy < 12.0;
                    let tile = mix(&[
                        seed,
                        ((p.x + 10_000.0) / 600.0) as u64,
                        ((p.y + 10_000.0) / 600.0) as u64,
                        5,
                    ]) % 9;
                    let base = 50.0 + tile as f64 * 1.5 + 14.0 * value_noise(seed, p.x, p.y, 90.0);
                    if grout { base - 14.0 } else { base }
                }
                1 => 70.0 + 10.0 * value_noise(seed ^ 3, p.x, p.y, 400.0),
                _ => {
                    let along = if face == 2 { p.y } else { p.x };
                    let mut val = 34.0
                        + 18.0 * value_noise(seed ^ 7, along, p.z, 250.0)
                        + 6.0 * value_noise(seed ^ 9, along, p.z, 40.0);
                    // Skirting board and a few darker panels.
                    if p.z < 120.0 {
                        val = 26.0;
                    } else if ((along + 10_000.0) / 1100.0) as i64 % 3 == 0
                        && p.z > 900.0
                        && p.z < 1900.0
                    {
                        val -= 9.0;
                    }
                    val
                }
            };
            // Vignetting towards the image corners.
            let r2 = (xn * xn + yn * yn) as f64;
            let shade = gain * (1.0 - 0.25 * r2.min(1.0));
            bg[i] = (val * shade).round().clamp(0.0, 255.0) as u8;
        }
    }
    (bg, floor)
}

/// The body's shadow on the floor: a grid of shadowed cells, 10 mm each.
#[derive(Default)]
pub struct ShadowMap {
    origin: Vec2,
    cols: usize,
    rows: usize,
    cells: Vec<u8>,
}

const CELL_MM: f32 = 10.0;
/// Shadowed floor keeps this fraction of its brightness.
const SHADOW_FACTOR: u16 = 150; // of 256

impl ShadowMap {
    pub fn clear(&mut self) {
        self.cols = 0;
        self.rows = 0;
        self.cells.clear();
    }

    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }

    /// Rasterises the shadow of `parts` cast along `-light` onto z = 0.
    pub fn build(&mut self, parts: &[Part], light: Vec3) {
        self.clear();
        if parts.is_empty() || light.z <= 0.05 {
            return;
        }
        let slide =
            |p: Vec3| Vec2::new(p.x - light.x / light.z * p.z, p.y - light.y / light.z * p.z);
        let mut lo = Vec2::splat(f32::MAX);
        let mut hi = Vec2::splat(f32::MIN);
        for p in parts {
            let c = slide(p.bound_centre);
            let r =
                p.bound_radius * (1.0 + (light.x * light.x + light.y * light.y).sqrt() / light.z);
            lo = lo.min(c - Vec2::splat(r));
            hi = hi.max(c + Vec2::splat(r));
        }
        self.origin = lo;
        self.cols = ((hi.x - lo.x) / CELL_MM).ceil() as usize + 1;
        self.rows = ((hi.y - lo.y) / CELL_MM).ceil() as usize + 1;
        self.cells = vec![0; self.cols * self.rows];
        // Light rays from each cell centre, tested against each part in its local frame.
        let locals: Vec<(Shape, glam::Mat3, Vec3)> = parts
            .iter()
            .map(|p| {
                let inv = p.linear.inverse();
                (p.shape, inv, p.origin)
            })
            .collect();
        for r in 0..self.rows {
            for c in 0..self.cols {
                let x = self.origin.x + (c as f32 + 0.5) * CELL_MM;
                let y = self.origin.y + (r as f32 + 0.5) * CELL_MM;
                let q = Vec3::new(x, y, 0.0);
                let hit = locals.iter().any(|(shape, inv, origin)| {
                    let o = *inv * (q - *origin);
                    let d = *inv * light;
                    match shape {
                        Shape::Ellipsoid => super::hit_sphere(o, d).is_some(),
                        Shape::Cone { k } => super::hit_cone(o, d, *k).is_some(),
                    }
                });
                if hit {
                    self.cells[r * self.cols + c] = 1;
                }
            }
        }
    }

    /// Darkens the floor pixels of one camera that fall in shadow.
    pub fn darken(&self, _cam: &Camera, floor_xy: &[[f32; 2]], _width: usize, out: &mut [u8]) {
        let (ox, oy) = (self.origin.x, self.origin.y);
        let x1 = ox + self.cols as f32 * CELL_MM;
        let y1 = oy + self.rows as f32 * CELL_MM;
        for (px, f) in out.iter_mut().zip(floor_xy) {
            let [x, y] = *f;
            if !(x >= ox && x < x1 && y >= oy && y < y1) {
                continue;
            }
            let c = ((x - ox) / CELL_MM) as usize;
            let r = ((y - oy) / CELL_MM) as usize;
            if self.cells[r * self.cols + c] != 0 {
                *px = ((*px as u16 * SHADOW_FACTOR) >> 8) as u8;
            }
        }
    }
}
