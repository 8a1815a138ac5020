//! Silhouettes: the background model and per-camera segmentation.
//!
//! Input: a camera's mono8 frame and its [`CamBackground`] (per-pixel robust
//! centre — the median of the empty-room frames — and a threshold scaled by
//! the robust spread, 1.4826 × MAD). Output: a [`Silhouette`] — a 0/1 mask,
//! its bounding box and an integral image over that box, which answers "how
//! many foreground pixels in this rectangle" in O(1) for the carver.
//!
//! Segmentation is one vectorised threshold pass, a hysteresis grow (pixels
//! over `silhouette.hysteresis` × the threshold join the foreground they
//! touch), then connected components on run-length encoded rows
//! (8-connected foreground, 4-connected background) to drop small blobs and
//! fill small holes. All buffers are owned and reused: nothing is allocated
//! per frame once warmed up.

use voxcap_core::config::SilhouetteConfig;

/// The background of one camera.
#[derive(Clone, Debug, PartialEq)]
pub struct CamBackground {
    pub width: usize,
    pub height: usize,
    /// Robust centre (median) per pixel.
    pub centre: Vec<u8>,
    /// Foreground threshold per pixel: max(min_threshold, ceil(k_sigma × spread)).
    pub threshold: Vec<u8>,
}

/// Background models of every camera of a rig.
#[derive(Clone, Debug, PartialEq)]
pub struct BackgroundModel {
    pub cams: Vec<CamBackground>,
}

/// Errors in the inputs of the silhouette stage.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SilhouetteError {
    #[error("camera {camera}: frame has {got} bytes, expected {width}x{height} = {}", width * height)]
    WrongSize {
        camera: usize,
        got: usize,
        width: usize,
        height: usize,
    },
    #[error("camera {camera}: no background frames")]
    NoBackground { camera: usize },
}

impl CamBackground {
    /// Learns a camera's background from empty-room frames (all the same size).
    pub fn learn(
        camera: usize,
        width: usize,
        height: usize,
        frames: &[&[u8]],
        cfg: &SilhouetteConfig,
    ) -> Result<Self, SilhouetteError> {
        if frames.is_empty() {
            return Err(SilhouetteError::NoBackground { camera });
        }
        let n = width * height;
        if let Some(f) = frames.iter().find(|f| f.len() != n) {
            return Err(SilhouetteError::WrongSize {
                camera,
                got: f.len(),
                width,
                height,
            });
        }
        let k = frames.len();
        let mut centre = vec![0u8; n];
        let mut threshold = vec![0u8; n];
        let mut vals = vec![0u8; k];
        let mut devs = vec![0u8; k];
        for i in 0..n {
            for (v, f) in vals.iter_mut().zip(frames) {
                *v = f[i];
            }
            vals.sort_unstable();
            let med = if k % 2 == 1 {
                vals[k / 2]
            } else {
                (vals[k / 2 - 1] as u16 + vals[k / 2] as u16).div_ceil(2) as u8
            };
            for (d, v) in devs.iter_mut().zip(&vals) {
                *d = v.abs_diff(med);
            }
            devs.sort_unstable();
            let mad = if k % 2 == 1 {
                devs[k / 2] as f32
            } else {
                (devs[k / 2 - 1] as f32 + devs[k / 2] as f32) / 2.0
            };
            // 1.4826 × MAD estimates σ; at least half a grey level (quantisation).
            let spread = (1.4826 * mad).max(0.5);
            centre[i] = med;
            threshold[i] = (cfg.k_sigma * spread)
                .ceil()
                .clamp(cfg.min_threshold as f32, 255.0) as u8;
        }
        Ok(Self {
            width,
            height,
            centre,
            threshold,
        })
    }
}

/// A camera's silhouette for one frame.
#[derive(Clone, Debug, Default)]
pub struct Silhouette {
    pub width: usize,
    pub height: usize,
    /// 1 = foreground, 0 = background, row-major.
    pub mask: Vec<u8>,
    /// Inclusive bounding box of the foreground `[u0, u1, v0, v1]`; `None` if empty.
    pub bbox: Option<[usize; 4]>,
    /// Foreground pixel count.
    pub area: u32,
    /// Integral image over the bounding box, `(bw + 1) × (bh + 1)`.
    integral: Vec<u32>,
    iw: usize,
    /// The mask as bits, `words` u64 per row (only bounding-box rows are non-zero).
    bits: Vec<u64>,
    words: usize,
    /// Rows of `bits` that may be non-zero (the previous bounding box).
    dirty_rows: Option<(usize, usize)>,
}

/// How a rectangle meets a silhouette.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Coverage {
    /// No foreground pixel.
    None,
    /// Every pixel is foreground.
    Full,
    /// Some but not all.
    Partial,
}

impl Silhouette {
    pub fn new(width: usize, height: usize) -> Self {
        let words = width.div_ceil(64);
        Self {
            width,
            height,
            mask: vec![0; width * height],
            bits: vec![0; words * height],
            words,
            ..Default::default()
        }
    }

    /// A silhouette from a ready mask (any non-zero byte is foreground).
    pub fn from_mask(width: usize, height: usize, mask: &[u8]) -> Self {
        let mut s = Self::new(width, height);
        for (d, m) in s.mask.iter_mut().zip(mask) {
            *d = (*m != 0) as u8;
        }
        s.finish();
        s
    }

    /// Recomputes the bounding box and the integral image from `mask`.
    pub fn finish(&mut self) {
        let (w, h) = (self.width, self.height);
        if self.words != w.div_ceil(64) || self.bits.len() != self.words * h {
            self.words = w.div_ceil(64);
            self.bits = vec![0; self.words * h];
            self.dirty_rows = None;
        }
        if let Some((a, b)) = self.dirty_rows.take() {
            self.bits[a * self.words..(b + 1) * self.words].fill(0);
        }
        let (mut u0, mut u1, mut v0, mut v1) = (usize::MAX, 0, usize::MAX, 0);
        for v in 0..h {
            let row = &self.mask[v * w..(v + 1) * w];
            if let Some(a) = row.iter().position(|m| *m != 0) {
                let b = w
                    - 1
                    - row
                        .iter()
                        .rev()
                        .position(|m| *m != 0)
                        .expect("a set pixel exists");
                u0 = u0.min(a);
                u1 = u1.max(b);
                v0 = v0.min(v);
                v1 = v1.max(v);
            }
        }
        if u0 == usize::MAX {
            self.bbox = None;
            self.area = 0;
            self.integral.clear();
            self.iw = 0;
            return;
        }
        self.bbox = Some([u0, u1, v0, v1]);
        let bw = u1 - u0 + 1;
        let bh = v1 - v0 + 1;
        self.iw = bw + 1;
        self.integral.clear();
        self.integral.resize((bw + 1) * (bh + 1), 0);
        for y in 0..bh {
            let row = &self.mask[(v0 + y) * w + u0..(v0 + y) * w + u0 + bw];
            let mut acc = 0u32;
            let (prev, cur) = self.integral.split_at_mut((y + 1) * self.iw);
            let prev = &prev[y * self.iw..];
            for x in 0..bw {
                acc += row[x] as u32;
                cur[x + 1] = prev[x + 1] + acc;
            }
        }
        self.area = *self.integral.last().unwrap_or(&0);
        for v in v0..=v1 {
            let row = &self.mask[v * w..(v + 1) * w];
            let bits = &mut self.bits[v * self.words..(v + 1) * self.words];
            for u in u0..=u1 {
                bits[u / 64] |= (row[u] as u64) << (u % 64);
            }
        }
        self.dirty_rows = Some((v0, v1));
    }

    /// The mask as bits (`words` u64 per row, low bit first) and `words`.
    #[inline]
    pub fn bit_rows(&self) -> (&[u64], usize) {
        (&self.bits, self.words)
    }

    /// The bits of row `v` from `u0` to `u1` (inclusive, `u1 - u0 < 64`), low bit first.
    #[inline]
    fn row_bits(&self, v: usize, u0: usize, u1: usize) -> u64 {
        let row = &self.bits[v * self.words..(v + 1) * self.words];
        let (w0, b0) = (u0 / 64, u0 % 64);
        let n = u1 - u0 + 1;
        let mut x = row[w0] >> b0;
        if b0 + n > 64 {
            x |= row[w0 + 1] << (64 - b0);
        }
        if n == 64 { x } else { x & ((1u64 << n) - 1) }
    }

    /// How the inclusive rectangle meets the silhouette (outside the image
    /// counts as foreground). Narrow rectangles are read from the bitmap.
    #[inline]
    pub fn coverage(&self, u0: i64, u1: i64, v0: i64, v1: i64) -> Coverage {
        let (w, h) = (self.width as i64, self.height as i64);
        let inside = u0 >= 0 && v0 >= 0 && u1 < w && v1 < h;
        if inside && u1 - u0 < 64 && v1 - v0 < 24 {
            let Some([bu0, bu1, bv0, bv1]) = self.bbox else {
                return Coverage::None;
            };
            if u1 < bu0 as i64 || u0 > bu1 as i64 || v1 < bv0 as i64 || v0 > bv1 as i64 {
                return Coverage::None;
            }
            let n = (u1 - u0 + 1) as u32;
            let full = if n == 64 { u64::MAX } else { (1u64 << n) - 1 };
            let (mut any, mut all) = (false, true);
            for v in v0..=v1 {
                let b = self.row_bits(v as usize, u0 as usize, u1 as usize);
                any |= b != 0;
                all &= b == full;
                if any && !all {
                    return Coverage::Partial;
                }
            }
            return if all {
                Coverage::Full
            } else if any {
                Coverage::Partial
            } else {
                Coverage::None
            };
        }
        let n = self.count(u0, u1, v0, v1);
        let area = ((u1 - u0 + 1) * (v1 - v0 + 1)) as u64;
        if n == 0 {
            Coverage::None
        } else if n == area {
            Coverage::Full
        } else {
            Coverage::Partial
        }
    }

    /// Foreground count in the inclusive pixel rectangle; pixels outside the
    /// image count as foreground (a camera cannot carve what it does not see).
    #[inline]
    pub fn count(&self, u0: i64, u1: i64, v0: i64, v1: i64) -> u64 {
        debug_assert!(u0 <= u1 && v0 <= v1);
        let (w, h) = (self.width as i64, self.height as i64);
        let area = ((u1 - u0 + 1) * (v1 - v0 + 1)) as u64;
        let cu0 = u0.max(0);
        let cu1 = u1.min(w - 1);
        let cv0 = v0.max(0);
        let cv1 = v1.min(h - 1);
        let inside_area = if cu0 > cu1 || cv0 > cv1 {
            0
        } else {
            ((cu1 - cu0 + 1) * (cv1 - cv0 + 1)) as u64
        };
        let outside = area - inside_area;
        let Some([bu0, bu1, bv0, bv1]) = self.bbox else {
            return outside;
        };
        let x0 = cu0.max(bu0 as i64);
        let x1 = cu1.min(bu1 as i64);
        let y0 = cv0.max(bv0 as i64);
        let y1 = cv1.min(bv1 as i64);
        if x0 > x1 || y0 > y1 {
            return outside;
        }
        let (x0, x1, y0, y1) = (
            (x0 - bu0 as i64) as usize,
            (x1 - bu0 as i64) as usize + 1,
            (y0 - bv0 as i64) as usize,
            (y1 - bv0 as i64) as usize + 1,
        );
        let iw = self.iw;
        let s = self.integral[y1 * iw + x1] + self.integral[y0 * iw + x0]
            - self.integral[y0 * iw + x1]
            - self.integral[y1 * iw + x0];
        outside + s as u64
    }

    /// Whether the inclusive rectangle holds any foreground (outside the image
    /// counts as foreground); small rectangles are read from the mask directly.
    #[inline]
    pub fn any(&self, u0: i64, u1: i64, v0: i64, v1: i64) -> bool {
        let (w, h) = (self.width as i64, self.height as i64);
        if u0 < 0 || v0 < 0 || u1 >= w || v1 >= h {
            return true;
        }
        if u1 - u0 >= 64 || v1 - v0 >= 24 {
            return self.count(u0, u1, v0, v1) > 0;
        }
        let Some([bu0, bu1, bv0, bv1]) = self.bbox else {
            return false;
        };
        if u1 < bu0 as i64 || u0 > bu1 as i64 || v1 < bv0 as i64 || v0 > bv1 as i64 {
            return false;
        }
        (v0..=v1).any(|v| self.row_bits(v as usize, u0 as usize, u1 as usize) != 0)
    }

    /// Whether pixel (u, v) is foreground; outside the image counts as foreground.
    #[inline]
    pub fn at(&self, u: i64, v: i64) -> bool {
        if u < 0 || v < 0 || u >= self.width as i64 || v >= self.height as i64 {
            return true;
        }
        self.mask[v as usize * self.width + u as usize] != 0
    }
}

#[derive(Clone, Copy, Debug)]
struct Run {
    row: u32,
    start: u32,
    end: u32, // exclusive
}

/// Reusable segmentation state (run lists, union-find).
#[derive(Default)]
pub struct Segmenter {
    runs: Vec<Run>,
    row_start: Vec<usize>,
    parent: Vec<u32>,
    area: Vec<u32>,
    bg_runs: Vec<Run>,
    bg_row_start: Vec<usize>,
    exterior: Vec<bool>,
    /// The weak pixels a hysteresis grow still has to spread from.
    queue: Vec<u32>,
}

fn find(parent: &mut [u32], mut x: u32) -> u32 {
    while parent[x as usize] != x {
        let p = parent[x as usize];
        parent[x as usize] = parent[p as usize];
        x = p;
    }
    x
}

fn union(parent: &mut [u32], a: u32, b: u32) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra != rb {
        let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
        parent[hi as usize] = lo;
    }
}

/// Appends the runs of non-zero bytes of `row` (within `[lo, hi)`) to `out`.
fn row_runs(row: &[u8], r: u32, lo: usize, hi: usize, want: u8, out: &mut Vec<Run>) {
    let mut x = lo;
    while x < hi {
        // Skip quickly over bytes that are not `want`, eight at a time.
        if want == 1 {
            while x + 8 <= hi && u64::from_ne_bytes(row[x..x + 8].try_into().expect("8 bytes")) == 0
            {
                x += 8;
            }
        }
        while x < hi && row[x] != want {
            x += 1;
        }
        if x >= hi {
            break;
        }
        let s = x;
        while x < hi && row[x] == want {
            x += 1;
        }
        out.push(Run {
            row: r,
            start: s as u32,
            end: x as u32,
        });
    }
}

/// Unions runs of consecutive rows that touch (8-connected when `diag`).
fn connect(runs: &[Run], row_start: &[usize], parent: &mut [u32], diag: bool) {
    let slack = diag as u32;
    for r in 1..row_start.len() - 1 {
        let (a0, a1) = (row_start[r - 1], row_start[r]);
        let (b0, b1) = (row_start[r], row_start[r + 1]);
        if a0 == a1 || b0 == b1 {
            continue;
        }
        let (mut i, mut j) = (a0, b0);
        while i < a1 && j < b1 {
            let (a, b) = (runs[i], runs[j]);
            if a.start < b.end + slack && b.start < a.end + slack {
                union(parent, i as u32, j as u32);
            }
            if a.end < b.end {
                i += 1;
            } else {
                j += 1;
            }
        }
    }
}

impl Segmenter {
    pub fn new() -> Self {
        Self::default()
    }

    /// Segments one frame against its background into `out`.
    pub fn segment(
        &mut self,
        bg: &CamBackground,
        frame: &[u8],
        cfg: &SilhouetteConfig,
        camera: usize,
        out: &mut Silhouette,
    ) -> Result<(), SilhouetteError> {
        let (w, h) = (bg.width, bg.height);
        if frame.len() != w * h {
            return Err(SilhouetteError::WrongSize {
                camera,
                got: frame.len(),
                width: w,
                height: h,
            });
        }
        if out.width != w || out.height != h || out.mask.len() != w * h {
            *out = Silhouette::new(w, h);
        }
        // 1. Threshold (vectorised).
        if cfg.shadow_suppression {
            for (((m, &f), &c), &t) in out
                .mask
                .iter_mut()
                .zip(frame)
                .zip(&bg.centre)
                .zip(&bg.threshold)
            {
                let fg = f.abs_diff(c) > t;
                // A cast shadow darkens the floor by a roughly uniform factor.
                let (f16, c16) = (f as u16, c as u16);
                let shadow = f < c && f16 * 20 >= c16 * 9 && f16 * 20 <= c16 * 18;
                *m = (fg && !shadow) as u8;
            }
        } else if cfg.hysteresis > 0.0 {
            // 1 where over the threshold, 2 where over its weak fraction.
            let weak = (cfg.hysteresis.min(1.0) * 256.0).round() as u16;
            for (((m, &f), &c), &t) in out
                .mask
                .iter_mut()
                .zip(frame)
                .zip(&bg.centre)
                .zip(&bg.threshold)
            {
                let d = f.abs_diff(c);
                // Both sides at most 255 × 256: within u16.
                let over_weak = d as u16 * 256 > t as u16 * weak;
                *m = if d > t { 1 } else { 2 * over_weak as u8 };
            }
            grow_weak(&mut out.mask, w, h, &mut self.queue);
        } else {
            for (((m, &f), &c), &t) in out
                .mask
                .iter_mut()
                .zip(frame)
                .zip(&bg.centre)
                .zip(&bg.threshold)
            {
                *m = (f.abs_diff(c) > t) as u8;
            }
        }
        self.clean(out, cfg.min_blob_px, cfg.max_hole_px);
        out.finish();
        Ok(())
    }

    /// Removes foreground blobs smaller than `min_blob` and fills background
    /// holes smaller than `max_hole` (in pixels), in place.
    pub fn clean(&mut self, s: &mut Silhouette, min_blob: u32, max_hole: u32) {
        let (w, h) = (s.width, s.height);
        self.runs.clear();
        self.row_start.clear();
        for v in 0..h {
            self.row_start.push(self.runs.len());
            row_runs(
                &s.mask[v * w..(v + 1) * w],
                v as u32,
                0,
                w,
                1,
                &mut self.runs,
            );
        }
        self.row_start.push(self.runs.len());
        let n = self.runs.len();
        if n == 0 {
            return;
        }
        self.parent.clear();
        self.parent.extend(0..n as u32);
        connect(&self.runs, &self.row_start, &mut self.parent, true);
        self.area.clear();
        self.area.resize(n, 0);
        for i in 0..n {
            let r = find(&mut self.parent, i as u32) as usize;
            self.area[r] += self.runs[i].end - self.runs[i].start;
        }
        // Drop small blobs; find the bounding box of what stays.
        let (mut c0, mut c1, mut r0, mut r1) = (usize::MAX, 0usize, usize::MAX, 0usize);
        for i in 0..n {
            let run = self.runs[i];
            let root = find(&mut self.parent, i as u32) as usize;
            if self.area[root] < min_blob {
                let o = run.row as usize * w;
                s.mask[o + run.start as usize..o + run.end as usize].fill(0);
            } else {
                c0 = c0.min(run.start as usize);
                c1 = c1.max(run.end as usize - 1);
                r0 = r0.min(run.row as usize);
                r1 = r1.max(run.row as usize);
            }
        }
        if c0 == usize::MAX || max_hole == 0 {
            return;
        }
        // Background runs inside the bounding box; those on its edge are exterior.
        self.bg_runs.clear();
        self.bg_row_start.clear();
        self.bg_row_start.push(0);
        for v in r0..=r1 {
            row_runs(
                &s.mask[v * w..(v + 1) * w],
                v as u32,
                c0,
                c1 + 1,
                0,
                &mut self.bg_runs,
            );
            self.bg_row_start.push(self.bg_runs.len());
        }
        let m = self.bg_runs.len();
        if m == 0 {
            return;
        }
        self.parent.clear();
        self.parent.extend(0..m as u32);
        connect(&self.bg_runs, &self.bg_row_start, &mut self.parent, false);
        self.area.clear();
        self.area.resize(m, 0);
        self.exterior.clear();
        self.exterior.resize(m, false);
        for i in 0..m {
            let run = self.bg_runs[i];
            let root = find(&mut self.parent, i as u32) as usize;
            self.area[root] += run.end - run.start;
            let edge = run.start as usize == c0
                || run.end as usize == c1 + 1
                || run.row as usize == r0
                || run.row as usize == r1;
            if edge {
                self.exterior[root] = true;
            }
        }
        for i in 0..m {
            let root = find(&mut self.parent, i as u32) as usize;
            if !self.exterior[root] && self.area[root] <= max_hole {
                let run = self.bg_runs[i];
                let o = run.row as usize * w;
                s.mask[o + run.start as usize..o + run.end as usize].fill(1);
            }
        }
    }
}

/// Intersection over union of two masks (non-zero = set).
pub fn iou(a: &[u8], b: &[u8]) -> f64 {
    let (mut inter, mut uni) = (0u64, 0u64);
    for (x, y) in a.iter().zip(b) {
        let (x, y) = (*x != 0, *y != 0);
        inter += (x && y) as u64;
        uni += (x || y) as u64;
    }
    if uni == 0 {
        1.0
    } else {
        inter as f64 / uni as f64
    }
}

impl BackgroundModel {
    /// Learns every camera's background: `frames[c]` are camera c's empty-room frames.
    pub fn learn(
        sizes: &[(usize, usize)],
        frames: &[Vec<&[u8]>],
        cfg: &SilhouetteConfig,
    ) -> Result<Self, SilhouetteError> {
        use rayon::prelude::*;
        let cams = sizes
            .par_iter()
            .zip(frames.par_iter())
            .enumerate()
            .map(|(c, ((w, h), f))| CamBackground::learn(c, *w, *h, f, cfg))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self { cams })
    }
}

/// Hysteresis on a `w` × `h` mask of 0 (background), 1 (foreground) and 2
/// (weak: over a fraction of the threshold only): every weak pixel joined
/// to a foreground pixel through weak pixels (8-connected) becomes
/// foreground, the others background. `queue` is scratch, kept between
/// calls so that a warmed-up segmenter allocates nothing.
fn grow_weak(mask: &mut [u8], w: usize, h: usize, queue: &mut Vec<u32>) {
    queue.clear();
    let neighbours = |i: usize| {
        let (x, y) = (i % w, i / w);
        (y.saturating_sub(1)..(y + 2).min(h))
            .flat_map(move |v| (x.saturating_sub(1)..(x + 2).min(w)).map(move |u| v * w + u))
    };
    // Seeds: the weak pixels touching foreground (weak pixels are few: a
    // noisy background pixel passes a fraction near 1 of its threshold
    // rarely), found eight bytes at a time over the background's zeros.
    let mut i = 0;
    while i < mask.len() {
        if i + 8 <= mask.len()
            && u64::from_ne_bytes(mask[i..i + 8].try_into().expect("8 bytes")) & WEAK_BITS == 0
        {
            i += 8;
            continue;
        }
        if mask[i] == 2 && neighbours(i).any(|j| mask[j] == 1) {
            // Marked 3 (grown) when pushed, so each is pushed once.
            mask[i] = 3;
            queue.push(i as u32);
            while let Some(k) = queue.pop() {
                for j in neighbours(k as usize) {
                    if mask[j] == 2 {
                        mask[j] = 3;
                        queue.push(j as u32);
                    }
                }
            }
        }
        i += 1;
    }
    for m in mask.iter_mut() {
        *m &= 1;
    }
}

/// Bit 1 of each of eight bytes: set in a weak (2) or grown (3) pixel.
const WEAK_BITS: u64 = 0x0202_0202_0202_0202;

#[cfg(test)]
mod tests {
    use super::*;
    use std::ops::Range;

    /// Sets the pixels of columns `us` and rows `vs` of a `w`-wide image to `value`.
    fn fill(img: &mut [u8], w: usize, us: Range<usize>, vs: Range<usize>, value: u8) {
        for v in vs {
            img[v * w + us.start..v * w + us.end].fill(value);
        }
    }

    fn cfg() -> SilhouetteConfig {
        SilhouetteConfig {
            min_blob_px: 5,
            max_hole_px: 6,
            ..Default::default()
        }
    }

    #[test]
    fn blobs_removed_holes_filled_big_holes_kept() {
        let (w, h) = (30usize, 20usize);
        let mut m = vec![0u8; w * h];
        // A 10x10 square with a 2x2 hole and a 4x4 hole.
        fill(&mut m, w, 2..12, 2..12, 1);
        fill(&mut m, w, 4..6, 4..6, 0);
        fill(&mut m, w, 7..11, 7..11, 0);
        // A speck of 3 pixels.
        fill(&mut m, w, 20..23, 15..16, 1);
        let mut s = Silhouette::from_mask(w, h, &m);
        Segmenter::new().clean(&mut s, cfg().min_blob_px, cfg().max_hole_px);
        s.finish();
        assert_eq!(s.mask[15 * w + 21], 0, "speck removed");
        assert_eq!(s.mask[4 * w + 4], 1, "small hole filled");
        assert_eq!(s.mask[8 * w + 8], 0, "16-pixel hole kept");
        assert_eq!(s.area, 100 - 16);
        assert_eq!(s.bbox, Some([2, 11, 2, 11]));
    }

    #[test]
    fn weak_pixels_joined_to_foreground_grow_it_and_the_others_do_not() {
        let (w, h) = (12usize, 8usize);
        let mut m = vec![0u8; w * h];
        // Foreground at (1..3, 1..3); a chain of weak pixels from its corner
        // diagonally to (6, 6); a weak pair at (10, 1..3) touching nothing.
        fill(&mut m, w, 1..3, 1..3, 1);
        for k in 3..7 {
            m[k * w + k] = 2;
        }
        m[w + 10] = 2;
        m[2 * w + 10] = 2;
        let mut queue = Vec::new();
        grow_weak(&mut m, w, h, &mut queue);
        for k in 3..7 {
            assert_eq!(m[k * w + k], 1, "the chain grows to ({k}, {k})");
        }
        assert_eq!(m[w + 10], 0, "a weak pair alone stays background");
        assert_eq!(m[2 * w + 10], 0);
        assert_eq!(m.iter().filter(|x| **x == 1).count(), 4 + 4);
        assert!(m.iter().all(|x| *x <= 1));
    }

    #[test]
    fn a_low_contrast_part_of_the_body_stays_whole_with_hysteresis() {
        // Background 60, threshold 12. A body at +40 with a shaded patch at
        // +10 reaching its edge (an open notch, which hole filling cannot
        // close), and a lone +10 speck of noise away from it.
        let (w, h) = (40usize, 30usize);
        let bg = CamBackground {
            width: w,
            height: h,
            centre: vec![60; w * h],
            threshold: vec![12; w * h],
        };
        let mut frame = vec![60u8; w * h];
        fill(&mut frame, w, 10..20, 5..25, 100);
        fill(&mut frame, w, 14..20, 5..12, 70);
        fill(&mut frame, w, 30..33, 20..23, 70);
        let at = |s: &Silhouette, u: usize, v: usize| s.mask[v * w + u];
        let mut seg = Segmenter::new();
        let mut s = Silhouette::new(w, h);
        let plain = SilhouetteConfig {
            min_blob_px: 5,
            hysteresis: 0.0,
            ..Default::default()
        };
        seg.segment(&bg, &frame, &plain, 0, &mut s).unwrap();
        assert_eq!(
            at(&s, 16, 8),
            0,
            "without hysteresis the notch is background"
        );
        assert_eq!(s.area, 200 - 42);
        let hyst = SilhouetteConfig {
            hysteresis: 0.75,
            ..plain
        };
        seg.segment(&bg, &frame, &hyst, 0, &mut s).unwrap();
        assert_eq!(
            at(&s, 16, 8),
            1,
            "the notch (+10 > 0.75 × 12) joins the body"
        );
        assert_eq!(at(&s, 31, 21), 0, "the speck joins nothing");
        assert_eq!(s.area, 200);
        // At 0.9 of the threshold (10.8) the notch's +10 is not weak.
        let strict = SilhouetteConfig {
            hysteresis: 0.9,
            ..plain
        };
        seg.segment(&bg, &frame, &strict, 0, &mut s).unwrap();
        assert_eq!(s.area, 200 - 42);
    }

    #[test]
    fn integral_counts_match_brute_force() {
        for (w, h, blob) in [(17usize, 13usize, false), (90, 70, true)] {
            check_queries(w, h, blob);
        }
    }

    fn check_queries(w: usize, h: usize, blob: bool) {
        let mut rng = voxcap_core::rng::Rng::new(3);
        let m: Vec<u8> = (0..w * h)
            .map(|i| {
                let (u, v) = (i % w, i / w);
                let inside = !blob || (u > 40 && u < 52 && v > 30 && v < 45);
                (inside && !rng.next_u32().is_multiple_of(3)) as u8
            })
            .collect();
        let s = Silhouette::from_mask(w, h, &m);
        for _ in 0..500 {
            let u0 = rng.below(30) as i64 - 6;
            let v0 = rng.below(25) as i64 - 6;
            let big = rng.below(2) == 0;
            let u1 = u0 + rng.below(if big { 12 } else { 3 }) as i64;
            let v1 = v0 + rng.below(if big { 12 } else { 3 }) as i64;
            let mut brute = 0u64;
            for v in v0..=v1 {
                for u in u0..=u1 {
                    brute += s.at(u, v) as u64;
                }
            }
            assert_eq!(s.count(u0, u1, v0, v1), brute, "{u0} {u1} {v0} {v1}");
            let area = ((u1 - u0 + 1) * (v1 - v0 + 1)) as u64;
            let want = if brute == 0 {
                Coverage::None
            } else if brute == area {
                Coverage::Full
            } else {
                Coverage::Partial
            };
            assert_eq!(s.coverage(u0, u1, v0, v1), want);
            assert_eq!(s.any(u0, u1, v0, v1), brute > 0);
        }
    }

    #[test]
    fn background_learning_and_segmentation() {
        let (w, h) = (40usize, 30usize);
        let mut rng = voxcap_core::rng::Rng::new(9);
        let base: Vec<u8> = (0..w * h).map(|i| (60 + (i % 7) * 3) as u8).collect();
        let frames: Vec<Vec<u8>> = (0..9)
            .map(|_| {
                base.iter()
                    .map(|b| (*b as f64 + 2.0 * rng.normal()).round().clamp(0.0, 255.0) as u8)
                    .collect()
            })
            .collect();
        let refs: Vec<&[u8]> = frames.iter().map(|f| f.as_slice()).collect();
        let c = SilhouetteConfig::default();
        let bg = CamBackground::learn(0, w, h, &refs, &c).unwrap();
        assert!(
            bg.centre
                .iter()
                .zip(&base)
                .all(|(a, b)| a.abs_diff(*b) <= 3)
        );
        let mut frame = frames[0].clone();
        fill(&mut frame, w, 10..25, 10..20, 200);
        let mut s = Silhouette::new(w, h);
        Segmenter::new()
            .segment(&bg, &frame, &c, 0, &mut s)
            .unwrap();
        assert_eq!(s.area, 150);
        assert_eq!(s.bbox, Some([10, 24, 10, 19]));
        let e = Segmenter::new()
            .segment(&bg, &frame[..10], &c, 3, &mut s)
            .unwrap_err();
        assert!(matches!(e, SilhouetteError::WrongSize { camera: 3, .. }));
    }
}
