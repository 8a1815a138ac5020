//! Session reader. Opening scans the record headers of `frames.vxs` (not the
//! pixels) into an index; a partial record at the end of the file (a crash or
//! a full disk during writing) is reported as [`Truncation`] and everything
//! before it stays readable. Damage anywhere else is an error naming the file
//! and byte offset. Frames are decoded on demand into caller-provided buffers,
//! with `pread`, so one reader serves several threads.

use super::*;
use crate::rig::Rig;
use std::fs::File;
use std::io::Read;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

/// Where a frame's bytes are and what they are.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameIndex {
    pub camera: u16,
    pub codec: Codec,
    pub width: u32,
    pub height: u32,
    pub frame_counter: u64,
    pub camera_timestamp_us: i64,
    pub arrival_us: i64,
    pub payload_offset: u64,
    pub payload_len: u32,
    pub payload_crc: u32,
}

/// One frameset's header.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FrameSetIndex {
    pub offset: u64,
    pub pulse: u64,
    pub t_us: i64,
    pub flags: u16,
    pub frames: Vec<FrameIndex>,
}

impl FrameSetIndex {
    pub fn is_complete(&self) -> bool {
        self.flags & FLAG_COMPLETE != 0
    }
    pub fn is_background(&self) -> bool {
        self.flags & FLAG_BACKGROUND != 0
    }
    pub fn frame_of(&self, camera: u16) -> Option<&FrameIndex> {
        self.frames.iter().find(|f| f.camera == camera)
    }
}

/// A partial record at the end of a frame file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Truncation {
    pub file: PathBuf,
    /// Where the partial record starts.
    pub offset: u64,
    /// Bytes after the last complete record.
    pub dangling_bytes: u64,
    pub reason: String,
}

struct FrameFile {
    path: PathBuf,
    file: File,
    index: Vec<FrameSetIndex>,
    truncated: Option<Truncation>,
    len: u64,
}

fn u16_at(b: &[u8], o: usize) -> u16 {
    u16::from_le_bytes([b[o], b[o + 1]])
}
fn u32_at(b: &[u8], o: usize) -> u32 {
    u32::from_le_bytes(b[o..o + 4].try_into().expect("4 bytes"))
}
fn u64_at(b: &[u8], o: usize) -> u64 {
    u64::from_le_bytes(b[o..o + 8].try_into().expect("8 bytes"))
}

impl FrameFile {
    fn open(path: PathBuf, n_cams: usize) -> Result<Self, SessionError> {
        let file = File::open(&path).map_err(|e| SessionError::io(&path, e))?;
        let len = file
            .metadata()
            .map_err(|e| SessionError::io(&path, e))?
            .len();
        let mut head = [0u8; FILE_HEADER_LEN as usize];
        if len < FILE_HEADER_LEN {
            return Err(SessionError::corrupt(
                &path,
                0,
                format!("file is {len} bytes, shorter than the 16-byte header"),
            ));
        }
        file.read_exact_at(&mut head, 0)
            .map_err(|e| SessionError::io(&path, e))?;
        if &head[..8] != FILE_MAGIC {
            return Err(SessionError::corrupt(
                &path,
                0,
                "not a voxcap frame file (bad magic)",
            ));
        }
        let version = u32_at(&head, 8);
        if version != FORMAT_VERSION {
            return Err(SessionError::corrupt(
                &path,
                8,
                format!("format version {version}, this voxcap reads {FORMAT_VERSION}"),
            ));
        }
        let mut ff = FrameFile {
            path,
            file,
            index: Vec::new(),
            truncated: None,
            len,
        };
        ff.scan(n_cams)?;
        Ok(ff)
    }

    fn truncate_at(&mut self, offset: u64, reason: impl Into<String>) {
        self.truncated = Some(Truncation {
            file: self.path.clone(),
            offset,
            dangling_bytes: self.len - offset,
            reason: reason.into(),
        });
    }

    fn scan(&mut self, n_cams: usize) -> Result<(), SessionError> {
        let mut off = FILE_HEADER_LEN;
        let mut buf = Vec::new();
        let path = self.path.clone();
        while off < self.len {
            let remaining = self.len - off;
            if remaining < FIXED_HEADER_LEN as u64 {
                self.truncate_at(off, "file ends inside a frameset header");
                break;
            }
            buf.resize(FIXED_HEADER_LEN, 0);
            self.file
                .read_exact_at(&mut buf, off)
                .map_err(|e| SessionError::io(&path, e))?;
            if &buf[..4] != RECORD_MAGIC {
                return Err(SessionError::corrupt(
                    &path,
                    off,
                    "expected a frameset record (magic FSET)",
                ));
            }
            let header_len = u32_at(&buf, 4) as usize;
            let n = u16_at(&buf, 24) as usize;
            if n > MAX_FRAMES_PER_SET || header_len != FIXED_HEADER_LEN + ENTRY_LEN * n + 4 {
                return Err(SessionError::corrupt(
                    &path,
                    off + 4,
                    format!("header length {header_len} does not fit {n} frames"),
                ));
            }
            if remaining < header_len as u64 {
                self.truncate_at(off, "file ends inside a frameset header");
                break;
            }
            buf.resize(header_len, 0);
            self.file
                .read_exact_at(&mut buf, off)
                .map_err(|e| SessionError::io(&path, e))?;
            let stored = u32_at(&buf, header_len - 4);
            if crc32fast::hash(&buf[..header_len - 4]) != stored {
                return Err(SessionError::corrupt(
                    &path,
                    off,
                    "frameset header checksum mismatch",
                ));
            }
            let pulse = u64_at(&buf, 8);
            let t_us = u64_at(&buf, 16) as i64;
            let flags = u16_at(&buf, 26);
            let payload_total = u64_at(&buf, 32);
            let mut frames = Vec::with_capacity(n);
            let mut payload_offset = off + header_len as u64;
            let mut sum = 0u64;
            for i in 0..n {
                let e = FIXED_HEADER_LEN + ENTRY_LEN * i;
                let b = &buf[e..e + ENTRY_LEN];
                let camera = u16_at(b, 0);
                let eoff = off + e as u64;
                if camera as usize >= n_cams {
                    return Err(SessionError::corrupt(
                        &path,
                        eoff,
                        format!("camera index {camera}, the rig has {n_cams}"),
                    ));
                }
                if frames.iter().any(|f: &FrameIndex| f.camera == camera) {
                    return Err(SessionError::corrupt(
                        &path,
                        eoff,
                        format!("camera {camera} appears twice"),
                    ));
                }
                let codec = Codec::from_byte(b[2]).ok_or_else(|| {
                    SessionError::corrupt(&path, eoff + 2, format!("unknown codec {}", b[2]))
                })?;
                if b[3] != 0 {
                    return Err(SessionError::corrupt(
                        &path,
                        eoff + 3,
                        format!("unknown pixel format {}", b[3]),
                    ));
                }
                let width = u16_at(b, 4) as u32;
                let height = u16_at(b, 6) as u32;
                if width == 0
                    || height == 0
                    || (width as usize * height as usize) > MAX_FRAME_PIXELS
                {
                    return Err(SessionError::corrupt(
                        &path,
                        eoff + 4,
                        format!("frame size {width}x{height}"),
                    ));
                }
                let payload_len = u32_at(b, 32);
                if codec == Codec::Raw && payload_len as u64 != width as u64 * height as u64 {
                    return Err(SessionError::corrupt(
                        &path,
                        eoff + 32,
                        format!("raw {width}x{height} frame with {payload_len} bytes"),
                    ));
                }
                frames.push(FrameIndex {
                    camera,
                    codec,
                    width,
                    height,
                    frame_counter: u64_at(b, 8),
                    camera_timestamp_us: u64_at(b, 16) as i64,
                    arrival_us: u64_at(b, 24) as i64,
                    payload_offset,
                    payload_len,
                    payload_crc: u32_at(b, 36),
                });
                payload_offset += payload_len as u64;
                sum += payload_len as u64;
            }
            if sum != payload_total {
                return Err(SessionError::corrupt(
                    &path,
                    off + 32,
                    format!("payload total {payload_total} != sum of frames {sum}"),
                ));
            }
            let record_len = header_len as u64 + payload_total + TRAILER_LEN as u64;
            if remaining < record_len {
                self.truncate_at(off, format!("frameset at pulse {pulse} is incomplete ({remaining} of {record_len} bytes)"));
                break;
            }
            let toff = off + header_len as u64 + payload_total;
            let mut trailer = [0u8; TRAILER_LEN];
            self.file
                .read_exact_at(&mut trailer, toff)
                .map_err(|e| SessionError::io(&path, e))?;
            if &trailer[..4] != TRAILER_MAGIC
                || u64_at(&trailer, 4) != record_len
                || crc32fast::hash(&trailer[..12]) != u32_at(&trailer, 12)
            {
                return Err(SessionError::corrupt(&path, toff, "bad frameset trailer"));
            }
            if let Some(prev) = self.index.last()
                && pulse <= prev.pulse
            {
                return Err(SessionError::corrupt(
                    &path,
                    off + 8,
                    format!("pulse {pulse} after pulse {}", prev.pulse),
                ));
            }
            self.index.push(FrameSetIndex {
                offset: off,
                pulse,
                t_us,
                flags,
                frames,
            });
            off += record_len;
        }
        Ok(())
    }

    fn read_frame(
        &self,
        f: &FrameIndex,
        scratch: &mut Vec<u8>,
        out: &mut Vec<u8>,
    ) -> Result<(), SessionError> {
        scratch.resize(f.payload_len as usize, 0);
        self.file
            .read_exact_at(scratch, f.payload_offset)
            .map_err(|e| SessionError::io(&self.path, e))?;
        if crc32fast::hash(scratch) != f.payload_crc {
            return Err(SessionError::corrupt(
                &self.path,
                f.payload_offset,
                format!(
                    "camera {} frame {} fails its checksum",
                    f.camera, f.frame_counter
                ),
            ));
        }
        decode_frame(f.codec, f.width, f.height, scratch, out)
            .map_err(|m| SessionError::corrupt(&self.path, f.payload_offset, m))
    }
}

/// A session opened for reading.
pub struct SessionReader {
    dir: PathBuf,
    manifest: Manifest,
    rig: Rig,
    frames: FrameFile,
    masks: Option<FrameFile>,
}

impl SessionReader {
    /// Opens a session directory, validating the manifest and indexing the framesets.
    pub fn open(dir: &Path) -> Result<Self, SessionError> {
        let mpath = dir.join(MANIFEST_FILE);
        let mut text = String::new();
        File::open(&mpath)
            .and_then(|mut f| f.read_to_string(&mut text))
            .map_err(|e| SessionError::io(&mpath, e))?;
        let manifest: Manifest = serde_json::from_str(&text).map_err(|e| {
            SessionError::invalid(
                &mpath,
                format!("line {} column {}: {e}", e.line(), e.column()),
            )
        })?;
        if manifest.format != FORMAT_NAME {
            return Err(SessionError::invalid(
                &mpath,
                format!(
                    "format = \"{}\", expected \"{FORMAT_NAME}\"",
                    manifest.format
                ),
            ));
        }
        if manifest.version != FORMAT_VERSION {
            return Err(SessionError::invalid(
                &mpath,
                format!(
                    "version = {}, this voxcap reads {FORMAT_VERSION}",
                    manifest.version
                ),
            ));
        }
        let rig = manifest
            .rig
            .to_rig(&mpath, "rig")
            .map_err(|e| SessionError::invalid(&mpath, format!("{}: {}", e.key, e.message)))?;
        let n = rig.cameras.len();
        let frames = FrameFile::open(dir.join(FRAMES_FILE), n)?;
        for fs in &frames.index {
            for f in &fs.frames {
                let cam = &rig.cameras[f.camera as usize];
                if (f.width, f.height) != (cam.width(), cam.height()) {
                    return Err(SessionError::corrupt(
                        &frames.path,
                        fs.offset,
                        format!(
                            "camera {} frame is {}x{}, its calibration is {}x{}",
                            cam.id,
                            f.width,
                            f.height,
                            cam.width(),
                            cam.height()
                        ),
                    ));
                }
            }
        }
        if let Some(count) = manifest.framesets
            && frames.truncated.is_none()
            && count != frames.index.len() as u64
        {
            return Err(SessionError::invalid(
                &mpath,
                format!(
                    "framesets = {count}, but {} holds {}",
                    FRAMES_FILE,
                    frames.index.len()
                ),
            ));
        }
        let masks = if manifest.masks {
            Some(FrameFile::open(dir.join(MASKS_FILE), n)?)
        } else {
            None
        };
        Ok(Self {
            dir: dir.to_path_buf(),
            manifest,
            rig,
            frames,
            masks,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }
    pub fn rig(&self) -> &Rig {
        &self.rig
    }
    pub fn len(&self) -> usize {
        self.frames.index.len()
    }
    pub fn is_empty(&self) -> bool {
        self.frames.index.is_empty()
    }
    pub fn index(&self) -> &[FrameSetIndex] {
        &self.frames.index
    }
    pub fn frameset(&self, i: usize) -> &FrameSetIndex {
        &self.frames.index[i]
    }
    /// The partial record at the end of `frames.vxs`, if the writer was cut off.
    pub fn truncation(&self) -> Option<&Truncation> {
        self.frames.truncated.as_ref()
    }
    /// Bytes in `frames.vxs`.
    pub fn frames_file_len(&self) -> u64 {
        self.frames.len
    }
    pub fn has_masks(&self) -> bool {
        self.masks.is_some()
    }

    /// Decodes the frame of camera index `camera` in frameset `i` into `out`.
    /// Returns `Ok(false)` when that camera is missing from the frameset.
    pub fn read_frame(
        &self,
        i: usize,
        camera: u16,
        scratch: &mut Vec<u8>,
        out: &mut Vec<u8>,
    ) -> Result<bool, SessionError> {
        let fs = &self.frames.index[i];
        match fs.frame_of(camera) {
            Some(f) => self.frames.read_frame(f, scratch, out).map(|_| true),
            None => Ok(false),
        }
    }

    /// Decodes the true silhouette of camera `camera` at the frameset with `pulse`.
    pub fn read_mask(
        &self,
        pulse: u64,
        camera: u16,
        scratch: &mut Vec<u8>,
        out: &mut Vec<u8>,
    ) -> Result<bool, SessionError> {
        let Some(m) = &self.masks else {
            return Ok(false);
        };
        let Ok(k) = m.index.binary_search_by_key(&pulse, |f| f.pulse) else {
            return Ok(false);
        };
        match m.index[k].frame_of(camera) {
            Some(f) => m.read_frame(f, scratch, out).map(|_| true),
            None => Ok(false),
        }
    }

    /// Reads `truth.jsonl`; errors name the line.
    pub fn read_truth(&self) -> Result<Vec<TruthRecord>, SessionError> {
        let path = self.dir.join(TRUTH_FILE);
        if !self.manifest.truth {
            return Ok(Vec::new());
        }
        let text = std::fs::read_to_string(&path).map_err(|e| SessionError::io(&path, e))?;
        let mut out = Vec::new();
        let mut offset = 0u64;
        let complete = text.ends_with('\n');
        let lines: Vec<&str> = text.split_inclusive('\n').collect();
        for (i, line) in lines.iter().enumerate() {
            let last = i + 1 == lines.len();
            let body = line.trim_end();
            if body.is_empty() {
                offset += line.len() as u64;
                continue;
            }
            match serde_json::from_str::<TruthRecord>(body) {
                Ok(r) => out.push(r),
                // A cut-off last line is a truncated write, not corruption.
                Err(_) if last && !complete => break,
                Err(e) => {
                    return Err(SessionError::corrupt(
                        &path,
                        offset,
                        format!("line {}: {e}", i + 1),
                    ));
                }
            }
            offset += line.len() as u64;
        }
        Ok(out)
    }
}
