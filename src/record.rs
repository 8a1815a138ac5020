//! `voxcap record`: framesets from live cameras into a session on disk.
//!
//! The capture runs as in the daemon; a writer thread of its own takes
//! framesets from a bounded queue (full: the frameset is dropped and
//! counted, acquisition never waits) and appends them to the session. The
//! trigger's status and clock model are logged to `trigger.jsonl` once a
//! second, and the final report goes to `record.json`. SIGINT/SIGTERM (the
//! `shutdown` future) close the session cleanly; a write error (disk full)
//! stops the recording with the error reported, and every frameset written
//! before it stays readable (the format is append-only with per-record
//! checksums).

use crate::capture::Capture;
use crate::sync::FrameSet;
use serde::Serialize;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};
use voxcap_core::config::{Backend, Config};
use voxcap_core::session::{
    FORMAT_NAME, FORMAT_VERSION, FrameRef, Manifest, SessionWriter, Source,
};

/// When to stop.
#[derive(Clone, Debug, Default)]
pub struct RecordOptions {
    pub out: PathBuf,
    pub seconds: Option<f64>,
    pub framesets: Option<u64>,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct CameraReport {
    pub id: String,
    pub frames: u64,
    /// Frames written to the session.
    pub recorded: u64,
    /// Frames dropped before the barrier (no buffer, queue full, incomplete,
    /// bad, a trigger the camera missed).
    pub drops: u64,
    pub incomplete_buffers: u64,
    pub reopens: u64,
    /// Framesets it was missing from.
    pub missing: u64,
    /// Its frames that came after their frameset had gone out.
    pub late: u64,
    pub readded: u64,
}

/// What `voxcap record` prints and writes to `record.json`.
#[derive(Clone, Debug, Default, Serialize)]
pub struct RecordReport {
    pub session: String,
    pub framesets_written: u64,
    pub complete: u64,
    pub incomplete: u64,
    pub pulse_first: Option<u64>,
    pub pulse_last: Option<u64>,
    /// Framesets dropped: barrier queue full, or recorder queue full.
    pub dropped_framesets: u64,
    /// Framesets of pulses fired before the trigger stopped that came after
    /// `--framesets` was reached (not written; with `--seconds` or a signal
    /// they are written).
    pub after_limit: u64,
    pub bytes: u64,
    pub seconds: f64,
    /// Bytes written per second of recording, MB/s (10^6).
    pub write_mb_s: f64,
    /// Why it stopped: `limit`, `signal`, `write-error`, `trigger-error`.
    pub stopped_by: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    pub cameras: Vec<CameraReport>,
    pub link: crate::trigger::link::LinkCounts,
    pub sync: crate::sync::SyncStats,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub clock: Option<crate::trigger::clock::ClockFit>,
}

enum ToWriter {
    Set(FrameSet),
    Log(serde_json::Value),
}

/// Counts a frameset the writer had no room for, logging the first.
fn writer_dropped(drops: &mut u64) {
    if *drops == 0 {
        tracing::warn!("recorder behind the cameras: frameset dropped (further drops are counted)");
    }
    *drops += 1;
}

/// Records until the limit, `shutdown`, or an error.
pub async fn record(
    cfg: &Config,
    opts: &RecordOptions,
    shutdown: impl std::future::Future<Output = ()>,
) -> anyhow::Result<RecordReport> {
    let rt = tokio::runtime::Handle::current();
    let sim = cfg.raw.acquisition.backend == Backend::Sim;
    let manifest = Manifest {
        format: FORMAT_NAME.into(),
        version: FORMAT_VERSION,
        created_unix_ms: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_millis() as u64)
            .unwrap_or(0),
        rig: voxcap_core::rig::RigFile::from_rig(&cfg.rig),
        pixel_format: voxcap_core::session::PixelFormat::Mono8,
        codec: cfg.raw.recording.codec,
        // A simulated room shows the empty room first; a real one is learnt by `voxcap background`.
        background_framesets: if cfg.raw.acquisition.backend == Backend::Replay {
            // Pulse 1 replays the source's first frameset: its empty room leads here too.
            cfg.raw
                .acquisition
                .replay
                .as_ref()
                .and_then(|d| voxcap_core::session::SessionReader::open(d).ok())
                .map(|r| r.manifest().background_framesets)
                .unwrap_or(0)
        } else if sim {
            cfg.raw
                .simulate
                .as_ref()
                .map(|s| s.background_pulses.saturating_sub(2))
                .unwrap_or(0)
        } else {
            0
        },
        framesets: None,
        truth: false,
        masks: false,
        source: Source {
            kind: "live".into(),
            detail: serde_json::json!({ "config": cfg.source.display().to_string(), "trigger": format!("{:?}", cfg.raw.trigger.mode), "backend": format!("{:?}", cfg.raw.acquisition.backend) }),
        },
    };
    let writer = SessionWriter::create(&opts.out, manifest)?;
    let capture = Capture::start(cfg, &rt)?;

    // Writer thread with a bounded queue.
    let (tx, rx) = crossbeam_channel::bounded::<ToWriter>(cfg.raw.recording.queue_depth.max(1));
    let failed = Arc::new(AtomicBool::new(false));
    let written = Arc::new(AtomicU64::new(0));
    let (f2, w2) = (failed.clone(), written.clone());
    let writer_thread = std::thread::Builder::new().name("recorder".into()).spawn(
        move || -> (SessionWriter, Option<String>, Option<u64>, Option<u64>) {
            let mut w = writer;
            let (mut first, mut last) = (None, None);
            for msg in rx {
                match msg {
                    ToWriter::Log(v) => {
                        if let Err(e) = w.append_jsonl("trigger.jsonl", &v) {
                            f2.store(true, Ordering::Relaxed);
                            return (w, Some(e.to_string()), first, last);
                        }
                    }
                    ToWriter::Set(fs) => {
                        let refs: Vec<FrameRef<'_>> = fs
                            .frames
                            .iter()
                            .flatten()
                            .map(|f| FrameRef {
                                camera: f.camera,
                                frame_counter: f.frame_counter,
                                camera_timestamp_us: f.camera_timestamp_us,
                                arrival_us: f.arrival_us as i64,
                                width: f.width,
                                height: f.height,
                                pixels: &f.pixels,
                            })
                            .collect();
                        if let Err(e) = w.write_frameset(fs.pulse, fs.t_us as i64, &refs) {
                            f2.store(true, Ordering::Relaxed);
                            return (w, Some(e.to_string()), first, last);
                        }
                        first.get_or_insert(fs.pulse);
                        last = Some(fs.pulse);
                        w2.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
            (w, None, first, last)
        },
    )?;

    tokio::pin!(shutdown);
    let started = Instant::now();
    let mut writer_drops = 0u64;
    let mut stopped_by = "limit".to_string();
    let mut last_log = Instant::now();
    let limit_reached = |n: u64, t: f64| {
        opts.framesets.is_some_and(|m| n >= m) || opts.seconds.is_some_and(|s| t >= s)
    };
    let fs_rx = capture.framesets.clone();
    let mut accepted = 0u64;
    loop {
        if failed.load(Ordering::Relaxed) {
            stopped_by = "write-error".into();
            break;
        }
        if capture.trigger_failed() {
            stopped_by = "trigger-error".into();
            break;
        }
        if limit_reached(accepted, started.elapsed().as_secs_f64()) {
            break;
        }
        let next = {
            let rx = fs_rx.clone();
            tokio::task::spawn_blocking(move || rx.recv_timeout(Duration::from_millis(50)))
        };
        let got = tokio::select! {
            _ = &mut shutdown => { stopped_by = "signal".into(); break; }
            r = next => r.ok().and_then(|r| r.ok()),
        };
        if let Some(fs) = got {
            match tx.try_send(ToWriter::Set(fs)) {
                Ok(()) => accepted += 1,
                Err(crossbeam_channel::TrySendError::Full(_)) => writer_dropped(&mut writer_drops),
                Err(crossbeam_channel::TrySendError::Disconnected(_)) => {
                    stopped_by = "write-error".into();
                    break;
                }
            }
        }
        if last_log.elapsed() >= Duration::from_secs(1) {
            last_log = Instant::now();
            let st = capture.link.borrow().clone();
            let v = serde_json::json!({ "t_us": crate::clock::now_us(), "status": st, "counters": capture.link_counters.snapshot() });
            let _ = tx.try_send(ToWriter::Log(v));
        }
    }
    // Stop the pulses, then take the framesets of pulses already fired:
    // their frames are still on the way (cameras, barrier, queues). The
    // barrier sends each by its deadline, so once nothing has come for two
    // deadlines and three periods it holds nothing more. No new frames come,
    // so these wait for the writer (up to a second each) instead of being
    // dropped when its queue is full.
    let mut capture = capture;
    let trigger_err = capture.stop_trigger().await.err();
    let mut after_limit = 0u64;
    if stopped_by != "write-error" {
        let rate = cfg.raw.trigger.rate_hz.unwrap_or(cfg.rig.rate_hz).max(1.0);
        let quiet =
            Duration::from_secs_f64((2.0 * cfg.raw.sync.deadline_ms / 1e3 + 3.0 / rate).max(0.2));
        let give_up = Instant::now() + Duration::from_secs(3);
        while Instant::now() < give_up {
            let rx = fs_rx.clone();
            let got = tokio::task::spawn_blocking(move || rx.recv_timeout(quiet))
                .await
                .ok()
                .and_then(|r| r.ok());
            let Some(fs) = got else { break };
            if opts.framesets.is_some_and(|m| accepted >= m) {
                after_limit += 1;
                continue;
            }
            match tx.send_timeout(ToWriter::Set(fs), Duration::from_secs(1)) {
                Ok(()) => accepted += 1,
                Err(crossbeam_channel::SendTimeoutError::Timeout(_)) => {
                    writer_dropped(&mut writer_drops)
                }
                Err(crossbeam_channel::SendTimeoutError::Disconnected(_)) => break,
            }
        }
    }
    let seconds = started.elapsed().as_secs_f64();
    let link_status = capture.link.borrow().clone();
    let link_counts = capture.link_counters.snapshot();
    let barrier_drops = capture.dropped_framesets.load(Ordering::Relaxed);
    let cams: Vec<(String, crate::acquire::CameraCounts)> = capture
        .cameras
        .iter()
        .map(|c| (c.id.clone(), c.counters.snapshot()))
        .collect();
    let sync_stats = capture.sync.clone();
    let trigger_err = capture
        .stop()
        .await
        .err()
        .or(trigger_err)
        .map(|e| format!("{e:#}"));
    let sync = sync_stats.lock().ok().map(|s| s.clone());
    drop(tx);
    let (w, write_err, first, last) = writer_thread
        .join()
        .map_err(|_| anyhow::anyhow!("recorder thread panicked"))?;
    let stats = w.stats();
    let session = w.dir().display().to_string();
    let finish_err = if write_err.is_none() {
        w.finish().err().map(|e| e.to_string())
    } else {
        None
    };
    let sync = sync.unwrap_or_default();
    let mut report = RecordReport {
        session,
        framesets_written: written.load(Ordering::Relaxed),
        complete: 0,
        incomplete: 0,
        pulse_first: first,
        pulse_last: last,
        dropped_framesets: barrier_drops + writer_drops,
        after_limit,
        bytes: stats.bytes,
        seconds,
        write_mb_s: stats.bytes as f64 / 1e6 / seconds.max(1e-9),
        stopped_by,
        error: write_err.or(finish_err).or(trigger_err),
        cameras: cams
            .into_iter()
            .map(|(id, c)| CameraReport {
                id,
                frames: c.frames,
                recorded: 0,
                drops: c.no_buffer + c.queue_full + c.incomplete + c.bad_frames + c.missed_triggers,
                incomplete_buffers: c.incomplete,
                reopens: c.opens.saturating_sub(1),
                missing: 0,
                late: 0,
                readded: 0,
            })
            .collect(),
        link: link_counts,
        sync: sync.clone(),
        clock: link_status.fit,
    };
    for (i, c) in report.cameras.iter_mut().enumerate() {
        c.missing = sync.missing.get(i).copied().unwrap_or(0);
        c.late = sync.late.get(i).copied().unwrap_or(0);
        c.readded = sync.readded.get(i).copied().unwrap_or(0);
    }
    // Completeness of what was written, from the session itself.
    if let Ok(r) = voxcap_core::session::SessionReader::open(std::path::Path::new(&report.session))
    {
        let info = crate::info::info(&r);
        report.complete = info.complete;
        report.incomplete = info.incomplete;
        for fs in r.index() {
            for f in &fs.frames {
                if let Some(c) = report.cameras.get_mut(f.camera as usize) {
                    c.recorded += 1;
                }
            }
        }
    }
    let _ = std::fs::write(
        std::path::Path::new(&report.session).join("record.json"),
        serde_json::to_string_pretty(&report)?,
    );
    Ok(report)
}
