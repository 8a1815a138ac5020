//! TRC writer: OpenSim's tab-separated marker-trajectory format.
//!
//! Five header lines (`PathFileType 4 (X/Y/Z) NAME`; the names
//! `DataRate CameraRate NumFrames NumMarkers Units OrigDataRate
//! OrigDataStartFrame OrigNumFrames` and their values; the marker names,
//! each over three columns; `X1 Y1 Z1 …`; a blank line), then one row per
//! frame: frame number (from 1), time (s) and X Y Z per marker. One marker
//! per joint, in millimetres, in OpenSim's axes (Y up):
//! `(x, y, z)_trc = (x, z, −y)_world`. A gap frame has empty cells.

use super::{FrameWriter, Header};
use std::io::{BufWriter, Seek, SeekFrom, Write};
use voxcap_core::skeleton::{JOINT_COUNT, Joint, JointPositions};

pub struct TrcWriter {
    out: BufWriter<std::fs::File>,
    rate_hz: f64,
    /// Byte offsets of the two frame counts in the third line.
    counts_at: [u64; 2],
    frames: u64,
}

const COUNT_WIDTH: usize = 10;

impl TrcWriter {
    pub fn new(file: std::fs::File, header: &Header) -> std::io::Result<Self> {
        let rate = format!("{:.2}", header.rate_hz);
        let mut s = format!("PathFileType\t4\t(X/Y/Z)\t{}\n", header.name);
        s.push_str("DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n");
        s.push_str(&format!("{rate}\t{rate}\t"));
        let first = s.len() as u64;
        s.push_str(&format!(
            "{:<COUNT_WIDTH$}\t{JOINT_COUNT}\tmm\t{rate}\t1\t",
            0
        ));
        let second = s.len() as u64;
        s.push_str(&format!("{:<COUNT_WIDTH$}\n", 0));
        s.push_str("Frame#\tTime");
        for j in Joint::ALL {
            s.push_str(&format!("\t{}\t\t", j.name()));
        }
        s.push_str("\n\t");
        for k in 1..=JOINT_COUNT {
            s.push_str(&format!("\tX{k}\tY{k}\tZ{k}"));
        }
        s.push_str("\n\n");
        let mut out = BufWriter::new(file);
        out.write_all(s.as_bytes())?;
        Ok(Self {
            out,
            rate_hz: header.rate_hz,
            counts_at: [first, second],
            frames: 0,
        })
    }
}

impl FrameWriter for TrcWriter {
    fn frame(&mut self, joints: Option<&JointPositions>) -> std::io::Result<()> {
        let mut row = format!(
            "{}\t{}",
            self.frames + 1,
            super::fmt_f(self.frames as f64 / self.rate_hz)
        );
        for j in Joint::ALL {
            match joints {
                Some(p) => {
                    let v = p.get(j);
                    row.push_str(&format!("\t{:.3}\t{:.3}\t{:.3}", v.x, v.z, -v.y));
                }
                None => row.push_str("\t\t\t"),
            }
        }
        row.push('\n');
        self.out.write_all(row.as_bytes())?;
        self.frames += 1;
        Ok(())
    }

    fn finish(&mut self) -> std::io::Result<()> {
        self.out.flush()?;
        let f = self.out.get_mut();
        for at in self.counts_at {
            f.seek(SeekFrom::Start(at))?;
            f.write_all(format!("{:<COUNT_WIDTH$}", self.frames).as_bytes())?;
        }
        f.seek(SeekFrom::End(0))?;
        f.sync_data()
    }
}
