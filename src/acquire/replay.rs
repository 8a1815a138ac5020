//! Replay: virtual cameras playing back a recorded session behind the same
//! [`CameraSource`] trait as the hardware, so a session goes through the
//! same trigger, barrier and recorder as a live room.
//!
//! Each camera takes the trigger wire (like the simulated cameras): on pulse
//! `p` it delivers its frame of the session's frameset `(p − 1) mod len`
//! (looping), bytes as recorded, or nothing if it was missing from that
//! frameset. Pacing is the trigger's: real time with the software pulser or
//! a triggerbox. Recording a replay reproduces the session's frames byte
//! for byte (`tests/record.rs`).

use super::sim::TriggerLine;
use super::{CameraCounters, CameraError, CameraSource, DropLog, DropReason, Frame, FramePool};
use crate::clock::now_us;
use std::sync::Arc;
use std::time::Duration;
use voxcap_core::session::SessionReader;

pub struct ReplayCamera {
    id: String,
    index: u16,
    reader: Arc<SessionReader>,
    edges: TriggerLine,
    counter: u64,
    width: u32,
    height: u32,
    scratch: Vec<u8>,
    decoded: Vec<u8>,
}

impl ReplayCamera {
    pub fn new(reader: Arc<SessionReader>, index: usize, edges: TriggerLine) -> Self {
        let cam = &reader.rig().cameras[index];
        ReplayCamera {
            id: cam.id.clone(),
            index: index as u16,
            width: cam.width(),
            height: cam.height(),
            reader,
            edges,
            counter: 0,
            scratch: Vec::new(),
            decoded: Vec::new(),
        }
    }
}

impl CameraSource for ReplayCamera {
    fn id(&self) -> &str {
        &self.id
    }

    fn open(&mut self) -> Result<(), CameraError> {
        if self.reader.is_empty() {
            return Err(CameraError::Open {
                camera: self.id.clone(),
                reason: format!(
                    "{}: the session holds no framesets",
                    self.reader.dir().display()
                ),
            });
        }
        self.edges.open();
        Ok(())
    }

    fn next_frame(
        &mut self,
        pool: &Arc<FramePool>,
        timeout: Duration,
        counters: &CameraCounters,
        logged: &mut DropLog,
    ) -> Result<Option<Frame>, CameraError> {
        let Some((pulse, fired_us)) = self.edges.next(&self.id, timeout, counters, logged) else {
            return Ok(None);
        };
        self.counter += 1;
        let i = (pulse.max(1) as usize - 1) % self.reader.len();
        let present = self
            .reader
            .read_frame(i, self.index, &mut self.scratch, &mut self.decoded)
            .map_err(|e| CameraError::Failed {
                camera: self.id.clone(),
                reason: e.to_string(),
            })?;
        if !present {
            return Ok(None);
        }
        let Some(mut buf) = pool.take() else {
            counters.dropped(&self.id, DropReason::NoBuffer, logged);
            return Ok(None);
        };
        if self.decoded.len() != buf.len() {
            counters.dropped(&self.id, DropReason::BadFrame, logged);
            return Ok(None);
        }
        buf.copy_from_slice(&self.decoded);
        Ok(Some(Frame {
            camera: self.index,
            frame_counter: self.counter,
            camera_timestamp_us: fired_us as i64,
            arrival_us: now_us(),
            width: self.width,
            height: self.height,
            pixels: buf,
        }))
    }

    fn close(&mut self) {}

    fn frame_bytes(&self) -> usize {
        (self.width * self.height) as usize
    }
}
