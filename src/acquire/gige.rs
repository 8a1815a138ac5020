//! GigE Vision cameras through Aravis (feature `gige`).
//!
//! Opens the camera by its Aravis id (`Aravis-Fake-VXC01`), serial number
//! or IP address; sets Mono8, the rig's size, exposure, gain and packet size;
//! arms the trigger (`TriggerMode On` with the configured `TriggerSource`,
//! e.g. `Line0` for a trigger wire or `Software`) or free-runs; streams into
//! a fixed set of Aravis buffers, copying each completed frame into the
//! camera's pool. Incomplete buffers (lost packets) are counted and dropped.
//! A camera whose control channel is lost (its heartbeat failed: unplugged,
//! powered off) reports an error; the camera task reopens it with backoff,
//! so it comes back by itself.

use super::{CameraCounters, CameraError, CameraSource, DropReason, Frame, FramePool};
use crate::clock::now_us;
use aravis::prelude::*;
use aravis::{Buffer, BufferStatus, Camera, Stream};
use gio::prelude::*;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Settings of one GigE camera.
#[derive(Clone, Debug)]
pub struct GigeSettings {
    pub id: String,
    pub index: u16,
    /// Aravis device id, serial number or IP address.
    pub device_id: String,
    pub width: u32,
    pub height: u32,
    /// `None`: free-running.
    pub trigger_source: Option<String>,
    pub exposure_us: Option<f64>,
    pub gain: Option<f64>,
    pub packet_size: Option<u32>,
    /// Aravis stream buffers.
    pub stream_buffers: usize,
}

pub struct GigeCamera {
    s: GigeSettings,
    cam: Option<Camera>,
    stream: Option<Stream>,
    lost: Arc<AtomicBool>,
    last_frame_id: Option<u64>,
    block_ids: super::convert::BlockIdUnwrap,
    /// Incomplete buffers since the last complete one.
    incomplete_since_last: u64,
}

impl GigeCamera {
    pub fn new(s: GigeSettings) -> Self {
        Self {
            s,
            cam: None,
            stream: None,
            lost: Arc::new(AtomicBool::new(false)),
            last_frame_id: None,
            block_ids: Default::default(),
            incomplete_since_last: 0,
        }
    }

    fn err(&self, what: &str, e: impl std::fmt::Display) -> CameraError {
        CameraError::Open {
            camera: self.s.id.clone(),
            reason: format!("{what}: {e}"),
        }
    }
}

/// Aravis must be initialised once per process before any camera is opened.
fn aravis_token() {
    static INIT: std::sync::Once = std::sync::Once::new();
    INIT.call_once(|| {
        let _ = aravis::Aravis::initialize();
    });
}

impl CameraSource for GigeCamera {
    fn id(&self) -> &str {
        &self.s.id
    }

    fn open(&mut self) -> Result<(), CameraError> {
        aravis_token();
        self.close();
        let cam = Camera::new(Some(&self.s.device_id))
            .map_err(|e| self.err(&format!("no camera {:?}", self.s.device_id), e))?;
        cam.set_region(0, 0, self.s.width as i32, self.s.height as i32)
            .map_err(|e| self.err("setting the size", e))?;
        cam.set_pixel_format(aravis::PixelFormat::MONO_8)
            .map_err(|e| self.err("setting Mono8", e))?;
        if let Some(x) = self.s.exposure_us {
            cam.set_exposure_time(x)
                .map_err(|e| self.err("setting the exposure", e))?;
        }
        if let Some(g) = self.s.gain {
            cam.set_gain(g)
                .map_err(|e| self.err("setting the gain", e))?;
        }
        match &self.s.trigger_source {
            Some(src) => cam
                .set_trigger(src)
                .map_err(|e| self.err(&format!("arming trigger source {src:?}"), e))?,
            None => cam
                .clear_triggers()
                .map_err(|e| self.err("disarming the trigger", e))?,
        }
        cam.set_acquisition_mode(aravis::AcquisitionMode::Continuous)
            .map_err(|e| self.err("setting continuous acquisition", e))?;
        if let Some(p) = self.s.packet_size {
            cam.gv_set_packet_size(p as i32)
                .map_err(|e| self.err("setting the packet size", e))?;
        }
        // Packet sockets (the fast receive path) need CAP_NET_RAW and do not see loopback traffic.
        let loopback = cam
            .device()
            .and_then(|d| d.downcast::<aravis::GvDevice>().ok())
            .and_then(|d| d.device_address())
            .and_then(|a| a.downcast::<gio::InetSocketAddress>().ok())
            .map(|a| a.address().is_loopback())
            .unwrap_or(false);
        if loopback || std::env::var_os("VOXCAP_GIGE_NO_PACKET_SOCKET").is_some() {
            cam.gv_set_stream_options(aravis::GvStreamOption::PACKET_SOCKET_DISABLED);
        }
        let payload = cam
            .payload()
            .map_err(|e| self.err("reading the payload size", e))? as usize;
        let stream = cam
            .create_stream()
            .map_err(|e| self.err("creating the stream", e))?;
        for _ in 0..self.s.stream_buffers.max(2) {
            stream.push_buffer(Buffer::new_allocate(payload));
        }
        self.lost.store(false, Ordering::Relaxed);
        if let Some(dev) = cam.device() {
            let lost = self.lost.clone();
            dev.connect_control_lost(move |_| lost.store(true, Ordering::Relaxed));
        }
        cam.start_acquisition()
            .map_err(|e| self.err("starting the acquisition", e))?;
        self.cam = Some(cam);
        self.stream = Some(stream);
        self.last_frame_id = None;
        self.block_ids.reset();
        self.incomplete_since_last = 0;
        Ok(())
    }

    fn next_frame(
        &mut self,
        pool: &Arc<FramePool>,
        timeout: Duration,
        counters: &CameraCounters,
        logged: &mut super::DropLog,
    ) -> Result<Option<Frame>, CameraError> {
        if self.lost.load(Ordering::Relaxed) {
            return Err(CameraError::Failed {
                camera: self.s.id.clone(),
                reason: "control channel lost (camera gone or heartbeat failed)".into(),
            });
        }
        let Some(stream) = &self.stream else {
            return Ok(None);
        };
        let Some(buf) = stream.timeout_pop_buffer(timeout.as_micros() as u64) else {
            return Ok(None);
        };
        let arrival = now_us();
        let status = buf.status();
        let result = if status != BufferStatus::Success {
            // (An incomplete buffer's block id is not trusted: it may be 0.)
            tracing::debug!(camera = %self.s.id, ?status, "incomplete buffer");
            counters.dropped(&self.s.id, DropReason::Incomplete, logged);
            self.incomplete_since_last += 1;
            None
        } else {
            // Block ids the camera used that reached us as no buffer at all (a
            // lost leader packet loses the whole frame): packet loss too.
            let id = self.block_ids.push(buf.frame_id());
            if let Some(last) = self.last_frame_id
                && id > last + 1
                && id - last < 1 << 16
            {
                let unseen = (id - last - 1).saturating_sub(self.incomplete_since_last);
                for _ in 0..unseen {
                    counters.dropped(&self.s.id, DropReason::Incomplete, logged);
                }
            }
            self.last_frame_id = Some(id);
            self.incomplete_since_last = 0;
            let (ptr, len) = buf.data();
            let want = (self.s.width * self.s.height) as usize;
            if len < want
                || buf.image_width() as u32 != self.s.width
                || buf.image_height() as u32 != self.s.height
            {
                counters.dropped(&self.s.id, DropReason::BadFrame, logged);
                None
            } else if let Some(mut px) = pool.take() {
                // SAFETY: `buf.data()` points at the buffer's `len` bytes, owned by
                // `buf`, which is alive and not written by Aravis until it is pushed
                // back to the stream below; `want <= len` was checked above.
                let data = unsafe { std::slice::from_raw_parts(ptr as *const u8, want) };
                px.copy_from_slice(data);
                Some(Frame {
                    camera: self.s.index,
                    frame_counter: id,
                    camera_timestamp_us: (buf.timestamp() / 1000) as i64,
                    arrival_us: arrival,
                    width: self.s.width,
                    height: self.s.height,
                    pixels: px,
                })
            } else {
                counters.dropped(&self.s.id, DropReason::NoBuffer, logged);
                None
            }
        };
        stream.push_buffer(buf);
        Ok(result)
    }

    fn close(&mut self) {
        if let Some(stream) = &self.stream {
            let (completed, failures, underruns) = stream.statistics();
            tracing::info!(camera = %self.s.id, completed, failures, underruns, "GigE stream closed");
        }
        if let Some(cam) = self.cam.take() {
            let _ = cam.stop_acquisition();
        }
        self.stream = None;
    }

    fn frame_bytes(&self) -> usize {
        (self.s.width * self.s.height) as usize
    }

    fn software_trigger(&mut self) -> Result<(), CameraError> {
        if let Some(cam) = &self.cam {
            cam.software_trigger().map_err(|e| CameraError::Failed {
                camera: self.s.id.clone(),
                reason: format!("software trigger: {e}"),
            })?;
        }
        Ok(())
    }
}
