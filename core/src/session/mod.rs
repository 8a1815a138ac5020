//! The session format: a recorded (or rendered) capture, documented in
//! `docs/session-format.md`. A session is a directory:
//!
//! | file | what |
//! |---|---|
//! | `session.json` | manifest: version, rig with calibration, rate, pixel format, codec, background framesets, frameset count (written at close) |
//! | `frames.vxs` | framesets: per camera the pixels (raw or PNG) and the frame's counter, camera timestamp, host arrival time; per frameset the pulse number and exposure time |
//! | `masks.vxs` | optional: true silhouettes of synthetic sessions, same layout |
//! | `truth.jsonl` | optional: ground truth, one `{"pulse", "joints"}` per frameset with a person |
//! | `triggers.jsonl` | optional: trigger log of live recordings (pulses, clock samples) |
//! | `clock.json` | optional: the clock model at the end of a live recording |
//!
//! `frames.vxs` is append-only: a 16-byte file header, then records each of
//! which is complete only when its trailer is written, so a session cut off
//! mid-write reads back up to its last complete frameset.

mod reader;
mod writer;

pub use reader::{FrameIndex, FrameSetIndex, SessionReader, Truncation};
pub use writer::{FrameRef, SessionWriter, WriterStats};

use crate::rig::RigFile;
use crate::skeleton::JointPositions;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Current session format version.
pub const FORMAT_VERSION: u32 = 1;
/// `format` value of a manifest.
pub const FORMAT_NAME: &str = "voxcap-session";
/// File header of a `.vxs` frame file.
pub const FILE_MAGIC: &[u8; 8] = b"VXSFRAME";
pub(crate) const RECORD_MAGIC: &[u8; 4] = b"FSET";
pub(crate) const TRAILER_MAGIC: &[u8; 4] = b"FEND";
pub(crate) const FILE_HEADER_LEN: u64 = 16;
pub(crate) const FIXED_HEADER_LEN: usize = 40;
pub(crate) const ENTRY_LEN: usize = 40;
pub(crate) const TRAILER_LEN: usize = 16;
/// Largest frame the reader accepts (guards allocation on corrupt input).
pub const MAX_FRAME_PIXELS: usize = 8192 * 8192;
/// Largest number of frames in one frameset.
pub const MAX_FRAMES_PER_SET: usize = 64;

/// Frameset flag: every camera of the rig delivered.
pub const FLAG_COMPLETE: u16 = 1;
/// Frameset flag: an empty-room background frameset.
pub const FLAG_BACKGROUND: u16 = 2;

pub const MANIFEST_FILE: &str = "session.json";
pub const FRAMES_FILE: &str = "frames.vxs";
pub const MASKS_FILE: &str = "masks.vxs";
pub const TRUTH_FILE: &str = "truth.jsonl";
pub const TRIGGERS_FILE: &str = "triggers.jsonl";
pub const CLOCK_FILE: &str = "clock.json";

/// How a frame's pixels are stored.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Codec {
    /// Row-major mono8, `width × height` bytes.
    Raw,
    /// A complete PNG file (8-bit greyscale): lossless, opens in any image tool.
    #[default]
    Png,
}

impl Codec {
    pub(crate) fn to_byte(self) -> u8 {
        match self {
            Codec::Raw => 0,
            Codec::Png => 1,
        }
    }

    pub(crate) fn from_byte(b: u8) -> Option<Codec> {
        match b {
            0 => Some(Codec::Raw),
            1 => Some(Codec::Png),
            _ => None,
        }
    }
}

/// Pixel formats (sessions hold mono8 today).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PixelFormat {
    #[default]
    Mono8,
}

/// Where a session came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Source {
    /// `synthetic` (rendered by simcams) or `live` (recorded from cameras).
    pub kind: String,
    /// Free-form details (motion, seed, renderer settings; or devices and trigger).
    #[serde(default)]
    pub detail: serde_json::Value,
}

/// `session.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Always `voxcap-session`.
    pub format: String,
    /// Format version (1).
    pub version: u32,
    /// Creation time, ms since the Unix epoch.
    pub created_unix_ms: u64,
    /// Cameras and calibration; frames refer to cameras by their index here.
    pub rig: RigFile,
    pub pixel_format: PixelFormat,
    pub codec: Codec,
    /// Framesets `[0, background_framesets)` show the empty room.
    pub background_framesets: u64,
    /// Number of framesets, written when the session is closed (absent while recording or after a crash).
    #[serde(default)]
    pub framesets: Option<u64>,
    /// Whether the ground truth file exists.
    #[serde(default)]
    pub truth: bool,
    /// Whether true silhouette masks exist.
    #[serde(default)]
    pub masks: bool,
    pub source: Source,
}

/// One line of `truth.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TruthRecord {
    pub pulse: u64,
    pub joints: JointPositions,
}

/// Errors reading or writing sessions: always the file, and for frame data the byte offset.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: byte {offset}: {message}", path.display())]
    Corrupt {
        path: PathBuf,
        offset: u64,
        message: String,
    },
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
}

impl SessionError {
    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        SessionError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
    pub(crate) fn corrupt(path: &std::path::Path, offset: u64, message: impl Into<String>) -> Self {
        SessionError::Corrupt {
            path: path.to_path_buf(),
            offset,
            message: message.into(),
        }
    }
    pub(crate) fn invalid(path: &std::path::Path, message: impl Into<String>) -> Self {
        SessionError::Invalid {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
}

/// Encodes mono8 pixels with a codec into `out` (cleared first).
pub fn encode_frame(codec: Codec, width: u32, height: u32, pixels: &[u8], out: &mut Vec<u8>) {
    out.clear();
    match codec {
        Codec::Raw => out.extend_from_slice(pixels),
        Codec::Png => {
            let mut enc = png::Encoder::new(&mut *out, width, height);
            enc.set_color(png::ColorType::Grayscale);
            enc.set_depth(png::BitDepth::Eight);
            enc.set_compression(png::Compression::Fast);
            enc.set_filter(png::Filter::Sub);
            let mut w = enc.write_header().expect("writing to a Vec cannot fail");
            w.write_image_data(pixels)
                .expect("pixel count matches the header (checked by the caller)");
            w.finish().expect("writing to a Vec cannot fail");
        }
    }
}

/// Decodes a frame payload into `out` (resized to `width × height`).
pub fn decode_frame(
    codec: Codec,
    width: u32,
    height: u32,
    payload: &[u8],
    out: &mut Vec<u8>,
) -> Result<(), String> {
    let n = width as usize * height as usize;
    match codec {
        Codec::Raw => {
            if payload.len() != n {
                return Err(format!(
                    "raw frame of {width}x{height} needs {n} bytes, found {}",
                    payload.len()
                ));
            }
            out.clear();
            out.extend_from_slice(payload);
            Ok(())
        }
        Codec::Png => {
            let mut dec = png::Decoder::new(std::io::Cursor::new(payload));
            dec.set_transformations(png::Transformations::IDENTITY);
            let mut reader = dec.read_info().map_err(|e| format!("bad PNG: {e}"))?;
            let info = reader.info();
            if info.width != width || info.height != height {
                return Err(format!(
                    "PNG is {}x{}, the frame header says {width}x{height}",
                    info.width, info.height
                ));
            }
            if info.color_type != png::ColorType::Grayscale
                || info.bit_depth != png::BitDepth::Eight
            {
                return Err(format!(
                    "PNG is {:?} {:?}, expected 8-bit greyscale",
                    info.color_type, info.bit_depth
                ));
            }
            out.resize(n, 0);
            let frame = reader
                .next_frame(out)
                .map_err(|e| format!("bad PNG data: {e}"))?;
            if frame.buffer_size() != n {
                return Err("PNG row layout does not match mono8".into());
            }
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests;
