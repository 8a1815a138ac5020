//! The AVX2 build of the body raster: eight pixels of a row at a time. Each
//! lane does the scalar loop's IEEE operations in the same order (no fused
//! multiply-adds, the same associativity), and a lane's writes are masked to
//! the pixels the scalar loop would write, so every frame is the same to the
//! byte (a test renders both ways and compares).

use super::body::Shape;
use super::{CamPart, CameraState};
use std::arch::x86_64::*;

/// The ray, hit and shading constants of one part, broadcast.
struct Lanes {
    d: [[__m256; 3]; 3],
    o: [__m256; 3],
    m: [[__m256; 3]; 3],
    light: [__m256; 3],
}

/// Rasters pixels `i0..i0 + n` of one row (`n` counted from the rect's
/// left edge) in groups of eight; returns how many it did (a multiple of
/// eight), the rest is the scalar loop's. `noise[j]`, when given, is added
/// (saturating) to what pixel `i0 + j` gets.
///
/// # Safety
/// The CPU must have AVX2.
#[target_feature(enable = "avx2")]
pub(super) unsafe fn raster_span(
    st: &mut CameraState,
    part: &CamPart,
    cur: u32,
    ambient: f32,
    out: &mut [u8],
    i0: usize,
    n: usize,
    noise: Option<&[i8]>,
) -> usize {
    let done = n / 8 * 8;
    assert!(
        noise.is_none_or(|t| t.len() >= done),
        "a noise value per pixel"
    );
    let end = i0 + done;
    assert!(
        end <= st.rays.len() && end <= st.stamp.len() && end <= st.depth.len() && end <= out.len(),
        "span inside the frame"
    );
    let b = _mm256_set1_ps;
    let v3 = |v: glam::Vec3| [b(v.x), b(v.y), b(v.z)];
    let k = Lanes {
        d: [v3(part.d0), v3(part.d1), v3(part.d2)],
        o: v3(part.o),
        // Rows of the normal matrix: component c of M n is
        // (x_axis[c] n.x + y_axis[c] n.y) + z_axis[c] n.z.
        m: [0, 1, 2].map(|c| {
            [
                b(part.normal_m.x_axis[c]),
                b(part.normal_m.y_axis[c]),
                b(part.normal_m.z_axis[c]),
            ]
        }),
        light: v3(st.light_cam),
    };
    let albedo = b(part.albedo);
    let amb = b(ambient);
    let direct = b(1.0 - ambient);
    let zero = _mm256_setzero_ps();
    let one = b(1.0);
    let inf = b(f32::INFINITY);
    let sign = b(-0.0);
    let curv = _mm256_set1_epi32(cur as i32);
    let mut i = i0;
    while i < end {
        // SAFETY: i + 8 <= end, checked against every buffer above; the
        // rays are pairs of f32, so 16 floats from pixel i.
        let (xn, yn) = unsafe {
            let p = st.rays.as_ptr().add(i) as *const f32;
            let lo = _mm256_loadu_ps(p);
            let hi = _mm256_loadu_ps(p.add(8));
            // Per 128-bit half: x of lo, x of hi; then the halves in order.
            let xs = _mm256_shuffle_ps::<0b10_00_10_00>(lo, hi);
            let ys = _mm256_shuffle_ps::<0b11_01_11_01>(lo, hi);
            let order = |v: __m256| {
                _mm256_castpd_ps(_mm256_permute4x64_pd::<0b11_01_10_00>(_mm256_castps_pd(v)))
            };
            (order(xs), order(ys))
        };
        let d = [0, 1, 2].map(|c| {
            _mm256_add_ps(
                _mm256_add_ps(_mm256_mul_ps(k.d[0][c], xn), _mm256_mul_ps(k.d[1][c], yn)),
                k.d[2][c],
            )
        });
        let (t, nl, hit) = match part.shape {
            Shape::Ellipsoid => sphere(&k, d, part),
            Shape::Cone { k: taper } => cone(&k, d, part, taper),
        };
        // SAFETY: as above.
        let (stamp, depth) = unsafe {
            (
                _mm256_loadu_si256(st.stamp.as_ptr().add(i) as *const __m256i),
                _mm256_loadu_ps(st.depth.as_ptr().add(i)),
            )
        };
        let same = _mm256_castsi256_ps(_mm256_cmpeq_epi32(stamp, curv));
        let closer = _mm256_cmp_ps::<_CMP_LT_OQ>(t, depth);
        let take = _mm256_and_ps(
            hit,
            _mm256_or_ps(_mm256_andnot_ps(same, b(f32::from_bits(!0))), closer),
        );
        let mask = _mm256_movemask_ps(take);
        if mask != 0 {
            // SAFETY: as above.
            unsafe {
                _mm256_maskstore_epi32(
                    st.stamp.as_mut_ptr().add(i) as *mut i32,
                    _mm256_castps_si256(take),
                    curv,
                );
                _mm256_maskstore_ps(st.depth.as_mut_ptr().add(i), _mm256_castps_si256(take), t);
            }
            let nm = [0, 1, 2].map(|c| {
                _mm256_add_ps(
                    _mm256_add_ps(
                        _mm256_mul_ps(k.m[c][0], nl[0]),
                        _mm256_mul_ps(k.m[c][1], nl[1]),
                    ),
                    _mm256_mul_ps(k.m[c][2], nl[2]),
                )
            });
            let dot = |a: [__m256; 3], b: [__m256; 3]| {
                _mm256_add_ps(
                    _mm256_add_ps(_mm256_mul_ps(a[0], b[0]), _mm256_mul_ps(a[1], b[1])),
                    _mm256_mul_ps(a[2], b[2]),
                )
            };
            // normalize_or(Z): 1 / sqrt(n·n) when finite and positive.
            let rcp = _mm256_div_ps(one, _mm256_sqrt_ps(dot(nm, nm)));
            let ok = _mm256_and_ps(
                _mm256_cmp_ps::<_CMP_GT_OQ>(rcp, zero),
                _mm256_cmp_ps::<_CMP_LT_OQ>(rcp, inf),
            );
            let fallback = [zero, zero, one];
            let mut nv =
                [0, 1, 2].map(|c| _mm256_blendv_ps(fallback[c], _mm256_mul_ps(nm[c], rcp), ok));
            // Face the camera: flip where n · (x, y, 1) > 0.
            let facing = dot(nv, [xn, yn, one]);
            let flip = _mm256_and_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(facing, zero), sign);
            nv = nv.map(|v| _mm256_xor_ps(v, flip));
            // f32::max(x, 0) is 0 for NaN x, as max_ps with 0 second.
            let diffuse = _mm256_max_ps(dot(nv, k.light), zero);
            let shade = _mm256_mul_ps(albedo, _mm256_add_ps(amb, _mm256_mul_ps(direct, diffuse)));
            let grey = _mm256_cvttps_epi32(_mm256_min_ps(_mm256_max_ps(shade, zero), b(255.0)));
            let mut g = [0i32; 8];
            // SAFETY: g holds eight i32.
            unsafe { _mm256_storeu_si256(g.as_mut_ptr() as *mut __m256i, grey) };
            let mut m = mask as u32;
            while m != 0 {
                let lane = m.trailing_zeros() as usize;
                let n = noise.map_or(0, |t| t[i - i0 + lane]);
                out[i + lane] = (g[lane] as u8).saturating_add_signed(n);
                m &= m - 1;
            }
        }
        i += 8;
    }
    done
}

/// Ray `o + t d` against the unit sphere, as `super::hit_sphere`.
#[inline]
#[target_feature(enable = "avx2")]
fn sphere(k: &Lanes, d: [__m256; 3], part: &CamPart) -> (__m256, [__m256; 3], __m256) {
    let o = k.o;
    let a = _mm256_add_ps(
        _mm256_add_ps(_mm256_mul_ps(d[0], d[0]), _mm256_mul_ps(d[1], d[1])),
        _mm256_mul_ps(d[2], d[2]),
    );
    let bb = _mm256_add_ps(
        _mm256_add_ps(_mm256_mul_ps(o[0], d[0]), _mm256_mul_ps(o[1], d[1])),
        _mm256_mul_ps(o[2], d[2]),
    );
    let c = _mm256_set1_ps(part.o.dot(part.o) - 1.0);
    let disc = _mm256_sub_ps(_mm256_mul_ps(bb, bb), _mm256_mul_ps(a, c));
    // A negative discriminant gives a NaN root, which fails t > 0 as the
    // scalar early return does.
    let nb = _mm256_xor_ps(bb, _mm256_set1_ps(-0.0));
    let t = _mm256_div_ps(_mm256_sub_ps(nb, _mm256_sqrt_ps(disc)), a);
    let hit = _mm256_cmp_ps::<_CMP_GT_OQ>(t, _mm256_setzero_ps());
    let n = [0, 1, 2].map(|c| _mm256_add_ps(o[c], _mm256_mul_ps(d[c], t)));
    (t, n, hit)
}

/// Ray against the tapered cone with caps, as `super::hit_cone`.
#[inline]
#[target_feature(enable = "avx2")]
fn cone(k: &Lanes, d: [__m256; 3], part: &CamPart, taper: f32) -> (__m256, [__m256; 3], __m256) {
    let b = _mm256_set1_ps;
    let o = k.o;
    let po = part.o;
    let rz = 1.0 + taper * po.z;
    let kv = b(taper);
    let a = _mm256_sub_ps(
        _mm256_add_ps(_mm256_mul_ps(d[0], d[0]), _mm256_mul_ps(d[1], d[1])),
        _mm256_mul_ps(_mm256_mul_ps(b(taper * taper), d[2]), d[2]),
    );
    let bb = _mm256_sub_ps(
        _mm256_add_ps(_mm256_mul_ps(o[0], d[0]), _mm256_mul_ps(o[1], d[1])),
        _mm256_mul_ps(_mm256_mul_ps(kv, d[2]), b(rz)),
    );
    let c = b(po.x * po.x + po.y * po.y - rz * rz);
    let zero = _mm256_setzero_ps();
    let abs = |v: __m256| _mm256_andnot_ps(b(-0.0), v);
    let mut best = b(f32::INFINITY);
    let mut normal = [zero, zero, b(1.0)];
    let disc = _mm256_sub_ps(_mm256_mul_ps(bb, bb), _mm256_mul_ps(a, c));
    let side = _mm256_and_ps(
        _mm256_cmp_ps::<_CMP_GE_OQ>(disc, zero),
        _mm256_cmp_ps::<_CMP_GT_OQ>(abs(a), b(1e-12)),
    );
    let s = _mm256_sqrt_ps(disc);
    let nb = _mm256_xor_ps(bb, b(-0.0));
    for t in [
        _mm256_div_ps(_mm256_sub_ps(nb, s), a),
        _mm256_div_ps(_mm256_add_ps(nb, s), a),
    ] {
        let p = [0, 1, 2].map(|c| _mm256_add_ps(o[c], _mm256_mul_ps(d[c], t)));
        let ok = _mm256_and_ps(
            _mm256_and_ps(side, _mm256_cmp_ps::<_CMP_GT_OQ>(t, zero)),
            _mm256_and_ps(
                _mm256_cmp_ps::<_CMP_LT_OQ>(t, best),
                _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_LE_OQ>(zero, p[2]),
                    _mm256_cmp_ps::<_CMP_LE_OQ>(p[2], b(1.0)),
                ),
            ),
        );
        best = _mm256_blendv_ps(best, t, ok);
        let nz = _mm256_mul_ps(b(-taper), _mm256_add_ps(b(1.0), _mm256_mul_ps(kv, p[2])));
        normal = [
            _mm256_blendv_ps(normal[0], p[0], ok),
            _mm256_blendv_ps(normal[1], p[1], ok),
            _mm256_blendv_ps(normal[2], nz, ok),
        ];
    }
    let caps = _mm256_cmp_ps::<_CMP_GT_OQ>(abs(d[2]), b(1e-12));
    for (zc, nzc) in [(0.0f32, -1.0f32), (1.0, 1.0)] {
        let t = _mm256_div_ps(b(zc - po.z), d[2]);
        let p = [0, 1, 2].map(|c| _mm256_add_ps(o[c], _mm256_mul_ps(d[c], t)));
        let r = 1.0 + taper * zc;
        let inside = _mm256_cmp_ps::<_CMP_LE_OQ>(
            _mm256_add_ps(_mm256_mul_ps(p[0], p[0]), _mm256_mul_ps(p[1], p[1])),
            b(r * r),
        );
        let ok = _mm256_and_ps(
            _mm256_and_ps(caps, _mm256_cmp_ps::<_CMP_GT_OQ>(t, zero)),
            _mm256_and_ps(_mm256_cmp_ps::<_CMP_LT_OQ>(t, best), inside),
        );
        best = _mm256_blendv_ps(best, t, ok);
        normal = [
            _mm256_blendv_ps(normal[0], zero, ok),
            _mm256_blendv_ps(normal[1], zero, ok),
            _mm256_blendv_ps(normal[2], b(nzc), ok),
        ];
    }
    let hit = _mm256_cmp_ps::<_CMP_LT_OQ>(best, b(f32::INFINITY));
    (best, normal, hit)
}
