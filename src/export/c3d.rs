//! C3D writer: joint centres as 3-D points, the biomechanics interchange
//! format (c3d.org).
//!
//! Layout: a 512-byte header block, the parameter section from block 2, then
//! the data from the first block after it. Intel byte order (processor type
//! 84), floating-point data (`POINT:SCALE = −1`), one point per joint,
//! labelled with the joint names, in millimetres in the world frame (Z up).
//! Each point of each frame is X, Y, Z and a fourth word: 0 for a measured
//! point, −1 for a gap (a pulse without a pose). Frame counts are patched
//! when the writer finishes; C3D's 16-bit frame counters cap a file at
//! 65535 frames (36 min at 30 Hz).

use super::{FrameWriter, Header};
use std::io::{BufWriter, Seek, SeekFrom, Write};
use voxcap_core::skeleton::{JOINT_COUNT, Joint, JointPositions};

const BLOCK: usize = 512;
const MAX_FRAMES: u64 = 65535;

/// One parameter's value.
enum Value {
    I16(Vec<i16>),
    F32(Vec<f32>),
    /// Strings padded to one length: dims `[len, count]` (or `[len]` for one).
    Chars(Vec<String>),
}

struct Parameters {
    bytes: Vec<u8>,
    /// Byte offset (within the section) of POINT:FRAMES's value.
    frames_at: Option<usize>,
}

impl Parameters {
    fn new() -> Self {
        // Parameter-section header: first-byte pointer, key 0x50, block count
        // (patched), processor type 84 (Intel).
        Self {
            bytes: vec![1, 0x50, 0, 84],
            frames_at: None,
        }
    }

    fn group(&mut self, id: i8, name: &str, description: &str) {
        self.bytes.push(name.len() as u8);
        self.bytes.push((-id) as u8);
        self.bytes.extend_from_slice(name.as_bytes());
        let next = 2 + 1 + description.len();
        self.bytes.extend_from_slice(&(next as i16).to_le_bytes());
        self.bytes.push(description.len() as u8);
        self.bytes.extend_from_slice(description.as_bytes());
    }

    fn param(&mut self, group: i8, name: &str, value: Value, description: &str) {
        self.bytes.push(name.len() as u8);
        self.bytes.push(group as u8);
        self.bytes.extend_from_slice(name.as_bytes());
        let (kind, dims, data): (i8, Vec<u8>, Vec<u8>) = match &value {
            Value::I16(v) => (
                2,
                dims_of(v.len()),
                v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            ),
            Value::F32(v) => (
                4,
                dims_of(v.len()),
                v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            ),
            Value::Chars(v) => {
                let len = v.iter().map(|s| s.len()).max().unwrap_or(0).max(1);
                let mut data = Vec::new();
                for s in v {
                    data.extend_from_slice(s.as_bytes());
                    data.resize(data.len() + len - s.len(), b' ');
                }
                let dims = if v.len() == 1 {
                    vec![len as u8]
                } else {
                    vec![len as u8, v.len() as u8]
                };
                (-1, dims, data)
            }
        };
        let next = 2 + 1 + 1 + dims.len() + data.len() + 1 + description.len();
        self.bytes.extend_from_slice(&(next as i16).to_le_bytes());
        self.bytes.push(kind as u8);
        self.bytes.push(dims.len() as u8);
        self.bytes.extend_from_slice(&dims);
        if group == 1 && name == "FRAMES" {
            self.frames_at = Some(self.bytes.len());
        }
        self.bytes.extend_from_slice(&data);
        self.bytes.push(description.len() as u8);
        self.bytes.extend_from_slice(description.as_bytes());
    }

    /// Ends the section (a zero "next" pointer and name length) and pads it to blocks.
    fn finish(mut self) -> (Vec<u8>, usize) {
        self.bytes.extend_from_slice(&[0, 0, 0, 0]);
        let blocks = self.bytes.len().div_ceil(BLOCK);
        self.bytes.resize(blocks * BLOCK, 0);
        self.bytes[2] = blocks as u8;
        (self.bytes, self.frames_at.expect("POINT:FRAMES written"))
    }
}

/// A scalar is stored with no dimensions; a list with one.
fn dims_of(n: usize) -> Vec<u8> {
    if n == 1 { vec![] } else { vec![n as u8] }
}

pub struct C3dWriter {
    out: BufWriter<std::fs::File>,
    frames: u64,
    /// File offsets of the header's last-frame word and POINT:FRAMES's value.
    patch_at: [u64; 2],
}

impl C3dWriter {
    pub fn new(file: std::fs::File, header: &Header) -> std::io::Result<Self> {
        let rate = header.rate_hz as f32;
        let labels: Vec<String> = Joint::ALL.iter().map(|j| j.name().to_uppercase()).collect();
        let descriptions: Vec<String> = Joint::ALL
            .iter()
            .map(|j| format!("{} joint centre", j.name()))
            .collect();
        // The data start block depends on the parameter section's size, which
        // does not depend on the value: write it once to measure, once for real.
        let build = |data_start: i16| {
            let mut p = Parameters::new();
            p.group(1, "POINT", "3-D point parameters");
            p.param(
                1,
                "USED",
                Value::I16(vec![JOINT_COUNT as i16]),
                "number of points",
            );
            p.param(
                1,
                "SCALE",
                Value::F32(vec![-1.0]),
                "negative: floating-point data",
            );
            p.param(1, "RATE", Value::F32(vec![rate]), "frames per second");
            p.param(
                1,
                "DATA_START",
                Value::I16(vec![data_start]),
                "first data block",
            );
            p.param(1, "FRAMES", Value::I16(vec![0]), "number of frames");
            p.param(1, "LABELS", Value::Chars(labels.clone()), "point labels");
            p.param(
                1,
                "DESCRIPTIONS",
                Value::Chars(descriptions.clone()),
                "point descriptions",
            );
            p.param(1, "UNITS", Value::Chars(vec!["mm".into()]), "length unit");
            p.group(2, "ANALOG", "analog parameters");
            p.param(2, "USED", Value::I16(vec![0]), "number of analog channels");
            p.param(
                2,
                "RATE",
                Value::F32(vec![rate]),
                "analog samples per second",
            );
            p.group(3, "MANUFACTURER", "who wrote the file");
            p.param(3, "COMPANY", Value::Chars(vec!["voxcap".into()]), "");
            p.param(
                3,
                "SOFTWARE",
                Value::Chars(vec![format!("voxcap {}", env!("CARGO_PKG_VERSION"))]),
                "",
            );
            p.finish()
        };
        let (probe, _) = build(0);
        let data_start = (2 + probe.len() / BLOCK) as i16;
        let (params, frames_at) = build(data_start);

        let mut head = [0u8; BLOCK];
        let mut word =
            |w: usize, v: u16| head[2 * (w - 1)..2 * w].copy_from_slice(&v.to_le_bytes());
        word(1, u16::from_le_bytes([2, 0x50]));
        word(2, JOINT_COUNT as u16);
        word(3, 0); // analog measurements per frame
        word(4, 1); // first frame
        word(5, 0); // last frame (patched)
        word(6, 0); // maximum interpolation gap
        word(9, data_start as u16);
        word(10, 0); // analog samples per frame
        head[12..16].copy_from_slice(&(-1.0f32).to_le_bytes());
        head[20..24].copy_from_slice(&rate.to_le_bytes());

        let mut out = BufWriter::new(file);
        out.write_all(&head)?;
        out.write_all(&params)?;
        Ok(Self {
            out,
            frames: 0,
            patch_at: [8, (BLOCK + frames_at) as u64],
        })
    }
}

impl FrameWriter for C3dWriter {
    fn frame(&mut self, joints: Option<&JointPositions>) -> std::io::Result<()> {
        if self.frames >= MAX_FRAMES {
            return Err(std::io::Error::other(format!(
                "C3D holds at most {MAX_FRAMES} frames"
            )));
        }
        let mut buf = [0u8; JOINT_COUNT * 16];
        for (j, chunk) in Joint::ALL.iter().zip(buf.chunks_exact_mut(16)) {
            let (v, r) = match joints {
                Some(p) => (p.get(*j).as_vec3().to_array(), 0.0f32),
                None => ([0.0; 3], -1.0),
            };
            for (k, x) in v.iter().chain(std::iter::once(&r)).enumerate() {
                chunk[4 * k..4 * k + 4].copy_from_slice(&x.to_le_bytes());
            }
        }
        self.out.write_all(&buf)?;
        self.frames += 1;
        Ok(())
    }

    fn finish(&mut self) -> std::io::Result<()> {
        // Pad the data to whole blocks, as readers expect.
        let len = self.frames * (JOINT_COUNT as u64 * 16);
        let pad = (BLOCK as u64 - len % BLOCK as u64) % BLOCK as u64;
        self.out.write_all(&vec![0u8; pad as usize])?;
        self.out.flush()?;
        let f = self.out.get_mut();
        let n = self.frames as u16;
        for at in self.patch_at {
            f.seek(SeekFrom::Start(at))?;
            f.write_all(&n.to_le_bytes())?;
        }
        f.seek(SeekFrom::End(0))?;
        f.sync_data()
    }
}
