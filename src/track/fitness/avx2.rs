//! The 8-lane (AVX2) builds of the probe's hot loops, for CPUs without
//! AVX-512: the shell score (with the chunk test), the gather from the
//! hull's block index, the narrowing of a probe to a capsule and the claim.
//! Each gives what the portable loop gives, to the bit: the same float
//! operations in the same order (no fused multiply-add), the score's lane
//! `l` summing the points `i % 8 == l`; the selections keep the same points
//! in the same order.
//!
//! AVX2 has no compressed store: a selection permutes its kept lanes to the
//! front (one of 256 permutations, by the keep mask) and stores all eight,
//! into the vectors' spare capacity, setting the length once per call.

use super::{CHUNK, ChunkBounds, GatherConsts, LANES, LocalPoints, ShellConsts};
use glam::Vec3;
use std::arch::x86_64::*;

/// For each 8-bit keep mask, the indices of its kept lanes, in order, first
/// (the rest 0: stored, but past the length).
static PACK: [[i32; 8]; 256] = pack_table();

const fn pack_table() -> [[i32; 8]; 256] {
    let mut t = [[0i32; 8]; 256];
    let mut m = 0;
    while m < 256 {
        let (mut k, mut l) = (0usize, 0i32);
        while l < 8 {
            if m & (1 << l) != 0 {
                t[m][k] = l;
                k += 1;
            }
            l += 1;
        }
        m += 1;
    }
    t
}

/// (ax·bx + ay·by) + az·bz, the order of glam's `Vec3::dot`.
#[target_feature(enable = "avx2")]
#[inline]
fn dot(ax: __m256, ay: __m256, az: __m256, bx: __m256, by: __m256, bz: __m256) -> __m256 {
    _mm256_add_ps(
        _mm256_add_ps(_mm256_mul_ps(ax, bx), _mm256_mul_ps(ay, by)),
        _mm256_mul_ps(az, bz),
    )
}

/// The squared distance from `(qx, qy, qz)` to the segment from the origin
/// along `seg` (`inv` = 1 / |seg|²), the operations of the portable
/// `segment_dist2`.
#[target_feature(enable = "avx2")]
#[inline]
fn segment_dist2(
    (qx, qy, qz): (__m256, __m256, __m256),
    (sx, sy, sz): (__m256, __m256, __m256),
    inv: __m256,
) -> __m256 {
    let t = _mm256_mul_ps(dot(qx, qy, qz, sx, sy, sz), inv);
    let t = _mm256_min_ps(_mm256_max_ps(t, _mm256_setzero_ps()), _mm256_set1_ps(1.0));
    let (fx, fy, fz) = (
        _mm256_sub_ps(qx, _mm256_mul_ps(sx, t)),
        _mm256_sub_ps(qy, _mm256_mul_ps(sy, t)),
        _mm256_sub_ps(qz, _mm256_mul_ps(sz, t)),
    );
    dot(fx, fy, fz, fx, fy, fz)
}

/// The eight lanes of a comparison as a bit mask (lane `l` is bit `l`).
#[target_feature(enable = "avx2")]
#[inline]
fn bits(m: __m256) -> u32 {
    _mm256_movemask_ps(m) as u32
}

/// The x, y and z of eight consecutive `Vec3`s from the three loads of their
/// 24 floats: each coordinate's lanes are blended from the three, then
/// permuted into order.
#[target_feature(enable = "avx2")]
#[inline]
fn deinterleave(v0: __m256, v1: __m256, v2: __m256) -> (__m256, __m256, __m256) {
    // x lies at floats 0, 3, ..., 21: lanes 0 3 6 of v0, 1 4 7 of v1, 2 5
    // of v2 (and y, z one and two floats on).
    let x = _mm256_blend_ps::<0x24>(_mm256_blend_ps::<0x92>(v0, v1), v2);
    let y = _mm256_blend_ps::<0x49>(_mm256_blend_ps::<0x24>(v0, v1), v2);
    let z = _mm256_blend_ps::<0x92>(_mm256_blend_ps::<0x49>(v0, v1), v2);
    let perm = |i: [i32; 8]| _mm256_setr_epi32(i[0], i[1], i[2], i[3], i[4], i[5], i[6], i[7]);
    (
        _mm256_permutevar8x32_ps(x, perm([0, 3, 6, 1, 4, 7, 2, 5])),
        _mm256_permutevar8x32_ps(y, perm([1, 4, 7, 2, 5, 0, 3, 6])),
        _mm256_permutevar8x32_ps(z, perm([2, 5, 0, 3, 6, 1, 4, 7])),
    )
}

/// Packs the `keep` lanes of x, y, z, w and idx at index `m`.
///
/// # Safety
/// Every array of `out` has capacity for at least `m + 8` elements.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn store(out: &mut LocalPoints, m: usize, keep: u32, v: [__m256; 4], idx: __m256i) {
    // SAFETY: PACK has 256 rows of eight i32s and keep < 256 (eight lanes).
    let perm = unsafe { _mm256_loadu_si256(PACK[keep as usize & 0xff].as_ptr().cast()) };
    // SAFETY: the caller guarantees room for 8 floats (or u32s) at m in
    // every array; the permuted vectors are stored whole.
    unsafe {
        for (dst, v) in [&mut out.x, &mut out.y, &mut out.z, &mut out.w]
            .into_iter()
            .zip(v)
        {
            _mm256_storeu_ps(dst.as_mut_ptr().add(m), _mm256_permutevar8x32_ps(v, perm));
        }
        _mm256_storeu_si256(
            out.idx.as_mut_ptr().add(m).cast(),
            _mm256_permutevar8x32_epi32(idx, perm),
        );
    }
}

/// Gathers from one run of the hull's surface points (`pts`, the first at
/// index `first` of the surface list) what [`LocalPoints::gather_capsule`]
/// keeps; `left` is the stride countdown, carried from run to run.
#[target_feature(enable = "avx2")]
pub(super) fn gather_run(
    out: &mut LocalPoints,
    first: usize,
    pts: &[Vec3],
    k: &GatherConsts,
    claims: &[u8],
    left: &mut usize,
) {
    let full = pts.len() / 8 * 8;
    out.reserve_lanes(full, 8);
    let mut m = out.x.len();
    let set = _mm256_set1_ps;
    let (nx, ny, nz) = (set(k.anchor.x), set(k.anchor.y), set(k.anchor.z));
    let r2 = set(k.r2);
    let c = &k.cap;
    let (ax, ay, az) = (set(c.a.x), set(c.a.y), set(c.a.z));
    let (sx, sy, sz) = (set(c.seg.x), set(c.seg.y), set(c.seg.z));
    let (inv, lim2) = (set(c.inv_len2), set(c.lim2));
    let (zero, one, cw) = (_mm256_setzero_ps(), set(1.0), set(k.claimed_weight));
    let torso = c.torso.map(|t| {
        (
            (set(t.start.x), set(t.start.y), set(t.start.z)),
            (set(t.axis.x), set(t.axis.y), set(t.axis.z)),
            (set(t.across.x), set(t.across.y), set(t.across.z)),
            (set(t.depth.x), set(t.depth.y), set(t.depth.z)),
        )
    });
    let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let base = pts.as_ptr().cast::<f32>();
    let mut i = 0;
    while i < full {
        // SAFETY: `Vec3` is `repr(C)` with three f32 fields and no padding
        // (12 bytes, checked by a test), so `pts` is 3·len contiguous
        // floats; i + 8 <= full <= len, so the 24 floats read are in it.
        let (v0, v1, v2) = unsafe {
            (
                _mm256_loadu_ps(base.add(3 * i)),
                _mm256_loadu_ps(base.add(3 * i + 8)),
                _mm256_loadu_ps(base.add(3 * i + 16)),
            )
        };
        let (px, py, pz) = deinterleave(v0, v1, v2);
        // Within the anchor's ball.
        let (qx, qy, qz) = (
            _mm256_sub_ps(px, nx),
            _mm256_sub_ps(py, ny),
            _mm256_sub_ps(pz, nz),
        );
        let d2 = dot(qx, qy, qz, qx, qy, qz);
        let mut keep = bits(_mm256_cmp_ps::<_CMP_NGT_UQ>(d2, r2));
        // Within the capsule.
        let e = (
            _mm256_sub_ps(px, ax),
            _mm256_sub_ps(py, ay),
            _mm256_sub_ps(pz, az),
        );
        keep &= bits(_mm256_cmp_ps::<_CMP_NGT_UQ>(
            segment_dist2(e, (sx, sy, sz), inv),
            lim2,
        ));
        // Outside the torso section.
        if keep != 0
            && let Some(((tx, ty, tz), (dx, dy, dz), (ux, uy, uz), (vx, vy, vz))) = torso
        {
            let (wx, wy, wz) = (
                _mm256_sub_ps(px, tx),
                _mm256_sub_ps(py, ty),
                _mm256_sub_ps(pz, tz),
            );
            let tt = dot(wx, wy, wz, dx, dy, dz);
            let u = dot(wx, wy, wz, ux, uy, uz);
            let v = dot(wx, wy, wz, vx, vy, vz);
            let e = _mm256_add_ps(_mm256_mul_ps(u, u), _mm256_mul_ps(v, v));
            let inside = _mm256_and_ps(
                _mm256_cmp_ps::<_CMP_GT_OQ>(tt, zero),
                _mm256_cmp_ps::<_CMP_LT_OQ>(e, one),
            );
            keep &= !bits(inside);
        }
        if keep == 0 {
            i += 8;
            continue;
        }
        if k.stride > 1 {
            // Every `stride`-th kept point, counted down as the portable loop does.
            let mut chosen = 0u32;
            let mut rest = keep;
            while rest != 0 {
                let b = rest.trailing_zeros();
                rest &= rest - 1;
                *left -= 1;
                if *left == 0 {
                    *left = k.stride;
                    chosen |= 1 << b;
                }
            }
            keep = chosen;
            if keep == 0 {
                i += 8;
                continue;
            }
        }
        let gi = first + i;
        let w = if gi + 8 <= claims.len() {
            // SAFETY: gi + 8 <= claims.len(): the 8 bytes read are in the slice.
            let bytes = unsafe { _mm_loadl_epi64(claims.as_ptr().add(gi).cast()) };
            let b = _mm256_cvtepu8_epi32(bytes);
            let unclaimed = _mm256_cmpeq_epi32(b, _mm256_setzero_si256());
            _mm256_blendv_ps(cw, one, _mm256_castsi256_ps(unclaimed))
        } else {
            let mut w = [1f32; 8];
            for (l, w) in w.iter_mut().enumerate() {
                if claims.get(gi + l).copied().unwrap_or(0) != 0 {
                    *w = k.claimed_weight;
                }
            }
            // SAFETY: 8 floats.
            unsafe { _mm256_loadu_ps(w.as_ptr()) }
        };
        let idx = _mm256_add_epi32(_mm256_set1_epi32(gi as i32), lane);
        // SAFETY: `reserve_lanes` left room for len + full + 8 elements and
        // m <= len + i, so the 8 lanes stored at m are within capacity.
        unsafe { store(out, m, keep, [qx, qy, qz, w], idx) };
        m += keep.count_ones() as usize;
        i += 8;
    }
    // SAFETY: every element below m was written by a packed store (only its
    // kept lanes count) or was there before.
    unsafe { out.set_len_all(m) };
    for (j, p) in pts.iter().enumerate().skip(full) {
        out.gather_one(first + j, *p, k, claims, left);
    }
}

/// Narrows `src` to the points within the capsule (`a`, `seg`, `inv_len2`,
/// `lim2`), into `out` (cleared by the caller).
#[target_feature(enable = "avx2")]
pub(super) fn select_near_segment(
    src: &LocalPoints,
    a: Vec3,
    seg: Vec3,
    inv_len2: f32,
    lim2: f32,
    out: &mut LocalPoints,
) {
    let n = src.len();
    assert!(src.y.len() == n && src.z.len() == n && src.w.len() == n && src.idx.len() == n);
    let full = n / 8 * 8;
    out.reserve_lanes(full, 8);
    let mut m = out.x.len();
    let set = _mm256_set1_ps;
    let (ax, ay, az) = (set(a.x), set(a.y), set(a.z));
    let (sx, sy, sz) = (set(seg.x), set(seg.y), set(seg.z));
    let (inv, lim) = (set(inv_len2), set(lim2));
    let mut i = 0;
    while i < full {
        // SAFETY: i + 8 <= full <= n, the length of every array (asserted).
        let (x, y, z, w, idx) = unsafe {
            (
                _mm256_loadu_ps(src.x.as_ptr().add(i)),
                _mm256_loadu_ps(src.y.as_ptr().add(i)),
                _mm256_loadu_ps(src.z.as_ptr().add(i)),
                _mm256_loadu_ps(src.w.as_ptr().add(i)),
                _mm256_loadu_si256(src.idx.as_ptr().add(i).cast()),
            )
        };
        let q = (
            _mm256_sub_ps(x, ax),
            _mm256_sub_ps(y, ay),
            _mm256_sub_ps(z, az),
        );
        let keep = bits(_mm256_cmp_ps::<_CMP_LE_OQ>(
            segment_dist2(q, (sx, sy, sz), inv),
            lim,
        ));
        if keep != 0 {
            // SAFETY: room for len + full + 8 was reserved and m <= len + i.
            unsafe { store(out, m, keep, [x, y, z, w], idx) };
            m += keep.count_ones() as usize;
        }
        i += 8;
    }
    // SAFETY: the elements below m were written by the packed stores.
    unsafe { out.set_len_all(m) };
    src.select_tail(full, a, seg, inv_len2, lim2, out);
}

/// The shell score (see [`LocalPoints::shell_score`]), eight points per
/// step in the portable loop's fused multiply-adds, skipping (with `pruned`)
/// each chunk of 16 points whose bounding sphere lies clear of the cylinder,
/// eight spheres tested at a time.
#[target_feature(enable = "avx2,fma")]
pub(super) fn shell_score(
    p: &LocalPoints,
    k: &ShellConsts,
    start: Vec3,
    dir: Vec3,
    core_weight: f32,
    pruned: Option<&ChunkBounds>,
) -> (f32, u32) {
    let n = p.score_len();
    let full = n / LANES * LANES;
    let set = _mm256_set1_ps;
    let (dx, dy, dz) = (set(dir.x), set(dir.y), set(dir.z));
    let (sx, sy, sz) = (set(start.x), set(start.y), set(start.z));
    let (zero, one, lenv, rv) = (_mm256_setzero_ps(), set(1.0), set(k.len), set(k.r));
    let (inv_w, inner2, eq8) = (set(k.inv_w), set(k.inner2), set(k.eq8));
    let cw = set(core_weight);
    let abs_mask = _mm256_castsi256_ps(_mm256_set1_epi32(0x7fff_ffff));
    let mut acc = zero;
    let mut cnt = _mm256_setzero_si256();
    // The eight points from `i` into the sums.
    let mut eight = |i: usize| {
        // SAFETY: i + 8 <= full <= the length of every array read.
        let (x, y, z, wt) = unsafe {
            (
                _mm256_loadu_ps(p.x.as_ptr().add(i)),
                _mm256_loadu_ps(p.y.as_ptr().add(i)),
                _mm256_loadu_ps(p.z.as_ptr().add(i)),
                _mm256_loadu_ps(p.w.as_ptr().add(i)),
            )
        };
        let (qx, qy, qz) = (
            _mm256_sub_ps(x, sx),
            _mm256_sub_ps(y, sy),
            _mm256_sub_ps(z, sz),
        );
        let t = _mm256_fmadd_ps(qz, dz, _mm256_fmadd_ps(qy, dy, _mm256_mul_ps(qx, dx)));
        let q2 = _mm256_fmadd_ps(qz, qz, _mm256_fmadd_ps(qy, qy, _mm256_mul_ps(qx, qx)));
        let perp2 = _mm256_max_ps(_mm256_fnmadd_ps(t, t, q2), zero);
        let along = _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_GE_OQ>(t, zero),
            _mm256_cmp_ps::<_CMP_LE_OQ>(t, lenv),
        );
        // No test for eight points all out of reach (as the AVX-512 build
        // has): on the probes of a search, its branch mispredicted more than
        // it saved (bench median 14.6 → 14.0 ms, AMD EPYC).
        let perp = _mm256_sqrt_ps(perp2);
        let off = _mm256_and_ps(_mm256_sub_ps(perp, rv), abs_mask);
        let near = _mm256_max_ps(_mm256_fnmadd_ps(off, inv_w, one), zero);
        let deep = _mm256_and_ps(_mm256_cmp_ps::<_CMP_LT_OQ>(perp2, inner2), cw);
        let term = _mm256_and_ps(along, _mm256_sub_ps(near, deep));
        acc = _mm256_fmadd_ps(wt, term, acc);
        // A true lane is all ones (−1): subtracting it counts one.
        let counted = _mm256_and_ps(along, _mm256_cmp_ps::<_CMP_LE_OQ>(perp2, eq8));
        cnt = _mm256_sub_epi32(cnt, _mm256_castps_si256(counted));
    };
    match pruned {
        None => {
            for i in (0..full).step_by(LANES) {
                eight(i);
            }
        }
        Some(b) => {
            // Eight chunk spheres per test: visit the chunks whose sphere
            // reaches within the widest radius (plus slack) of the axis
            // segment, in order; the others add exactly +0 (a lane's sum is
            // never −0: it starts at +0, and x + (−x) rounds to +0). Past the last
            // whole chunk, up to eight points remain for the eight-lane step.
            assert!(b.chunks * CHUNK <= full && b.cx.len() >= b.chunks.div_ceil(8) * 8);
            assert!(
                b.cy.len() == b.cx.len() && b.cz.len() == b.cx.len() && b.cr.len() == b.cx.len()
            );
            let reach = set(k.prune_reach);
            for g in (0..b.chunks).step_by(8) {
                // SAFETY: the arrays are padded to whole groups of 16
                // (asserted above: at least of 8), so g + 8 <= their length.
                let (cx, cy, cz, cr) = unsafe {
                    (
                        _mm256_loadu_ps(b.cx.as_ptr().add(g)),
                        _mm256_loadu_ps(b.cy.as_ptr().add(g)),
                        _mm256_loadu_ps(b.cz.as_ptr().add(g)),
                        _mm256_loadu_ps(b.cr.as_ptr().add(g)),
                    )
                };
                let (qx, qy, qz) = (
                    _mm256_sub_ps(cx, sx),
                    _mm256_sub_ps(cy, sy),
                    _mm256_sub_ps(cz, sz),
                );
                let t = _mm256_min_ps(_mm256_max_ps(dot(qx, qy, qz, dx, dy, dz), zero), lenv);
                let (fx, fy, fz) = (
                    _mm256_sub_ps(qx, _mm256_mul_ps(dx, t)),
                    _mm256_sub_ps(qy, _mm256_mul_ps(dy, t)),
                    _mm256_sub_ps(qz, _mm256_mul_ps(dz, t)),
                );
                let r = _mm256_add_ps(reach, cr);
                let near = bits(_mm256_cmp_ps::<_CMP_NGT_UQ>(
                    dot(fx, fy, fz, fx, fy, fz),
                    _mm256_mul_ps(r, r),
                ));
                let valid = if b.chunks - g >= 8 {
                    0xff
                } else {
                    (1u32 << (b.chunks - g)) - 1
                };
                let mut visit = near & valid;
                while visit != 0 {
                    let c = g + visit.trailing_zeros() as usize;
                    visit &= visit - 1;
                    eight(c * CHUNK);
                    eight(c * CHUNK + LANES);
                }
            }
            for i in (b.chunks * CHUNK..full).step_by(LANES) {
                eight(i);
            }
        }
    }
    let mut score = [0f32; LANES];
    let mut count = [0u32; LANES];
    // SAFETY: both arrays hold eight lanes, the width of the stores.
    unsafe {
        _mm256_storeu_ps(score.as_mut_ptr(), acc);
        _mm256_storeu_si256(count.as_mut_ptr().cast(), cnt);
    }
    k.tail::<true>(p, full, n, dir, start, core_weight, &mut score, &mut count);
    (score.iter().sum(), count.iter().sum())
}

/// [`LocalPoints::claim_cylinder`]'s test, eight points per step: the same
/// float operations as the portable loop, so the same points are flagged.
/// Returns how many points it tested (the portable loop takes the rest).
#[target_feature(enable = "avx2")]
pub(super) fn claim_cylinder(
    p: &LocalPoints,
    start: Vec3,
    dir: Vec3,
    len: f32,
    r2: f32,
    claims: &mut [u8],
) -> usize {
    let n = p.score_len().min(p.idx.len());
    let full = n / 8 * 8;
    let set = _mm256_set1_ps;
    let (dx, dy, dz) = (set(dir.x), set(dir.y), set(dir.z));
    let (sx, sy, sz) = (set(start.x), set(start.y), set(start.z));
    let (zero, lenv, r2v) = (_mm256_setzero_ps(), set(len), set(r2));
    let mut i = 0;
    while i < full {
        // SAFETY: i + 8 <= full <= the length of every array read.
        let (x, y, z) = unsafe {
            (
                _mm256_loadu_ps(p.x.as_ptr().add(i)),
                _mm256_loadu_ps(p.y.as_ptr().add(i)),
                _mm256_loadu_ps(p.z.as_ptr().add(i)),
            )
        };
        let (qx, qy, qz) = (
            _mm256_sub_ps(x, sx),
            _mm256_sub_ps(y, sy),
            _mm256_sub_ps(z, sz),
        );
        let t = dot(qx, qy, qz, dx, dy, dz);
        let (fx, fy, fz) = (
            _mm256_sub_ps(qx, _mm256_mul_ps(dx, t)),
            _mm256_sub_ps(qy, _mm256_mul_ps(dy, t)),
            _mm256_sub_ps(qz, _mm256_mul_ps(dz, t)),
        );
        let inside = _mm256_and_ps(
            _mm256_and_ps(
                _mm256_cmp_ps::<_CMP_GE_OQ>(t, zero),
                _mm256_cmp_ps::<_CMP_LE_OQ>(t, lenv),
            ),
            _mm256_cmp_ps::<_CMP_LE_OQ>(dot(fx, fy, fz, fx, fy, fz), r2v),
        );
        let mut inside = bits(inside);
        while inside != 0 {
            let lane = inside.trailing_zeros() as usize;
            inside &= inside - 1;
            if let Some(c) = claims.get_mut(p.idx[i + lane] as usize) {
                *c = 1;
            }
        }
        i += 8;
    }
    full
}

/// [`LocalPoints::bound_chunks`]'s loop over the first `n` points (whole
/// chunks of 16): the same spheres to the bit (minima and maxima are exact
/// in any order; the squares summed in glam's order, one root of the
/// largest).
#[target_feature(enable = "avx2")]
pub(super) fn bound_chunks(p: &LocalPoints, n: usize, out: &mut ChunkBounds) {
    assert!(n.is_multiple_of(CHUNK) && n <= p.x.len() && n <= p.y.len() && n <= p.z.len());
    // The lanes' minimum and maximum, in lane 0.
    let hmin = |v: __m256| {
        let m = _mm_min_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
        let m = _mm_min_ps(m, _mm_movehl_ps(m, m));
        _mm_cvtss_f32(_mm_min_ss(m, _mm_shuffle_ps::<1>(m, m)))
    };
    let hmax = |v: __m256| {
        let m = _mm_max_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
        let m = _mm_max_ps(m, _mm_movehl_ps(m, m));
        _mm_cvtss_f32(_mm_max_ss(m, _mm_shuffle_ps::<1>(m, m)))
    };
    for c in (0..n).step_by(CHUNK) {
        // SAFETY: c + 16 <= n <= the length of x, y and z (asserted).
        let load = |v: &Vec<f32>| unsafe {
            (
                _mm256_loadu_ps(v.as_ptr().add(c)),
                _mm256_loadu_ps(v.as_ptr().add(c + 8)),
            )
        };
        let (x, y, z) = (load(&p.x), load(&p.y), load(&p.z));
        let lo = Vec3::new(
            hmin(_mm256_min_ps(x.0, x.1)),
            hmin(_mm256_min_ps(y.0, y.1)),
            hmin(_mm256_min_ps(z.0, z.1)),
        );
        let hi = Vec3::new(
            hmax(_mm256_max_ps(x.0, x.1)),
            hmax(_mm256_max_ps(y.0, y.1)),
            hmax(_mm256_max_ps(z.0, z.1)),
        );
        let centre = (lo + hi) * 0.5;
        let (cx, cy, cz) = (
            _mm256_set1_ps(centre.x),
            _mm256_set1_ps(centre.y),
            _mm256_set1_ps(centre.z),
        );
        let far2 = |x: __m256, y: __m256, z: __m256| {
            let (dx, dy, dz) = (
                _mm256_sub_ps(x, cx),
                _mm256_sub_ps(y, cy),
                _mm256_sub_ps(z, cz),
            );
            dot(dx, dy, dz, dx, dy, dz)
        };
        let d2 = _mm256_max_ps(far2(x.0, y.0, z.0), far2(x.1, y.1, z.1));
        // The portable fold starts at 0: squares are never below it.
        out.cx.push(centre.x);
        out.cy.push(centre.y);
        out.cz.push(centre.z);
        out.cr.push(hmax(d2).max(0.0).sqrt());
    }
}
