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

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;

/// The torso's cross-section a limb's gather leaves out: an elliptic
/// cylinder from `start` along the unit `axis`, open towards the top. A point
/// `p` is inside when `(p − start)·axis > 0` and
/// `((p − start)·across)² + ((p − start)·depth)² < 1`: `across` and `depth`
/// are perpendicular to the axis, each scaled by 1 / its semi-axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Section {
    pub start: Vec3,
    pub axis: Vec3,
    pub across: Vec3,
    pub depth: Vec3,
}

impl Section {
    #[inline(always)]
    pub fn contains(&self, p: Vec3) -> bool {
        let w = p - self.start;
        let (u, v) = (w.dot(self.across), w.dot(self.depth));
        (w.dot(self.axis) > 0.0) & (u * u + v * v < 1.0)
    }
}

/// The region a limb's gather keeps: the points within `lim` (squared:
/// `lim2`) of the segment from `a` along `seg`, outside the optional torso
/// section.
#[derive(Clone, Copy, Debug)]
pub struct Capsule {
    pub a: Vec3,
    pub seg: Vec3,
    /// 1 / |seg|².
    pub inv_len2: f32,
    pub lim2: f32,
    pub torso: Option<Section>,
}

/// The squared distance from `q` to the segment from the origin along
/// `seg` (`inv_len2` = 1 / |seg|²): the capsule test of the gathers and
/// selections (their SIMD builds do the same operations).
#[inline(always)]
fn segment_dist2(q: Vec3, seg: Vec3, inv_len2: f32) -> f32 {
    let t = (q.dot(seg) * inv_len2).clamp(0.0, 1.0);
    (q - seg * t).length_squared()
}

impl Capsule {
    /// Whether `p` lies outside the capsule or inside the torso.
    #[inline(always)]
    fn excludes(&self, p: Vec3) -> bool {
        let far = segment_dist2(p - self.a, self.seg, self.inv_len2) > self.lim2;
        far | self.torso.is_some_and(|t| t.contains(p))
    }
}

/// What one capsule gather keeps and how it weights it.
struct GatherConsts {
    anchor: Vec3,
    /// The anchor's ball, radius squared.
    r2: f32,
    cap: Capsule,
    stride: usize,
    claimed_weight: f32,
}

/// Whether the CPU runs the 16-lane (AVX-512F) selection loops.
#[cfg(target_arch = "x86_64")]
static AVX512: std::sync::LazyLock<bool> = std::sync::LazyLock::new(|| {
    std::env::var_os("VOXCAP_NO_AVX2").is_none()
        && std::env::var_os("VOXCAP_NO_AVX512").is_none()
        && std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("fma")
});

/// Surface points near one search, relative to an anchor, structure of arrays.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LocalPoints {
    pub anchor: Vec3,
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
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

    /// As [`Self::gather`] with nothing excluded: the same points in the
    /// same order, through the capsule gather's SIMD builds (a capsule of
    /// zero length whose limit is the ball's radius).
    pub fn gather_ball(&mut self, hull: &Hull, anchor: Vec3, radius: f32) {
        let cap = Capsule {
            a: anchor,
            seg: Vec3::ZERO,
            inv_len2: 1.0 / 1e-9,
            lim2: radius * radius,
            torso: None,
        };
        let near = (anchor, anchor, radius);
        self.gather_capsule(hull, anchor, radius, near, 1, &[], 1.0, cap);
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
        let near = (anchor, anchor, radius);
        self.gather_weighted(hull, anchor, radius, near, stride, &[], 1.0, exclude)
    }

    /// As [`Self::gather_every`] over the blocks within reach of `near` only
    /// (a segment and a distance: a caller's tighter bound of the region),
    /// weighting points
    /// flagged in `claims` (indexed like the hull's surface list) by
    /// `claimed_weight`.
    #[allow(clippy::too_many_arguments)]
    pub fn gather_weighted(
        &mut self,
        hull: &Hull,
        anchor: Vec3,
        radius: f32,
        near: (Vec3, Vec3, f32),
        stride: usize,
        claims: &[u8],
        claimed_weight: f32,
        exclude: impl Fn(Vec3) -> bool,
    ) {
        let stride = stride.max(1);
        let mut left = stride;
        let r2 = radius * radius;
        let (a, b, lim) = near;
        self.clear_for(anchor);
        hull.for_blocks_near_segment(a, b, lim, |first, pts| {
            for (i, p) in pts.iter().enumerate() {
                let q = *p - anchor;
                let d2 = q.length_squared();
                if d2 > r2 || exclude(*p) {
                    continue;
                }
                self.keep_every(stride, &mut left, first + i, q, claims, claimed_weight);
            }
        });
    }

    /// As [`Self::gather_weighted`] with the exclusion a [`Capsule`]: what
    /// a limb search gathers. The same points in the same order as the
    /// closure form, in 16 lanes where the CPU has AVX-512.
    #[allow(clippy::too_many_arguments)]
    pub fn gather_capsule(
        &mut self,
        hull: &Hull,
        anchor: Vec3,
        radius: f32,
        near: (Vec3, Vec3, f32),
        stride: usize,
        claims: &[u8],
        claimed_weight: f32,
        cap: Capsule,
    ) {
        let k = GatherConsts {
            anchor,
            r2: radius * radius,
            cap,
            stride: stride.max(1),
            claimed_weight,
        };
        let mut left = k.stride;
        self.clear_for(anchor);
        let (a, b, lim) = near;
        hull.for_blocks_near_segment(a, b, lim, |first, pts| {
            #[cfg(target_arch = "x86_64")]
            if *AVX512 {
                // SAFETY: AVX-512F was detected on this CPU (see `AVX512`),
                // all the `target_feature` function requires.
                unsafe { avx512::gather_run(self, first, pts, &k, claims, &mut left) };
                return;
            }
            #[cfg(target_arch = "x86_64")]
            if *AVX2 {
                // SAFETY: AVX2 was detected on this CPU (see `AVX2`), all
                // the `target_feature` function requires.
                unsafe { avx2::gather_run(self, first, pts, &k, claims, &mut left) };
                return;
            }
            for (i, p) in pts.iter().enumerate() {
                self.gather_one(first + i, *p, &k, claims, &mut left);
            }
        });
    }

    /// One point of [`Self::gather_capsule`] (the portable loop's body).
    #[inline(always)]
    fn gather_one(
        &mut self,
        gi: usize,
        p: Vec3,
        k: &GatherConsts,
        claims: &[u8],
        left: &mut usize,
    ) {
        let q = p - k.anchor;
        let d2 = q.length_squared();
        if d2 > k.r2 || k.cap.excludes(p) {
            return;
        }
        self.keep_every(k.stride, left, gi, q, claims, k.claimed_weight);
    }

    /// Keeps every `stride`-th accepted point (`left` counts down, no
    /// division): `q` relative to the anchor, `gi` its index in the hull's
    /// surface list, weighted by `claimed_weight` when `claims` flags it.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn keep_every(
        &mut self,
        stride: usize,
        left: &mut usize,
        gi: usize,
        q: Vec3,
        claims: &[u8],
        claimed_weight: f32,
    ) {
        *left -= 1;
        if *left > 0 {
            return;
        }
        *left = stride;
        self.x.push(q.x);
        self.y.push(q.y);
        self.z.push(q.z);
        self.w.push(if claims.get(gi).copied().unwrap_or(0) != 0 {
            claimed_weight
        } else {
            1.0
        });
        self.idx.push(gi as u32);
    }

    /// The length of the arrays a score reads (all equal when built here).
    #[inline(always)]
    fn score_len(&self) -> usize {
        self.x
            .len()
            .min(self.y.len())
            .min(self.z.len())
            .min(self.w.len())
    }

    /// Makes every array at least `n` long (the compaction's scratch room).
    fn grow_to(&mut self, n: usize) {
        if self.x.len() < n {
            for v in [&mut self.x, &mut self.y, &mut self.z, &mut self.w] {
                v.resize(n, 0.0);
            }
            self.idx.resize(n, 0);
        }
    }

    fn truncate(&mut self, n: usize) {
        for v in [&mut self.x, &mut self.y, &mut self.z, &mut self.w] {
            v.truncate(n);
        }
        self.idx.truncate(n);
    }

    /// Flags in `claims` the points within `r` of the cylinder from `start`
    /// (relative to the anchor) along `dir` for `len`.
    pub fn claim_cylinder(&self, start: Vec3, dir: Vec3, len: f32, r: f32, claims: &mut [u8]) {
        let r2 = r * r;
        let mut from = 0;
        #[cfg(target_arch = "x86_64")]
        if *AVX512 {
            // SAFETY: AVX-512F was detected on this CPU (see `AVX512`).
            from = unsafe { avx512::claim_cylinder(self, start, dir, len, r2, claims) };
        } else if *AVX2 {
            // SAFETY: AVX2 was detected on this CPU (see `AVX2`).
            from = unsafe { avx2::claim_cylinder(self, start, dir, len, r2, claims) };
        }
        self.claim_portable(from, start, dir, len, r2, claims);
    }

    /// The portable loop of [`Self::claim_cylinder`] from point `from` on
    /// (`r2` the radius squared).
    fn claim_portable(
        &self,
        from: usize,
        start: Vec3,
        dir: Vec3,
        len: f32,
        r2: f32,
        claims: &mut [u8],
    ) {
        let n = self.score_len().min(self.idx.len());
        for i in from..n {
            let q = Vec3::new(self.x[i], self.y[i], self.z[i]) - start;
            let t = q.dot(dir);
            if t >= 0.0
                && t <= len
                && (q - dir * t).length_squared() <= r2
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
        let (xs, ys, zs) = (&self.x[..n], &self.y[..n], &self.z[..n]);
        for i in 0..n {
            let (x, y, z) = (xs[i], ys[i], zs[i]);
            let pd = x * dir.x + y * dir.y + z * dir.z;
            let ps = x * start.x + y * start.y + z * start.z;
            let t = pd - sd;
            // |p|² in the order the probes' stored copy had (the counts
            // stay those of before).
            let q2 = (x * x + y * y + z * z) - 2.0 * ps + s2;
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
    #[allow(clippy::too_many_arguments)]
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
        self.shell_score_in(None, start, dir, len, r, w, core_weight, tol)
    }

    /// As [`Self::shell_score`], skipping each chunk of sixteen points whose
    /// bounding sphere (in `bounds`, made by [`Self::bound_chunks`] from
    /// these points) lies clear of the cylinder: the same score, to the bit,
    /// at a fraction of the cost when the cylinder covers little of the
    /// probe (the all-round searches of a recovery).
    #[inline]
    #[allow(clippy::too_many_arguments)]
    pub fn shell_score_pruned(
        &self,
        bounds: &ChunkBounds,
        start: Vec3,
        dir: Vec3,
        len: f32,
        r: f32,
        w: f32,
        core_weight: f32,
        tol: f32,
    ) -> (f32, u32) {
        assert_eq!(
            bounds.chunks,
            self.len() / CHUNK,
            "chunk bounds of another probe"
        );
        self.shell_score_in(Some(bounds), start, dir, len, r, w, core_weight, tol)
    }

    #[inline]
    #[allow(clippy::too_many_arguments)]
    fn shell_score_in(
        &self,
        pruned: Option<&ChunkBounds>,
        start: Vec3,
        dir: Vec3,
        len: f32,
        r: f32,
        w: f32,
        core_weight: f32,
        tol: f32,
    ) -> (f32, u32) {
        let k = ShellConsts::new(len, r, w, tol);
        #[cfg(target_arch = "x86_64")]
        {
            if *AVX512 {
                // SAFETY: AVX-512F and FMA were detected on this CPU (see
                // `AVX512`).
                return unsafe { avx512::shell_score(self, &k, start, dir, core_weight, pruned) };
            }
            if *AVX2 {
                // SAFETY: AVX2 and FMA were detected on this CPU (see
                // `AVX2`), which is all the `target_feature` function
                // requires.
                return unsafe { avx2::shell_score(self, &k, start, dir, core_weight, pruned) };
            }
        }
        // The portable loop scores every chunk: a scalar chunk test costs
        // about what the points it would skip do.
        let _ = pruned;
        shell_score_kernel::<PORTABLE_FUSES>(self, &k, start, dir, core_weight)
    }

    /// The bounding sphere of every full chunk of [`CHUNK`] points, in order
    /// (the last, shorter chunk has none: it is always scored).
    pub fn bound_chunks(&self, out: &mut ChunkBounds) {
        for v in [&mut out.cx, &mut out.cy, &mut out.cz, &mut out.cr] {
            v.clear();
        }
        let n = self.len() / CHUNK * CHUNK;
        out.chunks = n / CHUNK;
        #[cfg(target_arch = "x86_64")]
        if *AVX2 {
            // SAFETY: AVX2 was detected on this CPU (see `AVX2`).
            unsafe { avx2::bound_chunks(self, n, out) };
            out.pad();
            return;
        }
        self.bound_chunks_portable(n, out);
        out.pad();
    }

    /// [`Self::bound_chunks`]'s loop over the first `n` points (whole chunks).
    fn bound_chunks_portable(&self, n: usize, out: &mut ChunkBounds) {
        for c in (0..n).step_by(CHUNK) {
            let (xs, ys, zs) = (
                &self.x[c..c + CHUNK],
                &self.y[c..c + CHUNK],
                &self.z[c..c + CHUNK],
            );
            let lo_hi = |v: &[f32]| {
                v.iter()
                    .fold((f32::MAX, f32::MIN), |(lo, hi), &x| (lo.min(x), hi.max(x)))
            };
            let ((x0, x1), (y0, y1), (z0, z1)) = (lo_hi(xs), lo_hi(ys), lo_hi(zs));
            let centre = (Vec3::new(x0, y0, z0) + Vec3::new(x1, y1, z1)) * 0.5;
            // The farthest point's distance: one square root of the largest
            // square (the root is monotone, so the same value).
            let far2 = (0..CHUNK)
                .map(|i| (Vec3::new(xs[i], ys[i], zs[i]) - centre).length_squared())
                .fold(0.0f32, f32::max);
            let radius = far2.sqrt();
            out.cx.push(centre.x);
            out.cy.push(centre.y);
            out.cz.push(centre.z);
            out.cr.push(radius);
        }
    }
}

impl ChunkBounds {
    /// Pads to whole groups of 16: spheres of radius 0 too far to reach any
    /// cylinder (and never visited: past `chunks`).
    fn pad(&mut self) {
        while !self.cx.len().is_multiple_of(16) {
            self.cx.push(1e9);
            self.cy.push(1e9);
            self.cz.push(1e9);
            self.cr.push(0.0);
        }
    }
}

/// Points per chunk of [`ChunkBounds`].
pub const CHUNK: usize = 16;

/// Slack of the chunk test, mm: far more than the rounding of a point's
/// distance to a cylinder's axis in f32 (under 0.01 mm for probes within a
/// few metres), so a chunk the test skips has no point the kernel would
/// have counted.
const PRUNE_MARGIN_MM: f32 = 2.0;

/// Bounding spheres of a probe's chunks of [`CHUNK`] points (centre relative
/// to the probe's anchor, and radius; structure of arrays padded to whole
/// groups of 16), for [`LocalPoints::shell_score_pruned`].
#[derive(Clone, Debug, Default)]
pub struct ChunkBounds {
    cx: Vec<f32>,
    cy: Vec<f32>,
    cz: Vec<f32>,
    cr: Vec<f32>,
    /// Real chunks (the rest is padding).
    chunks: usize,
}

/// Whether the CPU runs the 8-lane (AVX2) builds of the selection loops and
/// the scoring kernel (where AVX-512 does not run).
#[cfg(target_arch = "x86_64")]
static AVX2: std::sync::LazyLock<bool> = std::sync::LazyLock::new(|| {
    std::env::var_os("VOXCAP_NO_AVX2").is_none()
        && std::arch::is_x86_feature_detected!("avx2")
        && std::arch::is_x86_feature_detected!("fma")
});

/// The build of the scoring and selection kernels this process runs:
/// `"AVX-512"`, `"AVX2"` or `"portable"` (`VOXCAP_NO_AVX512=1` and
/// `VOXCAP_NO_AVX2=1` step down). The benchmarks print it with their
/// figures: on one first-generation Zen EPYC the track bench read 26–33 ms
/// a frameset in the AVX2 build and 174 ms in the portable one.
pub fn kernel_build() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if *AVX512 {
            return "AVX-512";
        }
        if *AVX2 {
            return "AVX2";
        }
    }
    "portable"
}

/// Lanes of the shell score's sums: point `i` adds to lane `i % LANES` in
/// every build (portable, AVX2, AVX-512), and the lanes are summed in order
/// at the end, so all builds agree to the bit.
const LANES: usize = 8;

/// The per-call constants of the shell score.
struct ShellConsts {
    len: f32,
    r: f32,
    inv_w: f32,
    inner2: f32,
    outer2: f32,
    eq8: f32,
    /// The widest radius any term reaches, plus the chunk test's slack.
    prune_reach: f32,
}

impl ShellConsts {
    #[inline(always)]
    fn new(len: f32, r: f32, w: f32, tol: f32) -> Self {
        let inner = (r - w).max(0.0);
        let outer = r + w;
        Self {
            len,
            r,
            inv_w: 1.0 / w,
            inner2: inner * inner,
            outer2: outer * outer,
            eq8: (r + tol) * (r + tol),
            prune_reach: outer.max(inner).max(r + tol) + PRUNE_MARGIN_MM,
        }
    }

    /// Whether every point of a chunk with bounding sphere `b` lies farther
    /// than the widest radius (plus slack) from the cylinder's axis segment,
    /// so that each would add exactly +0 to the score and the count: the
    /// rule the AVX-512 kernel applies to 16 chunks at a time.
    #[cfg(test)]
    fn misses(&self, b: &[f32; 4], start: Vec3, dir: Vec3) -> bool {
        let q = Vec3::new(b[0], b[1], b[2]) - start;
        let t = q.dot(dir).clamp(0.0, self.len);
        let reach = self.prune_reach + b[3];
        (q - dir * t).length_squared() > reach * reach
    }

    /// Points `from..to` into their lanes (`i % LANES`), one at a time.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn tail<const FUSED: bool>(
        &self,
        p: &LocalPoints,
        from: usize,
        to: usize,
        dir: Vec3,
        start: Vec3,
        core_weight: f32,
        score: &mut [f32; LANES],
        count: &mut [u32; LANES],
    ) {
        for i in from..to {
            let (term, c) = self.point::<FUSED>(p.x[i], p.y[i], p.z[i], dir, start, core_weight);
            score[i % LANES] = fmadd::<FUSED>(p.w[i], term, score[i % LANES]);
            count[i % LANES] += c;
        }
    }

    /// One point's score term (before its weight) and eq 8 count, in fused
    /// multiply-adds (`FUSED`, as every SIMD build: then all give the same
    /// bits) or in separate ones. `near` falls to 0 at `r ± w`, the shell's
    /// edges, so it needs no shell test of its own; past the ends (`along`
    /// false) a point adds +0.
    #[inline(always)]
    fn point<const FUSED: bool>(
        &self,
        x: f32,
        y: f32,
        z: f32,
        dir: Vec3,
        start: Vec3,
        core_weight: f32,
    ) -> (f32, u32) {
        let (qx, qy, qz) = (x - start.x, y - start.y, z - start.z);
        let f = fmadd::<FUSED>;
        let t = f(qz, dir.z, f(qy, dir.y, qx * dir.x));
        let q2 = f(qz, qz, f(qy, qy, qx * qx));
        let perp2 = f(-t, t, q2).max(0.0);
        let along = (t >= 0.0) & (t <= self.len);
        let perp = perp2.sqrt();
        let near = f(-(perp - self.r).abs(), self.inv_w, 1.0).max(0.0);
        let deep = if perp2 < self.inner2 {
            core_weight
        } else {
            0.0
        };
        let term = if along { near - deep } else { 0.0 };
        (term, (along & (perp2 <= self.eq8)) as u32)
    }
}

/// `a · b + c`, rounded once (`FUSED`) or twice.
#[inline(always)]
fn fmadd<const FUSED: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FUSED { a.mul_add(b, c) } else { a * b + c }
}

/// Whether `f32::mul_add` is one instruction in the portable build (else a
/// library call, several times slower than a multiply and an add).
const PORTABLE_FUSES: bool = cfg!(any(target_arch = "aarch64", target_feature = "fma"));

/// The shell score over [`LANES`] lanes, lane `i % LANES` summing point `i`
/// (the order the SIMD builds keep), in fused multiply-adds when `FUSED`:
/// then its bits are the SIMD builds' (which all fuse). The portable build
/// fuses where the CPU does it in hardware ([`PORTABLE_FUSES`]); on an
/// x86-64 CPU without FMA its scores differ from the SIMD builds' in their
/// last bits (the same on every run).
#[inline(always)]
fn shell_score_kernel<const FUSED: bool>(
    this: &LocalPoints,
    k: &ShellConsts,
    start: Vec3,
    dir: Vec3,
    core_weight: f32,
) -> (f32, u32) {
    let mut score = [0f32; LANES];
    let mut count = [0u32; LANES];
    let n = this.x.len();
    k.tail::<FUSED>(this, 0, n, dir, start, core_weight, &mut score, &mut count);
    (score.iter().sum(), count.iter().sum())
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

    /// The points within `r` of `centre`, and of those the ones within
    /// `core` (`core` ≤ `r`), in one pass.
    pub fn count_ball_and_core(&self, centre: Vec3, r: f32, core: f32) -> (u32, u32) {
        let (r2, c2) = (r * r, core * core);
        let (mut ball, mut inner) = (0u32, 0u32);
        let n = self.x.len();
        let (xs, ys, zs) = (&self.x[..n], &self.y[..n], &self.z[..n]);
        for i in 0..n {
            let (dx, dy, dz) = (xs[i] - centre.x, ys[i] - centre.y, zs[i] - centre.z);
            let d2 = dx * dx + dy * dy + dz * dz;
            ball += (d2 <= r2) as u32;
            inner += (d2 <= c2) as u32;
        }
        (ball, inner)
    }

    /// Every `k`-th point into `out` (a subsample for coarse searches).
    pub fn subsample_into(&self, k: usize, out: &mut LocalPoints) {
        out.clear_for(self.anchor);
        let k = k.max(1);
        for (to, from) in [
            (&mut out.x, &self.x),
            (&mut out.y, &self.y),
            (&mut out.z, &self.z),
            (&mut out.w, &self.w),
        ] {
            to.extend(from.iter().step_by(k));
        }
        out.idx.extend(self.idx.iter().step_by(k));
    }

    /// Into `out`, the points within `lim` of the segment from `a` to `b`
    /// (both relative to the anchor). Every score whose cylinder lies within
    /// that capsule is the same on `out` as on `self`, over fewer points.
    pub fn select_near_segment(&self, a: Vec3, b: Vec3, lim: f32, out: &mut LocalPoints) {
        out.clear_for(self.anchor);
        let seg = b - a;
        let inv_len2 = 1.0 / seg.length_squared().max(1e-9);
        let lim2 = lim * lim;
        #[cfg(target_arch = "x86_64")]
        if *AVX512 {
            // SAFETY: AVX-512F was detected on this CPU (see `AVX512`).
            unsafe { avx512::select_near_segment(self, a, seg, inv_len2, lim2, out) };
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if *AVX2 {
            // SAFETY: AVX2 was detected on this CPU (see `AVX2`).
            unsafe { avx2::select_near_segment(self, a, seg, inv_len2, lim2, out) };
            return;
        }
        self.select_portable(a, seg, inv_len2, lim2, out);
    }

    /// The portable loop of [`Self::select_near_segment`]: a branch-free
    /// compaction into `out` (cleared by the caller).
    fn select_portable(&self, a: Vec3, seg: Vec3, inv_len2: f32, lim2: f32, out: &mut LocalPoints) {
        let n = self.x.len();
        out.grow_to(n);
        let mut m = 0usize;
        for i in 0..n {
            let q = Vec3::new(self.x[i], self.y[i], self.z[i]) - a;
            out.x[m] = self.x[i];
            out.y[m] = self.y[i];
            out.z[m] = self.z[i];
            out.w[m] = self.w[i];
            out.idx[m] = self.idx[i];
            m += (segment_dist2(q, seg, inv_len2) <= lim2) as usize;
        }
        out.truncate(m);
    }

    /// The selection's points `from..` one at a time, after a SIMD build's
    /// whole steps.
    #[cfg(target_arch = "x86_64")]
    fn select_tail(
        &self,
        from: usize,
        a: Vec3,
        seg: Vec3,
        inv_len2: f32,
        lim2: f32,
        out: &mut LocalPoints,
    ) {
        for j in from..self.len() {
            let q = Vec3::new(self.x[j], self.y[j], self.z[j]) - a;
            if segment_dist2(q, seg, inv_len2) <= lim2 {
                out.push_from(self, j);
            }
        }
    }

    /// Reserves room for `extra` more points plus one full store of `lanes`
    /// (a SIMD selection writes whole vectors into the spare capacity).
    #[cfg(target_arch = "x86_64")]
    fn reserve_lanes(&mut self, extra: usize, lanes: usize) {
        let n = extra + lanes;
        for v in [&mut self.x, &mut self.y, &mut self.z, &mut self.w] {
            v.reserve(n);
        }
        self.idx.reserve(n);
    }

    /// Sets every array's length to `m`.
    ///
    /// # Safety
    /// The first `m` elements of every array are initialised, and `m` is
    /// within each array's capacity.
    #[cfg(target_arch = "x86_64")]
    unsafe fn set_len_all(&mut self, m: usize) {
        // SAFETY: the caller initialised the first `m` elements, within
        // each array's capacity.
        unsafe {
            for v in [&mut self.x, &mut self.y, &mut self.z, &mut self.w] {
                v.set_len(m);
            }
            self.idx.set_len(m);
        }
    }

    fn clear_for(&mut self, anchor: Vec3) {
        self.anchor = anchor;
        self.x.clear();
        self.y.clear();
        self.z.clear();
        self.w.clear();
        self.idx.clear();
    }

    #[inline]
    fn push_from(&mut self, src: &LocalPoints, i: usize) {
        self.x.push(src.x[i]);
        self.y.push(src.y[i]);
        self.z.push(src.z[i]);
        self.w.push(src.w[i]);
        self.idx.push(src.idx[i]);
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
            l.w.push(1.0);
            l.idx.push(i as u32);
        }
        l
    }

    fn rand_vec(rng: &mut voxcap_core::rng::Rng, lo: f64, hi: f64) -> Vec3 {
        Vec3::new(
            rng.range(lo, hi) as f32,
            rng.range(lo, hi) as f32,
            rng.range(lo, hi) as f32,
        )
    }

    fn rand_dir(rng: &mut voxcap_core::rng::Rng) -> Vec3 {
        Vec3::new(
            rng.normal() as f32,
            rng.normal() as f32,
            rng.normal() as f32,
        )
        .normalize()
    }

    fn cloud(seed: u64, n: usize) -> (Vec<Vec3>, LocalPoints) {
        let mut rng = voxcap_core::rng::Rng::new(seed);
        let v: Vec<Vec3> = (0..n).map(|_| rand_vec(&mut rng, -300.0, 300.0)).collect();
        let l = pts(&v);
        (v, l)
    }

    /// The section is the ellipse (semi-axes 160 across, 100 deep) swept
    /// up the axis from its start: tilted here, so every component counts.
    #[test]
    fn the_torso_section_is_an_elliptic_cylinder_open_above() {
        let axis = Vec3::new(0.2, 0.1, 1.0).normalize();
        let across = axis.cross(Vec3::X).normalize();
        let depth = axis.cross(across);
        let start = Vec3::new(10.0, -20.0, 900.0);
        let t = Section {
            start,
            axis,
            across: across / 160.0,
            depth: depth / 100.0,
        };
        let at = |h: f32, u: f32, v: f32| start + axis * h + across * u + depth * v;
        for h in [1.0, 200.0, 2000.0] {
            assert!(t.contains(at(h, 150.0, 0.0)), "inside across at {h}");
            assert!(!t.contains(at(h, 170.0, 0.0)), "outside across at {h}");
            assert!(t.contains(at(h, 0.0, -95.0)), "inside deep at {h}");
            assert!(!t.contains(at(h, 0.0, -105.0)), "outside deep at {h}");
            // (120/160)² + (70/100)² = 1.05: just outside, off both axes.
            assert!(
                !t.contains(at(h, 120.0, 70.0)),
                "outside the diagonal at {h}"
            );
            assert!(t.contains(at(h, 110.0, 65.0)), "inside the diagonal at {h}");
        }
        assert!(!t.contains(at(-1.0, 0.0, 0.0)), "below the start");
    }

    #[test]
    fn the_kernel_build_named_is_the_widest_the_cpu_runs() {
        let build = kernel_build();
        #[cfg(target_arch = "x86_64")]
        {
            let off = |v: &str| std::env::var_os(v).is_some();
            let fma = std::arch::is_x86_feature_detected!("fma");
            let want = if !off("VOXCAP_NO_AVX2")
                && !off("VOXCAP_NO_AVX512")
                && fma
                && std::arch::is_x86_feature_detected!("avx512f")
            {
                "AVX-512"
            } else if !off("VOXCAP_NO_AVX2") && fma && std::arch::is_x86_feature_detected!("avx2") {
                "AVX2"
            } else {
                "portable"
            };
            assert_eq!(build, want);
        }
        #[cfg(not(target_arch = "x86_64"))]
        assert_eq!(build, "portable");
    }

    #[test]
    fn every_build_of_the_shell_score_agrees_to_the_bit() {
        let mut rng = voxcap_core::rng::Rng::new(9);
        for n in [0, 1, 7, 8, 9, 15, 16, 17, 63, 1001] {
            let (_, mut l) = cloud(n as u64 + 1, n);
            for w in l.w.iter_mut() {
                *w = if rng.range(0.0, 1.0) < 0.3 { 0.25 } else { 1.0 };
            }
            for _ in 0..40 {
                let s = rand_vec(&mut rng, -50.0, 50.0);
                let d = rand_dir(&mut rng);
                let (len, r) = (rng.range(50.0, 300.0) as f32, rng.range(20.0, 120.0) as f32);
                let w = r * 0.35;
                let k = ShellConsts::new(len, r, w, 5.0);
                let portable = shell_score_kernel::<true>(&l, &k, s, d, 2.0);
                // Rounded twice, the score moves in its last bits only.
                let unfused = shell_score_kernel::<false>(&l, &k, s, d, 2.0);
                let slack = 1e-4 * (n as f32 + 1.0);
                assert!((unfused.0 - portable.0).abs() <= slack, "unfused n {n}");
                assert!(unfused.1.abs_diff(portable.1) <= 1, "unfused n {n}");
                // The dispatching call: the widest build this CPU runs, or
                // the portable loop (fused where the CPU fuses).
                let best = l.shell_score(s, d, len, r, w, 2.0, 5.0);
                #[cfg(target_arch = "x86_64")]
                let simd = *AVX512 || *AVX2;
                #[cfg(not(target_arch = "x86_64"))]
                let simd = false;
                let expect = if simd || PORTABLE_FUSES {
                    portable
                } else {
                    unfused
                };
                assert_eq!(expect.0.to_bits(), best.0.to_bits(), "n {n}");
                assert_eq!(expect.1, best.1, "n {n}");
                #[cfg(target_arch = "x86_64")]
                {
                    if std::arch::is_x86_feature_detected!("avx2")
                        && std::arch::is_x86_feature_detected!("fma")
                    {
                        // SAFETY: AVX2 and FMA were detected just above.
                        let simd = unsafe { avx2::shell_score(&l, &k, s, d, 2.0, None) };
                        assert_eq!(portable.0.to_bits(), simd.0.to_bits(), "avx2 n {n}");
                        assert_eq!(portable.1, simd.1, "avx2 n {n}");
                    }
                    if std::arch::is_x86_feature_detected!("avx512f")
                        && std::arch::is_x86_feature_detected!("fma")
                    {
                        // SAFETY: AVX-512F and FMA were detected just above.
                        let simd = unsafe { avx512::shell_score(&l, &k, s, d, 2.0, None) };
                        assert_eq!(portable.0.to_bits(), simd.0.to_bits(), "avx512 n {n}");
                        assert_eq!(portable.1, simd.1, "avx512 n {n}");
                    }
                }
            }
        }
    }

    /// A cloud sorted the way a gather leaves it: by 40 mm block, so that
    /// chunks of sixteen points are compact.
    fn block_sorted_cloud(seed: u64, n: usize) -> LocalPoints {
        let (mut v, _) = cloud(seed, n);
        let key = |p: &Vec3| {
            let b = ((*p + Vec3::splat(300.0)) / 40.0).floor();
            (b.z as i32, b.y as i32, b.x as i32)
        };
        v.sort_by_key(key);
        pts(&v)
    }

    #[test]
    fn a_pruned_score_equals_the_full_score_to_the_bit() {
        let mut rng = voxcap_core::rng::Rng::new(31);
        let mut bounds = ChunkBounds::default();
        let mut skipped = 0usize;
        for n in [0, 15, 16, 17, 40, 1000, 20_000] {
            let mut l = block_sorted_cloud(n as u64 + 7, n);
            for w in l.w.iter_mut() {
                *w = if rng.range(0.0, 1.0) < 0.3 { 0.25 } else { 1.0 };
            }
            l.bound_chunks(&mut bounds);
            assert_eq!(bounds.chunks, n / CHUNK);
            assert_eq!(bounds.cx.len() % 16, 0);
            for _ in 0..200 {
                let s = rand_vec(&mut rng, -150.0, 150.0);
                let d = rand_dir(&mut rng);
                let (len, r) = (rng.range(20.0, 400.0) as f32, rng.range(10.0, 100.0) as f32);
                let w = r * 0.35;
                let full = l.shell_score(s, d, len, r, w, 2.0, 5.0);
                let pruned = l.shell_score_pruned(&bounds, s, d, len, r, w, 2.0, 5.0);
                assert_eq!(full.0.to_bits(), pruned.0.to_bits(), "n {n}");
                assert_eq!(full.1, pruned.1, "n {n}");
                let k = ShellConsts::new(len, r, w, 5.0);
                // The SIMD builds fuse (as the portable loop may not).
                #[cfg(target_arch = "x86_64")]
                let full = shell_score_kernel::<true>(&l, &k, s, d, 2.0);
                #[cfg(target_arch = "x86_64")]
                if std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: AVX-512F and FMA were detected just above.
                    let simd = unsafe { avx512::shell_score(&l, &k, s, d, 2.0, Some(&bounds)) };
                    assert_eq!(full.0.to_bits(), simd.0.to_bits(), "avx512 n {n}");
                    assert_eq!(full.1, simd.1, "avx512 n {n}");
                }
                #[cfg(target_arch = "x86_64")]
                if std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: AVX2 and FMA were detected just above.
                    let simd = unsafe { avx2::shell_score(&l, &k, s, d, 2.0, Some(&bounds)) };
                    assert_eq!(full.0.to_bits(), simd.0.to_bits(), "avx2 n {n}");
                    assert_eq!(full.1, simd.1, "avx2 n {n}");
                }
                skipped += (0..bounds.chunks)
                    .filter(|&c| {
                        let b = [bounds.cx[c], bounds.cy[c], bounds.cz[c], bounds.cr[c]];
                        k.misses(&b, s, d)
                    })
                    .count();
            }
        }
        // The test means something only if chunks were skipped.
        assert!(skipped > 100_000, "{skipped} chunks skipped");
    }

    #[test]
    fn a_point_the_chunk_test_clears_adds_nothing() {
        // Points just outside the slack around each cylinder's widest
        // radius, anywhere along it and past its ends, up to 1.5 m from the
        // anchor: the chunk test (a sphere of radius 0 at the point) clears
        // them, and the kernel gives each exactly nothing.
        let mut rng = voxcap_core::rng::Rng::new(8);
        let mut cleared = 0;
        for _ in 0..2000 {
            let s = rand_vec(&mut rng, -1000.0, 1000.0);
            let d = rand_dir(&mut rng);
            let (len, r) = (rng.range(20.0, 400.0) as f32, rng.range(10.0, 100.0) as f32);
            let w = r * 0.35;
            let k = ShellConsts::new(len, r, w, 5.0);
            for _ in 0..20 {
                let t = rng.range(-5.0, len as f64 + 5.0) as f32;
                let e = rand_dir(&mut rng);
                let e = (e - d * e.dot(d)).normalize_or(Vec3::X);
                let off = k.prune_reach + rng.range(0.0, 0.05) as f32;
                let p = s + d * t.clamp(0.0, len) + e * off + d * (t - t.clamp(0.0, len));
                if !k.misses(&[p.x, p.y, p.z, 0.0], s, d) {
                    continue;
                }
                cleared += 1;
                let (term, c) = k.point::<true>(p.x, p.y, p.z, d, s, 2.0);
                // +0 exactly (not −0), so a lane's sum is unchanged.
                assert_eq!((term.to_bits(), c), (0, 0), "a cleared point at {p} scored");
            }
        }
        assert!(cleared > 30_000, "{cleared} points cleared");
    }

    #[test]
    fn the_selection_keeps_what_the_portable_loop_keeps_in_order() {
        let mut rng = voxcap_core::rng::Rng::new(12);
        for n in [0, 1, 15, 16, 17, 100, 4000] {
            let (_, mut l) = cloud(n as u64 + 20, n);
            for (i, w) in l.w.iter_mut().enumerate() {
                *w = if i % 3 == 0 { 0.25 } else { 1.0 };
            }
            let (mut fast, mut slow) = (LocalPoints::default(), LocalPoints::default());
            for _ in 0..20 {
                let a = rand_vec(&mut rng, -100.0, 100.0);
                let b = a + rand_dir(&mut rng) * rng.range(0.0, 300.0) as f32;
                let lim = rng.range(10.0, 200.0) as f32;
                l.select_near_segment(a, b, lim, &mut fast);
                slow.clear_for(l.anchor);
                let seg = b - a;
                l.select_portable(
                    a,
                    seg,
                    1.0 / seg.length_squared().max(1e-9),
                    lim * lim,
                    &mut slow,
                );
                assert_eq!(fast, slow, "n {n}");
                #[cfg(target_arch = "x86_64")]
                if std::arch::is_x86_feature_detected!("avx2") {
                    let mut simd = LocalPoints::default();
                    simd.clear_for(l.anchor);
                    let inv = 1.0 / seg.length_squared().max(1e-9);
                    // SAFETY: AVX2 was detected just above.
                    unsafe { avx2::select_near_segment(&l, a, seg, inv, lim * lim, &mut simd) };
                    assert_eq!(simd, slow, "avx2 n {n}");
                }
                // And it is the capsule: brute force over the points.
                let expect = l
                    .points()
                    .filter(|p| {
                        let q = *p - a;
                        let t = (q.dot(seg) / seg.length_squared().max(1e-9)).clamp(0.0, 1.0);
                        (q - seg * t).length() <= lim + 1e-3
                    })
                    .count();
                assert!(
                    fast.len().abs_diff(expect) <= 2,
                    "{} vs {expect}",
                    fast.len()
                );
            }
        }
    }

    #[test]
    fn a_claim_flags_what_the_portable_loop_flags() {
        let mut rng = voxcap_core::rng::Rng::new(14);
        for n in [0, 1, 15, 16, 17, 100, 4000] {
            let (pts, mut l) = cloud(n as u64 + 40, n);
            // Surface indices out of order, some past the claims' end.
            l.idx = (0..n as u32).map(|i| (i * 7919) % (n as u32 + 5)).collect();
            for _ in 0..20 {
                let s = rand_vec(&mut rng, -80.0, 80.0);
                let d = rand_dir(&mut rng);
                let (len, r) = (rng.range(20.0, 300.0) as f32, rng.range(10.0, 120.0) as f32);
                let (mut fast, mut slow) = (vec![0u8; n], vec![0u8; n]);
                l.claim_cylinder(s, d, len, r, &mut fast);
                l.claim_portable(0, s, d, len, r * r, &mut slow);
                assert_eq!(fast, slow, "n {n}");
                #[cfg(target_arch = "x86_64")]
                if std::arch::is_x86_feature_detected!("avx2") {
                    let mut simd = vec![0u8; n];
                    // SAFETY: AVX2 was detected just above.
                    let from = unsafe { avx2::claim_cylinder(&l, s, d, len, r * r, &mut simd) };
                    l.claim_portable(from, s, d, len, r * r, &mut simd);
                    assert_eq!(simd, slow, "avx2 n {n}");
                }
                // And they are the points in the cylinder.
                let inside_by = |p: Vec3, e: f32| {
                    let q = p - l.anchor - s;
                    let t = q.dot(d);
                    (e..=len - e).contains(&t) && (q - d * t).length() <= r - e
                };
                let inside = |p: Vec3| inside_by(p, 0.0);
                for (i, p) in pts.iter().enumerate() {
                    if let Some(c) = fast.get(l.idx[i] as usize)
                        && inside_by(*p, 1e-3)
                    {
                        assert_eq!(*c, 1, "n {n}: point {i} in the cylinder not flagged");
                    }
                }
                let flagged = fast.iter().filter(|c| **c == 1).count();
                let expect = (0..n)
                    .filter(|i| inside(pts[*i]) && (l.idx[*i] as usize) < n)
                    .map(|i| l.idx[i])
                    .collect::<std::collections::BTreeSet<_>>()
                    .len();
                assert!(
                    flagged.abs_diff(expect) <= 2,
                    "n {n}: {flagged} vs {expect}"
                );
            }
        }
    }

    /// The capsule gather's SIMD builds keep the points, weights and indices
    /// the portable loop keeps, in order, with the stride's countdown carried
    /// across runs; every build this CPU has is checked.
    #[test]
    fn every_build_of_the_capsule_gather_keeps_the_same_points() {
        let mut rng = voxcap_core::rng::Rng::new(21);
        let mut kept = 0;
        for n in [0, 1, 7, 8, 9, 15, 16, 17, 100, 3000] {
            let (pts, _) = cloud(n as u64 + 60, n);
            let claims: Vec<u8> = (0..n + 3)
                .map(|_| (rng.range(0.0, 1.0) < 0.3) as u8)
                .collect();
            for k in 0..30 {
                let a = rand_vec(&mut rng, -150.0, 150.0);
                let seg = rand_dir(&mut rng) * rng.range(0.0, 300.0) as f32;
                let lim = rng.range(20.0, 200.0) as f32;
                let torso = (k % 2 == 0).then(|| {
                    let axis = rand_dir(&mut rng);
                    let across = axis.any_orthonormal_vector();
                    Section {
                        start: a - axis * 100.0,
                        axis,
                        across: across / 160.0,
                        depth: axis.cross(across) / 100.0,
                    }
                });
                let g = GatherConsts {
                    anchor: rand_vec(&mut rng, -50.0, 50.0),
                    r2: (rng.range(100.0, 400.0) as f32).powi(2),
                    cap: Capsule {
                        a,
                        seg,
                        inv_len2: 1.0 / seg.length_squared().max(1e-9),
                        lim2: lim * lim,
                        torso,
                    },
                    stride: if k % 3 == 0 { 3 } else { 1 },
                    claimed_weight: 0.25,
                };
                // Claims short of the points on some calls.
                let claims = if k % 5 == 4 {
                    &claims[..n / 2]
                } else {
                    &claims[..]
                };
                let runs = [(0, &pts[..n / 3]), (n / 3, &pts[n / 3..])];
                let mut slow = LocalPoints::default();
                slow.clear_for(g.anchor);
                let mut slow_left = g.stride;
                for (first, run) in runs {
                    for (i, p) in run.iter().enumerate() {
                        slow.gather_one(first + i, *p, &g, claims, &mut slow_left);
                    }
                }
                kept += slow.len();
                #[cfg(target_arch = "x86_64")]
                {
                    type Run =
                        fn(&mut LocalPoints, usize, &[Vec3], &GatherConsts, &[u8], &mut usize);
                    let mut builds: Vec<(&str, Run)> = Vec::new();
                    if std::arch::is_x86_feature_detected!("avx2") {
                        // SAFETY: AVX2 was detected just above.
                        builds.push(("avx2", |o, f, p, g, c, l| unsafe {
                            avx2::gather_run(o, f, p, g, c, l)
                        }));
                    }
                    if std::arch::is_x86_feature_detected!("avx512f") {
                        // SAFETY: AVX-512F was detected just above.
                        builds.push(("avx512", |o, f, p, g, c, l| unsafe {
                            avx512::gather_run(o, f, p, g, c, l)
                        }));
                    }
                    for (name, run_fn) in builds {
                        let mut fast = LocalPoints::default();
                        fast.clear_for(g.anchor);
                        let mut left = g.stride;
                        for (first, run) in runs {
                            run_fn(&mut fast, first, run, &g, claims, &mut left);
                        }
                        assert_eq!(fast, slow, "{name} n {n} call {k}");
                        assert_eq!(left, slow_left, "{name} n {n} call {k}");
                    }
                }
            }
        }
        assert!(kept > 1_000, "the capsules keep points: {kept}");
    }

    #[test]
    fn every_build_of_the_chunk_bounds_agrees_to_the_bit() {
        for n in [0, 15, 16, 17, 40, 1000, 5000] {
            let l = block_sorted_cloud(n as u64 + 90, n);
            let mut fast = ChunkBounds::default();
            l.bound_chunks(&mut fast);
            let mut slow = ChunkBounds::default();
            l.bound_chunks_portable(n / CHUNK * CHUNK, &mut slow);
            slow.pad();
            assert_eq!(fast.chunks, n / CHUNK);
            for (f, s) in [
                (&fast.cx, &slow.cx),
                (&fast.cy, &slow.cy),
                (&fast.cz, &slow.cz),
                (&fast.cr, &slow.cr),
            ] {
                let bits = |v: &Vec<f32>| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(f), bits(s), "n {n}");
            }
            // Each sphere holds its chunk's points.
            for c in 0..fast.chunks {
                let centre = Vec3::new(fast.cx[c], fast.cy[c], fast.cz[c]);
                for i in c * CHUNK..(c + 1) * CHUNK {
                    let p = Vec3::new(l.x[i], l.y[i], l.z[i]);
                    assert!(p.distance(centre) <= fast.cr[c] * (1.0 + 1e-6));
                }
            }
        }
    }

    #[test]
    fn a_vec3_is_three_packed_floats() {
        // The AVX-512 gather reads a `&[Vec3]` as 3·len floats.
        assert_eq!(std::mem::size_of::<Vec3>(), 12);
        assert_eq!(std::mem::align_of::<Vec3>(), 4);
        let v = [Vec3::new(1.0, 2.0, 3.0), Vec3::new(4.0, 5.0, 6.0)];
        // SAFETY: reading the two values as six floats, the layout asserted above.
        let f = unsafe { std::slice::from_raw_parts(v.as_ptr().cast::<f32>(), 6) };
        assert_eq!(f, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    }

    #[test]
    fn a_score_inside_the_selected_capsule_is_unchanged() {
        let (_, l) = cloud(5, 4000);
        let mut near = LocalPoints::default();
        let mut rng = voxcap_core::rng::Rng::new(6);
        for _ in 0..30 {
            let s = Vec3::new(
                rng.range(-50.0, 50.0) as f32,
                0.0,
                rng.range(-50.0, 50.0) as f32,
            );
            let d = rand_dir(&mut rng);
            let (len, r, w) = (200.0, 60.0, 21.0);
            // The capsule reaches r + w (all a score can see) around the axis.
            l.select_near_segment(s, s + d * len, r + w + 1.0, &mut near);
            assert!(near.len() < l.len());
            let all = l.shell_score(s, d, len, r, w, 2.0, 5.0);
            let some = near.shell_score(s, d, len, r, w, 2.0, 5.0);
            assert_eq!(all.1, some.1);
            assert!(
                (all.0 - some.0).abs() <= 1e-3 * all.0.abs().max(1.0),
                "{all:?} {some:?}"
            );
        }
    }

    #[test]
    fn cylinder_and_sphere_counts_match_brute_force() {
        let mut rng = voxcap_core::rng::Rng::new(4);
        let v: Vec<Vec3> = (0..3000)
            .map(|_| rand_vec(&mut rng, -300.0, 300.0))
            .collect();
        let l = pts(&v);
        for _ in 0..50 {
            let s = rand_vec(&mut rng, -50.0, 50.0);
            let d = rand_dir(&mut rng);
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
            // The ball and its core in one pass are the two spheres' counts.
            let core = 0.6 * r;
            assert_eq!(
                l.count_ball_and_core(s, r, core),
                (l.count_sphere(s, r), l.count_sphere(s, core))
            );
        }
    }
}
