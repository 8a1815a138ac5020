//! Pose outputs: the pose bus and what hangs off it — the WebSocket stream
//! and viewer (HTTP), VMC over OSC/UDP, and pose files.
//!
//! The pipeline publishes each pose once ([`PoseBus::publish`]): it is
//! serialised there, once, and handed to every consumer through a bounded
//! broadcast ring. Publishing never waits. A consumer that falls more than the
//! ring behind skips to the newest pose and the poses it missed are counted
//! (and logged once per consumer), so a slow or stuck client never slows the
//! pipeline or grows memory. The message schema is in `docs/protocols.md`.

pub mod osc;
pub mod server;
pub mod vmc;

use crate::pose::Pose;
use serde::Serialize;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use tokio::sync::broadcast;
use voxcap_core::rig::Rig;
use voxcap_core::skeleton::Joint;

/// Version of the JSON messages (`docs/protocols.md`).
pub const SCHEMA_VERSION: u32 = 1;

/// At most this many surface voxels go to viewers per pose (evenly subsampled).
pub const VIEWER_VOXELS: usize = 6000;

/// One published pose, serialised once for all consumers.
#[derive(Debug)]
pub struct Published {
    pub pose: Pose,
    /// The `pose` message.
    pub json: String,
    /// The `voxels` message (for viewers), when the publisher had a hull.
    pub voxels_json: Option<String>,
}

/// The bus's counters.
#[derive(Debug, Default)]
pub struct BusStats {
    pub published: AtomicU64,
    /// Poses consumers skipped because they fell behind, all consumers.
    pub skipped: AtomicU64,
    pub websocket_clients: AtomicUsize,
    pub websocket_clients_total: AtomicU64,
    pub vmc_packets: AtomicU64,
    pub vmc_errors: AtomicU64,
}

/// A snapshot of [`BusStats`] (`GET /stats`).
#[derive(Clone, Debug, Default, Serialize, serde::Deserialize, PartialEq)]
pub struct StatsSnapshot {
    pub published: u64,
    pub skipped: u64,
    pub websocket_clients: usize,
    pub websocket_clients_total: u64,
    pub vmc_packets: u64,
    pub vmc_errors: u64,
}

/// The bus.
#[derive(Debug)]
pub struct PoseBus {
    /// `None` once closed: consumers then finish.
    tx: Mutex<Option<broadcast::Sender<Arc<Published>>>>,
    latest: Mutex<Option<Arc<Published>>>,
    hello: String,
    pub stats: BusStats,
}

#[derive(Serialize)]
struct PoseMessage<'a> {
    #[serde(rename = "type")]
    kind: &'static str,
    version: u32,
    #[serde(flatten)]
    pose: &'a Pose,
}

#[derive(Serialize)]
struct VoxelsMessage<'a> {
    #[serde(rename = "type")]
    kind: &'static str,
    version: u32,
    pulse: u64,
    voxel_mm: f64,
    /// Total surface voxels in the hull.
    surface: usize,
    /// x, y, z of each point sent, mm, rounded.
    points: &'a [i32],
}

/// The `hello` message: what a client needs before the first pose.
#[derive(Serialize, serde::Deserialize, Debug, Clone, PartialEq)]
pub struct Hello {
    #[serde(rename = "type")]
    pub kind: String,
    pub schema: String,
    pub version: u32,
    pub rate_hz: f64,
    pub skeleton: SkeletonInfo,
    pub cameras: Vec<CameraInfo>,
    pub volume: VolumeInfo,
}

#[derive(Serialize, serde::Deserialize, Debug, Clone, PartialEq)]
pub struct SkeletonInfo {
    /// Joint names, in the order of `parents`.
    pub joints: Vec<String>,
    /// Index of each joint's parent (−1 for the root).
    pub parents: Vec<i32>,
}

#[derive(Serialize, serde::Deserialize, Debug, Clone, PartialEq)]
pub struct CameraInfo {
    pub id: String,
    pub size: [u32; 2],
    /// Optical centre, world frame, mm.
    pub centre_mm: [f64; 3],
    /// The image corners' rays at 500 mm depth (top-left, top-right,
    /// bottom-right, bottom-left), world frame, mm: the frustum to draw.
    pub frustum_mm: Vec<[f64; 3]>,
}

#[derive(Serialize, serde::Deserialize, Debug, Clone, PartialEq)]
pub struct VolumeInfo {
    pub min_mm: [f64; 3],
    pub max_mm: [f64; 3],
    pub voxel_mm: f64,
}

impl Hello {
    pub fn new(rig: &Rig, volume: &voxcap_core::config::Volume) -> Self {
        let cameras = rig
            .cameras
            .iter()
            .map(|c| {
                let (w, h) = (c.width() as f64, c.height() as f64);
                let frustum_mm = [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)]
                    .iter()
                    .filter_map(|&(u, v)| c.unproject(glam::DVec2::new(u, v), 500.0))
                    .map(|p| p.to_array())
                    .collect();
                CameraInfo {
                    id: c.id.clone(),
                    size: [c.width(), c.height()],
                    centre_mm: c.centre_in_world().to_array(),
                    frustum_mm,
                }
            })
            .collect();
        Self {
            kind: "hello".into(),
            schema: "voxcap-pose".into(),
            version: SCHEMA_VERSION,
            rate_hz: rig.rate_hz,
            skeleton: SkeletonInfo {
                joints: Joint::NAMES.iter().map(|s| s.to_string()).collect(),
                parents: Joint::ALL
                    .iter()
                    .map(|j| j.parent().map(|p| p.index() as i32).unwrap_or(-1))
                    .collect(),
            },
            cameras,
            volume: VolumeInfo {
                min_mm: volume.min_mm.to_array(),
                max_mm: volume.max_mm.to_array(),
                voxel_mm: volume.voxel_mm,
            },
        }
    }
}

impl PoseBus {
    /// A bus whose consumers may fall `capacity` poses behind before they skip.
    pub fn new(hello: &Hello, capacity: usize) -> Arc<Self> {
        let (tx, _) = broadcast::channel(capacity.max(1));
        Arc::new(Self {
            tx: Mutex::new(Some(tx)),
            latest: Mutex::new(None),
            hello: serde_json::to_string(hello).expect("hello serialises"),
            stats: BusStats::default(),
        })
    }

    /// Publishes a pose (and, for viewers, the hull's surface voxels). Never waits.
    pub fn publish(&self, pose: Pose, surface_mm: Option<(&[glam::Vec3], f64)>) {
        let json = serde_json::to_string(&PoseMessage {
            kind: "pose",
            version: SCHEMA_VERSION,
            pose: &pose,
        })
        .expect("poses serialise");
        let voxels_json = surface_mm.map(|(pts, voxel_mm)| {
            let step = pts.len().div_ceil(VIEWER_VOXELS).max(1);
            let flat: Vec<i32> = pts
                .iter()
                .step_by(step)
                .flat_map(|p| [p.x.round() as i32, p.y.round() as i32, p.z.round() as i32])
                .collect();
            serde_json::to_string(&VoxelsMessage {
                kind: "voxels",
                version: SCHEMA_VERSION,
                pulse: pose.pulse,
                voxel_mm,
                surface: pts.len(),
                points: &flat,
            })
            .expect("voxels serialise")
        });
        let p = Arc::new(Published {
            pose,
            json,
            voxels_json,
        });
        *self.latest.lock().unwrap_or_else(|e| e.into_inner()) = Some(p.clone());
        self.stats.published.fetch_add(1, Ordering::Relaxed);
        if let Some(tx) = self.tx.lock().unwrap_or_else(|e| e.into_inner()).as_ref() {
            // No receivers is not an error: nobody is listening yet.
            let _ = tx.send(p);
        }
    }

    /// No more poses: every consumer finishes after what it has.
    pub fn close(&self) {
        self.tx.lock().unwrap_or_else(|e| e.into_inner()).take();
    }

    pub fn hello_json(&self) -> &str {
        &self.hello
    }

    pub fn latest(&self) -> Option<Arc<Published>> {
        self.latest
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    pub fn subscribe(self: &Arc<Self>, consumer: String) -> Subscription {
        let rx = match self.tx.lock().unwrap_or_else(|e| e.into_inner()).as_ref() {
            Some(tx) => tx.subscribe(),
            // Closed: a receiver whose sender is already gone.
            None => broadcast::channel(1).1,
        };
        Subscription {
            rx,
            bus: self.clone(),
            consumer,
            skipped: 0,
        }
    }

    pub fn snapshot(&self) -> StatsSnapshot {
        let s = &self.stats;
        StatsSnapshot {
            published: s.published.load(Ordering::Relaxed),
            skipped: s.skipped.load(Ordering::Relaxed),
            websocket_clients: s.websocket_clients.load(Ordering::Relaxed),
            websocket_clients_total: s.websocket_clients_total.load(Ordering::Relaxed),
            vmc_packets: s.vmc_packets.load(Ordering::Relaxed),
            vmc_errors: s.vmc_errors.load(Ordering::Relaxed),
        }
    }
}

/// One consumer's view of the bus.
pub struct Subscription {
    rx: broadcast::Receiver<Arc<Published>>,
    bus: Arc<PoseBus>,
    consumer: String,
    skipped: u64,
}

impl Subscription {
    /// The next pose; after falling behind, the newest one. `None` when the
    /// publisher is gone.
    pub async fn next(&mut self) -> Option<Arc<Published>> {
        loop {
            match self.rx.recv().await {
                Ok(p) => return Some(p),
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    if self.skipped == 0 {
                        tracing::warn!(
                            consumer = %self.consumer,
                            "pose consumer fell behind; it gets the newest poses only (skips counted in `skipped`)"
                        );
                    }
                    self.skipped += n;
                    self.bus.stats.skipped.fetch_add(n, Ordering::Relaxed);
                    // Skip everything still queued: only the newest is worth sending.
                    let mut newest = None;
                    loop {
                        match self.rx.try_recv() {
                            Ok(p) => {
                                if newest.is_some() {
                                    self.skipped += 1;
                                    self.bus.stats.skipped.fetch_add(1, Ordering::Relaxed);
                                }
                                newest = Some(p);
                            }
                            Err(broadcast::error::TryRecvError::Lagged(n)) => {
                                self.skipped += n;
                                self.bus.stats.skipped.fetch_add(n, Ordering::Relaxed);
                            }
                            Err(_) => break,
                        }
                    }
                    if let Some(p) = newest {
                        return Some(p);
                    }
                }
                Err(broadcast::error::RecvError::Closed) => return None,
            }
        }
    }

    pub fn skipped(&self) -> u64 {
        self.skipped
    }
}

/// Sends every pose on the bus as a VMC bundle to each target.
pub async fn run_vmc(bus: Arc<PoseBus>, targets: Vec<std::net::SocketAddr>) -> std::io::Result<()> {
    let local = if targets.iter().all(|t| t.ip().is_loopback()) {
        "127.0.0.1:0"
    } else {
        "0.0.0.0:0"
    };
    let sock = tokio::net::UdpSocket::bind(local).await?;
    let enc = vmc::VmcEncoder::new();
    let mut sub = bus.subscribe("vmc".into());
    let mut buf = Vec::with_capacity(2048);
    let mut failed_once = false;
    while let Some(p) = sub.next().await {
        let msgs = enc.messages(&p.pose.joints, p.pose.t_us as f64 / 1e6);
        osc::encode_bundle(&msgs, &mut buf);
        for t in &targets {
            match sock.send_to(&buf, t).await {
                Ok(_) => {
                    bus.stats.vmc_packets.fetch_add(1, Ordering::Relaxed);
                }
                Err(e) => {
                    // A target without a listener refuses datagrams: count it, log it once.
                    bus.stats.vmc_errors.fetch_add(1, Ordering::Relaxed);
                    if !failed_once {
                        tracing::warn!(target_addr = %t, error = %e, "VMC send failed (counted in vmc_errors)");
                        failed_once = true;
                    }
                }
            }
        }
    }
    Ok(())
}

/// The live outputs of a config: HTTP (viewer, `/ws`, and whatever extra
/// routes the caller adds), the extra WebSocket listener and the VMC senders.
pub struct Outputs {
    pub bus: Arc<PoseBus>,
    /// Where the viewer and `/ws` are served.
    pub http: Option<std::net::SocketAddr>,
    /// The extra WebSocket listener (`[outputs] websocket`), if any.
    pub websocket: Option<std::net::SocketAddr>,
    /// A runtime of their own, when started from synchronous code.
    runtime: Option<tokio::runtime::Runtime>,
    stop: tokio::sync::watch::Sender<bool>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl Outputs {
    /// Starts the outputs on the current tokio runtime; `extra` is merged
    /// into the HTTP router (the daemon's `/metrics` and `/health`).
    pub async fn spawn(
        cfg: &voxcap_core::config::OutputsConfig,
        http: Option<std::net::SocketAddr>,
        hello: &Hello,
        extra: axum::Router,
    ) -> anyhow::Result<Self> {
        let bus = PoseBus::new(hello, 64);
        let (stop, stop_rx) = tokio::sync::watch::channel(false);
        let stopped = move || {
            let mut rx = stop_rx.clone();
            async move {
                let _ = rx.wait_for(|s| *s).await;
            }
        };
        let mut tasks = Vec::new();
        let mut listeners = Vec::new();
        if let Some(a) = http {
            listeners.push((a, "http.listen", server::router(bus.clone()).merge(extra)));
        }
        if let Some(w) = &cfg.websocket {
            listeners.push((
                w.listen,
                "outputs.websocket.listen",
                server::router(bus.clone()),
            ));
        }
        let mut bound = Vec::new();
        for (addr, what, router) in listeners {
            let (local, task) = server::serve(addr, router, stopped())
                .await
                .map_err(|e| anyhow::anyhow!("{what}: cannot listen on {addr}: {e}"))?;
            tasks.push(tokio::spawn(async move {
                if let Ok(Err(e)) = task.await {
                    tracing::error!(error = %e, "HTTP server failed");
                }
            }));
            bound.push((what, local));
        }
        let find = |w: &str| bound.iter().find(|(k, _)| *k == w).map(|(_, a)| *a);
        if !cfg.osc.is_empty() {
            let targets: Vec<_> = cfg.osc.iter().map(|o| o.target).collect();
            let b = bus.clone();
            tasks.push(tokio::spawn(async move {
                if let Err(e) = run_vmc(b, targets).await {
                    tracing::error!(error = %e, "VMC output failed");
                }
            }));
        }
        Ok(Self {
            bus,
            http: find("http.listen"),
            websocket: find("outputs.websocket.listen"),
            runtime: None,
            stop,
            tasks,
        })
    }

    /// As [`Self::spawn`], on a one-worker runtime of their own (for
    /// synchronous callers such as `voxcap replay`).
    pub fn start(
        cfg: &voxcap_core::config::OutputsConfig,
        http: Option<std::net::SocketAddr>,
        hello: &Hello,
    ) -> anyhow::Result<Self> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("voxcap-outputs")
            .enable_all()
            .build()?;
        let mut o = runtime.block_on(Self::spawn(cfg, http, hello, axum::Router::new()))?;
        o.runtime = Some(runtime);
        Ok(o)
    }

    /// Waits until `n` WebSocket clients are connected (or `timeout`).
    pub fn wait_for_clients(&self, n: usize, timeout: std::time::Duration) -> anyhow::Result<()> {
        let t0 = std::time::Instant::now();
        while self.bus.stats.websocket_clients.load(Ordering::Relaxed) < n {
            anyhow::ensure!(
                t0.elapsed() < timeout,
                "waited {timeout:?} for {n} WebSocket client(s); {} connected",
                self.bus.stats.websocket_clients.load(Ordering::Relaxed)
            );
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        Ok(())
    }

    /// Closes the bus (clients get what is left, then a close) and stops serving.
    pub async fn stop(mut self) {
        self.bus.close();
        let _ = self.stop.send(true);
        for t in std::mem::take(&mut self.tasks) {
            let _ = tokio::time::timeout(std::time::Duration::from_secs(2), t).await;
        }
    }

    /// For [`Self::start`]ed outputs: closes the bus, serves the last pose
    /// for `linger` more, then stops.
    pub fn finish(mut self, linger: std::time::Duration) {
        self.bus.close();
        std::thread::sleep(linger);
        match self.runtime.take() {
            Some(rt) => {
                rt.block_on(self.stop());
                rt.shutdown_timeout(std::time::Duration::from_secs(1));
            }
            None => tracing::error!("Outputs::finish on spawned outputs: use stop().await"),
        }
    }
}
