//! The capture half of the daemon, assembled from a config: the trigger
//! (triggerbox link, software pulser, or none when free-running), one
//! acquisition task per camera, and the sync barrier on a thread of its own,
//! whose framesets go into a bounded queue that drops the oldest when its
//! consumer falls behind (counted), so acquisition never waits.

use crate::acquire::sim::{Scene, TriggerLine, VirtualCamera, WireListener};
use crate::acquire::{self, CameraSource, CameraTask, Frame};
use crate::clock::now_us;
use crate::sync::{BarrierSettings, ClockView, FrameSet, FreeRunGrouper, PulseBarrier, SyncStats};
use crate::trigger::clock::ClockFit;
use crate::trigger::link::{self, ArmGate, LinkCounters, LinkSettings, LinkStatus};
use crossbeam_channel::{Receiver, Sender};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use voxcap_core::config::{Backend, Config, TriggerMode};

/// A running capture.
pub struct Capture {
    pub cameras: Vec<CameraTask>,
    /// Complete and incomplete framesets, oldest first.
    pub framesets: Receiver<FrameSet>,
    pub link: tokio::sync::watch::Receiver<LinkStatus>,
    pub link_counters: Arc<LinkCounters>,
    pub sync: Arc<Mutex<SyncStats>>,
    /// Framesets dropped because the consumer fell behind.
    pub dropped_framesets: Arc<AtomicU64>,
    /// Virtual cameras' unplug switches (fault tests), by rig index.
    pub unplug: Vec<Option<Arc<AtomicBool>>>,
    /// The simulated scene, when the cameras are virtual.
    pub scene: Option<Arc<Scene>>,
    stop: Arc<AtomicBool>,
    barrier: Option<std::thread::JoinHandle<()>>,
    trigger_stop: Option<tokio::sync::oneshot::Sender<()>>,
    trigger_task: Option<tokio::task::JoinHandle<anyhow::Result<()>>>,
    _wire: Option<WireListener>,
}

fn backend_of(cfg: &Config, id: &str) -> Backend {
    cfg.raw
        .acquisition
        .cameras
        .iter()
        .find(|c| c.id == id)
        .and_then(|c| c.backend)
        .unwrap_or(cfg.raw.acquisition.backend)
}

impl Capture {
    /// Starts everything on `rt`.
    pub fn start(cfg: &Config, rt: &tokio::runtime::Handle) -> anyhow::Result<Capture> {
        let rig = &cfg.rig;
        let n = rig.cameras.len();
        let mode = cfg.raw.trigger.mode;
        let rate = cfg.raw.trigger.rate_hz.unwrap_or(rig.rate_hz);
        let (frames_tx, frames_rx) = crossbeam_channel::bounded::<Frame>(n * 4);

        // Virtual cameras share one scene and one wire listener.
        let any_sim = rig
            .cameras
            .iter()
            .any(|c| backend_of(cfg, &c.id) == Backend::Sim);
        let sim_cfg = cfg.raw.simulate.clone();
        let scene = if any_sim {
            let s = sim_cfg.as_ref().ok_or_else(|| {
                anyhow::anyhow!(
                    "{}: `sim` cameras need a [simulate] section (motion, …)",
                    cfg.source.display()
                )
            })?;
            let motion = s.motion.clone().unwrap_or_else(|| "builtin:walk".into());
            Some(Arc::new(Scene::new(
                rig,
                &motion,
                &cfg.volume,
                s.background_pulses,
                (s.loop_s, s.tpose_each_pass),
                s.seed,
            )?))
        } else {
            None
        };
        // Replayed cameras share one session reader.
        let replay = match &cfg.raw.acquisition.replay {
            Some(dir)
                if rig
                    .cameras
                    .iter()
                    .any(|c| backend_of(cfg, &c.id) == Backend::Replay) =>
            {
                let r = voxcap_core::session::SessionReader::open(dir)?;
                let cams = &r.rig().cameras;
                let fits = cams.len() == rig.cameras.len()
                    && cams
                        .iter()
                        .zip(&rig.cameras)
                        .all(|(a, b)| (a.width(), a.height()) == (b.width(), b.height()));
                if !fits {
                    anyhow::bail!(
                        "{}: acquisition.replay {}: its {} cameras do not match the config's rig of {} (same count and image sizes needed)",
                        cfg.source.display(),
                        dir.display(),
                        cams.len(),
                        rig.cameras.len()
                    );
                }
                Some(Arc::new(r))
            }
            _ => None,
        };
        let mut edge_txs = Vec::new();
        let mut sources: Vec<Box<dyn CameraSource>> = Vec::new();
        let mut unplug = Vec::new();
        for (i, cam) in rig.cameras.iter().enumerate() {
            let acq = cfg.raw.acquisition.cameras.iter().find(|c| c.id == cam.id);
            match backend_of(cfg, &cam.id) {
                Backend::Sim => {
                    let (tap, line) = TriggerLine::new();
                    edge_txs.push(tap);
                    let v = VirtualCamera::new(scene.clone().expect("made above"), i, line);
                    unplug.push(Some(v.unplugged.clone()));
                    sources.push(Box::new(v));
                }
                Backend::Gige => {
                    unplug.push(None);
                    sources.push(gige_source(cfg, i, acq, mode)?);
                }
                Backend::Replay => {
                    let reader = replay.clone().ok_or_else(|| {
                        anyhow::anyhow!(
                            "{}: camera {}: backend replay needs acquisition.replay",
                            cfg.source.display(),
                            cam.id
                        )
                    })?;
                    let (tap, line) = TriggerLine::new();
                    edge_txs.push(tap);
                    unplug.push(None);
                    sources.push(Box::new(acquire::replay::ReplayCamera::new(
                        reader, i, line,
                    )));
                }
                Backend::V4l2 => {
                    unplug.push(None);
                    sources.push(v4l2_source(cfg, i, acq, mode)?);
                }
            }
        }
        let wire = if edge_txs.is_empty() {
            None
        } else {
            // With a triggerbox the wire comes from outside, at the configured address;
            // in software mode our own pulser drives it, on any free port.
            let bind = match (mode, &sim_cfg) {
                (TriggerMode::Triggerbox, Some(s)) => s.wire,
                _ => std::net::SocketAddr::from(([127, 0, 0, 1], 0)),
            };
            Some(
                WireListener::start(bind, edge_txs)
                    .map_err(|e| anyhow::anyhow!("trigger wire {bind}: {e}"))?,
            )
        };
        let buffers = cfg.raw.acquisition.buffers_per_camera;
        let cameras: Vec<CameraTask> = sources
            .into_iter()
            .map(|s| acquire::spawn(rt, s, buffers, frames_tx.clone()))
            .collect();
        drop(frames_tx);
        // The first pulse waits for every camera to be open and armed.
        let arm_gate = {
            let armed: Vec<(String, Arc<acquire::CameraCounters>)> = cameras
                .iter()
                .map(|c| (c.id.clone(), c.counters.clone()))
                .collect();
            ArmGate {
                unarmed: Arc::new(move || {
                    armed
                        .iter()
                        .filter(|(_, c)| !c.connected.load(Ordering::Relaxed))
                        .map(|(id, _)| id.clone())
                        .collect()
                }),
                timeout: Duration::from_millis(cfg.raw.trigger.arm_wait_ms),
            }
        };

        // Trigger.
        let (status_tx, status_rx) = tokio::sync::watch::channel(LinkStatus::default());
        let counters = Arc::new(LinkCounters::default());
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let trigger_task = match mode {
            TriggerMode::Triggerbox => {
                let mut s = LinkSettings::from_config(&cfg.raw.trigger, rig.rate_hz)
                    .ok_or_else(|| {
                        anyhow::anyhow!(
                            "{}: trigger.device is unset: name the triggerbox's serial device (only `voxcap run` starts the simulated triggerbox by itself)",
                            cfg.source.display()
                        )
                    })?;
                s.arm_gate = Some(arm_gate);
                let c2 = counters.clone();
                Some(rt.spawn(async move {
                    link::run(
                        s,
                        async move {
                            let _ = stop_rx.await;
                        },
                        status_tx,
                        c2,
                    )
                    .await?;
                    Ok(())
                }))
            }
            TriggerMode::Software => {
                let wire_addr = wire.as_ref().map(|w| w.addr);
                let triggers: Vec<Sender<()>> = rig
                    .cameras
                    .iter()
                    .zip(&cameras)
                    .filter(|(c, _)| {
                        !matches!(backend_of(cfg, &c.id), Backend::Sim | Backend::Replay)
                    })
                    .map(|(_, t)| t.trigger.clone())
                    .collect();
                let gap = Duration::from_millis(cfg.raw.trigger.start_gap_ms.min(1000));
                Some(rt.spawn(software_pulser(
                    rate, gap, arm_gate, wire_addr, triggers, status_tx, stop_rx,
                )))
            }
            TriggerMode::FreeRun => {
                drop(stop_rx);
                status_tx.send_modify(|s| {
                    s.running = true;
                    s.rate_hz = Some(rate);
                });
                None
            }
        };

        // Barrier thread.
        let depth = cfg.raw.sync.queue_depth.max(1);
        let (fs_tx, fs_rx) = crossbeam_channel::bounded::<FrameSet>(depth);
        let dropped = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let sync = Arc::new(Mutex::new(SyncStats::default()));
        let latency: Vec<f64> = rig
            .cameras
            .iter()
            .map(|c| {
                cfg.raw
                    .acquisition
                    .cameras
                    .iter()
                    .find(|a| a.id == c.id)
                    .and_then(|a| a.latency_us)
                    .unwrap_or(0.0)
            })
            .collect();
        let settings = BarrierSettings {
            deadline_us: cfg.raw.sync.deadline_ms * 1000.0,
            live_timeout_us: (20.0 * 1e6 / rate).max(300_000.0) as u64,
            latency_us: latency,
        };
        let (s2, d2, y2, rx2, st2, fsr2) = (
            stop.clone(),
            dropped.clone(),
            sync.clone(),
            status_rx.clone(),
            frames_rx,
            fs_rx.clone(),
        );
        let free_run = mode == TriggerMode::FreeRun;
        let barrier = std::thread::Builder::new()
            .name("sync-barrier".into())
            .spawn(move || {
                barrier_loop(
                    n, rate, free_run, settings, st2, rx2, fs_tx, fsr2, d2, y2, s2,
                );
            })?;
        Ok(Capture {
            cameras,
            framesets: fs_rx,
            link: status_rx,
            link_counters: counters,
            sync,
            dropped_framesets: dropped,
            unplug,
            scene,
            stop,
            barrier: Some(barrier),
            trigger_stop: Some(stop_tx),
            trigger_task,
            _wire: wire,
        })
    }

    /// Stops the pulses (the triggerbox gets `S0`, the software pulser ends)
    /// and waits for the trigger task, leaving cameras and barrier running:
    /// the frames of pulses already fired still arrive and still make
    /// framesets. Later calls (and [`Capture::stop`]) return `Ok` at once.
    pub async fn stop_trigger(&mut self) -> anyhow::Result<()> {
        if let Some(tx) = self.trigger_stop.take() {
            let _ = tx.send(());
        }
        match self.trigger_task.take() {
            Some(t) => t
                .await
                .map_err(|e| anyhow::anyhow!("trigger task: {e}"))
                .and_then(|r| r),
            None => Ok(()),
        }
    }

    /// Stops the trigger (the triggerbox gets `S0`), the cameras and the barrier.
    pub async fn stop(mut self) -> anyhow::Result<()> {
        let result = self.stop_trigger().await;
        for c in std::mem::take(&mut self.cameras) {
            c.join().await;
        }
        self.stop.store(true, Ordering::Relaxed);
        if let Some(b) = self.barrier.take() {
            let _ = b.join();
        }
        result
    }

    /// Whether the trigger task ended (a fatal link error).
    pub fn trigger_failed(&self) -> bool {
        self.trigger_task.as_ref().is_some_and(|t| t.is_finished())
    }
}

#[cfg(feature = "gige")]
fn gige_source(
    cfg: &Config,
    i: usize,
    acq: Option<&voxcap_core::config::CameraAcquisition>,
    mode: TriggerMode,
) -> anyhow::Result<Box<dyn CameraSource>> {
    let cam = &cfg.rig.cameras[i];
    let device_id = acq.and_then(|a| a.device_id.clone()).ok_or_else(|| {
        anyhow::anyhow!(
            "{}: acquisition.camera {:?}: a gige camera needs `device_id`",
            cfg.source.display(),
            cam.id
        )
    })?;
    let trigger_source = match mode {
        TriggerMode::FreeRun => None,
        TriggerMode::Software => Some("Software".to_string()),
        TriggerMode::Triggerbox => Some(
            acq.and_then(|a| a.trigger_source.clone())
                .unwrap_or_else(|| "Line0".into()),
        ),
    };
    Ok(Box::new(acquire::gige::GigeCamera::new(
        acquire::gige::GigeSettings {
            id: cam.id.clone(),
            index: i as u16,
            device_id,
            width: cam.width(),
            height: cam.height(),
            trigger_source,
            exposure_us: acq.and_then(|a| a.exposure_us),
            gain: acq.and_then(|a| a.gain),
            packet_size: acq.and_then(|a| a.packet_size),
            stream_buffers: cfg.raw.acquisition.buffers_per_camera.max(4),
        },
    )))
}

/// A V4L2 camera: free-running only (V4L2 has no trigger input).
#[cfg(feature = "v4l2")]
fn v4l2_source(
    cfg: &Config,
    i: usize,
    acq: Option<&voxcap_core::config::CameraAcquisition>,
    mode: TriggerMode,
) -> anyhow::Result<Box<dyn CameraSource>> {
    let cam = &cfg.rig.cameras[i];
    if mode != TriggerMode::FreeRun {
        anyhow::bail!(
            "{}: camera {:?} is a v4l2 camera, which cannot be triggered: set trigger.mode = \"free-run\"",
            cfg.source.display(),
            cam.id
        );
    }
    let device = acq.and_then(|a| a.device.clone()).ok_or_else(|| {
        anyhow::anyhow!(
            "{}: acquisition.camera {:?}: a v4l2 camera needs `device` (e.g. /dev/video0)",
            cfg.source.display(),
            cam.id
        )
    })?;
    Ok(Box::new(acquire::v4l2::V4l2Camera::new(
        acquire::v4l2::V4l2Settings {
            id: cam.id.clone(),
            index: i as u16,
            device,
            width: cam.width(),
            height: cam.height(),
            rate_hz: cfg.rig.rate_hz,
            buffers: cfg.raw.acquisition.buffers_per_camera.max(4) as u32,
        },
    )))
}

#[cfg(not(feature = "v4l2"))]
fn v4l2_source(
    cfg: &Config,
    i: usize,
    _acq: Option<&voxcap_core::config::CameraAcquisition>,
    _mode: TriggerMode,
) -> anyhow::Result<Box<dyn CameraSource>> {
    anyhow::bail!(
        "{}: camera {:?} uses the v4l2 backend: rebuild voxcap with `--features v4l2` (needs libclang-dev)",
        cfg.source.display(),
        cfg.rig.cameras[i].id
    )
}

#[cfg(not(feature = "gige"))]
fn gige_source(
    cfg: &Config,
    i: usize,
    _acq: Option<&voxcap_core::config::CameraAcquisition>,
    _mode: TriggerMode,
) -> anyhow::Result<Box<dyn CameraSource>> {
    Err(acquire::CameraError::NotBuilt {
        camera: cfg.rig.cameras[i].id.clone(),
        backend: "gige",
    }
    .into())
}

fn clock_view(s: &LinkStatus) -> ClockView {
    ClockView {
        // A stopped generation stays current (`stopped_us` says when it
        // stopped): the frames of its last pulses are still on their way.
        generation: s.generation,
        started_us: s.started_us.unwrap_or(0),
        stopped_us: s.stopped_us,
        period_us: 1e6 / s.rate_hz.unwrap_or(30.0),
        fit: s.fit,
    }
}

#[allow(clippy::too_many_arguments)]
fn barrier_loop(
    n: usize,
    rate: f64,
    free_run: bool,
    settings: BarrierSettings,
    frames: Receiver<Frame>,
    status: tokio::sync::watch::Receiver<LinkStatus>,
    out: Sender<FrameSet>,
    out_rx: Receiver<FrameSet>,
    dropped: Arc<AtomicU64>,
    stats: Arc<Mutex<SyncStats>>,
    stop: Arc<AtomicBool>,
) {
    let mut barrier = PulseBarrier::new(n, settings);
    let mut grouper: FreeRunGrouper<Frame> = FreeRunGrouper::new(n, 1e6 / rate);
    let mut ready = Vec::new();
    let mut groups = Vec::new();
    let mut seq = 0u64;
    let mut drop_logged = false;
    let mut send = |fs: FrameSet| {
        let mut fs = fs;
        loop {
            match out.try_send(fs) {
                Ok(()) => return,
                Err(crossbeam_channel::TrySendError::Full(back)) => {
                    // Drop the oldest waiting frameset, keep the newest.
                    if out_rx.try_recv().is_ok() {
                        dropped.fetch_add(1, Ordering::Relaxed);
                        if !drop_logged {
                            drop_logged = true;
                            tracing::warn!(
                                "frameset dropped: compute is behind (oldest first; further drops are counted)"
                            );
                        }
                    }
                    fs = back;
                }
                Err(crossbeam_channel::TrySendError::Disconnected(_)) => return,
            }
        }
    };
    while !stop.load(Ordering::Relaxed) {
        let got = frames.recv_timeout(Duration::from_millis(2));
        let now = now_us();
        if free_run {
            if let Ok(f) = got {
                let t = f.arrival_us as f64;
                grouper.push(f.camera as usize, t, f);
            }
            groups.clear();
            grouper.pop(now as f64, &mut groups);
            for g in groups.drain(..) {
                seq += 1;
                let ts: Vec<f64> = g.iter().flatten().map(|x| x.0).collect();
                let t_us = (ts.iter().sum::<f64>() / ts.len().max(1) as f64) as u64;
                let frames: Vec<Option<Frame>> = g.into_iter().map(|x| x.map(|y| y.1)).collect();
                send(FrameSet {
                    pulse: seq,
                    t_us,
                    frames,
                });
            }
            continue;
        }
        let view = clock_view(&status.borrow());
        match got {
            Ok(f) => {
                barrier.push(f, &view, &mut ready);
                // Place every frame already queued before judging deadlines:
                // a stall of this thread must not make frames that came in
                // time late. (At most a channel's worth, so this ends.)
                for _ in 0..frames.capacity().unwrap_or(4 * n) {
                    let Ok(f) = frames.try_recv() else { break };
                    barrier.push(f, &view, &mut ready);
                }
            }
            Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break,
            Err(_) => {}
        }
        barrier.poll(now_us(), &mut ready);
        for fs in ready.drain(..) {
            send(fs);
        }
        if let Ok(mut s) = stats.try_lock() {
            *s = barrier.stats.clone();
        }
    }
    barrier.flush(&mut ready);
    for fs in ready.drain(..) {
        send(fs);
    }
    if let Ok(mut s) = stats.lock() {
        *s = barrier.stats.clone();
    }
}

/// The software trigger: voxcap is the clock. Pulses fire on the host's
/// timer; each goes down the virtual cameras' wire and into every other
/// camera as a software trigger. Its clock model is exact.
#[allow(clippy::too_many_arguments)]
async fn software_pulser(
    rate: f64,
    gap: Duration,
    arm_gate: ArmGate,
    wire: Option<std::net::SocketAddr>,
    triggers: Vec<Sender<()>>,
    status: tokio::sync::watch::Sender<LinkStatus>,
    mut stop: tokio::sync::oneshot::Receiver<()>,
) -> anyhow::Result<()> {
    let sock = tokio::net::UdpSocket::bind("127.0.0.1:0").await?;
    // Let every camera open and drain before the first pulse, and arm.
    tokio::select! {
        _ = &mut stop => return Ok(()),
        _ = tokio::time::sleep(gap) => {}
    }
    let since = tokio::time::Instant::now();
    while !arm_gate.done(since.elapsed(), "software trigger") {
        tokio::select! {
            _ = &mut stop => return Ok(()),
            _ = tokio::time::sleep(ArmGate::POLL) => {}
        }
    }
    let period_us = 1e6 / rate;
    let started = now_us();
    status.send_modify(|s| {
        s.connected = true;
        s.running = true;
        s.generation = 1;
        s.started_us = Some(started);
        s.rate_hz = Some(rate);
        s.fit = Some(ClockFit {
            gain_us: period_us,
            offset_us: started as f64,
            residual_rms_us: 0.0,
            residual_max_us: 0.0,
            samples: usize::MAX,
        });
    });
    let t0 = tokio::time::Instant::now();
    let mut pulse: u32 = 0;
    loop {
        pulse = pulse.wrapping_add(1);
        let due = t0 + Duration::from_secs_f64(pulse as f64 * period_us / 1e6);
        tokio::select! {
            _ = &mut stop => {
                status.send_modify(|s| s.mark_stopped(now_us()));
                return Ok(());
            }
            _ = tokio::time::sleep_until(due) => {}
        }
        let fired = now_us();
        if let Some(w) = wire {
            let _ = sock
                .send_to(&simcams::triggerbox::wire_message(pulse, fired), w)
                .await;
        }
        for t in &triggers {
            let _ = t.try_send(());
        }
        status.send_modify(|s| s.last_pulse = Some(pulse));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stopped_generation_stays_current_with_its_stop_time() {
        let mut s = LinkStatus {
            running: true,
            generation: 3,
            started_us: Some(1_000),
            rate_hz: Some(30.0),
            ..Default::default()
        };
        assert_eq!(clock_view(&s).generation, 3);
        assert_eq!(clock_view(&s).stopped_us, None);
        s.mark_stopped(9_000);
        let v = clock_view(&s);
        assert_eq!(
            (v.generation, v.started_us, v.stopped_us),
            (3, 1_000, Some(9_000))
        );
        // Before any `S1` there is no generation: every frame is stale.
        assert_eq!(clock_view(&LinkStatus::default()).generation, 0);
    }
}
