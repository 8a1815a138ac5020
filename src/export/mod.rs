//! Pose files: JSONL (every pose as published), BVH (a rotation hierarchy of
//! the measured skeleton), C3D (joint centres as points, for biomechanics
//! tools) and TRC (OpenSim's marker format).
//!
//! Every writer streams: it takes poses in pulse order as they are published
//! and patches its frame count when finished, so the daemon uses the same
//! writers live that `voxcap export` uses on a JSONL file. Frames are one per
//! trigger pulse; a pulse without a pose (a dropped frameset) is a gap: BVH
//! repeats the previous pose, C3D marks the points invalid, TRC leaves the
//! cells blank. Gaps are counted in the [`Summary`].

pub mod bvh;
pub mod c3d;
pub mod kinematics;
pub mod trc;

use crate::pose::Pose;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use voxcap_core::config::FileFormat;
use voxcap_core::skeleton::{BoneLengths, JointPositions};

/// An export error, naming the file (and line) it is about.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}:{line}: not a pose: {message}")]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error(
        "{path}:{line}: pulse {pulse} does not follow pulse {previous} (poses must be in pulse order)"
    )]
    Order {
        path: PathBuf,
        line: usize,
        pulse: u64,
        previous: u64,
    },
    #[error("{path}: no poses")]
    Empty { path: PathBuf },
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
}

/// What a writer wrote.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Summary {
    /// Frames in the file (pulses from the first pose to the last).
    pub frames: u64,
    /// Frames with no pose (dropped framesets).
    pub gaps: u64,
    pub rate_hz: f64,
}

/// Everything a writer needs before the first pose.
#[derive(Clone, Debug)]
pub struct Header {
    pub rate_hz: f64,
    /// Bone lengths of the skeleton (BVH offsets).
    pub lengths: BoneLengths,
    /// Name written into the files (TRC's `PathFileType` line).
    pub name: String,
}

/// A file format's writer, fed one frame per pulse.
pub trait FrameWriter: Send {
    /// The next pulse's joints (`None`: a gap).
    fn frame(&mut self, joints: Option<&JointPositions>) -> std::io::Result<()>;
    /// Patches the header and flushes.
    fn finish(&mut self) -> std::io::Result<()>;
}

/// A writer for a pose file: turns poses in pulse order into frames.
pub struct PoseFile {
    path: PathBuf,
    format: FileFormat,
    /// (device, inode) of the file as created: tells a rotated path.
    identity: (u64, u64),
    writer: Box<dyn FrameWriter>,
    last_pulse: Option<u64>,
    summary: Summary,
    /// JSONL writes poses whole instead of frames.
    jsonl: Option<std::io::BufWriter<std::fs::File>>,
}

impl PoseFile {
    pub fn create(path: &Path, format: FileFormat, header: &Header) -> Result<Self, ExportError> {
        let io = |source| ExportError::Io {
            path: path.to_path_buf(),
            source,
        };
        let file = std::fs::File::create(path).map_err(io)?;
        let identity = {
            use std::os::unix::fs::MetadataExt;
            let m = file.metadata().map_err(io)?;
            (m.dev(), m.ino())
        };
        let (writer, jsonl): (Box<dyn FrameWriter>, _) = match format {
            FileFormat::Jsonl => (Box::new(NoFrames), Some(std::io::BufWriter::new(file))),
            FileFormat::Bvh => (
                Box::new(bvh::BvhWriter::new(file, header).map_err(io)?),
                None,
            ),
            FileFormat::C3d => (
                Box::new(c3d::C3dWriter::new(file, header).map_err(io)?),
                None,
            ),
            FileFormat::Trc => (
                Box::new(trc::TrcWriter::new(file, header).map_err(io)?),
                None,
            ),
        };
        Ok(Self {
            path: path.to_path_buf(),
            format,
            identity,
            writer,
            last_pulse: None,
            summary: Summary {
                rate_hz: header.rate_hz,
                ..Default::default()
            },
            jsonl,
        })
    }

    /// Whether this writer's file is still the one at `path` in `format`
    /// (false once the path was moved away, as log rotation does).
    pub fn is_current(&self, path: &Path, format: FileFormat) -> bool {
        use std::os::unix::fs::MetadataExt;
        self.path == path
            && self.format == format
            && std::fs::metadata(path).is_ok_and(|m| (m.dev(), m.ino()) == self.identity)
    }

    fn io(&self, source: std::io::Error) -> ExportError {
        ExportError::Io {
            path: self.path.clone(),
            source,
        }
    }

    /// Adds a pose; poses must come in increasing pulse order.
    pub fn pose(&mut self, pose: &Pose) -> Result<(), ExportError> {
        if let Some(w) = self.jsonl.as_mut() {
            let r = serde_json::to_writer(&mut *w, pose)
                .map_err(std::io::Error::from)
                .and_then(|_| w.write_all(b"\n"));
            r.map_err(|e| self.io(e))?;
            self.summary.frames += 1;
            return Ok(());
        }
        if let Some(prev) = self.last_pulse {
            if pose.pulse <= prev {
                return Err(ExportError::Format {
                    path: self.path.clone(),
                    message: format!("pose of pulse {} after pulse {prev}", pose.pulse),
                });
            }
            for _ in prev + 1..pose.pulse {
                self.writer.frame(None).map_err(|e| self.io(e))?;
                self.summary.frames += 1;
                self.summary.gaps += 1;
            }
        }
        self.writer
            .frame(Some(&pose.joints))
            .map_err(|e| self.io(e))?;
        self.summary.frames += 1;
        self.last_pulse = Some(pose.pulse);
        Ok(())
    }

    pub fn finish(mut self) -> Result<Summary, ExportError> {
        if let Some(w) = self.jsonl.as_mut() {
            w.flush().map_err(|e| ExportError::Io {
                path: self.path.clone(),
                source: e,
            })?;
        }
        self.writer.finish().map_err(|e| self.io(e))?;
        Ok(self.summary)
    }
}

struct NoFrames;

impl FrameWriter for NoFrames {
    fn frame(&mut self, _: Option<&JointPositions>) -> std::io::Result<()> {
        Ok(())
    }
    fn finish(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// Reads a poses JSONL file (as `voxcap replay --poses` and the daemon write it).
pub fn read_jsonl(path: &Path) -> Result<Vec<Pose>, ExportError> {
    let file = std::fs::File::open(path).map_err(|source| ExportError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut out: Vec<Pose> = Vec::new();
    for (i, line) in std::io::BufReader::new(file).lines().enumerate() {
        let line = line.map_err(|source| ExportError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        if line.trim().is_empty() {
            continue;
        }
        let pose: Pose = serde_json::from_str(&line).map_err(|e| ExportError::Parse {
            path: path.to_path_buf(),
            line: i + 1,
            message: e.to_string(),
        })?;
        if let Some(prev) = out.last()
            && pose.pulse <= prev.pulse
        {
            return Err(ExportError::Order {
                path: path.to_path_buf(),
                line: i + 1,
                pulse: pose.pulse,
                previous: prev.pulse,
            });
        }
        out.push(pose);
    }
    if out.is_empty() {
        return Err(ExportError::Empty {
            path: path.to_path_buf(),
        });
    }
    Ok(out)
}

/// The pulse rate of a pose sequence: pulses per second of exposure time
/// from the first pose to the last (30 Hz when there is only one pose).
pub fn rate_of(poses: &[Pose]) -> f64 {
    match (poses.first(), poses.last()) {
        (Some(a), Some(b)) if b.pulse > a.pulse && b.t_us > a.t_us => {
            (b.pulse - a.pulse) as f64 * 1e6 / (b.t_us - a.t_us) as f64
        }
        _ => 30.0,
    }
}

/// `voxcap export`: a poses JSONL file into another format.
pub fn export(input: &Path, format: FileFormat, out: &Path) -> Result<Summary, ExportError> {
    let poses = read_jsonl(input)?;
    let joints: Vec<JointPositions> = poses.iter().map(|p| p.joints).collect();
    let header = Header {
        rate_hz: rate_of(&poses),
        lengths: BoneLengths::median_of(&joints),
        name: out
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
    };
    let mut f = PoseFile::create(out, format, &header)?;
    for p in &poses {
        f.pose(p)?;
    }
    f.finish()
}

/// Seconds with six decimals, as the text formats write time.
pub(crate) fn fmt_f(v: f64) -> String {
    format!("{v:.6}")
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn pose_line(pulse: u64) -> String {
        let mut joints = JointPositions::default();
        for (i, j) in voxcap_core::skeleton::Joint::ALL.iter().enumerate() {
            joints.set(
                *j,
                glam::DVec3::new(i as f64, 2.0 * i as f64, 1000.0 + 10.0 * i as f64),
            );
        }
        let p = Pose {
            pulse,
            t_us: pulse as i64 * 33_333,
            joints,
            angles: Default::default(),
            fitness: Default::default(),
            cameras: vec!["cam00".into()],
            lost: false,
            latency_ms: None,
        };
        serde_json::to_string(&p).unwrap() + "\n"
    }

    fn write(text: &str) -> (tempfile::TempDir, PathBuf) {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("poses.jsonl");
        std::fs::write(&p, text).unwrap();
        (d, p)
    }

    #[test]
    fn bad_lines_are_named_by_file_and_line() {
        let (_d, p) = write(&(pose_line(1) + "{\"pulse\": 2}\n"));
        let e = read_jsonl(&p).unwrap_err().to_string();
        assert!(
            e.contains("poses.jsonl:2: not a pose") && e.contains("missing field"),
            "{e}"
        );
        let (_d, p) = write(&(pose_line(5) + &pose_line(4)));
        let e = read_jsonl(&p).unwrap_err().to_string();
        assert!(e.contains(":2: pulse 4 does not follow pulse 5"), "{e}");
        let (_d, p) = write("\n");
        assert!(
            read_jsonl(&p)
                .unwrap_err()
                .to_string()
                .ends_with("no poses")
        );
    }

    #[test]
    fn gaps_are_counted_and_rate_follows_the_exposures() {
        let (d, p) = write(&(pose_line(10) + &pose_line(11) + &pose_line(14)));
        for f in [FileFormat::Bvh, FileFormat::C3d, FileFormat::Trc] {
            let s = export(&p, f, &d.path().join("out")).unwrap();
            assert_eq!((s.frames, s.gaps), (5, 2));
            assert!((s.rate_hz - 30.0).abs() < 0.01, "{}", s.rate_hz);
        }
    }

    proptest! {
        #[test]
        fn arbitrary_files_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
            let d = tempfile::tempdir().unwrap();
            let p = d.path().join("x.jsonl");
            std::fs::write(&p, &bytes).unwrap();
            if let Err(e) = read_jsonl(&p) {
                prop_assert!(e.to_string().contains("x.jsonl"));
            }
        }
    }
}
