//! Session writer. Each frameset is assembled in memory and appended with one
//! write, so whatever reaches the disk is a prefix of whole records plus at
//! most one partial record at the end, which the reader ignores. After any
//! write error (disk full) the writer refuses further writes: appending after a
//! partial record would corrupt the middle of the file.

use super::*;
use crate::session::Manifest;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

/// One frame to write.
#[derive(Clone, Copy, Debug)]
pub struct FrameRef<'a> {
    /// Index of the camera in the manifest's rig.
    pub camera: u16,
    /// The camera's own frame counter (64-bit, unwrapped).
    pub frame_counter: u64,
    /// The camera's timestamp of the exposure, µs (camera clock).
    pub camera_timestamp_us: i64,
    /// Host time the frame arrived, µs (host clock).
    pub arrival_us: i64,
    pub width: u32,
    pub height: u32,
    /// Row-major mono8 pixels, `width × height` bytes.
    pub pixels: &'a [u8],
}

/// Totals of a writer.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WriterStats {
    pub framesets: u64,
    pub frames: u64,
    /// Bytes written to `frames.vxs` (and `masks.vxs`).
    pub bytes: u64,
}

struct FrameFile {
    path: PathBuf,
    file: File,
    record: Vec<u8>,
    scratch: Vec<u8>,
}

impl FrameFile {
    fn create(path: PathBuf) -> Result<Self, SessionError> {
        let mut file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(|e| SessionError::io(&path, e))?;
        let mut header = Vec::with_capacity(FILE_HEADER_LEN as usize);
        header.extend_from_slice(FILE_MAGIC);
        header.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        header.extend_from_slice(&0u32.to_le_bytes());
        file.write_all(&header)
            .map_err(|e| SessionError::io(&path, e))?;
        Ok(Self {
            path,
            file,
            record: Vec::new(),
            scratch: Vec::new(),
        })
    }

    /// Builds one record in `self.record` and appends it. Returns its length.
    fn append(
        &mut self,
        codec: Codec,
        pulse: u64,
        t_us: i64,
        flags: u16,
        frames: &[FrameRef<'_>],
    ) -> Result<u64, SessionError> {
        let n = frames.len();
        if n > MAX_FRAMES_PER_SET {
            return Err(SessionError::invalid(
                &self.path,
                format!("{n} frames in one frameset (max {MAX_FRAMES_PER_SET})"),
            ));
        }
        let header_len = FIXED_HEADER_LEN + ENTRY_LEN * n + 4;
        let r = &mut self.record;
        r.clear();
        r.resize(header_len, 0);
        let mut payload_total = 0u64;
        for (i, f) in frames.iter().enumerate() {
            let expect = f.width as usize * f.height as usize;
            if f.pixels.len() != expect
                || f.width == 0
                || f.height == 0
                || f.width > 65535
                || f.height > 65535
            {
                return Err(SessionError::invalid(
                    &self.path,
                    format!(
                        "camera {}: {} bytes for a {}x{} frame",
                        f.camera,
                        f.pixels.len(),
                        f.width,
                        f.height
                    ),
                ));
            }
            if frames[..i].iter().any(|o| o.camera == f.camera) {
                return Err(SessionError::invalid(
                    &self.path,
                    format!("camera {} twice in frameset {pulse}", f.camera),
                ));
            }
            let start = r.len();
            match codec {
                Codec::Raw => r.extend_from_slice(f.pixels),
                Codec::Png => {
                    encode_frame(codec, f.width, f.height, f.pixels, &mut self.scratch);
                    r.extend_from_slice(&self.scratch);
                }
            }
            let len = (r.len() - start) as u32;
            let crc = crc32fast::hash(&r[start..]);
            payload_total += len as u64;
            let e = FIXED_HEADER_LEN + ENTRY_LEN * i;
            let entry = &mut r[e..e + ENTRY_LEN];
            entry[0..2].copy_from_slice(&f.camera.to_le_bytes());
            entry[2] = codec.to_byte();
            entry[3] = 0; // pixel format: mono8
            entry[4..6].copy_from_slice(&(f.width as u16).to_le_bytes());
            entry[6..8].copy_from_slice(&(f.height as u16).to_le_bytes());
            entry[8..16].copy_from_slice(&f.frame_counter.to_le_bytes());
            entry[16..24].copy_from_slice(&f.camera_timestamp_us.to_le_bytes());
            entry[24..32].copy_from_slice(&f.arrival_us.to_le_bytes());
            entry[32..36].copy_from_slice(&len.to_le_bytes());
            entry[36..40].copy_from_slice(&crc.to_le_bytes());
        }
        r[0..4].copy_from_slice(RECORD_MAGIC);
        r[4..8].copy_from_slice(&(header_len as u32).to_le_bytes());
        r[8..16].copy_from_slice(&pulse.to_le_bytes());
        r[16..24].copy_from_slice(&t_us.to_le_bytes());
        r[24..26].copy_from_slice(&(n as u16).to_le_bytes());
        r[26..28].copy_from_slice(&flags.to_le_bytes());
        r[28..32].copy_from_slice(&0u32.to_le_bytes());
        r[32..40].copy_from_slice(&payload_total.to_le_bytes());
        let hcrc = crc32fast::hash(&r[..header_len - 4]);
        r[header_len - 4..header_len].copy_from_slice(&hcrc.to_le_bytes());
        let record_len = r.len() as u64 + TRAILER_LEN as u64;
        let tstart = r.len();
        r.extend_from_slice(TRAILER_MAGIC);
        r.extend_from_slice(&record_len.to_le_bytes());
        let tcrc = crc32fast::hash(&r[tstart..tstart + 12]);
        r.extend_from_slice(&tcrc.to_le_bytes());
        self.file
            .write_all(r)
            .map_err(|e| SessionError::io(&self.path, e))?;
        Ok(record_len)
    }
}

/// Writes a session directory.
pub struct SessionWriter {
    dir: PathBuf,
    manifest: Manifest,
    frames: FrameFile,
    masks: Option<FrameFile>,
    truth: Option<File>,
    stats: WriterStats,
    failed: bool,
}

fn write_manifest(dir: &Path, m: &Manifest) -> Result<(), SessionError> {
    let path = dir.join(MANIFEST_FILE);
    let tmp = dir.join(format!("{MANIFEST_FILE}.tmp"));
    let text = serde_json::to_string_pretty(m).expect("manifest serializes");
    let mut f = File::create(&tmp).map_err(|e| SessionError::io(&tmp, e))?;
    f.write_all(text.as_bytes())
        .and_then(|_| f.write_all(b"\n"))
        .and_then(|_| f.sync_all())
        .map_err(|e| SessionError::io(&tmp, e))?;
    std::fs::rename(&tmp, &path).map_err(|e| SessionError::io(&path, e))
}

impl SessionWriter {
    /// Creates `dir` (which must not exist, or be empty) and writes the manifest.
    pub fn create(dir: &Path, mut manifest: Manifest) -> Result<Self, SessionError> {
        if dir.exists() {
            let empty = std::fs::read_dir(dir)
                .map_err(|e| SessionError::io(dir, e))?
                .next()
                .is_none();
            if !empty {
                return Err(SessionError::invalid(
                    dir,
                    "session directory exists and is not empty",
                ));
            }
        } else {
            std::fs::create_dir_all(dir).map_err(|e| SessionError::io(dir, e))?;
        }
        manifest.format = FORMAT_NAME.to_string();
        manifest.version = FORMAT_VERSION;
        manifest.framesets = None;
        write_manifest(dir, &manifest)?;
        let frames = FrameFile::create(dir.join(FRAMES_FILE))?;
        let masks = if manifest.masks {
            Some(FrameFile::create(dir.join(MASKS_FILE))?)
        } else {
            None
        };
        let truth = if manifest.truth {
            let p = dir.join(TRUTH_FILE);
            Some(File::create(&p).map_err(|e| SessionError::io(&p, e))?)
        } else {
            None
        };
        Ok(Self {
            dir: dir.to_path_buf(),
            manifest,
            frames,
            masks,
            truth,
            stats: WriterStats::default(),
            failed: false,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    pub fn stats(&self) -> WriterStats {
        self.stats
    }

    fn check(&self) -> Result<(), SessionError> {
        if self.failed {
            return Err(SessionError::invalid(
                &self.dir,
                "an earlier write failed: the session is closed to further writes",
            ));
        }
        Ok(())
    }

    /// Appends a frameset. Cameras missing from `frames` are recorded as missing.
    pub fn write_frameset(
        &mut self,
        pulse: u64,
        t_us: i64,
        frames: &[FrameRef<'_>],
    ) -> Result<(), SessionError> {
        self.check()?;
        let n_cams = self.manifest.rig.cameras.len();
        if let Some(f) = frames.iter().find(|f| f.camera as usize >= n_cams) {
            return Err(SessionError::invalid(
                &self.dir,
                format!("camera index {} but the rig has {n_cams}", f.camera),
            ));
        }
        let mut flags = 0;
        if frames.len() == n_cams {
            flags |= FLAG_COMPLETE;
        }
        if self.stats.framesets < self.manifest.background_framesets {
            flags |= FLAG_BACKGROUND;
        }
        let codec = self.manifest.codec;
        match self.frames.append(codec, pulse, t_us, flags, frames) {
            Ok(len) => {
                self.stats.framesets += 1;
                self.stats.frames += frames.len() as u64;
                self.stats.bytes += len;
                Ok(())
            }
            Err(e) => {
                self.failed = matches!(e, SessionError::Io { .. });
                Err(e)
            }
        }
    }

    /// Appends the true silhouettes of a frameset (masks: 0 or 255 per pixel).
    pub fn write_masks(
        &mut self,
        pulse: u64,
        t_us: i64,
        masks: &[FrameRef<'_>],
    ) -> Result<(), SessionError> {
        self.check()?;
        let Some(m) = self.masks.as_mut() else {
            return Err(SessionError::invalid(
                &self.dir,
                "the manifest says masks = false",
            ));
        };
        match m.append(Codec::Png, pulse, t_us, 0, masks) {
            Ok(len) => {
                self.stats.bytes += len;
                Ok(())
            }
            Err(e) => {
                self.failed = matches!(e, SessionError::Io { .. });
                Err(e)
            }
        }
    }

    /// Appends a ground-truth line.
    pub fn write_truth(&mut self, rec: &TruthRecord) -> Result<(), SessionError> {
        self.check()?;
        let path = self.dir.join(TRUTH_FILE);
        let Some(f) = self.truth.as_mut() else {
            return Err(SessionError::invalid(
                &self.dir,
                "the manifest says truth = false",
            ));
        };
        let mut line = serde_json::to_string(rec).expect("truth serializes");
        line.push('\n');
        f.write_all(line.as_bytes()).map_err(|e| {
            self.failed = true;
            SessionError::io(&path, e)
        })
    }

    /// Appends a line to an auxiliary JSON-lines file (e.g. `triggers.jsonl`).
    pub fn append_jsonl(
        &mut self,
        file: &str,
        value: &serde_json::Value,
    ) -> Result<(), SessionError> {
        let path = self.dir.join(file);
        let mut f = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|e| SessionError::io(&path, e))?;
        let mut line = serde_json::to_string(value).expect("json serializes");
        line.push('\n');
        f.write_all(line.as_bytes())
            .map_err(|e| SessionError::io(&path, e))
    }

    /// Writes an auxiliary JSON file (e.g. `clock.json`), atomically.
    pub fn write_json(&self, file: &str, value: &serde_json::Value) -> Result<(), SessionError> {
        let path = self.dir.join(file);
        let tmp = self.dir.join(format!("{file}.tmp"));
        let text = serde_json::to_string_pretty(value).expect("json serializes");
        std::fs::write(&tmp, text).map_err(|e| SessionError::io(&tmp, e))?;
        std::fs::rename(&tmp, &path).map_err(|e| SessionError::io(&path, e))
    }

    /// Forces the frames written so far onto the disk (`fdatasync`).
    pub fn sync(&mut self) -> Result<(), SessionError> {
        self.frames
            .file
            .sync_data()
            .map_err(|e| SessionError::io(&self.frames.path, e))
    }

    /// Flushes everything to disk and records the frameset count in the manifest.
    pub fn finish(mut self) -> Result<WriterStats, SessionError> {
        let sync = |f: &File, p: &Path| f.sync_all().map_err(|e| SessionError::io(p, e));
        sync(&self.frames.file, &self.frames.path)?;
        if let Some(m) = &self.masks {
            sync(&m.file, &m.path)?;
        }
        if let Some(t) = &self.truth {
            sync(t, &self.dir.join(TRUTH_FILE))?;
        }
        self.manifest.framesets = Some(self.stats.framesets);
        write_manifest(&self.dir, &self.manifest)?;
        Ok(self.stats)
    }
}
