//! `voxcap run`: the daemon. The capture (trigger, cameras, sync barrier; see
//! `capture.rs`) feeds a bounded frameset queue that drops the oldest when
//! compute falls behind. Two pipelined stages follow, each on its own
//! thread: reconstruction learns the background from the first framesets,
//! then runs silhouettes and carving (rayon) on each frameset; tracking fits
//! the body to each hull and publishes the pose to the bus, the pose files
//! and the live outputs. Between them a handoff of one hull and a pool of
//! [`crate::pipeline::HULLS_IN_FLIGHT`] hulls. HTTP serves the viewer, `/ws`, `/metrics` and `/health`.
//! systemd is told READY, a STATUS line and WATCHDOG pings; SIGTERM/SIGINT
//! finish the pose files and stop; SIGHUP reopens the pose files.

use crate::capture::Capture;
use crate::clock::now_us;
use crate::export::{Header, PoseFile};
use crate::metrics::{Observed, PipelineMetrics};
use crate::output::{Hello, Outputs, PoseBus};
use crate::pipeline::{Step, Tracking};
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
    /// Whole-run figures from the first pose on: the benchmark a
    /// `voxcap run --seconds 60` (or a soak) reports.
    pub bench: BenchReport,
}

/// Throughput, latency, drops and memory from the first pose to the stop.
#[derive(Clone, Debug, Default, Serialize)]
pub struct BenchReport {
    /// Seconds from the first pose to the stop.
    pub seconds: f64,
    pub poses: u64,
    pub poses_per_s: f64,
    /// Exposure to publication, every pose of the run (1 ms bins).
    pub latency_ms: BenchLatency,
    /// Framesets dropped oldest-first after the first pose.
    pub dropped_framesets: u64,
    /// Resident memory, MB: `warm` 30 s after the first pose, `max` and
    /// `end` after it, and the change from warm to end, %.
    pub rss_mb: RssReport,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct BenchLatency {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct RssReport {
    pub warm: Option<f64>,
    pub max: Option<f64>,
    pub end: Option<f64>,
    pub drift_pct: Option<f64>,
}

/// Seconds after the first pose at which memory counts as warmed up.
const WARM_UP_S: f64 = 30.0;

/// This process's resident set, MB (Linux `/proc/self/statm`).
fn rss_mb() -> Option<f64> {
    let statm = std::fs::read_to_string("/proc/self/statm").ok()?;
    let pages: f64 = statm.split_whitespace().nth(1)?.parse().ok()?;
    Some(pages * 4096.0 / 1e6)
}

/// Samples what the benchmark report needs once a tick.
#[derive(Default)]
struct BenchClock {
    first_pose: Option<(Instant, u64)>,
    rss: RssReport,
}

impl BenchClock {
    fn tick(&mut self, metrics: &PipelineMetrics) {
        let now = Instant::now();
        if self.first_pose.is_none() && metrics.poses_out.load(Ordering::Relaxed) > 0 {
            self.first_pose = Some((now, metrics.dropped_framesets.load(Ordering::Relaxed)));
        }
        let Some((t0, _)) = self.first_pose else {
            return;
        };
        if now.duration_since(t0).as_secs_f64() < WARM_UP_S {
            return;
        }
        if let Some(mb) = rss_mb() {
            self.rss.warm.get_or_insert(mb);
            self.rss.max = Some(self.rss.max.map_or(mb, |m| m.max(mb)));
            self.rss.end = Some(mb);
        }
    }

    fn report(&self, metrics: &PipelineMetrics) -> BenchReport {
        let Some((t0, dropped0)) = self.first_pose else {
            return BenchReport::default();
        };
        let seconds = t0.elapsed().as_secs_f64();
        let poses = metrics.poses_out.load(Ordering::Relaxed);
        let [p50, p99, max] = metrics.run_latency_quantiles([0.5, 0.99, 1.0]);
        let mut rss = self.rss.clone();
        rss.drift_pct = rss.warm.zip(rss.end).map(|(w, e)| (e - w) / w * 100.0);
        BenchReport {
            seconds,
            poses,
            poses_per_s: poses as f64 / seconds.max(1e-9),
            latency_ms: BenchLatency { p50, p99, max },
            dropped_framesets: metrics
                .dropped_framesets
                .load(Ordering::Relaxed)
                .saturating_sub(dropped0),
            rss_mb: rss,
        }
    }
}

/// Messages to the tracking stage.
enum Control {
    /// Finish the pose files and open these (SIGHUP).
    Files(Vec<FileOutput>),
}

/// A carved frameset, from the reconstruction stage to the tracking stage.
struct Carved {
    pulse: u64,
    t_us: u64,
    /// Bit c: camera c delivered a frame.
    cameras: u64,
    hull: crate::carve::Hull,
    silhouette_ms: f64,
    carve_ms: f64,
    started: Instant,
}

/// Stage 1 (its own thread, rayon inside): learns the background from the
/// first complete framesets, then turns each frameset into a hull.
struct ReconstructStage {
    cfg: Config,
    metrics: Arc<PipelineMetrics>,
    stop: Arc<AtomicBool>,
    framesets: crossbeam_channel::Receiver<crate::sync::FrameSet>,
    free_hulls: crossbeam_channel::Receiver<crate::carve::Hull>,
    carved: crossbeam_channel::Sender<Carved>,
}

impl ReconstructStage {
    fn run(self) -> anyhow::Result<()> {
        let cfg = &self.cfg;
        let rig = &cfg.rig;
        let n = rig.cameras.len();
        let want_bg = cfg.raw.silhouette.background_frames.max(1);
        let mut bg: Vec<Vec<Vec<u8>>> = vec![Vec::with_capacity(want_bg); n];
        let mut rec: Option<Reconstructor> = None;
        let mut error_logged = false;
        let mut spare: Option<crate::carve::Hull> = None;
        while !self.stop.load(Ordering::Relaxed) {
            // A free hull first (tracking may be behind), then the oldest
            // frameset still queued.
            if rec.is_some() && spare.is_none() {
                match self.free_hulls.recv_timeout(Duration::from_millis(50)) {
                    Ok(h) => spare = Some(h),
                    Err(crossbeam_channel::RecvTimeoutError::Timeout) => continue,
                    Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break,
                }
            }
            let fs = match self.framesets.recv_timeout(Duration::from_millis(50)) {
                Ok(fs) => fs,
                Err(crossbeam_channel::RecvTimeoutError::Timeout) => continue,
                Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break,
            };
            self.metrics.framesets_in.fetch_add(1, Ordering::Relaxed);
            let Some(r) = rec.as_mut() else {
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
                    rec = Some(Reconstructor::new(
                        rig,
                        &cfg.volume,
                        &cfg.raw.silhouette,
                        &cfg.raw.carve,
                        model,
                    )?);
                    self.metrics.background_ready.store(true, Ordering::Relaxed);
                    bg = Vec::new();
                    tracing::info!(
                        framesets = want_bg,
                        "background learnt; tracking starts at the first T-pose"
                    );
                }
                continue;
            };
            let started = Instant::now();
            // On the stack: the carver takes at most 64 cameras.
            let mut frames: [Option<&[u8]>; 64] = [None; 64];
            let mut cameras = 0u64;
            for (c, (slot, f)) in frames.iter_mut().zip(&fs.frames).enumerate() {
                *slot = f.as_ref().map(|f| &f.pixels[..]);
                cameras |= (f.is_some() as u64) << c;
            }
            if let Err(e) = r.process(&frames[..n.min(64)]) {
                if let crate::reconstruct::ReconstructError::TooFewCameras { present, needed } = e {
                    if self
                        .metrics
                        .skipped_few_cameras
                        .fetch_add(1, Ordering::Relaxed)
                        == 0
                    {
                        tracing::warn!(
                            pulse = fs.pulse,
                            present,
                            needed,
                            "frameset skipped: too few cameras to carve (further skips are counted)"
                        );
                    }
                    continue;
                }
                self.metrics.process_errors.fetch_add(1, Ordering::Relaxed);
                if !error_logged {
                    tracing::warn!(pulse = fs.pulse, error = %e, "frameset not processed (further errors are counted)");
                    error_logged = true;
                }
                continue;
            }
            self.metrics.processed.fetch_add(1, Ordering::Relaxed);
            // Hand the carved hull on; the reconstructor keeps the spare's
            // buffers for the next carve.
            let mut hull = spare.take().expect("a free hull was taken above");
            std::mem::swap(&mut hull, &mut r.hull);
            let msg = Carved {
                pulse: fs.pulse,
                t_us: fs.t_us,
                cameras,
                hull,
                silhouette_ms: r.timing.silhouette_ms,
                carve_ms: r.timing.carve_ms,
                started,
            };
            drop(fs);
            if self.carved.send(msg).is_err() {
                break;
            }
        }
        Ok(())
    }
}

/// Stage 2 (its own thread): tracks each hull and publishes the pose to the
/// bus, the pose files and the live outputs.
struct TrackStage {
    cfg: Config,
    bus: Arc<PoseBus>,
    metrics: Arc<PipelineMetrics>,
    control: crossbeam_channel::Receiver<Control>,
    carved: crossbeam_channel::Receiver<Carved>,
    free_hulls: crossbeam_channel::Sender<crate::carve::Hull>,
}

/// The shortest time between two warnings of a re-anchored fit.
const REANCHOR_WARN_EVERY: Duration = Duration::from_secs(10);

impl TrackStage {
    fn run(self) -> anyhow::Result<()> {
        let cfg = &self.cfg;
        let ids: Vec<String> = cfg.rig.cameras.iter().map(|c| c.id.clone()).collect();
        let profile = match &cfg.raw.track.profile {
            Some(p) => Some(crate::body::BodyProfile::load(p).map_err(anyhow::Error::msg)?),
            None => None,
        };
        let params = crate::replay::track_params(cfg, cfg.volume.voxel_mm);
        let rate_hz = cfg.raw.trigger.rate_hz.unwrap_or(cfg.rig.rate_hz);
        let release = crate::pipeline::release_framesets(cfg, rate_hz);
        let mut tracking = Tracking::new(cfg.volume.voxel_mm, profile, params, release);
        // The files open at the first start, with that profile's header,
        // and stay open across releases: a later track goes on in the same
        // files (no take is overwritten).
        let mut header_profile: Option<crate::body::BodyProfile> = None;
        // Re-anchorings are warned of at most once per REANCHOR_WARN_EVERY
        // (a person lost in a held T-pose could restart every few framesets);
        // each is counted in /metrics.
        let mut reanchors_seen = 0;
        let mut reanchor_warned: Option<std::time::Instant> = None;
        let mut file_cfg = cfg.raw.outputs.files.clone();
        let mut files: Vec<PoseFile> = Vec::new();
        loop {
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
                if let Some(p) = &header_profile {
                    files.extend(open_files(&missing, cfg, p));
                }
                file_cfg = next;
            }
            // Runs until the reconstruction stage hangs up (so the last
            // carved hull is still tracked and written).
            let c = match self.carved.recv_timeout(Duration::from_millis(50)) {
                Ok(c) => c,
                Err(crossbeam_channel::RecvTimeoutError::Timeout) => continue,
                Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break,
            };
            let (step, track_ms) = tracking.step(&c.hull);
            self.metrics.tracking.publish(&tracking, &step);
            let mut latency = None;
            match step {
                Step::WaitingForTPose | Step::Empty => {}
                Step::Started => {
                    let t = tracking.tracker.as_ref().expect("just started");
                    tracing::info!(
                        pulse = c.pulse,
                        track = tracking.starts,
                        "tracker started from a T-pose"
                    );
                    if header_profile.is_none() {
                        files = open_files(&file_cfg, cfg, t.profile());
                        header_profile = Some(t.profile().clone());
                    }
                }
                Step::Released => {
                    tracing::info!(
                        pulse = c.pulse,
                        seconds = cfg.raw.track.release_after_empty_s,
                        "the room is empty: the track ended; the next T-pose starts a new one"
                    );
                }
                Step::Tracked(out) => {
                    let cams = crate::pipeline::camera_ids(&ids, c.cameras);
                    let mut pose =
                        crate::pose::Pose::from_track(c.pulse, c.t_us as i64, &out, cams);
                    let lat = now_us().saturating_sub(c.t_us) as f64 / 1e3;
                    pose.latency_ms = Some(lat);
                    latency = Some(lat);
                    self.metrics
                        .tracker_lost
                        .fetch_add(out.lost as u64, Ordering::Relaxed);
                    if tracking.reanchors > reanchors_seen
                        && reanchor_warned.is_none_or(|t| t.elapsed() >= REANCHOR_WARN_EVERY)
                    {
                        tracing::warn!(
                            pulse = c.pulse,
                            restarts = tracking.reanchors - reanchors_seen,
                            total = tracking.reanchors,
                            "the lost fit was restarted from a T-pose"
                        );
                        reanchors_seen = tracking.reanchors;
                        reanchor_warned = Some(std::time::Instant::now());
                    }
                    files.retain_mut(|f| match f.pose(&pose) {
                        Ok(()) => true,
                        Err(e) => {
                            tracing::error!(error = %e, "pose file failed; it is closed");
                            false
                        }
                    });
                    self.bus
                        .publish(pose, Some((&c.hull.surface_mm, cfg.volume.voxel_mm)));
                    self.metrics.poses_out.fetch_add(1, Ordering::Relaxed);
                }
            }
            let total = c.started.elapsed().as_secs_f64() * 1e3;
            self.metrics
                .record([c.silhouette_ms, c.carve_ms, track_ms, total], latency);
            // Back to the pool (the reconstruction stage may have stopped).
            let _ = self.free_hulls.try_send(c.hull);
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
    let (free_tx, free_rx) = crate::pipeline::hull_pool();
    let (carved_tx, carved_rx) = crossbeam_channel::bounded(1);
    let reconstruct = ReconstructStage {
        cfg: cfg.clone(),
        metrics: pipeline_metrics.clone(),
        stop: stop.clone(),
        framesets: capture.framesets.clone(),
        free_hulls: free_rx,
        carved: carved_tx,
    };
    let track = TrackStage {
        cfg: cfg.clone(),
        bus: outputs.bus.clone(),
        metrics: pipeline_metrics.clone(),
        control: control_rx,
        carved: carved_rx,
        free_hulls: free_tx,
    };
    let workers = [
        std::thread::Builder::new()
            .name("voxcap-reconstruct".into())
            .spawn(move || reconstruct.run())?,
        std::thread::Builder::new()
            .name("voxcap-track".into())
            .spawn(move || track.run())?,
    ];

    notify.send("READY=1\nSTATUS=learning the background");
    let mut hup = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::hangup())?;
    tokio::pin!(shutdown);
    let tick = notify
        .watchdog
        .unwrap_or(Duration::from_secs(1))
        .min(Duration::from_secs(1));
    let mut ticker = tokio::time::interval(tick);
    let mut last_processed = 0u64;
    let mut bench = BenchClock::default();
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
                if workers.iter().any(|w| w.is_finished()) {
                    break "pipeline-error".to_string();
                }
                if capture.trigger_failed() {
                    break "trigger-error".to_string();
                }
                if opts.seconds.is_some_and(|s| started.elapsed().as_secs_f64() >= s) {
                    break "limit".to_string();
                }
                bench.tick(&pipeline_metrics);
                let h = observed.health();
                // The watchdog is fed only while the pipeline moves: it
                // processed something, or it has nothing waiting.
                let processed = pipeline_metrics.framesets_in.load(Ordering::Relaxed);
                let alive = processed > last_processed || capture.framesets.is_empty();
                last_processed = processed;
                let status = format!(
                    "STATUS={} · {} · {:.1} fps · p99 {:.0} ms · {}/{} cameras · {} framesets dropped",
                    h.status, h.tracking, h.fps, h.latency_ms.p99, h.cameras.live, h.cameras.total, h.dropped_framesets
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
    let bench = bench.report(&pipeline_metrics);
    stop.store(true, Ordering::Relaxed);
    // The reconstruction stage stops; the tracking stage drains what it
    // carved, finishes the files and stops.
    let worker_result = tokio::task::spawn_blocking(move || {
        workers
            .into_iter()
            .map(|w| {
                w.join()
                    .map_err(|_| anyhow::anyhow!("pipeline thread panicked"))?
            })
            .collect::<anyhow::Result<Vec<()>>>()
    })
    .await?;
    let report = RunReport {
        seconds: started.elapsed().as_secs_f64(),
        framesets_in: pipeline_metrics.framesets_in.load(Ordering::Relaxed),
        processed: pipeline_metrics.processed.load(Ordering::Relaxed),
        poses: pipeline_metrics.poses_out.load(Ordering::Relaxed),
        dropped_framesets: health.dropped_framesets,
        health,
        stopped_by,
        bench,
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
