//! `voxcap run`: the daemon. The capture (trigger, cameras, sync barrier; see
//! `capture.rs`) feeds a bounded frameset queue that drops the oldest when
//! compute falls behind; one pipeline thread learns the background from the
//! first framesets, then runs silhouettes and carving (rayon) and tracking on
//! each frameset and publishes the pose to the bus, the pose files and the
//! live outputs. HTTP serves the viewer, `/ws`, `/metrics` and `/health`.
//! systemd is told READY, a STATUS line and WATCHDOG pings; SIGTERM/SIGINT
//! finish the pose files and stop; SIGHUP reopens the pose files.

use crate::capture::Capture;
use crate::clock::now_us;
use crate::export::{Header, PoseFile};
use crate::metrics::{Observed, PipelineMetrics};
use crate::output::{Hello, Outputs, PoseBus};
use crate::pipeline::{Pipeline, Step};
use crate::reconstruct::Reconstructor;
use crate::silhouette::BackgroundModel;
use serde::Serialize;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use voxcap_core::config::{Config, FileOutput, TriggerMode};

/// Options of a run.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// Serve HTTP here instead of the config's `http.listen`.
    pub http: Option<std::net::SocketAddr>,
    /// Stop after this many seconds.
    pub seconds: Option<f64>,
}

/// What a run did (printed as JSON when it stops).
#[derive(Clone, Debug, Serialize)]
pub struct RunReport {
    pub seconds: f64,
    pub framesets_in: u64,
    pub processed: u64,
    pub poses: u64,
    pub dropped_framesets: u64,
    pub health: crate::metrics::Health,
    pub stopped_by: String,
}

/// Messages to the pipeline thread.
enum Control {
    /// Finish the pose files and open these (SIGHUP).
    Files(Vec<FileOutput>),
}

struct PipelineThread {
    cfg: Config,
    bus: Arc<PoseBus>,
    metrics: Arc<PipelineMetrics>,
    stop: Arc<AtomicBool>,
    control: crossbeam_channel::Receiver<Control>,
    framesets: crossbeam_channel::Receiver<crate::sync::FrameSet>,
}

impl PipelineThread {
    fn run(self) -> anyhow::Result<()> {
        let cfg = &self.cfg;
        let rig = &cfg.rig;
        let n = rig.cameras.len();
        let ids: Vec<String> = rig.cameras.iter().map(|c| c.id.clone()).collect();
        let want_bg = cfg.raw.silhouette.background_frames.max(1);
        let mut bg: Vec<Vec<Vec<u8>>> = vec![Vec::with_capacity(want_bg); n];
        let mut pipeline: Option<Pipeline> = None;
        let profile = match &cfg.raw.track.profile {
            Some(p) => Some(crate::body::BodyProfile::load(p).map_err(anyhow::Error::msg)?),
            None => None,
        };
        let params = crate::replay::track_params(cfg, cfg.volume.voxel_mm);
        let mut file_cfg = cfg.raw.outputs.files.clone();
        let mut files: Vec<PoseFile> = Vec::new();
        let mut error_logged = false;
        while !self.stop.load(Ordering::Relaxed) {
            if let Ok(Control::Files(next)) = self.control.try_recv() {
                // Keep the files still at their configured paths; finish the
                // rotated or unconfigured ones and open the rest afresh.
                let (keep, done): (Vec<PoseFile>, Vec<PoseFile>) = files
                    .drain(..)
                    .partition(|f| next.iter().any(|n| f.is_current(&n.path, n.format)));
                for f in done {
                    if let Err(e) = f.finish() {
                        tracing::error!(error = %e, "pose file");
                    }
                }
                let missing: Vec<FileOutput> = next
                    .iter()
                    .filter(|n| !keep.iter().any(|f| f.is_current(&n.path, n.format)))
                    .cloned()
                    .collect();
                files = keep;
                if let Some(t) = pipeline.as_ref().and_then(|p| p.tracker.as_ref()) {
                    files.extend(open_files(&missing, cfg, t.profile()));
                }
                file_cfg = next;
            }
            let fs = match self.framesets.recv_timeout(Duration::from_millis(50)) {
                Ok(fs) => fs,
                Err(crossbeam_channel::RecvTimeoutError::Timeout) => continue,
                Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break,
            };
            self.metrics.framesets_in.fetch_add(1, Ordering::Relaxed);
            let Some(p) = pipeline.as_mut() else {
                // Learn the empty room from the first complete framesets.
                if fs.complete() {
                    for (c, f) in fs.frames.iter().enumerate() {
                        if let Some(f) = f {
                            bg[c].push(f.pixels.to_vec());
                        }
                    }
                    self.metrics
                        .background_framesets
                        .fetch_add(1, Ordering::Relaxed);
                }
                if bg[0].len() >= want_bg {
                    let sizes: Vec<(usize, usize)> = rig
                        .cameras
                        .iter()
                        .map(|c| (c.width() as usize, c.height() as usize))
                        .collect();
                    let refs: Vec<Vec<&[u8]>> = bg
                        .iter()
                        .map(|v| v.iter().map(|x| x.as_slice()).collect())
                        .collect();
                    let model = BackgroundModel::learn(&sizes, &refs, &cfg.raw.silhouette)?;
                    let rec = Reconstructor::new(
                        rig,
                        &cfg.volume,
                        &cfg.raw.silhouette,
                        &cfg.raw.carve,
                        model,
                    )?;
                    pipeline = Some(Pipeline::new(
                        rec,
                        cfg.volume.voxel_mm,
                        profile.clone(),
                        params.clone(),
                    ));
                    self.metrics.background_ready.store(true, Ordering::Relaxed);
                    bg = Vec::new();
                    tracing::info!(
                        framesets = want_bg,
                        "background learnt; tracking starts at the first T-pose"
                    );
                }
                continue;
            };
            let t0 = Instant::now();
            // On the stack: the carver takes at most 64 cameras.
            let mut frames: [Option<&[u8]>; 64] = [None; 64];
            for (slot, f) in frames.iter_mut().zip(&fs.frames) {
                *slot = f.as_ref().map(|f| &f.pixels[..]);
            }
            let (step, times) = match p.step(&frames[..n.min(64)]) {
                Ok(r) => r,
                Err(e) => {
                    self.metrics.process_errors.fetch_add(1, Ordering::Relaxed);
                    if !error_logged {
                        tracing::warn!(pulse = fs.pulse, error = %e, "frameset not processed (further errors are counted)");
                        error_logged = true;
                    }
                    continue;
                }
            };
            self.metrics.processed.fetch_add(1, Ordering::Relaxed);
            let mut latency = None;
            match step {
                Step::WaitingForTPose => {}
                Step::Started => {
                    let t = p.tracker.as_ref().expect("just started");
                    tracing::info!(pulse = fs.pulse, "tracker started from a T-pose");
                    files = open_files(&file_cfg, cfg, t.profile());
                }
                Step::Tracked(out) => {
                    let cams: Vec<String> = fs
                        .frames
                        .iter()
                        .zip(&ids)
                        .filter(|(f, _)| f.is_some())
                        .map(|(_, id)| id.clone())
                        .collect();
                    let mut pose =
                        crate::pose::Pose::from_track(fs.pulse, fs.t_us as i64, &out, cams);
                    let lat = now_us().saturating_sub(fs.t_us) as f64 / 1e3;
                    pose.latency_ms = Some(lat);
                    latency = Some(lat);
                    self.metrics
                        .tracker_lost
                        .fetch_add(out.lost as u64, Ordering::Relaxed);
                    files.retain_mut(|f| match f.pose(&pose) {
                        Ok(()) => true,
                        Err(e) => {
                            tracing::error!(error = %e, "pose file failed; it is closed");
                            false
                        }
                    });
                    let surface = &p.rec.hull.surface_mm;
                    self.bus.publish(pose, Some((surface, cfg.volume.voxel_mm)));
                    self.metrics.poses_out.fetch_add(1, Ordering::Relaxed);
                }
            }
            let total = t0.elapsed().as_secs_f64() * 1e3;
            self.metrics.record(
                [times.silhouette_ms, times.carve_ms, times.track_ms, total],
                latency,
            );
        }
        for f in files {
            f.finish()?;
        }
        Ok(())
    }
}

fn open_files(
    files: &[FileOutput],
    cfg: &Config,
    profile: &crate::body::BodyProfile,
) -> Vec<PoseFile> {
    let header = Header {
        rate_hz: cfg.raw.trigger.rate_hz.unwrap_or(cfg.rig.rate_hz),
        lengths: profile.lengths,
        name: cfg.rig.name.clone(),
    };
    files
        .iter()
        .filter_map(|f| match PoseFile::create(&f.path, f.format, &header) {
            Ok(p) => Some(p),
            Err(e) => {
                tracing::error!(error = %e, "pose file not opened");
                None
            }
        })
        .collect()
}

/// Runs the daemon until `shutdown` resolves (or `opts.seconds` pass).
pub async fn run(
    cfg: &Config,
    opts: &RunOptions,
    shutdown: impl std::future::Future<Output = ()>,
) -> anyhow::Result<RunReport> {
    let notify = crate::notify::Notifier::from_env();
    let rt = tokio::runtime::Handle::current();
    let started = Instant::now();
    let mut cfg = cfg.clone();
    let sim_box = SimulatedTriggerbox::start_if_asked(&mut cfg)?;
    let cfg = &cfg;
    let capture = Capture::start(cfg, &rt)?;
    let pipeline_metrics = Arc::new(PipelineMetrics::new(capture.dropped_framesets.clone()));
    let hello = Hello::new(&cfg.rig, &cfg.volume);
    // The bus comes from the outputs, but /metrics needs the bus: build the
    // observed state around a placeholder, then serve it.
    let observed_slot: Arc<Mutex<Option<Arc<Observed>>>> = Arc::new(Mutex::new(None));
    let http = opts.http.or(cfg.raw.http.listen);
    let extra = observed_router(observed_slot.clone());
    let outputs = Outputs::spawn(&cfg.raw.outputs, http, &hello, extra).await?;
    let observed = Arc::new(Observed {
        cameras: capture
            .cameras
            .iter()
            .map(|c| (c.id.clone(), c.counters.clone()))
            .collect(),
        sync: capture.sync.clone(),
        link: capture.link.clone(),
        link_counters: capture.link_counters.clone(),
        has_link: cfg.raw.trigger.mode == TriggerMode::Triggerbox,
        queue: capture.framesets.clone(),
        pipeline: pipeline_metrics.clone(),
        bus: outputs.bus.clone(),
        started,
    });
    *observed_slot.lock().unwrap_or_else(|e| e.into_inner()) = Some(observed.clone());
    if let Some(a) = outputs.http {
        tracing::info!(
            "viewer at http://{a}/ · poses at ws://{a}/ws · metrics at http://{a}/metrics"
        );
        eprintln!("voxcap: viewer at http://{a}/ · poses at ws://{a}/ws · /metrics · /health");
    }

    let stop = Arc::new(AtomicBool::new(false));
    let (control_tx, control_rx) = crossbeam_channel::bounded(4);
    let thread = PipelineThread {
        cfg: cfg.clone(),
        bus: outputs.bus.clone(),
        metrics: pipeline_metrics.clone(),
        stop: stop.clone(),
        control: control_rx,
        framesets: capture.framesets.clone(),
    };
    let worker = std::thread::Builder::new()
        .name("voxcap-pipeline".into())
        .spawn(move || thread.run())?;

    notify.send("READY=1\nSTATUS=learning the background");
    let mut hup = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::hangup())?;
    tokio::pin!(shutdown);
    let tick = notify
        .watchdog
        .unwrap_or(Duration::from_secs(1))
        .min(Duration::from_secs(1));
    let mut ticker = tokio::time::interval(tick);
    let mut last_processed = 0u64;
    let stopped_by = loop {
        tokio::select! {
            _ = &mut shutdown => break "signal".to_string(),
            _ = hup.recv() => {
                match Config::load(&cfg.source) {
                    Ok(new) => {
                        tracing::info!(files = new.raw.outputs.files.len(), "SIGHUP: reopening pose files");
                        let _ = control_tx.try_send(Control::Files(new.raw.outputs.files.clone()));
                    }
                    Err(e) => tracing::error!(error = %e, "SIGHUP: config not reloaded"),
                }
            }
            _ = ticker.tick() => {
                if worker.is_finished() {
                    break "pipeline-error".to_string();
                }
                if capture.trigger_failed() {
                    break "trigger-error".to_string();
                }
                if opts.seconds.is_some_and(|s| started.elapsed().as_secs_f64() >= s) {
                    break "limit".to_string();
                }
                let h = observed.health();
                // The watchdog is fed only while the pipeline moves: it
                // processed something, or it has nothing waiting.
                let processed = pipeline_metrics.framesets_in.load(Ordering::Relaxed);
                let alive = processed > last_processed || capture.framesets.is_empty();
                last_processed = processed;
                let status = format!(
                    "STATUS={} · {:.1} fps · p99 {:.0} ms · {}/{} cameras · {} framesets dropped",
                    h.status, h.fps, h.latency_ms.p99, h.cameras.live, h.cameras.total, h.dropped_framesets
                );
                if alive {
                    notify.send(&format!("WATCHDOG=1\n{status}"));
                } else {
                    notify.send(&status);
                }
            }
        }
    };
    notify.send("STOPPING=1");
    // Health as it was while running (before the pipeline stops).
    let health = observed.health();
    stop.store(true, Ordering::Relaxed);
    let worker_result = tokio::task::spawn_blocking(move || worker.join())
        .await?
        .map_err(|_| anyhow::anyhow!("pipeline thread panicked"))?;
    let report = RunReport {
        seconds: started.elapsed().as_secs_f64(),
        framesets_in: pipeline_metrics.framesets_in.load(Ordering::Relaxed),
        processed: pipeline_metrics.processed.load(Ordering::Relaxed),
        poses: pipeline_metrics.poses_out.load(Ordering::Relaxed),
        dropped_framesets: health.dropped_framesets,
        health,
        stopped_by,
    };
    outputs.stop().await;
    let capture_result = capture.stop().await;
    if let Some(b) = sim_box {
        b.stop();
    }
    worker_result?;
    capture_result?;
    Ok(report)
}

/// The simulated triggerbox `voxcap run` starts itself: `[simulate]
/// triggerbox = true` with no `trigger.device`. Its pty is linked in a
/// private temporary directory; its wire goes to the virtual cameras and the
/// fake GigE cameras the config names.
struct SimulatedTriggerbox {
    device: simcams::triggerbox::SimTriggerbox,
    dir: std::path::PathBuf,
}

impl SimulatedTriggerbox {
    fn start_if_asked(cfg: &mut Config) -> anyhow::Result<Option<Self>> {
        let Some(sim) = cfg.raw.simulate.as_ref().filter(|s| s.triggerbox) else {
            return Ok(None);
        };
        if cfg.raw.trigger.mode != TriggerMode::Triggerbox || cfg.raw.trigger.device.is_some() {
            return Ok(None);
        }
        let dir = std::env::temp_dir().join(format!("voxcap-{}", std::process::id()));
        std::fs::create_dir_all(&dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
        let link = dir.join("ttyTB");
        let mut o = simcams::triggerbox::DeviceOptions::new(link.clone());
        o.wire.push(sim.wire);
        for g in &sim.fake_gige {
            o.wire.push((g.address, 3957).into());
        }
        let device = simcams::triggerbox::SimTriggerbox::start(o)?;
        tracing::info!(link = %link.display(), "simulated triggerbox started");
        cfg.raw.trigger.device = Some(link);
        Ok(Some(Self { device, dir }))
    }

    fn stop(self) {
        if let Err(e) = self.device.stop() {
            tracing::warn!(error = %e, "simulated triggerbox");
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// `/metrics` and `/health`, answering 503 until the observed state exists.
fn observed_router(slot: Arc<Mutex<Option<Arc<Observed>>>>) -> axum::Router {
    use axum::http::StatusCode;
    use axum::response::IntoResponse;
    use axum::routing::get;
    let get_obs = move || slot.lock().unwrap_or_else(|e| e.into_inner()).clone();
    let g1 = get_obs.clone();
    axum::Router::new()
        .route(
            "/metrics",
            get(move || async move {
                match g1() {
                    Some(o) => (
                        [(
                            axum::http::header::CONTENT_TYPE,
                            "text/plain; version=0.0.4",
                        )],
                        o.prometheus(),
                    )
                        .into_response(),
                    None => StatusCode::SERVICE_UNAVAILABLE.into_response(),
                }
            }),
        )
        .route(
            "/health",
            get(move || async move {
                match get_obs() {
                    Some(o) => axum::Json(o.health()).into_response(),
                    None => StatusCode::SERVICE_UNAVAILABLE.into_response(),
                }
            }),
        )
}
