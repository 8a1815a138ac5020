//! Projection for carving: a camera reduced to what the carver needs, with
//! the two queries it makes — the pixel a point falls in, and a pixel
//! rectangle guaranteed to contain the pixels of every point of a box.

use glam::{DMat3, DVec2, DVec3};
use voxcap_core::geometry::{Camera, Distortion};

/// A camera as the carver sees it.
#[derive(Clone, Debug)]
pub struct CamProjector {
    rot: DMat3,
    trans: DVec3,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    skew: f64,
    dist: Distortion,
    has_dist: bool,
    max_r2: f64,
    /// `lipschitz[i]`: bound on the spectral norm of the distortion's Jacobian
    /// over the disk of squared radius `(i + 1) / lipschitz_inv_step` (non-decreasing).
    lipschitz: Vec<f64>,
    /// `deviation[i]`: the same for the Jacobian minus the identity (how far
    /// the lens is from none there), same disks.
    deviation: Vec<f64>,
    lipschitz_inv_step: f64,
    /// Pixels per unit of distorted normalised coordinates (an upper bound).
    pixel_scale: f64,
    pub width: i64,
    pub height: i64,
    f32s: F32Cam,
    /// The CPU has AVX2 and FMA: project with 8-lane instructions.
    avx2: bool,
}

/// The same camera in f32, for projecting eight sibling cells at once.
#[derive(Clone, Debug)]
struct F32Cam {
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    skew: f32,
    k: [f32; 5],
    max_r2: f32,
    /// `|skew|`.
    abs_skew: f32,
    /// Columns of the rotation camera-from-world (`cols[j]` is world axis `j`
    /// in the camera frame), and `Σ_j |R_2j|`: how far a box offset can move
    /// a point along the optical axis per mm of its half-edge.
    cols: [[f32; 3]; 3],
    az: f32,
    /// The lens has tangential terms (`k[2]`, `k[3]`).
    tangential: bool,
}

/// Bit offsets (x, y, z) of the eight children of a cell, in child order.
pub const CHILD_BITS: [[f32; 3]; 8] = [
    [0.0, 0.0, 0.0],
    [1.0, 0.0, 0.0],
    [0.0, 1.0, 0.0],
    [1.0, 1.0, 0.0],
    [0.0, 0.0, 1.0],
    [1.0, 0.0, 1.0],
    [0.0, 1.0, 1.0],
    [1.0, 1.0, 1.0],
];

/// The same offsets as integers.
pub const CHILD_OFFSETS: [[usize; 3]; 8] = [
    [0, 0, 0],
    [1, 0, 0],
    [0, 1, 0],
    [1, 1, 0],
    [0, 0, 1],
    [1, 0, 1],
    [0, 1, 1],
    [1, 1, 1],
];

/// Eight sibling cells in one camera's frame: the first child's centre and
/// the steps to its siblings along each grid axis, all in camera coordinates (mm).
#[derive(Clone, Copy, Debug)]
pub struct Siblings {
    pub c0: [f32; 3],
    pub sx: [f32; 3],
    pub sy: [f32; 3],
    pub sz: [f32; 3],
}

/// Parameters of [`CamProjector::rects8`].
#[derive(Clone, Copy)]
struct RectParams {
    half_edge: f32,
    extra_px: f32,
    deviation: f32,
}

/// The eight-lane projection, written over fixed arrays so the compiler
/// vectorises it (4 lanes with SSE2, 8 with AVX2). Float operations are
/// never contracted or reordered, so every instruction set gives the same bits.
#[inline(always)]
fn rects8_kernel<const TAN: bool>(c: &F32Cam, s: &Siblings, p: &RectParams) -> Rects8 {
    let mut x = [0f32; 8];
    let mut y = [0f32; 8];
    let mut z = [0f32; 8];
    for i in 0..8 {
        let b = CHILD_BITS[i];
        x[i] = s.c0[0] + b[0] * s.sx[0] + b[1] * s.sy[0] + b[2] * s.sz[0];
        y[i] = s.c0[1] + b[0] * s.sx[1] + b[1] * s.sy[1] + b[2] * s.sz[1];
        z[i] = s.c0[2] + b[0] * s.sx[2] + b[1] * s.sy[2] + b[2] * s.sz[2];
    }
    let mut out = Rects8::default();
    let a = p.half_edge;
    let mut ok = [0u32; 8];
    for i in 0..8 {
        let inv = 1.0 / z[i];
        let nx = x[i] * inv;
        let ny = y[i] * inv;
        let n2 = nx * nx + ny * ny;
        // A point of the box is the centre plus δ = R d, |d_j| ≤ a (world
        // axes). Its normalised x moves by (δx − nx δz) / (z + δz): at most
        // a Σ_j |R_0j − nx R_2j| over z − a Σ_j |R_2j|; likewise y.
        let mut ax = 0.0;
        let mut ay = 0.0;
        for col in &c.cols {
            ax += (col[0] - nx * col[2]).abs();
            ay += (col[1] - ny * col[2]).abs();
        }
        let zmin = z[i] - a * c.az;
        let k = a / zmin;
        let ex = k * ax;
        let ey = k * ay;
        let e1 = ex + ey;
        let q = 2.0 * (n2 + e1 * e1);
        // Distortion (OpenCV), then intrinsics.
        let radial = 1.0 + n2 * (c.k[0] + n2 * (c.k[1] + n2 * c.k[4]));
        let (dx, dy) = distort::<TAN>(c, nx, ny, n2, radial);
        let u = c.fx * dx + c.skew * dy + c.cx;
        let v = c.fy * dy + c.cy;
        // The lens moves the distorted point by the offset plus at most
        // `deviation` times its length (≤ e1) each way.
        let ddx = ex + p.deviation * e1;
        let ddy = ey + p.deviation * e1;
        let hu = c.fx * ddx + c.abs_skew * ddy + p.extra_px;
        let hv = c.fy * ddy + p.extra_px;
        let good = (zmin > 1.0)
            & (q <= c.max_r2)
            & (hu < 1e5)
            & (hv < 1e5)
            & (u.abs() < 1e5)
            & (v.abs() < 1e5);
        ok[i] = good as u32;
        out.u0[i] = floor_f32(u - hu + 0.5);
        out.u1[i] = floor_f32(u + hu + 0.5);
        out.v0[i] = floor_f32(v - hv + 0.5);
        out.v1[i] = floor_f32(v + hv + 0.5);
    }
    for (i, o) in ok.iter().enumerate() {
        out.ok |= (*o as u8) << i;
    }
    out
}

/// The distorted normalised point (OpenCV model) from its radial factor;
/// `TAN = false` for a camera without tangential terms, which skips them
/// (adding their zero terms would change no bit of a finite result).
#[inline(always)]
fn distort<const TAN: bool>(c: &F32Cam, nx: f32, ny: f32, n2: f32, radial: f32) -> (f32, f32) {
    if TAN {
        let xy2 = 2.0 * nx * ny;
        (
            nx * radial + c.k[2] * xy2 + c.k[3] * (n2 + 2.0 * nx * nx),
            ny * radial + c.k[2] * (n2 + 2.0 * ny * ny) + c.k[3] * xy2,
        )
    } else {
        (nx * radial, ny * radial)
    }
}

/// The centre pixels of eight sibling voxels: the leaf's share of
/// [`rects8_kernel`], same arithmetic, without the rectangles.
#[inline(always)]
fn centres8_kernel<const TAN: bool>(c: &F32Cam, s: &Siblings) -> Centres8 {
    let mut out = Centres8::default();
    let mut ok = [0u32; 8];
    for i in 0..8 {
        let b = CHILD_BITS[i];
        let x = s.c0[0] + b[0] * s.sx[0] + b[1] * s.sy[0] + b[2] * s.sz[0];
        let y = s.c0[1] + b[0] * s.sx[1] + b[1] * s.sy[1] + b[2] * s.sz[1];
        let z = s.c0[2] + b[0] * s.sx[2] + b[1] * s.sy[2] + b[2] * s.sz[2];
        let inv = 1.0 / z;
        let nx = x * inv;
        let ny = y * inv;
        let n2 = nx * nx + ny * ny;
        let radial = 1.0 + n2 * (c.k[0] + n2 * (c.k[1] + n2 * c.k[4]));
        let (dx, dy) = distort::<TAN>(c, nx, ny, n2, radial);
        let u = c.fx * dx + c.skew * dy + c.cx;
        let v = c.fy * dy + c.cy;
        let good = (z > 1.0) & (2.0 * n2 <= c.max_r2) & (u.abs() < 1e5) & (v.abs() < 1e5);
        ok[i] = good as u32;
        out.pu[i] = floor_f32(u + 0.5);
        out.pv[i] = floor_f32(v + 0.5);
    }
    for (i, o) in ok.iter().enumerate() {
        out.ok |= (*o as u8) << i;
    }
    out
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn centres8_avx2<const TAN: bool>(c: &F32Cam, s: &Siblings) -> Centres8 {
    centres8_kernel::<TAN>(c, s)
}

/// The pixels of eight sibling voxel centres, and which lanes the camera
/// can project (in front of it, inside its lens model).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Centres8 {
    pub pu: [i32; 8],
    pub pv: [i32; 8],
    pub ok: u8,
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn rects8_avx2<const TAN: bool>(c: &F32Cam, s: &Siblings, p: &RectParams) -> Rects8 {
    rects8_kernel::<TAN>(c, s, p)
}

/// Rectangles of eight siblings (inclusive pixel bounds) and which lanes hold one.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Rects8 {
    pub u0: [i32; 8],
    pub u1: [i32; 8],
    pub v0: [i32; 8],
    pub v1: [i32; 8],
    pub ok: u8,
}

impl Rects8 {
    #[inline]
    pub fn get(&self, i: usize) -> [i32; 4] {
        [self.u0[i], self.u1[i], self.v0[i], self.v1[i]]
    }
}

/// Error allowance of the f32 projection, pixels (its rounding is ~1e-4 px).
pub const F32_SLACK_PX: f32 = 0.01;

/// `floor(x)` as an integer without a libm call (x86-64's baseline has no
/// rounding instruction, and `f64::floor` becomes a function call there).
#[inline(always)]
pub fn floor_i64(x: f64) -> i64 {
    let i = x as i64;
    i - ((i as f64) > x) as i64
}

fn avx2_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        if std::env::var_os("VOXCAP_NO_AVX2").is_some() {
            return false;
        }
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `floor(t)` for |t| < 2²², with float operations and a bit cast only (the
/// saturating `as i32` cast does not vectorise). Outside that range the
/// result is meaningless, never undefined.
#[inline(always)]
pub fn floor_f32(t: f32) -> i32 {
    const MAGIC: f32 = 12_582_912.0; // 1.5 · 2²³: adding it rounds to an integer
    let r = (t + MAGIC) - MAGIC;
    let f = r - ((r > t) as u32 as f32);
    ((f + MAGIC).to_bits() as i32).wrapping_sub(MAGIC.to_bits() as i32)
}

/// Where a cell lands in one image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CellRect {
    /// Inclusive pixel rectangle `[u0, u1, v0, v1]` containing the pixel of every point of the cell.
    Rect([i64; 4]),
    /// The cell is too close to the camera or to the edge of the lens model to bound.
    Unbounded,
}

impl CamProjector {
    pub fn new(cam: &Camera) -> Self {
        let i = &cam.intrinsics;
        let max_r2 = cam.max_normalised_r2();
        let has_dist = !i.distortion.is_zero();
        let r2_max = if max_r2.is_finite() { max_r2 } else { 1.0 };
        let (lipschitz, deviation, step) = if has_dist {
            jacobian_bounds(&i.distortion, r2_max)
        } else {
            (vec![1.0], vec![0.0], f64::INFINITY)
        };
        let rot = cam.camera_from_world.rotation;
        let col = |v: DVec3| [v.x as f32, v.y as f32, v.z as f32];
        Self {
            rot: cam.camera_from_world.rotation,
            trans: cam.camera_from_world.translation,
            fx: i.fx,
            fy: i.fy,
            cx: i.cx,
            cy: i.cy,
            skew: i.skew,
            dist: i.distortion,
            has_dist,
            max_r2,
            lipschitz,
            deviation,
            lipschitz_inv_step: 1.0 / step,
            pixel_scale: i.fx.max(i.fy) + i.skew.abs(),
            width: i.width as i64,
            height: i.height as i64,
            f32s: F32Cam {
                fx: i.fx as f32,
                fy: i.fy as f32,
                cx: i.cx as f32,
                cy: i.cy as f32,
                skew: i.skew as f32,
                k: [
                    i.distortion.k1 as f32,
                    i.distortion.k2 as f32,
                    i.distortion.p1 as f32,
                    i.distortion.p2 as f32,
                    i.distortion.k3 as f32,
                ],
                max_r2: if max_r2.is_finite() {
                    max_r2 as f32
                } else {
                    f32::MAX
                },
                abs_skew: i.skew.abs() as f32,
                cols: [col(rot.x_axis), col(rot.y_axis), col(rot.z_axis)],
                // Rounded up, as it bounds a distance.
                az: ((rot.x_axis.z.abs() + rot.y_axis.z.abs() + rot.z_axis.z.abs()) * (1.0 + 1e-6))
                    as f32,
                tangential: i.distortion.p1 != 0.0 || i.distortion.p2 != 0.0,
            },
            avx2: avx2_available(),
        }
    }

    /// The camera frame of eight siblings of edge `child_voxels`, the first at
    /// voxel-centre-box centre `first_centre` (mm, world), on a grid of `voxel_mm`.
    #[inline]
    pub fn siblings(&self, first_centre: DVec3, child_voxels: usize, voxel_mm: f64) -> Siblings {
        self.siblings_at(first_centre, &self.sibling_steps(child_voxels, voxel_mm))
    }

    /// The steps between siblings of edge `child_voxels` (camera frame, mm),
    /// the part of [`Self::siblings`] the carver computes once per level.
    pub fn sibling_steps(&self, child_voxels: usize, voxel_mm: f64) -> [[f32; 3]; 3] {
        let step = child_voxels as f64 * voxel_mm;
        let f = |v: DVec3| [v.x as f32, v.y as f32, v.z as f32];
        [
            f(self.rot.x_axis * step),
            f(self.rot.y_axis * step),
            f(self.rot.z_axis * step),
        ]
    }

    /// [`Self::siblings`] with the steps given.
    #[inline]
    pub fn siblings_at(&self, first_centre: DVec3, steps: &[[f32; 3]; 3]) -> Siblings {
        let c0 = self.rot * first_centre + self.trans;
        Siblings {
            c0: [c0.x as f32, c0.y as f32, c0.z as f32],
            sx: steps[0],
            sy: steps[1],
            sz: steps[2],
        }
    }

    /// Pixel rectangles of the eight siblings: each holds the pixel of every
    /// point of the axis-aligned box of half-edge `half_edge` mm around its
    /// centre, grown by `extra_px` pixels each way, given `deviation`, a bound
    /// on the distortion Jacobian minus the identity over the region they
    /// lie in. The bound follows the box (not its circumsphere) through the
    /// rotation and perspective exactly, so each side is as tight as the
    /// camera's view of the box allows. Lanes the camera cannot bound (too
    /// close, beyond the lens model) are clear in `ok`. Written over fixed
    /// arrays so the compiler vectorises it.
    #[inline]
    pub fn rects8(&self, s: &Siblings, half_edge: f32, extra_px: f32, deviation: f32) -> Rects8 {
        let p = RectParams {
            half_edge,
            extra_px,
            deviation,
        };
        #[cfg(target_arch = "x86_64")]
        if self.avx2 {
            // SAFETY: `avx2` is set only when the CPU reports AVX2 and FMA
            // (`is_x86_feature_detected!` in `new`), which is all the
            // `target_feature` function requires.
            return unsafe {
                if self.f32s.tangential {
                    rects8_avx2::<true>(&self.f32s, s, &p)
                } else {
                    rects8_avx2::<false>(&self.f32s, s, &p)
                }
            };
        }
        if self.f32s.tangential {
            rects8_kernel::<true>(&self.f32s, s, &p)
        } else {
            rects8_kernel::<false>(&self.f32s, s, &p)
        }
    }

    /// The centre pixels of eight sibling voxels (child edge 1), for the
    /// leaves of both carvers.
    #[inline]
    pub fn centres8(&self, s: &Siblings) -> Centres8 {
        #[cfg(target_arch = "x86_64")]
        if self.avx2 {
            // SAFETY: `avx2` is set only when the CPU reports AVX2 and FMA,
            // which is all the `target_feature` function requires.
            return unsafe {
                if self.f32s.tangential {
                    centres8_avx2::<true>(&self.f32s, s)
                } else {
                    centres8_avx2::<false>(&self.f32s, s)
                }
            };
        }
        if self.f32s.tangential {
            centres8_kernel::<true>(&self.f32s, s)
        } else {
            centres8_kernel::<false>(&self.f32s, s)
        }
    }

    #[inline]
    fn to_pixel(&self, n: DVec2) -> DVec2 {
        let d = if self.has_dist { self.dist.apply(n) } else { n };
        DVec2::new(
            self.fx * d.x + self.skew * d.y + self.cx,
            self.fy * d.y + self.cy,
        )
    }

    /// The pixel a world point (mm) falls in, or `None` when the camera
    /// cannot see it (behind the camera, outside the lens model).
    #[inline]
    pub fn pixel(&self, p: DVec3) -> Option<(i64, i64)> {
        let c = self.rot * p + self.trans;
        if c.z <= 1e-6 {
            return None;
        }
        let inv_z = 1.0 / c.z;
        let n = DVec2::new(c.x * inv_z, c.y * inv_z);
        if n.x * n.x + n.y * n.y > self.max_r2 {
            return None;
        }
        let px = self.to_pixel(n);
        Some((floor_i64(px.x + 0.5), floor_i64(px.y + 0.5)))
    }

    /// A rectangle holding the pixels of every point within `half_diag` of `centre`.
    ///
    /// For an offset of length ≤ h from a point at depth z with normalised
    /// coordinates n, the normalised coordinates move by at most
    /// h·sqrt(1 + |n|²)/(z − h) ≤ h·(1 + |n|²/2)·(1 + 2h/z)/z (when h/z ≤ ½),
    /// and the pixel by that times the distortion's Jacobian bound over the
    /// disk reached (radius² ≤ 2|n|² + 2·moved²) times the focal length.
    /// Written without square roots and with one division: it runs per voxel.
    #[inline]
    pub fn rect(&self, centre: DVec3, half_diag: f64) -> CellRect {
        self.rect_plus(centre, half_diag, 0.0)
    }

    /// Two rectangles around the same projection: radius grown by
    /// `outer_px` and by `inner_px` pixels (`None` when unbounded).
    #[inline]
    pub fn rect_pair(
        &self,
        centre: DVec3,
        half_diag: f64,
        outer_px: f64,
        inner_px: f64,
    ) -> Option<([i64; 4], [i64; 4])> {
        let c = self.rot * centre + self.trans;
        if c.z <= 1.0 {
            return None;
        }
        let inv_z = 1.0 / c.z;
        let eps = half_diag * inv_z;
        if eps > 0.5 {
            return None;
        }
        let n = DVec2::new(c.x * inv_z, c.y * inv_z);
        let n2 = n.x * n.x + n.y * n.y;
        let nr = eps * (1.0 + 0.5 * n2) * (1.0 + 2.0 * eps);
        let reach2 = 2.0 * (n2 + nr * nr);
        if reach2 > self.max_r2 {
            return None;
        }
        let px = self.to_pixel(n);
        let li = ((reach2 * self.lipschitz_inv_step) as usize).min(self.lipschitz.len() - 1);
        let rb = self.lipschitz[li] * self.pixel_scale * nr * (1.0 + 1e-9) + 1e-6;
        let rect = |r: f64| {
            [
                floor_i64(px.x - r + 0.5),
                floor_i64(px.x + r + 0.5),
                floor_i64(px.y - r + 0.5),
                floor_i64(px.y + r + 0.5),
            ]
        };
        let (ro, ri) = (rb + outer_px, rb + inner_px);
        if !ro.is_finite() {
            return None;
        }
        Some((rect(ro), rect(ri)))
    }

    /// Bounds that hold for every voxel of a top cell (`centre` ± `half`):
    /// the voxel footprint radius in pixels (0 when `cube_half` is 0, `∞`
    /// when the box is too close or leaves the lens model) and the bound on
    /// the distortion Jacobian minus the identity over the disk the box's
    /// voxel centres reach (for [`Self::rects8`]).
    pub fn top_bounds(&self, centre: DVec3, half: f64, cube_half: f64) -> (f32, f32) {
        let c = self.rot * centre + self.trans;
        let zmin = c.z - half - cube_half;
        if zmin <= 1.0 {
            return (f32::INFINITY, f32::INFINITY);
        }
        let nb = ((c.x * c.x + c.y * c.y).sqrt() + half) / zmin;
        let ring = |reach2: f64| -> usize {
            if reach2 > self.max_r2 {
                usize::MAX
            } else {
                (reach2 * self.lipschitz_inv_step) as usize
            }
        };
        let lip_at = |reach2: f64| self.lipschitz[ring(reach2).min(self.lipschitz.len() - 1)];
        let dev = self.deviation[ring(nb * nb).min(self.deviation.len() - 1)];
        let dev = (dev * 1.0001 + 1e-6) as f32;
        if cube_half == 0.0 {
            return (0.0, dev);
        }
        let nr = cube_half * (1.0 + nb * nb).sqrt() / zmin;
        let reach2 = (nb + nr) * (nb + nr);
        if reach2 > self.max_r2 {
            return (f32::INFINITY, dev);
        }
        (
            (lip_at(reach2) * self.pixel_scale * nr * (1.0 + 1e-9)) as f32,
            dev,
        )
    }

    /// As [`Self::rect`], the radius grown by `extra_px` pixels.
    #[inline]
    pub fn rect_plus(&self, centre: DVec3, half_diag: f64, extra_px: f64) -> CellRect {
        let c = self.rot * centre + self.trans;
        if c.z <= 1.0 {
            return CellRect::Unbounded;
        }
        let inv_z = 1.0 / c.z;
        let eps = half_diag * inv_z;
        if eps > 0.5 {
            return CellRect::Unbounded;
        }
        let n = DVec2::new(c.x * inv_z, c.y * inv_z);
        let n2 = n.x * n.x + n.y * n.y;
        let nr = eps * (1.0 + 0.5 * n2) * (1.0 + 2.0 * eps);
        let reach2 = 2.0 * (n2 + nr * nr);
        if reach2 > self.max_r2 {
            return CellRect::Unbounded;
        }
        let px = self.to_pixel(n);
        let li = ((reach2 * self.lipschitz_inv_step) as usize).min(self.lipschitz.len() - 1);
        let r = self.lipschitz[li] * self.pixel_scale * nr * (1.0 + 1e-9) + 1e-6 + extra_px;
        if !r.is_finite() {
            return CellRect::Unbounded;
        }
        CellRect::Rect([
            floor_i64(px.x - r + 0.5),
            floor_i64(px.x + r + 0.5),
            floor_i64(px.y - r + 0.5),
            floor_i64(px.y + r + 0.5),
        ])
    }

    /// Whether the camera sees any part of the box `[lo, hi]` (mm).
    pub fn sees_box(&self, lo: DVec3, hi: DVec3) -> bool {
        let steps = 8;
        for a in 0..=steps {
            for b in 0..=steps {
                for c in 0..=steps {
                    let t = DVec3::new(a as f64, b as f64, c as f64) / steps as f64;
                    let p = lo + (hi - lo) * t;
                    if let Some((u, v)) = self.pixel(p)
                        && u >= 0
                        && v >= 0
                        && u < self.width
                        && v < self.height
                    {
                        return true;
                    }
                }
            }
        }
        false
    }
}

/// Bounds on the spectral norm of the distortion Jacobian over growing disks
/// up to squared radius `r2_max`: entry `i` covers squared radius
/// `(i + 1) · step`. Sampled on a polar grid with a 2 % margin (the Jacobian
/// is smooth), and non-decreasing.
fn jacobian_bounds(d: &Distortion, r2_max: f64) -> (Vec<f64>, Vec<f64>, f64) {
    let rings = 1024;
    let step = r2_max / rings as f64;
    let mut lip = Vec::with_capacity(rings + 1);
    let mut dev = Vec::with_capacity(rings + 1);
    let (mut worst, mut worst_dev) = (0.0f64, 0.0f64);
    let spokes = 72;
    // Spectral norm of the 2×2 matrix with columns (a11, a21), (a12, a22).
    let norm = |a11: f64, a21: f64, a12: f64, a22: f64| {
        let s1 = a11 * a11 + a12 * a12 + a21 * a21 + a22 * a22;
        let det = a11 * a22 - a12 * a21;
        let disc = (s1 * s1 - 4.0 * det * det).max(0.0).sqrt();
        ((s1 + disc) / 2.0).sqrt()
    };
    for i in 0..=rings {
        let r = (step * (i as f64 + 1.0)).sqrt();
        for k in 0..spokes {
            let a = std::f64::consts::TAU * k as f64 / spokes as f64;
            let (cx, cy) = d.jacobian(DVec2::new(r * a.cos(), r * a.sin()));
            worst = worst.max(norm(cx.x, cx.y, cy.x, cy.y));
            worst_dev = worst_dev.max(norm(cx.x - 1.0, cx.y, cy.x, cy.y - 1.0));
        }
        lip.push(worst * 1.02);
        // The sampled maximum, with the same relative allowance between
        // spokes and an absolute one for a lens that is nearly none.
        dev.push(worst_dev * 1.02 + 1e-4);
    }
    (lip, dev, step)
}

#[cfg(test)]
mod tests {
    use super::*;
    use voxcap_core::geometry::Intrinsics;
    use voxcap_core::rng::Rng;

    #[test]
    fn avx2_and_generic_kernels_agree_bit_for_bit() {
        let intr = Intrinsics {
            width: 648,
            height: 490,
            fx: 531.0,
            fy: 540.0,
            cx: 323.5,
            cy: 244.5,
            skew: 0.0,
            distortion: Distortion::from_array([-0.12, 0.02, 0.001, -0.002, 0.003]),
        };
        let cam = Camera::look_at(
            "c",
            intr,
            DVec3::new(-3500.0, -1750.0, 2900.0),
            DVec3::new(0.0, 0.0, 1100.0),
        );
        let p = CamProjector::new(&cam);
        let mut rng = Rng::new(11);
        for _ in 0..2000 {
            let c = DVec3::new(
                rng.range(-1000.0, 1000.0),
                rng.range(-1000.0, 1000.0),
                rng.range(0.0, 2200.0),
            );
            let sib = p.siblings(c, 1 << rng.below(5), 5.0);
            let params = RectParams {
                half_edge: if rng.below(4) == 0 {
                    0.0
                } else {
                    rng.range(0.0, 50.0) as f32
                },
                extra_px: 0.02,
                deviation: rng.range(0.0, 0.2) as f32,
            };
            let generic = rects8_kernel::<true>(&p.f32s, &sib, &params);
            let centres = centres8_kernel::<true>(&p.f32s, &sib);
            assert_eq!(p.centres8(&sib), centres);
            // Without tangential terms, skipping them changes no bit.
            let radial_only = F32Cam {
                k: [p.f32s.k[0], p.f32s.k[1], 0.0, 0.0, p.f32s.k[4]],
                ..p.f32s.clone()
            };
            assert_eq!(
                rects8_kernel::<true>(&radial_only, &sib, &params),
                rects8_kernel::<false>(&radial_only, &sib, &params)
            );
            assert_eq!(
                centres8_kernel::<true>(&radial_only, &sib),
                centres8_kernel::<false>(&radial_only, &sib)
            );
            #[cfg(target_arch = "x86_64")]
            if p.avx2 {
                // SAFETY: p.avx2 says the CPU has AVX2 and FMA.
                assert_eq!(unsafe { centres8_avx2::<true>(&p.f32s, &sib) }, centres);
                // SAFETY: as above.
                let fast = unsafe { rects8_avx2::<true>(&p.f32s, &sib, &params) };
                assert_eq!(fast, generic);
                // SAFETY: as above.
                let fast = unsafe { rects8_avx2::<false>(&radial_only, &sib, &params) };
                assert_eq!(fast, rects8_kernel::<false>(&radial_only, &sib, &params));
            }
            // Every lane's rectangle holds its centre's pixel.
            for i in 0..8 {
                if generic.ok & centres.ok & (1 << i) != 0 {
                    let [u0, u1, v0, v1] = generic.get(i);
                    assert!(
                        (u0..=u1).contains(&centres.pu[i]) && (v0..=v1).contains(&centres.pv[i])
                    );
                }
            }
            assert_eq!(
                p.rects8(&sib, params.half_edge, params.extra_px, params.deviation),
                generic
            );
        }
    }

    /// Each sibling's rectangle holds the pixel of every point of its box
    /// (corners first: the box's extremes are there), for strongly
    /// distorted lenses, with skew, seen from anywhere around the volume.
    #[test]
    fn rects8_hold_every_point_of_each_box() {
        let mut rng = Rng::new(17);
        let mut checked = 0u64;
        for trial in 0..60 {
            let intr = Intrinsics {
                width: 648,
                height: 490,
                fx: rng.range(300.0, 900.0),
                fy: rng.range(300.0, 900.0),
                cx: rng.range(280.0, 360.0),
                cy: rng.range(200.0, 290.0),
                skew: if trial % 3 == 0 {
                    rng.range(-3.0, 3.0)
                } else {
                    0.0
                },
                distortion: Distortion::from_array([
                    rng.range(-0.3, 0.15),
                    rng.range(-0.05, 0.08),
                    rng.range(-0.004, 0.004),
                    rng.range(-0.004, 0.004),
                    rng.range(-0.01, 0.01),
                ]),
            };
            let eye = DVec3::new(rng.normal(), rng.normal(), rng.normal().abs() * 0.5 + 0.1)
                .normalize()
                * rng.range(2500.0, 4500.0);
            let cam = Camera::look_at("c", intr, eye, DVec3::new(0.0, 0.0, 1000.0));
            let p = CamProjector::new(&cam);
            for _ in 0..60 {
                let c = DVec3::new(
                    rng.range(-1000.0, 1000.0),
                    rng.range(-1000.0, 1000.0),
                    rng.range(0.0, 2200.0),
                );
                let child = 1usize << rng.below(5);
                let voxel = rng.range(2.0, 20.0);
                let sib = p.siblings(c, child, voxel);
                let a = (child as f64 - 1.0) * voxel * 0.5;
                let step = child as f64 * voxel;
                // The deviation bound of a box holding all eight siblings.
                let all = c + DVec3::splat(step * 0.5);
                let (_, dev) = p.top_bounds(all, (step * 0.5 + a) * 3f64.sqrt(), 0.0);
                if !dev.is_finite() {
                    continue;
                }
                let rects = p.rects8(&sib, a as f32, 0.02, dev);
                for (i, b) in CHILD_BITS.iter().enumerate() {
                    if rects.ok & (1 << i) == 0 {
                        continue;
                    }
                    let [u0, u1, v0, v1] = rects.get(i);
                    let centre = c + DVec3::new(b[0] as f64, b[1] as f64, b[2] as f64) * step;
                    for k in 0..16 {
                        let d = if k < 8 {
                            DVec3::new(
                                if k & 1 == 0 { -a } else { a },
                                if k & 2 == 0 { -a } else { a },
                                if k & 4 == 0 { -a } else { a },
                            )
                        } else {
                            DVec3::new(rng.range(-a, a), rng.range(-a, a), rng.range(-a, a))
                        };
                        if let Some((u, v)) = p.pixel(centre + d) {
                            checked += 1;
                            assert!(
                                (u0 as i64..=u1 as i64).contains(&u)
                                    && (v0 as i64..=v1 as i64).contains(&v),
                                "trial {trial}: box point -> ({u}, {v}) outside {:?}",
                                [u0, u1, v0, v1]
                            );
                        }
                    }
                }
            }
        }
        assert!(checked > 100_000, "{checked} points checked");
    }

    #[test]
    fn fast_floor_matches_floor() {
        let mut rng = Rng::new(2);
        for _ in 0..100_000 {
            let t = rng.range(-5000.0, 5000.0) as f32;
            assert_eq!(floor_f32(t), t.floor() as i32, "{t}");
        }
        for t in [
            0.0f32,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            2.999_999_8,
            -3.0,
            4_000_000.0,
            -4_000_000.5,
        ] {
            assert_eq!(floor_f32(t), t.floor() as i32, "{t}");
        }
    }

    #[test]
    fn rect_contains_every_point_of_the_cell() {
        let intr = Intrinsics {
            width: 648,
            height: 490,
            fx: 531.0,
            fy: 540.0,
            cx: 323.5,
            cy: 244.5,
            skew: 0.0,
            distortion: Distortion::from_array([-0.12, 0.02, 0.001, -0.002, 0.0]),
        };
        let cam = Camera::look_at(
            "c",
            intr,
            DVec3::new(-3500.0, -1750.0, 2900.0),
            DVec3::new(0.0, 0.0, 1100.0),
        );
        let p = CamProjector::new(&cam);
        let mut rng = Rng::new(5);
        for _ in 0..2000 {
            let c = DVec3::new(
                rng.range(-1000.0, 1000.0),
                rng.range(-1000.0, 1000.0),
                rng.range(0.0, 2200.0),
            );
            let h = rng.range(1.0, 150.0);
            let CellRect::Rect([u0, u1, v0, v1]) = p.rect(c, h) else {
                continue;
            };
            for _ in 0..20 {
                let dir = DVec3::new(rng.normal(), rng.normal(), rng.normal()).normalize();
                let q = c + dir * h * rng.next_f64().cbrt();
                if let Some((u, v)) = p.pixel(q) {
                    assert!(
                        u >= u0 && u <= u1 && v >= v0 && v <= v1,
                        "{q} -> ({u},{v}) outside {:?}",
                        [u0, u1, v0, v1]
                    );
                }
            }
        }
    }
}
