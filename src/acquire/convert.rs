//! Pixel conversions and timestamp logic of the V4L2 backend, kept apart
//! from the device code so they are tested on every build (no V4L2 device
//! exists on our CI machines): GREY, YUYV and MJPEG to mono8, V4L2 buffer
//! timestamps to host µs, and 32-bit sequence numbers unwrapped.

/// Copies a GREY image with `stride` bytes per row into `out` (w×h).
pub fn grey_to_mono8(
    src: &[u8],
    width: usize,
    height: usize,
    stride: usize,
    out: &mut [u8],
) -> Result<(), String> {
    check(src.len(), stride, width, height, out.len())?;
    for y in 0..height {
        out[y * width..(y + 1) * width].copy_from_slice(&src[y * stride..y * stride + width]);
    }
    Ok(())
}

/// YUYV (Y0 U Y1 V per two pixels): the luma is the mono8 image.
pub fn yuyv_to_mono8(
    src: &[u8],
    width: usize,
    height: usize,
    stride: usize,
    out: &mut [u8],
) -> Result<(), String> {
    if !width.is_multiple_of(2) {
        return Err(format!("YUYV width {width} is odd"));
    }
    check(
        src.len(),
        stride,
        width * 2,
        height,
        out.len().max(width * height),
    )?;
    if out.len() != width * height {
        return Err(format!(
            "output of {} bytes for {width}×{height}",
            out.len()
        ));
    }
    for y in 0..height {
        let row = &src[y * stride..y * stride + 2 * width];
        for (o, px) in out[y * width..(y + 1) * width]
            .iter_mut()
            .zip(row.chunks_exact(2))
        {
            *o = px[0];
        }
    }
    Ok(())
}

/// Decodes an MJPEG frame to mono8 (luma: BT.601 from RGB, or the grey plane).
pub fn mjpeg_to_mono8(
    src: &[u8],
    width: usize,
    height: usize,
    out: &mut [u8],
) -> Result<(), String> {
    let mut d = jpeg_decoder::Decoder::new(src);
    let pixels = d.decode().map_err(|e| format!("MJPEG frame: {e}"))?;
    let info = d.info().ok_or("MJPEG frame: no header")?;
    if (info.width as usize, info.height as usize) != (width, height) {
        return Err(format!(
            "MJPEG frame is {}×{}, expected {width}×{height}",
            info.width, info.height
        ));
    }
    if out.len() != width * height {
        return Err(format!(
            "output of {} bytes for {width}×{height}",
            out.len()
        ));
    }
    match info.pixel_format {
        jpeg_decoder::PixelFormat::L8 => out.copy_from_slice(&pixels),
        jpeg_decoder::PixelFormat::RGB24 => {
            for (o, p) in out.iter_mut().zip(pixels.chunks_exact(3)) {
                *o = ((77 * p[0] as u32 + 150 * p[1] as u32 + 29 * p[2] as u32 + 128) >> 8) as u8;
            }
        }
        other => return Err(format!("MJPEG pixel format {other:?} is not supported")),
    }
    Ok(())
}

fn check(
    len: usize,
    stride: usize,
    row_bytes: usize,
    height: usize,
    out: usize,
) -> Result<(), String> {
    if stride < row_bytes {
        return Err(format!(
            "stride {stride} is shorter than a row of {row_bytes} bytes"
        ));
    }
    if height > 0 && len < stride * (height - 1) + row_bytes {
        return Err(format!(
            "buffer of {len} bytes is too short for {height} rows of stride {stride}"
        ));
    }
    if out == 0 && height > 0 {
        return Err("empty output".into());
    }
    Ok(())
}

/// `V4L2_BUF_FLAG_TIMESTAMP_MASK` and its monotonic value.
pub const TIMESTAMP_MASK: u32 = 0x0000_e000;
pub const TIMESTAMP_MONOTONIC: u32 = 0x0000_2000;

/// A V4L2 buffer's timestamp as host µs (CLOCK_MONOTONIC, like
/// `clock::now_us`), when the driver says it is monotonic; else `None`
/// (the caller uses the arrival time).
pub fn v4l2_timestamp_us(sec: i64, usec: i64, flags: u32) -> Option<u64> {
    if flags & TIMESTAMP_MASK != TIMESTAMP_MONOTONIC || sec < 0 || !(0..1_000_000).contains(&usec) {
        return None;
    }
    Some(sec as u64 * 1_000_000 + usec as u64)
}

/// Unwraps a 32-bit counter into 64 bits.
#[derive(Default, Clone, Copy, Debug)]
pub struct Unwrap32 {
    last: Option<u32>,
    high: u64,
}

impl Unwrap32 {
    pub fn push(&mut self, v: u32) -> u64 {
        if let Some(l) = self.last
            && v < l
            && l - v > u32::MAX / 2
        {
            self.high += 1 << 32;
        }
        self.last = Some(v);
        self.high + v as u64
    }
}

/// Unwraps GigE Vision stream block ids into a frame counter that never
/// goes back. GVSP 1.x block ids are 16 bits and skip 0 (…, 65534, 65535,
/// 1, 2, …); GEV 2.x extended ids are 64 bits and never wrap, so values
/// above 65535 pass through. Aravis's fake camera starts near the top of
/// the 16-bit range, so a recording meets the wrap within seconds.
#[derive(Default)]
pub struct BlockIdUnwrap {
    last: Option<u64>,
    laps: u64,
}

impl BlockIdUnwrap {
    pub fn push(&mut self, id: u64) -> u64 {
        if id > 0xFFFF {
            return id;
        }
        if let Some(l) = self.last
            && id < l
            && l - id > 0x8000
        {
            self.laps += 1;
        }
        self.last = Some(id);
        // 65535 ids per lap (0 is never used).
        self.laps * 0xFFFF + id
    }

    pub fn reset(&mut self) {
        *self = Self::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gvsp_block_ids_unwrap_across_the_16_bit_wrap() {
        let mut u = BlockIdUnwrap::default();
        let seq: Vec<u64> = [65533u64, 65534, 65535, 1, 2, 4]
            .iter()
            .map(|&i| u.push(i))
            .collect();
        assert_eq!(seq, [65533, 65534, 65535, 65536, 65537, 65539]);
        // A frame that arrived out of order stays behind, not a lap ahead.
        assert_eq!(u.push(3), 65538);
        // Extended (64-bit) ids are already monotonic.
        assert_eq!(u.push(1 << 40), 1 << 40);
    }

    #[test]
    fn grey_and_yuyv_strides() {
        let src: Vec<u8> = (0..4 * 3).map(|i| i as u8).collect();
        let mut out = vec![0; 6];
        grey_to_mono8(&src, 2, 3, 4, &mut out).unwrap();
        assert_eq!(out, [0, 1, 4, 5, 8, 9]);
        // 2×2 YUYV, stride 6 (2 bytes of padding).
        let yuyv = [10, 128, 11, 128, 0, 0, 20, 128, 21, 128, 0, 0];
        let mut out = vec![0; 4];
        yuyv_to_mono8(&yuyv, 2, 2, 6, &mut out).unwrap();
        assert_eq!(out, [10, 11, 20, 21]);
        assert!(
            yuyv_to_mono8(&yuyv[..8], 2, 2, 6, &mut out)
                .unwrap_err()
                .contains("too short")
        );
        assert!(
            grey_to_mono8(&src, 5, 3, 4, &mut [0; 15])
                .unwrap_err()
                .contains("stride")
        );
    }

    #[test]
    fn mjpeg_decodes_to_luma() {
        // A 16×8 grey JPEG made by OpenCV (see tests/data/v4l2/SOURCE.txt).
        let jpg = include_bytes!("../../tests/data/v4l2/ramp16x8.jpg");
        let mut out = vec![0; 16 * 8];
        mjpeg_to_mono8(jpg, 16, 8, &mut out).unwrap();
        // A horizontal ramp 0..240 step 16: JPEG is lossy, within a few levels.
        for y in 0..8 {
            for x in 0..16 {
                let v = out[y * 16 + x] as i32;
                assert!((v - 16 * x as i32).abs() <= 6, "pixel ({x},{y}) = {v}");
            }
        }
        assert!(
            mjpeg_to_mono8(jpg, 8, 8, &mut out)
                .unwrap_err()
                .contains("16×8")
        );
        assert!(mjpeg_to_mono8(&jpg[..40], 16, 8, &mut out).is_err());
    }

    #[test]
    fn timestamps_and_wrapping_counters() {
        assert_eq!(
            v4l2_timestamp_us(12, 345_678, TIMESTAMP_MONOTONIC),
            Some(12_345_678)
        );
        assert_eq!(
            v4l2_timestamp_us(12, 345_678, 0x4000),
            None,
            "copied timestamps are not host time"
        );
        assert_eq!(v4l2_timestamp_us(12, 2_000_000, TIMESTAMP_MONOTONIC), None);
        let mut u = Unwrap32::default();
        assert_eq!(u.push(u32::MAX - 1), u32::MAX as u64 - 1);
        assert_eq!(u.push(u32::MAX), u32::MAX as u64);
        assert_eq!(u.push(0), 1 << 32);
        assert_eq!(u.push(5), (1 << 32) + 5);
    }
}
