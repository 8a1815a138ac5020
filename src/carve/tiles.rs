//! Dilated silhouettes in 8 × 8-pixel tiles: the carver's fast cell test.
//!
//! Under the footprint rule a camera keeps a voxel when some foreground pixel
//! lies within `R` pixels (a `(2R + 1)²` box) of the pixel of the voxel's
//! centre, `R` the footprint radius of its top cell rounded to whole pixels.
//! That is the centre rule on the silhouette dilated by that box, so each
//! camera's silhouette is dilated once per frame for each radius the carve
//! needs; a voxel then costs one bit and a small cell a few tile loads.
//!
//! Outside the image counts as foreground (a camera cannot carve what it does
//! not see), so pixels within `R` of the border are set in the dilated mask.
//! A tile is one `u64`: bit `8 r + c` is pixel `(8 tx + c, 8 ty + r)`.

use crate::silhouette::Silhouette;

/// `COL[a][b]`: columns `a..=b` of a tile, in every row.
const COL: [[u64; 8]; 8] = {
    let mut t = [[0u64; 8]; 8];
    let mut a = 0;
    while a < 8 {
        let mut b = a;
        while b < 8 {
            let byte = ((1u64 << (b + 1)) - 1) & !((1u64 << a) - 1);
            t[a][b] = byte * 0x0101_0101_0101_0101;
            b += 1;
        }
        a += 1;
    }
    t
};

/// `ROW[a][b]`: rows `a..=b` of a tile.
const ROW: [[u64; 8]; 8] = {
    let mut t = [[0u64; 8]; 8];
    let mut a = 0;
    while a < 8 {
        let mut b = a;
        while b < 8 {
            let mut m = 0u64;
            let mut r = a;
            while r <= b {
                m |= 0xFF << (8 * r);
                r += 1;
            }
            t[a][b] = m;
            b += 1;
        }
        a += 1;
    }
    t
};

/// `ROW_BYTES[m]`: the rows of a tile whose bits are set in `m`, as bytes.
const ROW_BYTES: [u64; 256] = {
    let mut t = [0u64; 256];
    let mut m = 0;
    while m < 256 {
        let mut r = 0;
        while r < 8 {
            if m & (1 << r) != 0 {
                t[m] |= 0xFF << (8 * r);
            }
            r += 1;
        }
        m += 1;
    }
    t
};

/// One camera's silhouette dilated by a `(2R + 1)²` box, in tiles.
#[derive(Clone, Debug, Default)]
pub struct TileMask {
    radius: usize,
    width: usize,
    height: usize,
    /// Tiles per row.
    tw: usize,
    tiles: Vec<u64>,
    /// The tiles of an empty silhouette: the bands within `R` of the border.
    base: Vec<u64>,
    /// Scratch: one row, vertically dilated, in words.
    col: Vec<u64>,
    /// Tiles the last build wrote beyond the border pattern, inclusive
    /// `(ty0, ty1, tx0, tx1)`: all a rebuild has to restore.
    dirty: Option<(usize, usize, usize, usize)>,
}

impl TileMask {
    /// An empty mask for a `width × height` image and radius `radius` (< 64).
    pub fn new(width: usize, height: usize, radius: usize) -> Self {
        assert!(radius < 64, "dilation radius {radius} must be under 64");
        // One spare tile column and row, always clear, so a two-by-two
        // window of tiles never leaves the array.
        let tw = width.div_ceil(8) + 1;
        let th = height.div_ceil(8) + 1;
        let mut base = vec![0u64; tw * th];
        for v in 0..height {
            for u in 0..width {
                let near_border =
                    u < radius || v < radius || u + radius >= width || v + radius >= height;
                if near_border {
                    base[(v / 8) * tw + u / 8] |= 1u64 << (8 * (v % 8) + u % 8);
                }
            }
        }
        Self {
            radius,
            width,
            height,
            tw,
            tiles: base.clone(),
            base,
            col: vec![0; width.div_ceil(64)],
            dirty: None,
        }
    }

    pub fn radius(&self) -> usize {
        self.radius
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    /// Whether the mask fits an image of this size.
    pub fn fits(&self, width: usize, height: usize) -> bool {
        self.width == width && self.height == height
    }

    /// Fills the mask from `sil` (same size) dilated by the radius. Only the
    /// rows and words of the silhouette's bounding box grown by `R` are
    /// touched beyond a copy of the border pattern.
    pub fn build(&mut self, sil: &Silhouette) {
        debug_assert!(self.fits(sil.width, sil.height));
        if let Some((ty0, ty1, tx0, tx1)) = self.dirty.take() {
            for ty in ty0..=ty1 {
                let span = ty * self.tw + tx0..=ty * self.tw + tx1;
                self.tiles[span.clone()].copy_from_slice(&self.base[span]);
            }
        }
        let Some([u0, u1, v0, v1]) = sil.bbox else {
            return;
        };
        let (bits, words) = sil.bit_rows();
        let r = self.radius;
        let (w, h) = (self.width, self.height);
        let ua = u0.saturating_sub(r);
        let ub = (u1 + r).min(w - 1);
        let (wa, wb) = (ua / 64, ub / 64);
        let (txa, txb) = (ua / 8, ub / 8);
        let (va, vb) = (v0.saturating_sub(r), (v1 + r).min(h - 1));
        self.dirty = Some((va / 8, vb / 8, txa, txb));
        for v in va..=vb {
            // Vertical: OR of the silhouette rows within R (rows outside the
            // bounding box are empty).
            let lo = v.saturating_sub(r).max(v0);
            let hi = (v + r).min(v1);
            for x in wa..=wb {
                let mut acc = 0u64;
                for row in lo..=hi {
                    acc |= bits[row * words + x];
                }
                self.col[x] = acc;
            }
            // Horizontal: each word grows by R bits both ways, with carries
            // from its neighbours (zero beyond the box's words).
            let ty = v / 8;
            let shift = 8 * (v % 8);
            // The word before `wa` holds no foreground within R of the box.
            let mut prev = 0u64;
            for x in wa..=wb {
                let cur = self.col[x];
                let next = if x < wb { self.col[x + 1] } else { 0 };
                let mut d = cur;
                for k in 1..=r {
                    d |= (cur << k) | (prev >> (64 - k)) | (cur >> k) | (next << (64 - k));
                }
                prev = cur;
                // Scatter this word's bytes into their tiles' row.
                let first = (x * 8).max(txa);
                let last = (x * 8 + 7).min(txb);
                for tx in first..=last {
                    let byte = (d >> (8 * (tx - x * 8))) & 0xFF;
                    self.tiles[ty * self.tw + tx] |= byte << shift;
                }
            }
        }
    }

    /// [`Self::query`] for a rectangle inside the image at most 9 pixels
    /// each way: it lies in the 2 × 2 tiles from its first pixel's tile, so
    /// four loads and masks answer it without a branch.
    #[inline]
    fn window(&self, u0: usize, u1: usize, v0: usize, v1: usize) -> (bool, bool) {
        // Columns (rows) covered, as bits of the 16-pixel span of two tiles.
        let cols = ((1u32 << (u1 - u0 + 1)) - 1) << (u0 & 7);
        let rows = ((1u32 << (v1 - v0 + 1)) - 1) << (v0 & 7);
        let c0 = (cols & 0xFF) as u64 * 0x0101_0101_0101_0101;
        let c1 = (cols >> 8) as u64 * 0x0101_0101_0101_0101;
        let r0 = ROW_BYTES[(rows & 0xFF) as usize];
        let r1 = ROW_BYTES[(rows >> 8) as usize];
        let i = (v0 >> 3) * self.tw + (u0 >> 3);
        let m = [c0 & r0, c1 & r0, c0 & r1, c1 & r1];
        let t = [
            self.tiles[i] & m[0],
            self.tiles[i + 1] & m[1],
            self.tiles[i + self.tw] & m[2],
            self.tiles[i + self.tw + 1] & m[3],
        ];
        let any = (t[0] | t[1] | t[2] | t[3]) != 0;
        let missing = (t[0] ^ m[0]) | (t[1] ^ m[1]) | (t[2] ^ m[2]) | (t[3] ^ m[3]);
        (any, missing == 0)
    }

    /// Whether pixel `(u, v)` is set; it must lie inside the image.
    #[inline]
    pub fn pixel(&self, u: usize, v: usize) -> bool {
        (self.tiles[(v >> 3) * self.tw + (u >> 3)] >> (8 * (v & 7) + (u & 7))) & 1 != 0
    }

    /// `(any, all)` for the inclusive rectangle: whether some pixel of it is
    /// set and whether every one is. `None` when the rectangle leaves the
    /// image or spans more than three tiles either way (ask the silhouette).
    #[inline]
    pub fn query(&self, u0: i32, u1: i32, v0: i32, v1: i32) -> Option<(bool, bool)> {
        if u0 < 0 || v0 < 0 || u1 >= self.width as i32 || v1 >= self.height as i32 {
            return None;
        }
        let (u0, u1, v0, v1) = (u0 as usize, u1 as usize, v0 as usize, v1 as usize);
        if u1 - u0 < 9 && v1 - v0 < 9 {
            return Some(self.window(u0, u1, v0, v1));
        }
        let (tx0, tx1, ty0, ty1) = (u0 >> 3, u1 >> 3, v0 >> 3, v1 >> 3);
        if tx1 - tx0 > 2 || ty1 - ty0 > 2 {
            return None;
        }
        let mut any = 0u64;
        let mut all = true;
        for ty in ty0..=ty1 {
            let ra = if ty == ty0 { v0 & 7 } else { 0 };
            let rb = if ty == ty1 { v1 & 7 } else { 7 };
            let rows = ROW[ra][rb];
            let line = &self.tiles[ty * self.tw + tx0..=ty * self.tw + tx1];
            for (tx, tile) in (tx0..=tx1).zip(line) {
                let ca = if tx == tx0 { u0 & 7 } else { 0 };
                let cb = if tx == tx1 { u1 & 7 } else { 7 };
                let m = COL[ca][cb] & rows;
                let t = tile & m;
                any |= t;
                all &= t == m;
            }
        }
        Some((any != 0, all))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The dilated mask, pixel by pixel from its definition.
    fn dilated(s: &Silhouette, r: i64, u: i64, v: i64) -> bool {
        s.any(u - r, u + r, v - r, v + r)
    }

    fn blobs(w: usize, h: usize, seed: u64) -> Silhouette {
        let mut state = seed;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 33) as usize
        };
        let mut mask = vec![0u8; w * h];
        for _ in 0..6 {
            let (cu, cv, ru, rv) = (next() % w, next() % h, 1 + next() % 9, 1 + next() % 7);
            for v in cv.saturating_sub(rv)..(cv + rv).min(h) {
                for u in cu.saturating_sub(ru)..(cu + ru).min(w) {
                    mask[v * w + u] = 1;
                }
            }
        }
        for _ in 0..20 {
            mask[(next() % h) * w + next() % w] = 1;
        }
        Silhouette::from_mask(w, h, &mask)
    }

    #[test]
    fn every_pixel_and_rectangle_matches_the_dilation_by_definition() {
        for (w, h, seed) in [
            (70usize, 37usize, 1u64),
            (130, 66, 2),
            (64, 64, 3),
            (9, 5, 4),
        ] {
            let s = blobs(w, h, seed);
            for r in [0usize, 1, 2, 3, 7] {
                let mut t = TileMask::new(w, h, r);
                t.build(&s);
                for v in 0..h {
                    for u in 0..w {
                        assert_eq!(
                            t.pixel(u, v),
                            dilated(&s, r as i64, u as i64, v as i64),
                            "{w}x{h} R={r} pixel ({u}, {v})"
                        );
                    }
                }
                for (u0, v0) in [(0, 0), (5, 3), (17, 9), (w / 2, h / 2), (w - 3, h - 2)] {
                    for (du, dv) in [(0, 0), (2, 1), (7, 7), (12, 15), (23, 2), (30, 30)] {
                        let (u1, v1) = (u0 + du, v0 + dv);
                        let got = t.query(u0 as i32, u1 as i32, v0 as i32, v1 as i32);
                        if u1 >= w || v1 >= h {
                            assert_eq!(got, None);
                            continue;
                        }
                        let Some((any, all)) = got else {
                            assert!(u1 / 8 - u0 / 8 > 2 || v1 / 8 - v0 / 8 > 2);
                            continue;
                        };
                        let mut n = 0;
                        for v in v0..=v1 {
                            for u in u0..=u1 {
                                n += t.pixel(u, v) as usize;
                            }
                        }
                        let area = (du + 1) * (dv + 1);
                        assert_eq!(
                            (any, all),
                            (n > 0, n == area),
                            "R={r} rect at ({u0}, {v0}) + ({du}, {dv})"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn a_rebuild_forgets_the_previous_frame() {
        let empty = Silhouette::from_mask(90, 50, &vec![0u8; 90 * 50]);
        let frames = [
            blobs(90, 50, 7),
            empty.clone(),
            blobs(90, 50, 8),
            blobs(90, 50, 9),
            empty,
        ];
        let mut t = TileMask::new(90, 50, 2);
        for (f, s) in frames.iter().enumerate() {
            t.build(s);
            for v in 0..50 {
                for u in 0..90 {
                    assert_eq!(
                        t.pixel(u, v),
                        dilated(s, 2, u as i64, v as i64),
                        "frame {f} ({u}, {v})"
                    );
                }
            }
        }
    }
}
