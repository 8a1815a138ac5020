//! Acquisition: one task per camera delivering pooled mono8 frames with the
//! camera's own frame counter and timestamp and the host arrival time.
//!
//! Every backend implements [`CameraSource`]: `sim` (virtual cameras
//! rendering the simulated room on each pulse of the trigger wire), `gige`
//! (GigE Vision through Aravis, feature `gige`), `v4l2` (feature `v4l2`).
//! [`spawn`] runs a source on a blocking task of the tokio runtime: it opens
//! the camera, forwards frames into a bounded channel towards the sync
//! barrier (a full channel drops the frame and counts it), and reopens the
//! camera with backoff when it fails or disappears.
//!
//! Frames live in a [`FramePool`] per camera: buffers are allocated once and
//! return to the pool when the last stage drops the frame. A camera with no
//! free buffer drops the frame (counted): a slow consumer never makes
//! acquisition allocate or block.

pub mod convert;
#[cfg(feature = "gige")]
pub mod gige;
pub mod replay;
pub mod sim;
pub mod v4l2;

use crossbeam_channel::{Receiver, Sender, TrySendError};
use serde::Serialize;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

/// A fixed set of frame buffers.
pub struct FramePool {
    free_tx: Sender<Vec<u8>>,
    free_rx: Receiver<Vec<u8>>,
    pub size: usize,
}

impl FramePool {
    /// `count` buffers of `size` bytes, allocated now.
    pub fn new(count: usize, size: usize) -> Arc<FramePool> {
        let (free_tx, free_rx) = crossbeam_channel::bounded(count.max(1));
        for _ in 0..count.max(1) {
            let _ = free_tx.try_send(vec![0u8; size]);
        }
        Arc::new(FramePool {
            free_tx,
            free_rx,
            size,
        })
    }

    /// A free buffer, or `None` when every buffer is in flight.
    pub fn take(self: &Arc<Self>) -> Option<PooledBuf> {
        self.free_rx.try_recv().ok().map(|buf| PooledBuf {
            buf,
            pool: self.clone(),
        })
    }

    pub fn free(&self) -> usize {
        self.free_rx.len()
    }
}

/// A buffer that goes back to its pool when dropped.
pub struct PooledBuf {
    buf: Vec<u8>,
    pool: Arc<FramePool>,
}

impl std::ops::Deref for PooledBuf {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        &self.buf
    }
}

impl std::ops::DerefMut for PooledBuf {
    fn deref_mut(&mut self) -> &mut [u8] {
        &mut self.buf
    }
}

impl Drop for PooledBuf {
    fn drop(&mut self) {
        let buf = std::mem::take(&mut self.buf);
        if buf.len() == self.pool.size {
            let _ = self.pool.free_tx.try_send(buf);
        }
    }
}

/// One frame, as a camera delivered it.
pub struct Frame {
    /// Index of the camera in the rig.
    pub camera: u16,
    /// The camera's own frame counter (unwrapped).
    pub frame_counter: u64,
    /// The camera's timestamp of the exposure, µs on its own clock.
    pub camera_timestamp_us: i64,
    /// Host time the frame arrived, µs (`clock::now_us`).
    pub arrival_us: u64,
    pub width: u32,
    pub height: u32,
    pub pixels: PooledBuf,
}

/// Why a frame was dropped before the barrier.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DropReason {
    /// The camera's frame pool was empty (frames are held downstream).
    NoBuffer,
    /// The channel to the barrier was full.
    QueueFull,
    /// Incomplete buffer (GigE packets lost).
    Incomplete,
    /// Wrong size or pixel format.
    BadFrame,
    /// A trigger the camera could not take (a virtual camera with
    /// [`sim::TriggerLine::DEPTH`] edges waiting): no frame was made.
    MissedTrigger,
}

impl DropReason {
    /// Every reason, in the order of [`DropReason::index`].
    pub const ALL: [DropReason; 5] = [
        DropReason::NoBuffer,
        DropReason::QueueFull,
        DropReason::Incomplete,
        DropReason::BadFrame,
        DropReason::MissedTrigger,
    ];
    pub const COUNT: usize = Self::ALL.len();

    /// This reason's place in a [`DropLog`].
    pub fn index(self) -> usize {
        self as usize
    }
}

/// Which drop reasons a camera has logged (each is logged once).
pub type DropLog = [bool; DropReason::COUNT];

/// Per-camera counters.
#[derive(Debug, Default)]
pub struct CameraCounters {
    pub frames: AtomicU64,
    pub no_buffer: AtomicU64,
    pub queue_full: AtomicU64,
    pub incomplete: AtomicU64,
    pub bad_frames: AtomicU64,
    pub missed_triggers: AtomicU64,
    pub opens: AtomicU64,
    pub failures: AtomicU64,
    pub connected: AtomicBool,
}

#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct CameraCounts {
    pub frames: u64,
    pub no_buffer: u64,
    pub queue_full: u64,
    pub incomplete: u64,
    pub bad_frames: u64,
    pub missed_triggers: u64,
    pub opens: u64,
    pub failures: u64,
    pub connected: bool,
}

impl CameraCounters {
    pub fn snapshot(&self) -> CameraCounts {
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        CameraCounts {
            frames: g(&self.frames),
            no_buffer: g(&self.no_buffer),
            queue_full: g(&self.queue_full),
            incomplete: g(&self.incomplete),
            bad_frames: g(&self.bad_frames),
            missed_triggers: g(&self.missed_triggers),
            opens: g(&self.opens),
            failures: g(&self.failures),
            connected: self.connected.load(Ordering::Relaxed),
        }
    }

    /// Counts a drop; logs the first of each reason for this camera.
    pub fn dropped(&self, camera: &str, reason: DropReason, logged: &mut DropLog) {
        self.dropped_n(camera, reason, 1, logged);
    }

    /// Counts `n` drops of one reason at once (a backlog found in one
    /// look); logs as [`Self::dropped`] does, and does nothing for 0.
    pub fn dropped_n(&self, camera: &str, reason: DropReason, n: u64, logged: &mut DropLog) {
        if n == 0 {
            return;
        }
        let c = match reason {
            DropReason::NoBuffer => &self.no_buffer,
            DropReason::QueueFull => &self.queue_full,
            DropReason::Incomplete => &self.incomplete,
            DropReason::BadFrame => &self.bad_frames,
            DropReason::MissedTrigger => &self.missed_triggers,
        };
        c.fetch_add(n, Ordering::Relaxed);
        if !logged[reason.index()] {
            logged[reason.index()] = true;
            tracing::warn!(
                camera,
                ?reason,
                "frame dropped (further drops of this kind are counted, not logged)"
            );
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    #[error("camera {camera}: cannot open: {reason}")]
    Open { camera: String, reason: String },
    #[error("camera {camera}: {reason}")]
    Failed { camera: String, reason: String },
    #[error(
        "camera {camera}: backend `{backend}` is not built in (rebuild with `--features {backend}`)"
    )]
    NotBuilt {
        camera: String,
        backend: &'static str,
    },
}

/// What a camera backend does. Calls come from one thread (the camera's
/// task); `next_frame` blocks at most `timeout`.
pub trait CameraSource: Send {
    fn id(&self) -> &str;
    /// Opens (or reopens) the device and starts streaming.
    fn open(&mut self) -> Result<(), CameraError>;
    /// The next frame, `Ok(None)` when none came within `timeout`. A
    /// returned error closes the camera; the task reopens it with backoff.
    fn next_frame(
        &mut self,
        pool: &Arc<FramePool>,
        timeout: Duration,
        counters: &CameraCounters,
        logged: &mut DropLog,
    ) -> Result<Option<Frame>, CameraError>;
    /// Stops streaming and releases the device.
    fn close(&mut self);
    /// Bytes per frame (for the pool).
    fn frame_bytes(&self) -> usize;
    /// Fires a software trigger (trigger mode `software`); cameras on a
    /// trigger wire ignore it.
    fn software_trigger(&mut self) -> Result<(), CameraError> {
        Ok(())
    }
}

/// A running camera task.
pub struct CameraTask {
    pub id: String,
    pub counters: Arc<CameraCounters>,
    pub pool: Arc<FramePool>,
    stop: Arc<AtomicBool>,
    handle: Option<tokio::task::JoinHandle<()>>,
    /// Software triggers for this camera (trigger mode `software`).
    pub trigger: Sender<()>,
}

impl CameraTask {
    pub fn stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
    }

    pub async fn join(mut self) {
        self.stop();
        if let Some(h) = self.handle.take() {
            let _ = h.await;
        }
    }
}

/// Runs `source` on a blocking task of `rt`, sending frames to `out`.
pub fn spawn(
    rt: &tokio::runtime::Handle,
    mut source: Box<dyn CameraSource>,
    buffers: usize,
    out: Sender<Frame>,
) -> CameraTask {
    let id = source.id().to_string();
    let counters = Arc::new(CameraCounters::default());
    let pool = FramePool::new(buffers, source.frame_bytes());
    let stop = Arc::new(AtomicBool::new(false));
    let (trig_tx, trig_rx) = crossbeam_channel::bounded::<()>(4);
    let (c2, p2, s2, id2) = (counters.clone(), pool.clone(), stop.clone(), id.clone());
    let handle = rt.spawn_blocking(move || {
        let mut logged: DropLog = [false; DropReason::COUNT];
        let mut backoff = Duration::from_millis(100);
        let mut failure_logged = false;
        while !s2.load(Ordering::Relaxed) {
            match source.open() {
                Ok(()) => {
                    c2.opens.fetch_add(1, Ordering::Relaxed);
                    c2.connected.store(true, Ordering::Relaxed);
                    if failure_logged {
                        tracing::info!(camera = %id2, "camera back");
                    } else {
                        tracing::info!(camera = %id2, "camera open and acquiring");
                    }
                    failure_logged = false;
                    backoff = Duration::from_millis(100);
                }
                Err(e) => {
                    c2.failures.fetch_add(1, Ordering::Relaxed);
                    if !failure_logged {
                        tracing::warn!(camera = %id2, error = %e, "camera unavailable; retrying with backoff");
                        failure_logged = true;
                    }
                    std::thread::sleep(backoff);
                    backoff = (backoff * 2).min(Duration::from_secs(2));
                    continue;
                }
            }
            while !s2.load(Ordering::Relaxed) {
                while trig_rx.try_recv().is_ok() {
                    if let Err(e) = source.software_trigger() {
                        tracing::debug!(camera = %id2, error = %e, "software trigger failed");
                    }
                }
                match source.next_frame(&p2, Duration::from_millis(5), &c2, &mut logged) {
                    Ok(Some(f)) => {
                        c2.frames.fetch_add(1, Ordering::Relaxed);
                        match out.try_send(f) {
                            Ok(()) => {}
                            Err(TrySendError::Full(_)) => c2.dropped(&id2, DropReason::QueueFull, &mut logged),
                            Err(TrySendError::Disconnected(_)) => {
                                s2.store(true, Ordering::Relaxed);
                            }
                        }
                    }
                    Ok(None) => {}
                    Err(e) => {
                        c2.failures.fetch_add(1, Ordering::Relaxed);
                        c2.connected.store(false, Ordering::Relaxed);
                        tracing::warn!(camera = %id2, error = %e, "camera lost; reopening");
                        failure_logged = true;
                        source.close();
                        break;
                    }
                }
            }
        }
        source.close();
        c2.connected.store(false, Ordering::Relaxed);
    });
    CameraTask {
        id,
        counters,
        pool,
        stop,
        handle: Some(handle),
        trigger: trig_tx,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_drop_reason_is_logged_once_in_its_own_slot() {
        for (i, r) in DropReason::ALL.into_iter().enumerate() {
            assert_eq!(r.index(), i);
            let counters = CameraCounters::default();
            let mut logged: DropLog = [false; DropReason::COUNT];
            counters.dropped("cam00", r, &mut logged);
            counters.dropped("cam00", r, &mut logged);
            let mut want: DropLog = [false; DropReason::COUNT];
            want[i] = true;
            assert_eq!(logged, want, "{r:?}");
            let c = counters.snapshot();
            let counted = [
                c.no_buffer,
                c.queue_full,
                c.incomplete,
                c.bad_frames,
                c.missed_triggers,
            ];
            assert_eq!(counted.iter().sum::<u64>(), 2, "{r:?}");
            assert_eq!(counted[i], 2, "{r:?}");
        }
    }

    #[test]
    fn a_backlog_of_drops_counts_in_one_call_and_logs_once() {
        let counters = CameraCounters::default();
        let mut logged: DropLog = [false; DropReason::COUNT];
        counters.dropped_n("cam00", DropReason::MissedTrigger, 0, &mut logged);
        assert_eq!(logged, [false; DropReason::COUNT], "no drop, no log");
        assert_eq!(counters.snapshot().missed_triggers, 0);
        counters.dropped_n(
            "cam00",
            DropReason::MissedTrigger,
            5_000_000_000,
            &mut logged,
        );
        counters.dropped("cam00", DropReason::MissedTrigger, &mut logged);
        let i = DropReason::MissedTrigger.index();
        assert!(logged[i]);
        assert_eq!(logged.iter().filter(|l| **l).count(), 1);
        assert_eq!(counters.snapshot().missed_triggers, 5_000_000_001);
    }

    #[test]
    fn pool_recycles_and_runs_dry() {
        let pool = FramePool::new(2, 16);
        let a = pool.take().unwrap();
        let b = pool.take().unwrap();
        assert!(pool.take().is_none(), "two buffers only");
        let pa = a.as_ptr();
        drop(a);
        let c = pool.take().unwrap();
        assert_eq!(c.as_ptr(), pa, "the same allocation comes back");
        drop((b, c));
        assert_eq!(pool.free(), 2);
    }
}
