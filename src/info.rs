//! What a session holds (`voxcap info`), and a full read of it (`voxcap check`).

use serde::Serialize;
use std::path::Path;
use voxcap_core::session::{SessionError, SessionReader};

/// One camera's share of a session.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct CameraInfo {
    pub id: String,
    /// Frames recorded.
    pub frames: u64,
    /// Framesets this camera is missing from.
    pub drops: u64,
}

/// A gap in the pulse sequence: pulses `from..=to` have no frameset.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct PulseGap {
    pub from: u64,
    pub to: u64,
}

/// `voxcap info --json`.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct SessionInfo {
    pub path: String,
    pub kind: String,
    pub rate_hz: f64,
    pub framesets: u64,
    pub complete: u64,
    pub incomplete: u64,
    pub background_framesets: u64,
    pub pulse_first: Option<u64>,
    pub pulse_last: Option<u64>,
    pub pulse_gaps: Vec<PulseGap>,
    pub duration_s: f64,
    pub size_bytes: u64,
    pub codec: String,
    pub truth: bool,
    pub masks: bool,
    /// Set when the session was cut off mid-write (bytes after the last complete frameset).
    pub truncated_bytes: Option<u64>,
    /// Whether the writer closed the session cleanly.
    pub closed: bool,
    pub cameras: Vec<CameraInfo>,
}

fn dir_size(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .filter_map(|e| e.metadata().ok())
                .filter(|m| m.is_file())
                .map(|m| m.len())
                .sum()
        })
        .unwrap_or(0)
}

pub fn info(reader: &SessionReader) -> SessionInfo {
    let m = reader.manifest();
    let rig = reader.rig();
    let idx = reader.index();
    let mut cams: Vec<CameraInfo> = rig
        .cameras
        .iter()
        .map(|c| CameraInfo {
            id: c.id.clone(),
            frames: 0,
            drops: 0,
        })
        .collect();
    let mut complete = 0;
    let mut gaps = Vec::new();
    for (i, fs) in idx.iter().enumerate() {
        if fs.frames.len() == cams.len() {
            complete += 1;
        }
        for c in cams.iter_mut() {
            c.drops += 1;
        }
        for f in &fs.frames {
            cams[f.camera as usize].frames += 1;
            cams[f.camera as usize].drops -= 1;
        }
        if i > 0 && fs.pulse > idx[i - 1].pulse + 1 {
            gaps.push(PulseGap {
                from: idx[i - 1].pulse + 1,
                to: fs.pulse - 1,
            });
        }
    }
    let n = idx.len() as u64;
    let duration_s = match (idx.first(), idx.last()) {
        (Some(a), Some(b)) => (b.t_us - a.t_us) as f64 / 1e6 + 1.0 / reader.rig().rate_hz,
        _ => 0.0,
    };
    SessionInfo {
        path: reader.dir().display().to_string(),
        kind: m.source.kind.clone(),
        rate_hz: rig.rate_hz,
        framesets: n,
        complete,
        incomplete: n - complete,
        background_framesets: m.background_framesets.min(n),
        pulse_first: idx.first().map(|f| f.pulse),
        pulse_last: idx.last().map(|f| f.pulse),
        pulse_gaps: gaps,
        duration_s,
        size_bytes: dir_size(reader.dir()),
        codec: format!("{:?}", m.codec).to_lowercase(),
        truth: m.truth,
        masks: m.masks,
        truncated_bytes: reader.truncation().map(|t| t.dangling_bytes),
        closed: m.framesets.is_some(),
        cameras: cams,
    }
}

impl SessionInfo {
    pub fn to_text(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "session    {} ({}, {})",
            self.path,
            self.kind,
            if self.closed {
                "closed cleanly"
            } else {
                "not closed: recording or cut off"
            }
        );
        let _ = writeln!(
            s,
            "framesets  {} ({} complete, {} incomplete, {} background) at {} Hz, {:.2} s",
            self.framesets,
            self.complete,
            self.incomplete,
            self.background_framesets,
            self.rate_hz,
            self.duration_s
        );
        match (self.pulse_first, self.pulse_last) {
            (Some(a), Some(b)) => {
                let _ = writeln!(s, "pulses     {a}..{b}, {} gaps", self.pulse_gaps.len());
                for g in self.pulse_gaps.iter().take(10) {
                    let _ = writeln!(
                        s,
                        "  missing  {}..{} ({} pulses)",
                        g.from,
                        g.to,
                        g.to - g.from + 1
                    );
                }
            }
            _ => {
                let _ = writeln!(s, "pulses     none");
            }
        }
        let _ = writeln!(
            s,
            "size       {:.1} MB ({} frames)",
            self.size_bytes as f64 / 1e6,
            self.codec
        );
        let _ = writeln!(s, "extras     truth={} masks={}", self.truth, self.masks);
        if let Some(t) = self.truncated_bytes {
            let _ = writeln!(
                s,
                "truncated  {t} bytes after the last complete frameset are ignored"
            );
        }
        for c in &self.cameras {
            let _ = writeln!(
                s,
                "  {:<10} {:>7} frames {:>6} drops",
                c.id, c.frames, c.drops
            );
        }
        s
    }
}

/// Result of reading every byte of a session.
#[derive(Clone, Debug, Serialize)]
pub struct CheckReport {
    pub info: SessionInfo,
    pub frames_read: u64,
    pub truth_records: usize,
}

/// Opens a session and decodes every frame, mask and truth record.
pub fn check_session(dir: &Path) -> Result<CheckReport, SessionError> {
    let r = SessionReader::open(dir)?;
    let (mut scratch, mut out) = (Vec::new(), Vec::new());
    let mut frames = 0;
    for i in 0..r.len() {
        let fs = r.frameset(i).clone();
        for f in &fs.frames {
            r.read_frame(i, f.camera, &mut scratch, &mut out)?;
            frames += 1;
            if r.has_masks() {
                r.read_mask(fs.pulse, f.camera, &mut scratch, &mut out)?;
            }
        }
    }
    let truth = r.read_truth()?;
    Ok(CheckReport {
        info: info(&r),
        frames_read: frames,
        truth_records: truth.len(),
    })
}
