//! The paper's matching function (eq 8): the number of surface voxels that
//! fall inside a cylinder (or the head sphere), with a shell tolerance of
//! about one voxel on the radius.
//!
//! A search evaluates one joint's cylinder in many candidate directions. The
//! surface voxels that any candidate can reach are gathered once from the
//! hull's block index into a small structure-of-arrays buffer (relative to
//! the cylinder's start), and every candidate is then a branch-free pass
//! over that buffer that the compiler vectorises — never a scan of all voxels.

use crate::carve::Hull;
use glam::Vec3;

/// Surface points near one search, relative to an anchor, structure of arrays.
#[derive(Clone, Debug, Default)]
pub struct LocalPoints {
    pub anchor: Vec3,
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    /// |p − anchor|², cached.
    d2: Vec<f32>,
    /// Weight of each point in scores (voxels another part has claimed count less).
    w: Vec<f32>,
    /// Index of each point in the hull's surface list.
    idx: Vec<u32>,
}

impl LocalPoints {
    pub fn len(&self) -> usize {
        self.x.len()
    }

    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// Gathers the hull's surface points within `radius` of `anchor`, except
    /// those for which `exclude` returns true.
    pub fn gather(
        &mut self,
        hull: &Hull,
        anchor: Vec3,
        radius: f32,
        exclude: impl Fn(Vec3) -> bool,
    ) {
        self.gather_every(hull, anchor, radius, 1, exclude)
    }

    /// As [`Self::gather`], keeping one accepted point in `stride` (a uniform
    /// subsample for coarse searches).
    pub fn gather_every(
        &mut self,
        hull: &Hull,
        anchor: Vec3,
        radius: f32,
        stride: usize,
        exclude: impl Fn(Vec3) -> bool,
    ) {
        self.gather_weighted(hull, anchor, radius, stride, &[], 1.0, exclude)
    }

    /// As [`Self::gather_every`], weighting points flagged in `claims`
    /// (indexed like the hull's surface list) by `claimed_weight`.
    #[allow(clippy::too_many_arguments)]
    pub fn gather_weighted(
        &mut self,
        hull: &Hull,
        anchor: Vec3,
        radius: f32,
        stride: usize,
        claims: &[u8],
        claimed_weight: f32,
        exclude: impl Fn(Vec3) -> bool,
    ) {
        let stride = stride.max(1);
        let mut k = 0usize;
        self.anchor = anchor;
        self.x.clear();
        self.y.clear();
        self.z.clear();
        self.d2.clear();
        self.w.clear();
        self.idx.clear();
        let r2 = radius * radius;
        let lo = anchor - Vec3::splat(radius);
        let hi = anchor + Vec3::splat(radius);
        hull.for_blocks_in(lo, hi, |first, pts| {
            for (i, p) in pts.iter().enumerate() {
                let q = *p - anchor;
                let d2 = q.length_squared();
                if d2 <= r2 && !exclude(*p) {
                    k += 1;
                    if !k.is_multiple_of(stride) {
                        continue;
                    }
                    let gi = first + i;
                    self.x.push(q.x);
                    self.y.push(q.y);
                    self.z.push(q.z);
                    self.d2.push(d2);
                    self.w.push(if claims.get(gi).copied().unwrap_or(0) != 0 {
                        claimed_weight
                    } else {
                        1.0
                    });
                    self.idx.push(gi as u32);
                }
            }
        });
    }

    /// Flags in `claims` the points within `r` of the cylinder from `start`
    /// (relative to the anchor) along `dir` for `len`.
    pub fn claim_cylinder(&self, start: Vec3, dir: Vec3, len: f32, r: f32, claims: &mut [u8]) {
        for i in 0..self.x.len() {
            let q = Vec3::new(self.x[i], self.y[i], self.z[i]) - start;
            let t = q.dot(dir);
            if t >= 0.0
                && t <= len
                && (q - dir * t).length_squared() <= r * r
                && let Some(c) = claims.get_mut(self.idx[i] as usize)
            {
                *c = 1;
            }
        }
    }

    /// Points inside the cylinder from `start` (relative to the anchor) along
    /// unit `dir` for `len`, radius `r`.
    #[inline]
    pub fn count_cylinder(&self, start: Vec3, dir: Vec3, len: f32, r: f32) -> u32 {
        self.count_cylinder_core(start, dir, len, r, 0.0).0
    }

    /// As [`Self::count_cylinder`], and the points within `core` of the axis
    /// (surface voxels of other parts, or of a misplaced cylinder's own body).
    #[inline]
    pub fn count_cylinder_core(
        &self,
        start: Vec3,
        dir: Vec3,
        len: f32,
        r: f32,
        core: f32,
    ) -> (u32, u32) {
        let r2 = r * r;
        let c2 = core * core;
        let mut inner = 0u32;
        // t = (p − s)·d; |p − s|² = |p|² − 2 p·s + |s|².
        let s2 = start.length_squared();
        let sd = start.dot(dir);
        let mut count = 0u32;
        let n = self.x.len();
        let (xs, ys, zs, ds) = (&self.x[..n], &self.y[..n], &self.z[..n], &self.d2[..n]);
        for i in 0..n {
            let (x, y, z) = (xs[i], ys[i], zs[i]);
            let pd = x * dir.x + y * dir.y + z * dir.z;
            let ps = x * start.x + y * start.y + z * start.z;
            let t = pd - sd;
            let q2 = ds[i] - 2.0 * ps + s2;
            let perp2 = q2 - t * t;
            let along = (t >= 0.0) & (t <= len);
            count += (along & (perp2 <= r2)) as u32;
            inner += (along & (perp2 <= c2)) as u32;
        }
        (count, inner)
    }

    /// The shell score of a cylinder: every point between the cylinder's ends
    /// scores `1 − |perp − r| / w` when within `w` of the cylinder surface
    /// (a surface voxel where the surface should be), and `−core_weight` when
    /// deeper than `r − w` inside (a voxel the cylinder should not contain).
    /// Also returns the eq 8 count (points within `r + tol`).
    #[inline]
    pub fn shell_score(
        &self,
        start: Vec3,
        dir: Vec3,
        len: f32,
        r: f32,
        w: f32,
        core_weight: f32,
        tol: f32,
    ) -> (f32, u32) {
        #[cfg(target_arch = "x86_64")]
        if *AVX2 {
            // SAFETY: AVX2 and FMA were detected on this CPU (see `AVX2`),
            // which is all the `target_feature` function requires.
            return unsafe { shell_score_avx2(self, start, dir, len, r, w, core_weight, tol) };
        }
        shell_score_kernel(self, start, dir, len, r, w, core_weight, tol)
    }
}

/// Whether the CPU runs the 8-lane (AVX2 + FMA) build of the scoring kernel.
#[cfg(target_arch = "x86_64")]
static AVX2: std::sync::LazyLock<bool> = std::sync::LazyLock::new(|| {
    std::env::var_os("VOXCAP_NO_AVX2").is_none()
        && std::arch::is_x86_feature_detected!("avx2")
        && std::arch::is_x86_feature_detected!("fma")
});

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
fn shell_score_avx2(
    p: &LocalPoints,
    start: Vec3,
    dir: Vec3,
    len: f32,
    r: f32,
    w: f32,
    core_weight: f32,
    tol: f32,
) -> (f32, u32) {
    shell_score_kernel(p, start, dir, len, r, w, core_weight, tol)
}

/// The shell score over fixed 8-lane chunks (vectorised by the compiler;
/// no float contraction or reordering, so every instruction set agrees).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn shell_score_kernel(
    this: &LocalPoints,
    start: Vec3,
    dir: Vec3,
    len: f32,
    r: f32,
    w: f32,
    core_weight: f32,
    tol: f32,
) -> (f32, u32) {
    {
        let s2 = start.length_squared();
        let sd = start.dot(dir);
        let inv_w = 1.0 / w;
        let inner = (r - w).max(0.0);
        let inner2 = inner * inner;
        let outer = r + w;
        let outer2 = outer * outer;
        let eq8 = (r + tol) * (r + tol);
        // Eight independent partial sums: a fixed order the compiler can vectorise.
        let mut score = [0f32; 8];
        let mut count = [0u32; 8];
        let n = this.x.len();
        let full = n / 8 * 8;
        let pad = |v: &[f32], i: usize| -> [f32; 8] {
            let mut out = [0f32; 8];
            let m = (v.len() - i).min(8);
            out[..m].copy_from_slice(&v[i..i + m]);
            out
        };
        let mut i = 0;
        while i < n {
            let (xs, ys, zs, ds, ws, valid) = if i < full {
                let c = |v: &[f32]| -> [f32; 8] { v[i..i + 8].try_into().expect("8 lanes") };
                (
                    c(&this.x),
                    c(&this.y),
                    c(&this.z),
                    c(&this.d2),
                    c(&this.w),
                    8,
                )
            } else {
                (
                    pad(&this.x, i),
                    pad(&this.y, i),
                    pad(&this.z, i),
                    pad(&this.d2, i),
                    pad(&this.w, i),
                    n - i,
                )
            };
            for k in 0..8 {
                let (x, y, z) = (xs[k], ys[k], zs[k]);
                let pd = x * dir.x + y * dir.y + z * dir.z;
                let ps = x * start.x + y * start.y + z * start.z;
                let t = pd - sd;
                let perp2 = (ds[k] - 2.0 * ps + s2 - t * t).max(0.0);
                let along = (t >= 0.0) & (t <= len) & (k < valid);
                let perp = perp2.sqrt();
                let near = (1.0 - (perp - r).abs() * inv_w).max(0.0);
                let in_shell = (along & (perp2 <= outer2) & (perp2 >= inner2)) as u32 as f32;
                let deep = (along & (perp2 < inner2)) as u32 as f32;
                score[k] += ws[k] * (in_shell * near - deep * core_weight);
                count[k] += (along & (perp2 <= eq8)) as u32;
            }
            i += 8;
        }
        (score.iter().sum(), count.iter().sum())
    }
}

impl LocalPoints {
    /// Points inside the sphere at `centre` (relative to the anchor), radius `r`.
    #[inline]
    pub fn count_sphere(&self, centre: Vec3, r: f32) -> u32 {
        let r2 = r * r;
        let mut count = 0u32;
        let n = self.x.len();
        let (xs, ys, zs) = (&self.x[..n], &self.y[..n], &self.z[..n]);
        for i in 0..n {
            let (dx, dy, dz) = (xs[i] - centre.x, ys[i] - centre.y, zs[i] - centre.z);
            count += (dx * dx + dy * dy + dz * dz <= r2) as u32;
        }
        count
    }

    /// Every `k`-th point into `out` (a subsample for coarse searches).
    pub fn subsample_into(&self, k: usize, out: &mut LocalPoints) {
        let k = k.max(1);
        out.anchor = self.anchor;
        out.x.clear();
        out.y.clear();
        out.z.clear();
        out.d2.clear();
        out.w.clear();
        out.idx.clear();
        for i in (0..self.x.len()).step_by(k) {
            out.x.push(self.x[i]);
            out.y.push(self.y[i]);
            out.z.push(self.z[i]);
            out.d2.push(self.d2[i]);
            out.w.push(self.w[i]);
            out.idx.push(self.idx[i]);
        }
    }

    /// The points, for tests and initialisation (absolute coordinates).
    pub fn points(&self) -> impl Iterator<Item = Vec3> + '_ {
        (0..self.x.len()).map(move |i| Vec3::new(self.x[i], self.y[i], self.z[i]) + self.anchor)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pts(v: &[Vec3]) -> LocalPoints {
        let mut l = LocalPoints::default();
        for (i, p) in v.iter().enumerate() {
            l.x.push(p.x);
            l.y.push(p.y);
            l.z.push(p.z);
            l.d2.push(p.length_squared());
            l.w.push(1.0);
            l.idx.push(i as u32);
        }
        l
    }

    #[test]
    fn cylinder_and_sphere_counts_match_brute_force() {
        let mut rng = voxcap_core::rng::Rng::new(4);
        let v: Vec<Vec3> = (0..3000)
            .map(|_| {
                Vec3::new(
                    rng.range(-300.0, 300.0) as f32,
                    rng.range(-300.0, 300.0) as f32,
                    rng.range(-300.0, 300.0) as f32,
                )
            })
            .collect();
        let l = pts(&v);
        for _ in 0..50 {
            let s = Vec3::new(
                rng.range(-50.0, 50.0) as f32,
                rng.range(-50.0, 50.0) as f32,
                rng.range(-50.0, 50.0) as f32,
            );
            let d = Vec3::new(
                rng.normal() as f32,
                rng.normal() as f32,
                rng.normal() as f32,
            )
            .normalize();
            let (len, r) = (rng.range(50.0, 300.0) as f32, rng.range(20.0, 120.0) as f32);
            let brute = v
                .iter()
                .filter(|p| {
                    let q = **p - s;
                    let t = q.dot(d);
                    t >= 0.0 && t <= len && (q - d * t).length_squared() <= r * r
                })
                .count() as u32;
            let got = l.count_cylinder(s, d, len, r);
            // Float rounding may move a point on the boundary.
            assert!(got.abs_diff(brute) <= 2, "{got} vs {brute}");
            let sb = v.iter().filter(|p| (**p - s).length() <= r).count() as u32;
            assert!(l.count_sphere(s, r).abs_diff(sb) <= 1);
        }
    }
}
