//! The 16-lane (AVX-512F) builds of the probe's hot loops: the shell
//! score, the gather from the hull's block index and the narrowing of a
//! probe to a capsule. Each gives what the portable loop gives, to the bit:
//! the same float operations in the same order (no fused multiply-add), the
//! score's lanes summing the same points; the selections keep the same
//! points in the same order (`compress` packs the kept lanes).
//!
//! The selections write into the vectors' spare capacity and set the length once per
//! call: a compressed store always writes 16 lanes, of which only the kept
//! ones become part of the vector.

use super::{CHUNK, ChunkBounds, GatherConsts, LANES, LocalPoints, ShellConsts};
use glam::Vec3;
use std::arch::x86_64::*;

/// Lane indices that pull one coordinate (0 = x, 1 = y, 2 = z) of 16
/// consecutive `Vec3`s out of three 16-float loads: the first two-source
/// permute takes what lies in the first 32 floats, the second the rest.
fn deinterleave_indices(c: usize) -> ([i32; 16], [i32; 16]) {
    let (mut first, mut second) = ([0i32; 16], [0i32; 16]);
    for k in 0..16 {
        let f = 3 * k + c;
        if f < 32 {
            first[k] = f as i32;
            second[k] = k as i32;
        } else {
            second[k] = (16 + f - 32) as i32;
        }
    }
    (first, second)
}

/// Gathers from one run of the hull's surface points (`pts`, the first at
/// index `first` of the surface list) what [`LocalPoints::gather_capsule`]
/// keeps; `left` is the stride countdown, carried from run to run.
#[target_feature(enable = "avx512f")]
pub(super) fn gather_run(
    out: &mut LocalPoints,
    first: usize,
    pts: &[Vec3],
    k: &GatherConsts,
    claims: &[u8],
    left: &mut usize,
) {
    let full = pts.len() / 16 * 16;
    out.reserve_lanes(full, 16);
    let mut m = out.x.len();
    let set = _mm512_set1_ps;
    let (ix, jx) = deinterleave_indices(0);
    let (iy, jy) = deinterleave_indices(1);
    let (iz, jz) = deinterleave_indices(2);
    // SAFETY (loads of the index tables): each is 16 i32s.
    let load_i = |a: &[i32; 16]| unsafe { _mm512_loadu_si512(a.as_ptr().cast()) };
    let (ix, jx, iy, jy, iz, jz) = (
        load_i(&ix),
        load_i(&jx),
        load_i(&iy),
        load_i(&jy),
        load_i(&iz),
        load_i(&jz),
    );
    let (nx, ny, nz) = (set(k.anchor.x), set(k.anchor.y), set(k.anchor.z));
    let r2 = set(k.r2);
    let c = &k.cap;
    let (ax, ay, az) = (set(c.a.x), set(c.a.y), set(c.a.z));
    let (sx, sy, sz) = (set(c.seg.x), set(c.seg.y), set(c.seg.z));
    let (inv, lim2) = (set(c.inv_len2), set(c.lim2));
    let (zero, one, cw) = (_mm512_setzero_ps(), set(1.0), set(k.claimed_weight));
    let torso = c.torso.map(|t| {
        (
            (set(t.start.x), set(t.start.y), set(t.start.z)),
            (set(t.axis.x), set(t.axis.y), set(t.axis.z)),
            (set(t.across.x), set(t.across.y), set(t.across.z)),
            (set(t.depth.x), set(t.depth.y), set(t.depth.z)),
        )
    });
    let lane = _mm512_set_epi32(15, 14, 13, 12, 11, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1, 0);
    let base = pts.as_ptr().cast::<f32>();
    let mut i = 0;
    while i < full {
        // SAFETY: `Vec3` is `repr(C)` with three f32 fields and no padding
        // (12 bytes, checked by a test), so `pts` is 3·len contiguous
        // floats; i + 16 <= full <= len, so the 48 floats read are in it.
        let (v0, v1, v2) = unsafe {
            (
                _mm512_loadu_ps(base.add(3 * i)),
                _mm512_loadu_ps(base.add(3 * i + 16)),
                _mm512_loadu_ps(base.add(3 * i + 32)),
            )
        };
        let px = _mm512_permutex2var_ps(_mm512_permutex2var_ps(v0, ix, v1), jx, v2);
        let py = _mm512_permutex2var_ps(_mm512_permutex2var_ps(v0, iy, v1), jy, v2);
        let pz = _mm512_permutex2var_ps(_mm512_permutex2var_ps(v0, iz, v1), jz, v2);
        // Within the anchor's ball.
        let (qx, qy, qz) = (
            _mm512_sub_ps(px, nx),
            _mm512_sub_ps(py, ny),
            _mm512_sub_ps(pz, nz),
        );
        let d2 = dot(qx, qy, qz, qx, qy, qz);
        let mut keep = _mm512_cmp_ps_mask::<_CMP_NGT_UQ>(d2, r2);
        // Within the capsule.
        let (ex, ey, ez) = (
            _mm512_sub_ps(px, ax),
            _mm512_sub_ps(py, ay),
            _mm512_sub_ps(pz, az),
        );
        let t = _mm512_mul_ps(dot(ex, ey, ez, sx, sy, sz), inv);
        let t = _mm512_min_ps(_mm512_max_ps(t, zero), one);
        let (fx, fy, fz) = (
            _mm512_sub_ps(ex, _mm512_mul_ps(sx, t)),
            _mm512_sub_ps(ey, _mm512_mul_ps(sy, t)),
            _mm512_sub_ps(ez, _mm512_mul_ps(sz, t)),
        );
        keep &= _mm512_cmp_ps_mask::<_CMP_NGT_UQ>(dot(fx, fy, fz, fx, fy, fz), lim2);
        // Outside the torso section.
        if let Some(((tx, ty, tz), (dx, dy, dz), (ux, uy, uz), (vx, vy, vz))) = torso {
            let (wx, wy, wz) = (
                _mm512_sub_ps(px, tx),
                _mm512_sub_ps(py, ty),
                _mm512_sub_ps(pz, tz),
            );
            let tt = dot(wx, wy, wz, dx, dy, dz);
            let u = dot(wx, wy, wz, ux, uy, uz);
            let v = dot(wx, wy, wz, vx, vy, vz);
            let e = _mm512_add_ps(_mm512_mul_ps(u, u), _mm512_mul_ps(v, v));
            let inside = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(tt, zero)
                & _mm512_cmp_ps_mask::<_CMP_LT_OQ>(e, one);
            keep &= !inside;
        }
        if keep == 0 {
            i += 16;
            continue;
        }
        if k.stride > 1 {
            // Every `stride`-th kept point, counted down as the portable loop does.
            let mut chosen: __mmask16 = 0;
            let mut bits = keep;
            while bits != 0 {
                let b = bits.trailing_zeros();
                bits &= bits - 1;
                *left -= 1;
                if *left == 0 {
                    *left = k.stride;
                    chosen |= 1 << b;
                }
            }
            keep = chosen;
            if keep == 0 {
                i += 16;
                continue;
            }
        }
        let gi = first + i;
        let w = if gi + 16 <= claims.len() {
            // SAFETY: gi + 16 <= claims.len(): 16 bytes are in the slice.
            let bytes = unsafe { _mm_loadu_si128(claims.as_ptr().add(gi).cast()) };
            let b = _mm512_cvtepu8_epi32(bytes);
            _mm512_mask_blend_ps(_mm512_test_epi32_mask(b, b), one, cw)
        } else {
            let mut w = [1f32; 16];
            for (l, w) in w.iter_mut().enumerate() {
                if claims.get(gi + l).copied().unwrap_or(0) != 0 {
                    *w = k.claimed_weight;
                }
            }
            // SAFETY: 16 floats.
            unsafe { _mm512_loadu_ps(w.as_ptr()) }
        };
        let idx = _mm512_add_epi32(_mm512_set1_epi32(gi as i32), lane);
        // SAFETY: `reserve_lanes` left room for len + full + 16 elements and
        // m <= len + i, so the 16 lanes stored at m are within capacity.
        unsafe { store(out, m, keep, [qx, qy, qz, w], idx) };
        m += keep.count_ones() as usize;
        i += 16;
    }
    // SAFETY: every element below m was written by a compressed store
    // (only its kept lanes count) or was there before.
    unsafe { out.set_len_all(m) };
    for (j, p) in pts.iter().enumerate().skip(full) {
        out.gather_one(first + j, *p, k, claims, left);
    }
}

/// Narrows `src` to the points within the capsule (`a`, `seg`, `inv_len2`,
/// `lim2`), into `out` (cleared by the caller).
#[target_feature(enable = "avx512f")]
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
    let full = n / 16 * 16;
    out.reserve_lanes(full, 16);
    let mut m = out.x.len();
    let set = _mm512_set1_ps;
    let (ax, ay, az) = (set(a.x), set(a.y), set(a.z));
    let (sx, sy, sz) = (set(seg.x), set(seg.y), set(seg.z));
    let (inv, lim, zero, one) = (set(inv_len2), set(lim2), _mm512_setzero_ps(), set(1.0));
    let mut i = 0;
    while i < full {
        // SAFETY: i + 16 <= full <= n, the length of every array (asserted).
        let (x, y, z, w, idx) = unsafe {
            (
                _mm512_loadu_ps(src.x.as_ptr().add(i)),
                _mm512_loadu_ps(src.y.as_ptr().add(i)),
                _mm512_loadu_ps(src.z.as_ptr().add(i)),
                _mm512_loadu_ps(src.w.as_ptr().add(i)),
                _mm512_loadu_si512(src.idx.as_ptr().add(i).cast()),
            )
        };
        let (qx, qy, qz) = (
            _mm512_sub_ps(x, ax),
            _mm512_sub_ps(y, ay),
            _mm512_sub_ps(z, az),
        );
        let t = _mm512_mul_ps(dot(qx, qy, qz, sx, sy, sz), inv);
        let t = _mm512_min_ps(_mm512_max_ps(t, zero), one);
        let (fx, fy, fz) = (
            _mm512_sub_ps(qx, _mm512_mul_ps(sx, t)),
            _mm512_sub_ps(qy, _mm512_mul_ps(sy, t)),
            _mm512_sub_ps(qz, _mm512_mul_ps(sz, t)),
        );
        let keep = _mm512_cmp_ps_mask::<_CMP_LE_OQ>(dot(fx, fy, fz, fx, fy, fz), lim);
        if keep != 0 {
            // SAFETY: room for len + full + 16 was reserved and m <= len + i.
            unsafe { store(out, m, keep, [x, y, z, w], idx) };
            m += keep.count_ones() as usize;
        }
        i += 16;
    }
    // SAFETY: the elements below m were written by the compressed stores.
    unsafe { out.set_len_all(m) };
    src.select_tail(full, a, seg, inv_len2, lim2, out);
}

/// (ax·bx + ay·by) + az·bz, the order of glam's `Vec3::dot`.
#[target_feature(enable = "avx512f")]
#[inline]
fn dot(ax: __m512, ay: __m512, az: __m512, bx: __m512, by: __m512, bz: __m512) -> __m512 {
    _mm512_add_ps(
        _mm512_add_ps(_mm512_mul_ps(ax, bx), _mm512_mul_ps(ay, by)),
        _mm512_mul_ps(az, bz),
    )
}

/// The low and high eight lanes of `v`.
#[target_feature(enable = "avx512f")]
#[inline]
fn halves(v: __m512) -> (__m256, __m256) {
    (
        _mm512_castps512_ps256(v),
        _mm256_castpd_ps(_mm512_extractf64x4_pd::<1>(_mm512_castps_pd(v))),
    )
}

/// Packs the `keep` lanes of x, y, z, w and idx at index `m`.
///
/// # Safety
/// Every array of `out` has capacity for at least `m + 16` elements.
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn store(out: &mut LocalPoints, m: usize, keep: __mmask16, v: [__m512; 4], idx: __m512i) {
    // SAFETY: the caller guarantees room for 16 floats (or u32s) at m in
    // every array; the compressed vectors are stored whole.
    unsafe {
        for (dst, v) in [&mut out.x, &mut out.y, &mut out.z, &mut out.w]
            .into_iter()
            .zip(v)
        {
            _mm512_storeu_ps(dst.as_mut_ptr().add(m), _mm512_maskz_compress_ps(keep, v));
        }
        _mm512_storeu_si512(
            out.idx.as_mut_ptr().add(m).cast(),
            _mm512_maskz_compress_epi32(keep, idx),
        );
    }
}

/// The shell score (see [`LocalPoints::shell_score`]), sixteen points per
/// step. The terms of points `i..i+8` are added to an eight-lane sum, then
/// those of `i+8..i+16`: lane `l` sums the points `i % 8 == l` in order,
/// as the eight-lane builds do.
#[target_feature(enable = "avx512f,fma")]
pub(super) fn shell_score(
    p: &LocalPoints,
    k: &ShellConsts,
    start: Vec3,
    dir: Vec3,
    core_weight: f32,
    pruned: Option<&ChunkBounds>,
) -> (f32, u32) {
    let n = p.score_len();
    let full = n / 16 * 16;
    let set = _mm512_set1_ps;
    let (dx, dy, dz) = (set(dir.x), set(dir.y), set(dir.z));
    let (sx, sy, sz) = (set(start.x), set(start.y), set(start.z));
    let (zero, one, lenv, rv) = (_mm512_setzero_ps(), set(1.0), set(k.len), set(k.r));
    let (inv_w, inner2, eq8) = (set(k.inv_w), set(k.inner2), set(k.eq8));
    let cw = set(core_weight);
    let reach2 = set(k.outer2.max(k.inner2).max(k.eq8));
    let mut acc = _mm256_setzero_ps();
    let mut cnt = _mm512_setzero_si512();
    // The sixteen points from `i` into the sums, in the portable loop's
    // fused multiply-adds.
    let mut chunk = |i: usize| {
        // SAFETY: i + 16 <= full <= the length of every array read.
        let (x, y, z, wt) = unsafe {
            (
                _mm512_loadu_ps(p.x.as_ptr().add(i)),
                _mm512_loadu_ps(p.y.as_ptr().add(i)),
                _mm512_loadu_ps(p.z.as_ptr().add(i)),
                _mm512_loadu_ps(p.w.as_ptr().add(i)),
            )
        };
        let (qx, qy, qz) = (
            _mm512_sub_ps(x, sx),
            _mm512_sub_ps(y, sy),
            _mm512_sub_ps(z, sz),
        );
        let t = _mm512_fmadd_ps(qz, dz, _mm512_fmadd_ps(qy, dy, _mm512_mul_ps(qx, dx)));
        let q2 = _mm512_fmadd_ps(qz, qz, _mm512_fmadd_ps(qy, qy, _mm512_mul_ps(qx, qx)));
        let perp2 = _mm512_max_ps(_mm512_fnmadd_ps(t, t, q2), zero);
        let along =
            _mm512_cmp_ps_mask::<_CMP_GE_OQ>(t, zero) & _mm512_cmp_ps_mask::<_CMP_LE_OQ>(t, lenv);
        // Points outside every radius add exactly +0 (a lane's sum is never
        // −0: it starts at +0, and x + (−x) rounds to +0): skip the chunk.
        if along & _mm512_cmp_ps_mask::<_CMP_LE_OQ>(perp2, reach2) == 0 {
            return;
        }
        let perp = _mm512_sqrt_ps(perp2);
        let off = _mm512_abs_ps(_mm512_sub_ps(perp, rv));
        let near = _mm512_max_ps(_mm512_fnmadd_ps(off, inv_w, one), zero);
        let deep = _mm512_maskz_mov_ps(_mm512_cmp_ps_mask::<_CMP_LT_OQ>(perp2, inner2), cw);
        let term = _mm512_maskz_sub_ps(along, near, deep);
        // Each half into the 8-lane sums (lane i % 8, as the portable loop).
        let ((lo, hi), (wlo, whi)) = (halves(term), halves(wt));
        acc = _mm256_fmadd_ps(wlo, lo, acc);
        acc = _mm256_fmadd_ps(whi, hi, acc);
        let counted = along & _mm512_cmp_ps_mask::<_CMP_LE_OQ>(perp2, eq8);
        cnt = _mm512_mask_add_epi32(cnt, counted, cnt, _mm512_set1_epi32(1));
    };
    match pruned {
        None => {
            for i in (0..full).step_by(16) {
                chunk(i);
            }
        }
        Some(b) => {
            // Sixteen chunk spheres per test: visit the chunks whose sphere
            // reaches within the widest radius (plus slack) of the axis
            // segment, in order; the others add exactly +0.
            assert!(b.chunks * CHUNK <= full && b.cx.len() >= b.chunks.div_ceil(16) * 16);
            assert!(
                b.cy.len() == b.cx.len() && b.cz.len() == b.cx.len() && b.cr.len() == b.cx.len()
            );
            let reach = set(k.prune_reach);
            for g in (0..b.chunks).step_by(16) {
                // SAFETY: the arrays are padded to whole groups of 16
                // (asserted above), so g + 16 <= their length.
                let (cx, cy, cz, cr) = unsafe {
                    (
                        _mm512_loadu_ps(b.cx.as_ptr().add(g)),
                        _mm512_loadu_ps(b.cy.as_ptr().add(g)),
                        _mm512_loadu_ps(b.cz.as_ptr().add(g)),
                        _mm512_loadu_ps(b.cr.as_ptr().add(g)),
                    )
                };
                let (qx, qy, qz) = (
                    _mm512_sub_ps(cx, sx),
                    _mm512_sub_ps(cy, sy),
                    _mm512_sub_ps(cz, sz),
                );
                let t = _mm512_min_ps(_mm512_max_ps(dot(qx, qy, qz, dx, dy, dz), zero), lenv);
                let (fx, fy, fz) = (
                    _mm512_sub_ps(qx, _mm512_mul_ps(dx, t)),
                    _mm512_sub_ps(qy, _mm512_mul_ps(dy, t)),
                    _mm512_sub_ps(qz, _mm512_mul_ps(dz, t)),
                );
                let r = _mm512_add_ps(reach, cr);
                let near = _mm512_cmp_ps_mask::<_CMP_NGT_UQ>(
                    dot(fx, fy, fz, fx, fy, fz),
                    _mm512_mul_ps(r, r),
                );
                let valid = if b.chunks - g >= 16 {
                    u16::MAX
                } else {
                    (1u16 << (b.chunks - g)) - 1
                };
                let mut visit = near & valid;
                while visit != 0 {
                    let c = g + visit.trailing_zeros() as usize;
                    visit &= visit - 1;
                    chunk(c * CHUNK);
                }
            }
        }
    }
    let mut score = [0f32; LANES];
    let mut count = [0u32; LANES];
    let mut count16 = [0u32; 16];
    // SAFETY: `score` holds eight lanes and `count16` sixteen, the widths
    // of the stores.
    unsafe {
        _mm256_storeu_ps(score.as_mut_ptr(), acc);
        _mm512_storeu_si512(count16.as_mut_ptr().cast(), cnt);
    }
    for (l, c) in count16.iter().enumerate() {
        count[l % LANES] += c;
    }
    k.tail::<true>(p, full, n, dir, start, core_weight, &mut score, &mut count);
    (score.iter().sum(), count.iter().sum())
}

/// [`LocalPoints::claim_cylinder`]'s test, sixteen points per step: the
/// same float operations as the portable loop, so the same points are
/// flagged; a step none of whose points lies in the cylinder writes nothing.
#[target_feature(enable = "avx512f")]
pub(super) fn claim_cylinder(
    p: &LocalPoints,
    start: Vec3,
    dir: Vec3,
    len: f32,
    r2: f32,
    claims: &mut [u8],
) -> usize {
    let n = p.score_len().min(p.idx.len());
    let full = n / 16 * 16;
    let set = _mm512_set1_ps;
    let (dx, dy, dz) = (set(dir.x), set(dir.y), set(dir.z));
    let (sx, sy, sz) = (set(start.x), set(start.y), set(start.z));
    let (zero, lenv, r2v) = (_mm512_setzero_ps(), set(len), set(r2));
    let mut i = 0;
    while i < full {
        // SAFETY: i + 16 <= full <= the length of every array read.
        let (x, y, z) = unsafe {
            (
                _mm512_loadu_ps(p.x.as_ptr().add(i)),
                _mm512_loadu_ps(p.y.as_ptr().add(i)),
                _mm512_loadu_ps(p.z.as_ptr().add(i)),
            )
        };
        let (qx, qy, qz) = (
            _mm512_sub_ps(x, sx),
            _mm512_sub_ps(y, sy),
            _mm512_sub_ps(z, sz),
        );
        let t = dot(qx, qy, qz, dx, dy, dz);
        let (fx, fy, fz) = (
            _mm512_sub_ps(qx, _mm512_mul_ps(dx, t)),
            _mm512_sub_ps(qy, _mm512_mul_ps(dy, t)),
            _mm512_sub_ps(qz, _mm512_mul_ps(dz, t)),
        );
        let mut inside = _mm512_cmp_ps_mask::<_CMP_GE_OQ>(t, zero)
            & _mm512_cmp_ps_mask::<_CMP_LE_OQ>(t, lenv)
            & _mm512_cmp_ps_mask::<_CMP_LE_OQ>(dot(fx, fy, fz, fx, fy, fz), r2v);
        while inside != 0 {
            let lane = inside.trailing_zeros() as usize;
            inside &= inside - 1;
            if let Some(c) = claims.get_mut(p.idx[i + lane] as usize) {
                *c = 1;
            }
        }
        i += 16;
    }
    full
}
