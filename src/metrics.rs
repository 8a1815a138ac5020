//! The daemon's observability: counters and recent timings of the pipeline,
//! rendered as Prometheus text (`/metrics`) and a JSON health summary
//! (`/health`) together with the capture's own counters.

use crate::acquire::CameraCounters;
use crate::sync::SyncStats;
use crate::trigger::link::{LinkCounters, LinkStatus};
use serde::Serialize;
use std::collections::VecDeque;
use std::fmt::Write;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// Timings kept for quantiles (10 s at 30 Hz).
const RECENT: usize = 300;

/// The pipeline's stages, as labelled in `/metrics`.
pub const STAGES: [&str; 4] = ["silhouette", "carve", "track", "total"];

#[derive(Default)]
struct Recent {
    /// (publication instant, exposure-to-pose latency ms).
    latency: VecDeque<(Instant, f64)>,
    stage_ms: [VecDeque<f64>; 4],
    /// Every pose's latency since the start, in 1 ms bins (the last bin
    /// holds everything beyond), for the run report's whole-run quantiles.
    latency_hist: Vec<u64>,
}

/// Bins of the whole-run latency histogram, ms.
const HIST_BINS: usize = 5000;

/// Counters the pipeline thread updates.
#[derive(Default)]
pub struct PipelineMetrics {
    pub framesets_in: AtomicU64,
    pub background_framesets: AtomicU64,
    pub background_ready: AtomicBool,
    pub processed: AtomicU64,
    pub poses_out: AtomicU64,
    pub tracker_lost: AtomicU64,
    pub process_errors: AtomicU64,
    /// Framesets not carved: fewer cameras than `carve.min_cameras`.
    pub skipped_few_cameras: AtomicU64,
    /// Framesets dropped between the barrier and the pipeline (oldest first).
    pub dropped_framesets: Arc<AtomicU64>,
    pub tracking: TrackingMetrics,
    recent: Mutex<Recent>,
}

/// The tracking stage's state and its ways back from a lost person (see
/// [`crate::pipeline::Tracking`]).
#[derive(Default)]
pub struct TrackingMetrics {
    /// [`TrackingState`] as its index.
    state: AtomicU64,
    pub starts: AtomicU64,
    pub releases: AtomicU64,
    pub reanchors: AtomicU64,
    pub empty_framesets: AtomicU64,
}

/// What the tracking stage is doing, as `/health` names it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TrackingState {
    WaitingForTPose,
    Tracking,
    /// Tracking, and the fit has collapsed.
    Lost,
    /// Tracking, and the room shows no one.
    RoomEmpty,
}

impl TrackingState {
    const ALL: [TrackingState; 4] = [
        TrackingState::WaitingForTPose,
        TrackingState::Tracking,
        TrackingState::Lost,
        TrackingState::RoomEmpty,
    ];

    pub fn name(self) -> &'static str {
        match self {
            TrackingState::WaitingForTPose => "waiting-for-t-pose",
            TrackingState::Tracking => "tracking",
            TrackingState::Lost => "lost",
            TrackingState::RoomEmpty => "room-empty",
        }
    }
}

impl TrackingMetrics {
    /// Copies the tracking stage's counters and state after a step that gave `step`.
    pub fn publish(&self, t: &crate::pipeline::Tracking, step: &crate::pipeline::Step) {
        use crate::pipeline::Step;
        let state = match (step, &t.tracker) {
            (_, None) => TrackingState::WaitingForTPose,
            (Step::Empty, _) => TrackingState::RoomEmpty,
            (_, Some(tr)) if tr.lost_frames() > 0 => TrackingState::Lost,
            _ => TrackingState::Tracking,
        };
        let i = TrackingState::ALL
            .iter()
            .position(|s| *s == state)
            .unwrap_or(0);
        self.state.store(i as u64, Ordering::Relaxed);
        self.starts.store(t.starts, Ordering::Relaxed);
        self.releases.store(t.releases, Ordering::Relaxed);
        self.reanchors.store(t.reanchors, Ordering::Relaxed);
        self.empty_framesets
            .store(t.empty_framesets, Ordering::Relaxed);
    }

    pub fn state(&self) -> TrackingState {
        let i = self.state.load(Ordering::Relaxed) as usize;
        TrackingState::ALL[i.min(TrackingState::ALL.len() - 1)]
    }
}

fn push(q: &mut VecDeque<f64>, v: f64) {
    if q.len() == RECENT {
        q.pop_front();
    }
    q.push_back(v);
}

/// Nearest-rank quantile of unsorted values.
pub fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let i = ((q * s.len() as f64).ceil() as usize).clamp(1, s.len()) - 1;
    s[i]
}

impl PipelineMetrics {
    /// Metrics sharing the capture's dropped-frameset counter.
    pub fn new(dropped_framesets: Arc<AtomicU64>) -> Self {
        Self {
            dropped_framesets,
            ..Default::default()
        }
    }

    pub fn record(&self, stage_ms: [f64; 4], latency_ms: Option<f64>) {
        let mut r = self.recent.lock().unwrap_or_else(|e| e.into_inner());
        for (q, v) in r.stage_ms.iter_mut().zip(stage_ms) {
            push(q, v);
        }
        if let Some(l) = latency_ms {
            if r.latency.len() == RECENT {
                r.latency.pop_front();
            }
            r.latency.push_back((Instant::now(), l));
            if r.latency_hist.is_empty() {
                r.latency_hist = vec![0; HIST_BINS];
            }
            let bin = (l.max(0.0) as usize).min(HIST_BINS - 1);
            r.latency_hist[bin] += 1;
        }
    }

    /// Nearest-rank quantiles `qs` of every latency recorded since the
    /// start, ms (the upper edge of the 1 ms bin), or 0 with none.
    pub fn run_latency_quantiles<const N: usize>(&self, qs: [f64; N]) -> [f64; N] {
        let r = self.recent.lock().unwrap_or_else(|e| e.into_inner());
        let total: u64 = r.latency_hist.iter().sum();
        qs.map(|q| {
            if total == 0 {
                return 0.0;
            }
            let rank = ((q * total as f64).ceil() as u64).clamp(1, total);
            let mut seen = 0;
            for (bin, n) in r.latency_hist.iter().enumerate() {
                seen += n;
                if seen >= rank {
                    return (bin + 1) as f64;
                }
            }
            HIST_BINS as f64
        })
    }

    /// Poses per second over the last 2 s.
    pub fn fps(&self) -> f64 {
        let r = self.recent.lock().unwrap_or_else(|e| e.into_inner());
        let now = Instant::now();
        let n = r
            .latency
            .iter()
            .filter(|(t, _)| now.duration_since(*t).as_secs_f64() <= 2.0)
            .count();
        n as f64 / 2.0
    }

    fn latencies(&self) -> Vec<f64> {
        let r = self.recent.lock().unwrap_or_else(|e| e.into_inner());
        r.latency.iter().map(|(_, l)| *l).collect()
    }

    fn stages(&self) -> [Vec<f64>; 4] {
        let r = self.recent.lock().unwrap_or_else(|e| e.into_inner());
        std::array::from_fn(|i| r.stage_ms[i].iter().copied().collect())
    }
}

/// What `/metrics` and `/health` read: the capture's counters and the pipeline's.
pub struct Observed {
    pub cameras: Vec<(String, Arc<CameraCounters>)>,
    pub sync: Arc<Mutex<SyncStats>>,
    pub link: tokio::sync::watch::Receiver<LinkStatus>,
    pub link_counters: Arc<LinkCounters>,
    /// Whether a trigger link exists (mode `triggerbox`).
    pub has_link: bool,
    pub queue: crossbeam_channel::Receiver<crate::sync::FrameSet>,
    pub pipeline: Arc<PipelineMetrics>,
    pub bus: Arc<crate::output::PoseBus>,
    pub started: Instant,
}

/// `/health`.
#[derive(Clone, Debug, Serialize, serde::Deserialize, PartialEq)]
pub struct Health {
    /// `starting` (no pose yet), `ok`, or `degraded` (a camera or the trigger link is down).
    pub status: String,
    pub fps: f64,
    pub latency_ms: LatencyMs,
    pub dropped_framesets: u64,
    pub cameras: CamerasUp,
    pub poses: u64,
    pub trigger_connected: Option<bool>,
    pub uptime_s: f64,
    /// `waiting-for-t-pose`, `tracking`, `lost` (the fit has collapsed) or
    /// `room-empty` (tracking, and no one in the room).
    #[serde(default)]
    pub tracking: String,
}

#[derive(Clone, Debug, Serialize, serde::Deserialize, PartialEq)]
pub struct LatencyMs {
    pub p50: f64,
    pub p99: f64,
}

#[derive(Clone, Debug, Serialize, serde::Deserialize, PartialEq)]
pub struct CamerasUp {
    pub live: usize,
    pub total: usize,
}

impl Observed {
    pub fn health(&self) -> Health {
        let live = self
            .cameras
            .iter()
            .filter(|(_, c)| c.connected.load(Ordering::Relaxed))
            .count();
        let lat = self.pipeline.latencies();
        let poses = self.pipeline.poses_out.load(Ordering::Relaxed);
        let link_up = self.has_link.then(|| self.link.borrow().connected);
        let status = if poses == 0 {
            "starting"
        } else if live < self.cameras.len() || link_up == Some(false) {
            "degraded"
        } else {
            "ok"
        };
        Health {
            status: status.into(),
            fps: self.pipeline.fps(),
            latency_ms: LatencyMs {
                p50: quantile(&lat, 0.5),
                p99: quantile(&lat, 0.99),
            },
            dropped_framesets: self.pipeline.dropped_framesets.load(Ordering::Relaxed),
            cameras: CamerasUp {
                live,
                total: self.cameras.len(),
            },
            poses,
            trigger_connected: link_up,
            uptime_s: self.started.elapsed().as_secs_f64(),
            tracking: self.pipeline.tracking.state().name().into(),
        }
    }

    /// Prometheus text exposition format 0.0.4.
    pub fn prometheus(&self) -> String {
        let mut s = String::new();
        let mut family = |name: &str, kind: &str, help: &str, rows: Vec<(String, f64)>| {
            let _ = writeln!(s, "# HELP {name} {help}\n# TYPE {name} {kind}");
            for (labels, v) in rows {
                let _ = writeln!(s, "{name}{labels} {v}");
            }
        };
        let cam = |f: &dyn Fn(&CameraCounters) -> u64| -> Vec<(String, f64)> {
            self.cameras
                .iter()
                .map(|(id, c)| (format!("{{camera=\"{id}\"}}"), f(c) as f64))
                .collect()
        };
        let ld = |a: &AtomicU64| a.load(Ordering::Relaxed);
        family(
            "voxcap_camera_frames_total",
            "counter",
            "Frames delivered by each camera.",
            cam(&|c| ld(&c.frames)),
        );
        let mut drops = Vec::new();
        for (id, c) in &self.cameras {
            for (reason, v) in [
                ("no_buffer", ld(&c.no_buffer)),
                ("queue_full", ld(&c.queue_full)),
                ("bad_frame", ld(&c.bad_frames)),
                ("missed_trigger", ld(&c.missed_triggers)),
            ] {
                drops.push((format!("{{camera=\"{id}\",reason=\"{reason}\"}}"), v as f64));
            }
        }
        family(
            "voxcap_camera_frames_dropped_total",
            "counter",
            "Frames dropped before the sync barrier, by reason.",
            drops,
        );
        family(
            "voxcap_camera_incomplete_buffers_total",
            "counter",
            "Incomplete buffers (lost packets) per camera.",
            cam(&|c| ld(&c.incomplete)),
        );
        family(
            "voxcap_camera_reopens_total",
            "counter",
            "Times each camera was opened.",
            cam(&|c| ld(&c.opens)),
        );
        family(
            "voxcap_camera_up",
            "gauge",
            "1 while the camera is connected.",
            cam(&|c| c.connected.load(Ordering::Relaxed) as u64),
        );
        let sync = self.sync.lock().map(|s| s.clone()).unwrap_or_default();
        family(
            "voxcap_framesets_total",
            "counter",
            "Framesets out of the sync barrier, by completeness.",
            vec![
                ("{completeness=\"complete\"}".into(), sync.complete as f64),
                (
                    "{completeness=\"incomplete\"}".into(),
                    sync.incomplete as f64,
                ),
            ],
        );
        family(
            "voxcap_sync_frames_dropped_total",
            "counter",
            "Frames the barrier dropped, by reason.",
            vec![
                ("{reason=\"late\"}".into(), sync.late_frames as f64),
                (
                    "{reason=\"duplicate\"}".into(),
                    sync.duplicate_frames as f64,
                ),
                ("{reason=\"stale\"}".into(), sync.stale_frames as f64),
                ("{reason=\"settling\"}".into(), sync.settling_frames as f64),
            ],
        );
        family(
            "voxcap_sync_resyncs_total",
            "counter",
            "Cameras re-anchored by the barrier.",
            vec![(String::new(), sync.resyncs as f64)],
        );
        let p = &self.pipeline;
        family(
            "voxcap_framesets_dropped_total",
            "counter",
            "Whole framesets dropped (oldest first) because compute fell behind.",
            vec![(String::new(), ld(&p.dropped_framesets) as f64)],
        );
        family(
            "voxcap_queue_depth",
            "gauge",
            "Framesets waiting for the pipeline.",
            vec![(String::new(), self.queue.len() as f64)],
        );
        family(
            "voxcap_framesets_processed_total",
            "counter",
            "Framesets through the pipeline.",
            vec![(String::new(), ld(&p.processed) as f64)],
        );
        family(
            "voxcap_poses_total",
            "counter",
            "Poses published.",
            vec![(String::new(), ld(&p.poses_out) as f64)],
        );
        family(
            "voxcap_tracker_lost_total",
            "counter",
            "Framesets on which the fit collapsed.",
            vec![(String::new(), ld(&p.tracker_lost) as f64)],
        );
        let tr = &p.tracking;
        family(
            "voxcap_tracks_total",
            "counter",
            "Tracks, by how they ended or began: started (from a T-pose), released (the room stayed empty).",
            vec![
                ("{event=\"started\"}".into(), ld(&tr.starts) as f64),
                ("{event=\"released\"}".into(), ld(&tr.releases) as f64),
            ],
        );
        family(
            "voxcap_tracker_reanchors_total",
            "counter",
            "Collapsed fits restarted from a T-pose.",
            vec![(String::new(), ld(&tr.reanchors) as f64)],
        );
        family(
            "voxcap_empty_framesets_total",
            "counter",
            "Framesets that showed no one while tracking (no pose).",
            vec![(String::new(), ld(&tr.empty_framesets) as f64)],
        );
        let state = tr.state();
        family(
            "voxcap_tracking_state",
            "gauge",
            "1 for the tracking stage's current state.",
            TrackingState::ALL
                .iter()
                .map(|s| {
                    (
                        format!("{{state=\"{}\"}}", s.name()),
                        (*s == state) as u8 as f64,
                    )
                })
                .collect(),
        );
        family(
            "voxcap_pipeline_errors_total",
            "counter",
            "Framesets the pipeline could not process.",
            vec![(String::new(), ld(&p.process_errors) as f64)],
        );
        family(
            "voxcap_framesets_skipped_total",
            "counter",
            "Framesets not carved, by reason (too_few_cameras: under carve.min_cameras).",
            vec![(
                "{reason=\"too_few_cameras\"}".into(),
                ld(&p.skipped_few_cameras) as f64,
            )],
        );
        let stages = p.stages();
        let mut rows = Vec::new();
        for (name, v) in STAGES.iter().zip(&stages) {
            for q in [0.5, 0.99] {
                rows.push((
                    format!("{{stage=\"{name}\",quantile=\"{q}\"}}"),
                    quantile(v, q),
                ));
            }
        }
        family(
            "voxcap_stage_ms",
            "gauge",
            "Per-stage compute time over the last 300 framesets, ms.",
            rows,
        );
        let lat = p.latencies();
        family(
            "voxcap_latency_ms",
            "gauge",
            "Exposure to pose publication over the last 300 poses, ms.",
            vec![
                ("{quantile=\"0.5\"}".into(), quantile(&lat, 0.5)),
                ("{quantile=\"0.99\"}".into(), quantile(&lat, 0.99)),
            ],
        );
        let st = self.link.borrow().clone();
        if self.has_link {
            family(
                "voxcap_trigger_connected",
                "gauge",
                "1 while the triggerbox link is up.",
                vec![(String::new(), st.connected as u64 as f64)],
            );
            let lc = &self.link_counters;
            family(
                "voxcap_trigger_reconnects_total",
                "counter",
                "Triggerbox link connects.",
                vec![(String::new(), ld(&lc.connects) as f64)],
            );
            family(
                "voxcap_trigger_garbage_bytes_total",
                "counter",
                "Bytes from the triggerbox that were not a message.",
                vec![(String::new(), ld(&lc.garbage_bytes) as f64)],
            );
        }
        if let Some(fit) = st.fit {
            family(
                "voxcap_clock_residual_us",
                "gauge",
                "RMS residual of the trigger clock model, µs.",
                vec![(String::new(), fit.residual_rms_us)],
            );
        }
        let b = self.bus.snapshot();
        family(
            "voxcap_output_skipped_poses_total",
            "counter",
            "Poses consumers skipped because they fell behind.",
            vec![(String::new(), b.skipped as f64)],
        );
        family(
            "voxcap_websocket_clients",
            "gauge",
            "Connected WebSocket clients.",
            vec![(String::new(), b.websocket_clients as f64)],
        );
        family(
            "voxcap_vmc_packets_total",
            "counter",
            "VMC bundles sent.",
            vec![(String::new(), b.vmc_packets as f64)],
        );
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_quantiles() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(quantile(&v, 0.5), 50.0);
        assert_eq!(quantile(&v, 0.99), 99.0);
        assert_eq!(quantile(&[], 0.5), 0.0);
    }
}
