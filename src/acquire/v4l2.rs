//! V4L2 cameras (webcams, USB3 and CSI cameras through their Linux
//! drivers): free-running, mmap streaming, GREY, YUYV or (when a camera
//! offers nothing else) MJPEG, converted to mono8; the driver's sequence
//! number as the frame counter and its monotonic timestamp as the exposure
//! time. Frames are grouped by timestamp (`trigger.mode = "free-run"`).
//!
//! The format choice and the per-buffer decoding ([`FrameDecoder`]) are
//! device-independent and tested on every build; the device itself
//! (`V4l2Camera`, feature `v4l2`, through the `v4l` crate) needs a
//! `/dev/video*` node, which none of our CI machines has.

use super::convert::{Unwrap32, grey_to_mono8, mjpeg_to_mono8, v4l2_timestamp_us, yuyv_to_mono8};

/// Pixel formats voxcap reads, in order of preference.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PixelFormat {
    /// 8-bit luma (`GREY`): copied.
    Grey,
    /// 4:2:2 (`YUYV`): the luma bytes.
    Yuyv,
    /// Motion JPEG (`MJPG`): decoded; costs CPU, only when nothing else is offered.
    Mjpeg,
}

impl PixelFormat {
    pub fn fourcc(self) -> [u8; 4] {
        match self {
            PixelFormat::Grey => *b"GREY",
            PixelFormat::Yuyv => *b"YUYV",
            PixelFormat::Mjpeg => *b"MJPG",
        }
    }

    pub fn from_fourcc(f: [u8; 4]) -> Option<Self> {
        match &f {
            b"GREY" => Some(PixelFormat::Grey),
            b"YUYV" => Some(PixelFormat::Yuyv),
            b"MJPG" => Some(PixelFormat::Mjpeg),
            _ => None,
        }
    }
}

/// The best of the formats a camera offers, or an error listing them.
pub fn choose_format(offered: &[[u8; 4]]) -> Result<PixelFormat, String> {
    [PixelFormat::Grey, PixelFormat::Yuyv, PixelFormat::Mjpeg]
        .into_iter()
        .find(|p| offered.contains(&p.fourcc()))
        .ok_or_else(|| {
            let names: Vec<String> = offered
                .iter()
                .map(|f| String::from_utf8_lossy(f).into_owned())
                .collect();
            format!(
                "offers none of GREY, YUYV, MJPG (it offers {})",
                names.join(", ")
            )
        })
}

/// What one dequeued buffer says about its frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DecodedFrame {
    /// The driver's sequence number, unwrapped to 64 bits.
    pub frame_counter: u64,
    /// Exposure time, host µs on CLOCK_MONOTONIC: the driver's timestamp when
    /// it says it is monotonic, else the arrival time.
    pub timestamp_us: u64,
}

/// Turns dequeued V4L2 buffers of one negotiated format into mono8 frames.
pub struct FrameDecoder {
    pub format: PixelFormat,
    pub width: usize,
    pub height: usize,
    /// Bytes per row (`bytesperline`; 0 from a driver means packed).
    pub stride: usize,
    sequence: Unwrap32,
}

impl FrameDecoder {
    pub fn new(format: PixelFormat, width: usize, height: usize, stride: usize) -> Self {
        let packed = match format {
            PixelFormat::Yuyv => 2 * width,
            _ => width,
        };
        FrameDecoder {
            format,
            width,
            height,
            stride: if stride == 0 { packed } else { stride },
            sequence: Unwrap32::default(),
        }
    }

    /// Decodes the `bytesused` bytes of a buffer into `out` (width × height).
    pub fn decode(
        &mut self,
        buffer: &[u8],
        bytesused: u32,
        (sec, usec, flags): (i64, i64, u32),
        sequence: u32,
        arrival_us: u64,
        out: &mut [u8],
    ) -> Result<DecodedFrame, String> {
        let used = (bytesused as usize).min(buffer.len());
        let data = &buffer[..used];
        match self.format {
            PixelFormat::Grey => grey_to_mono8(data, self.width, self.height, self.stride, out),
            PixelFormat::Yuyv => yuyv_to_mono8(data, self.width, self.height, self.stride, out),
            PixelFormat::Mjpeg => mjpeg_to_mono8(data, self.width, self.height, out),
        }?;
        Ok(DecodedFrame {
            frame_counter: self.sequence.push(sequence),
            timestamp_us: v4l2_timestamp_us(sec, usec, flags).unwrap_or(arrival_us),
        })
    }
}

#[cfg(feature = "v4l2")]
pub use device::{V4l2Camera, V4l2Settings};

#[cfg(feature = "v4l2")]
mod device {
    use super::*;
    use crate::acquire::{CameraCounters, CameraError, CameraSource, DropReason, Frame, FramePool};
    use crate::clock::now_us;
    use std::path::PathBuf;
    use std::sync::Arc;
    use std::time::Duration;
    use v4l::io::traits::CaptureStream;
    use v4l::video::Capture;

    /// Settings of one V4L2 camera.
    #[derive(Clone, Debug)]
    pub struct V4l2Settings {
        pub id: String,
        pub index: u16,
        pub device: PathBuf,
        pub width: u32,
        pub height: u32,
        pub rate_hz: f64,
        /// Driver buffers (mmap).
        pub buffers: u32,
    }

    pub struct V4l2Camera {
        s: V4l2Settings,
        stream: Option<v4l::io::mmap::Stream<'static>>,
        // Declared after the stream: the stream's buffers are unmapped first.
        dev: Option<v4l::Device>,
        decoder: Option<FrameDecoder>,
    }

    impl V4l2Camera {
        pub fn new(s: V4l2Settings) -> Self {
            V4l2Camera {
                s,
                stream: None,
                dev: None,
                decoder: None,
            }
        }

        fn err(&self, what: &str, e: impl std::fmt::Display) -> CameraError {
            CameraError::Open {
                camera: self.s.id.clone(),
                reason: format!("{}: {what}: {e}", self.s.device.display()),
            }
        }
    }

    impl CameraSource for V4l2Camera {
        fn id(&self) -> &str {
            &self.s.id
        }

        fn open(&mut self) -> Result<(), CameraError> {
            self.close();
            let dev = v4l::Device::with_path(&self.s.device).map_err(|e| self.err("opening", e))?;
            let offered: Vec<[u8; 4]> = dev
                .enum_formats()
                .map_err(|e| self.err("listing formats", e))?
                .iter()
                .map(|d| d.fourcc.repr)
                .collect();
            let want = choose_format(&offered).map_err(|e| self.err("pixel format", e))?;
            let mut fmt = dev
                .format()
                .map_err(|e| self.err("reading the format", e))?;
            fmt.width = self.s.width;
            fmt.height = self.s.height;
            fmt.fourcc = v4l::FourCC::new(&want.fourcc());
            let got = dev
                .set_format(&fmt)
                .map_err(|e| self.err("setting the format", e))?;
            if (got.width, got.height, got.fourcc.repr)
                != (self.s.width, self.s.height, want.fourcc())
            {
                return Err(self.err(
                    "setting the format",
                    format!(
                        "asked for {}×{} {}, the driver gave {}×{} {}",
                        self.s.width,
                        self.s.height,
                        String::from_utf8_lossy(&want.fourcc()),
                        got.width,
                        got.height,
                        String::from_utf8_lossy(&got.fourcc.repr)
                    ),
                ));
            }
            // The frame interval is a request; drivers round it.
            let fps = self.s.rate_hz.round().max(1.0) as u32;
            let _ = dev.set_params(&v4l::video::capture::Parameters::with_fps(fps));
            let stream = v4l::io::mmap::Stream::with_buffers(
                &dev,
                v4l::buffer::Type::VideoCapture,
                self.s.buffers.max(2),
            )
            .map_err(|e| self.err("mapping buffers", e))?;
            self.decoder = Some(FrameDecoder::new(
                want,
                got.width as usize,
                got.height as usize,
                got.stride as usize,
            ));
            self.stream = Some(stream);
            self.dev = Some(dev);
            Ok(())
        }

        fn next_frame(
            &mut self,
            pool: &Arc<FramePool>,
            timeout: Duration,
            counters: &CameraCounters,
            logged: &mut crate::acquire::DropLog,
        ) -> Result<Option<Frame>, CameraError> {
            let (Some(stream), Some(decoder)) = (self.stream.as_mut(), self.decoder.as_mut())
            else {
                return Ok(None);
            };
            let failed = |reason: String| CameraError::Failed {
                camera: self.s.id.clone(),
                reason,
            };
            // Wait here rather than through the stream's own timeout: after a
            // timed-out dequeue the `v4l` stream would queue its last buffer twice.
            let ms = timeout.as_millis().min(i32::MAX as u128) as i32;
            let ready = stream
                .handle()
                .poll(libc_pollin(), ms)
                .map_err(|e| failed(format!("poll: {e}")))?;
            if ready == 0 {
                return Ok(None);
            }
            let (buf, meta) = CaptureStream::next(stream)
                .map_err(|e| failed(format!("dequeuing a buffer: {e}")))?;
            let arrival = now_us();
            let Some(mut px) = pool.take() else {
                counters.dropped(&self.s.id, DropReason::NoBuffer, logged);
                return Ok(None);
            };
            // `time_t` is 32 bits on some targets.
            #[allow(clippy::unnecessary_cast)]
            let ts = (
                meta.timestamp.sec as i64,
                meta.timestamp.usec as i64,
                meta.flags.bits(),
            );
            match decoder.decode(buf, meta.bytesused, ts, meta.sequence, arrival, &mut px) {
                Ok(d) => Ok(Some(Frame {
                    camera: self.s.index,
                    frame_counter: d.frame_counter,
                    camera_timestamp_us: d.timestamp_us as i64,
                    arrival_us: arrival,
                    width: self.s.width,
                    height: self.s.height,
                    pixels: px,
                })),
                Err(_) => {
                    counters.dropped(&self.s.id, DropReason::BadFrame, logged);
                    Ok(None)
                }
            }
        }

        fn close(&mut self) {
            self.stream = None;
            self.dev = None;
            self.decoder = None;
        }

        fn frame_bytes(&self) -> usize {
            (self.s.width * self.s.height) as usize
        }
    }

    /// `POLLIN` (0x001 on Linux).
    fn libc_pollin() -> i16 {
        0x001
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::acquire::convert::TIMESTAMP_MONOTONIC;

    #[test]
    fn format_preference_and_a_clear_refusal() {
        assert_eq!(choose_format(&[*b"MJPG", *b"YUYV"]), Ok(PixelFormat::Yuyv));
        assert_eq!(
            choose_format(&[*b"MJPG", *b"GREY", *b"YUYV"]),
            Ok(PixelFormat::Grey)
        );
        assert_eq!(choose_format(&[*b"MJPG"]), Ok(PixelFormat::Mjpeg));
        let e = choose_format(&[*b"NV12", *b"RGB3"]).unwrap_err();
        assert!(e.contains("NV12, RGB3"), "{e}");
        for p in [PixelFormat::Grey, PixelFormat::Yuyv, PixelFormat::Mjpeg] {
            assert_eq!(PixelFormat::from_fourcc(p.fourcc()), Some(p));
        }
    }

    #[test]
    fn decodes_yuyv_with_padding_and_keeps_driver_time_and_sequence() {
        // 4×2 YUYV with 4 bytes of row padding (stride 12).
        let mut buf = Vec::new();
        for y in 0..2u8 {
            for x in 0..4u8 {
                buf.extend_from_slice(&[10 * y + x, 128]);
            }
            buf.extend_from_slice(&[0xEE; 4]);
        }
        buf.extend_from_slice(&[0xAB; 8]); // beyond bytesused: ignored
        let mut d = FrameDecoder::new(PixelFormat::Yuyv, 4, 2, 12);
        let mut out = vec![0u8; 8];
        let f = d
            .decode(
                &buf,
                24,
                (12, 345_678, TIMESTAMP_MONOTONIC),
                u32::MAX,
                99_000_000,
                &mut out,
            )
            .unwrap();
        assert_eq!(out, [0, 1, 2, 3, 10, 11, 12, 13]);
        assert_eq!(f.timestamp_us, 12_345_678);
        assert_eq!(f.frame_counter, u32::MAX as u64);
        // The sequence wraps; a driver time that is not monotonic gives way to the arrival time.
        let f = d
            .decode(&buf, 24, (12, 400_000, 0), 0, 99_000_000, &mut out)
            .unwrap();
        assert_eq!((f.frame_counter, f.timestamp_us), (1 << 32, 99_000_000));
        // A short buffer is an error, not a panic.
        assert!(d.decode(&buf, 10, (0, 0, 0), 1, 0, &mut out).is_err());
    }

    #[test]
    fn decodes_grey_packed_and_mjpeg() {
        let mut d = FrameDecoder::new(PixelFormat::Grey, 3, 2, 0);
        let mut out = vec![0u8; 6];
        d.decode(&[1, 2, 3, 4, 5, 6], 6, (0, 0, 0), 7, 5, &mut out)
            .unwrap();
        assert_eq!(out, [1, 2, 3, 4, 5, 6]);
        let jpeg = std::fs::read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/data/v4l2/ramp16x8.jpg"
        ))
        .unwrap();
        let mut d = FrameDecoder::new(PixelFormat::Mjpeg, 16, 8, 0);
        let mut out = vec![0u8; 16 * 8];
        let n = jpeg.len() as u32;
        d.decode(&jpeg, n, (1, 0, TIMESTAMP_MONOTONIC), 3, 0, &mut out)
            .unwrap();
        assert!(out[15] > out[0], "a left-to-right ramp");
        let mut wrong = FrameDecoder::new(PixelFormat::Mjpeg, 8, 8, 0);
        let mut out = vec![0u8; 64];
        assert!(
            wrong
                .decode(&jpeg, n, (0, 0, 0), 0, 0, &mut out)
                .unwrap_err()
                .contains("16×8")
        );
    }
}
