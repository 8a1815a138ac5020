//! The triggerbox link against the simulated device on a real pty: the
//! version handshake, synchronised start, the clock model, and recovery from
//! garbage, stalls, a device reset and the device node vanishing.

use simcams::triggerbox::{DeviceOptions, Fault, SimTriggerbox};
use std::sync::Arc;
use std::time::Duration;
use voxcap::trigger::link::{ArmGate, LinkCounters, LinkError, LinkSettings, LinkStatus, run};

fn settings(link: &std::path::Path) -> LinkSettings {
    let mut s = LinkSettings::new(link.to_path_buf(), 30.0);
    s.start_gap = Duration::from_millis(300);
    s.open_wait = Duration::from_millis(50);
    s.stall_after = Duration::from_millis(600);
    s
}

/// Runs the link for `secs`, sampling the status every 100 ms.
fn drive(
    s: LinkSettings,
    secs: f64,
) -> (Vec<LinkStatus>, Arc<LinkCounters>, Result<(), LinkError>) {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let counters = Arc::new(LinkCounters::default());
    let (tx, rx) = tokio::sync::watch::channel(LinkStatus::default());
    let c2 = counters.clone();
    let (stx, srx) = tokio::sync::oneshot::channel::<()>();
    let history = rt.block_on(async move {
        let link = tokio::spawn(run(
            s,
            async move {
                let _ = srx.await;
            },
            tx,
            c2,
        ));
        let mut hist = Vec::new();
        let t0 = tokio::time::Instant::now();
        while t0.elapsed().as_secs_f64() < secs && !link.is_finished() {
            tokio::time::sleep(Duration::from_millis(100)).await;
            hist.push(rx.borrow().clone());
        }
        let _ = stx.send(());
        let r = link.await.unwrap();
        (hist, r)
    });
    (history.0, counters, history.1)
}

#[test]
fn handshake_start_and_clock_model() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("ttyTB");
    let dev = SimTriggerbox::start(DeviceOptions::new(link.clone())).unwrap();
    let (hist, counters, r) = drive(settings(&link), 3.0);
    r.unwrap();
    let last = hist.last().unwrap();
    assert_eq!(last.firmware, Some(14));
    assert!(last.running && last.connected);
    assert_eq!(last.generation, 1);
    let fit = last.fit.expect("a clock model after ~2 s of queries");
    // 30 Hz asks for prescaler 64, top 8333: 30.0012 Hz, 33332.0 µs per pulse.
    assert!(
        (fit.gain_us - 1e6 / 30.0012).abs() < 50.0,
        "gain {} µs/pulse",
        fit.gain_us
    );
    assert!(
        fit.residual_rms_us < 2000.0,
        "residual {} µs",
        fit.residual_rms_us
    );
    assert!(fit.samples >= 10);
    // S1 went out at started_us; pulse 1 fires one period later.
    let started = last.started_us.unwrap() as f64;
    let p1 = fit.host_us_of(1.0);
    assert!(
        (p1 - started - fit.gain_us).abs() < 5000.0,
        "pulse 1 at {:.0} µs after S1",
        p1 - started
    );
    let c = counters.snapshot();
    assert_eq!(
        (
            c.garbage_bytes,
            c.checksum_errors,
            c.device_resets,
            c.disconnects
        ),
        (0, 0, 0, 0)
    );
    assert!(dev.stats.pulses.load(std::sync::atomic::Ordering::Relaxed) > 50);
    dev.stop().unwrap();
}

/// A simulated device, and link settings whose arm gate covers one
/// camera, `cam00`, armed when the returned flag is set (waiting at most
/// `timeout`). The directory and device live as long as the caller keeps them.
fn gated_link(
    timeout: Duration,
) -> (
    tempfile::TempDir,
    SimTriggerbox,
    Arc<std::sync::atomic::AtomicBool>,
    LinkSettings,
) {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("ttyTB");
    let dev = SimTriggerbox::start(DeviceOptions::new(link.clone())).unwrap();
    let armed = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let a = armed.clone();
    let mut s = settings(&link);
    s.arm_gate = Some(ArmGate {
        unarmed: Arc::new(move || {
            if a.load(std::sync::atomic::Ordering::SeqCst) {
                Vec::new()
            } else {
                vec!["cam00".to_string()]
            }
        }),
        timeout,
    });
    (dir, dev, armed, s)
}

#[test]
fn the_first_pulse_waits_for_every_camera_to_arm() {
    let (_dir, _dev, armed, s) = gated_link(Duration::from_secs(60));
    // The camera arms 1.5 s in: well after the handshake and the 300 ms gap.
    let a = armed.clone();
    let armer = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(1500));
        let at = voxcap::clock::now_us();
        a.store(true, std::sync::atomic::Ordering::SeqCst);
        at
    });
    let (hist, _, r) = drive(s, 3.0);
    r.unwrap();
    let armed_us = armer.join().unwrap();
    let last = hist.last().unwrap();
    assert!(last.running && last.generation == 1, "{last:?}");
    // S1 went out after the camera armed, never before.
    let started = last.started_us.unwrap();
    assert!(
        started >= armed_us,
        "S1 at {started} µs, armed at {armed_us} µs"
    );
    assert!(
        hist.iter().any(|h| h.firmware == Some(14) && !h.running),
        "the link was up and waiting at some sample"
    );
}

#[test]
fn a_camera_that_never_arms_does_not_hold_the_pulses_back() {
    // The flag is never set: the camera never arms.
    let (_dir, _dev, _never, s) = gated_link(Duration::from_millis(400));
    // Past the 400 ms wait the pulses start anyway (and keep coming).
    let (hist, _, r) = drive(s, 2.5);
    r.unwrap();
    let last = hist.last().unwrap();
    assert!(last.running && last.generation == 1, "{last:?}");
    assert!(last.last_pulse.is_some_and(|p| p > 0), "{last:?}");
}

#[test]
fn wrong_firmware_is_refused_with_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("ttyTB");
    let mut o = DeviceOptions::new(link.clone());
    o.version = 13;
    let _dev = SimTriggerbox::start(o).unwrap();
    let (_, _, r) = drive(settings(&link), 3.0);
    let e = r.unwrap_err().to_string();
    assert!(
        e.contains("version 13") && e.contains("expected 14") && e.contains("ttyTB"),
        "{e}"
    );
}

#[test]
fn recovers_from_garbage_stall_reset_and_unplug() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("ttyTB");
    let mut o = DeviceOptions::new(link.clone());
    o.faults = vec![
        Fault::Garbage {
            at_s: 1.5,
            bytes: 300,
        },
        Fault::Stall {
            at_s: 2.5,
            ms: 1200,
        },
        Fault::Reset { at_s: 5.0 },
        Fault::Unplug { at_s: 7.5, ms: 700 },
    ];
    o.garble_ratio = 0.002;
    let _dev = SimTriggerbox::start(o).unwrap();
    let (hist, counters, r) = drive(settings(&link), 11.5);
    r.unwrap();
    let c = counters.snapshot();
    eprintln!("{c:?}");
    assert!(
        c.garbage_bytes > 0 || c.checksum_errors > 0 || c.bad_lengths > 0,
        "garbage was seen and skipped"
    );
    assert!(c.stalls >= 1, "the stall was noticed");
    assert!(c.device_resets >= 1, "the reset was noticed");
    assert!(
        c.disconnects >= 1 && c.connects >= 2,
        "the unplugged device was reopened"
    );
    let last = hist.last().unwrap();
    assert!(
        last.connected && last.running,
        "running again at the end: {last:?}"
    );
    assert!(
        last.generation >= 3,
        "restarted after the reset and after the unplug: generation {}",
        last.generation
    );
    let fit = last
        .fit
        .expect("a fresh clock model after the last restart");
    assert!(
        (fit.gain_us - 1e6 / 30.0012).abs() < 100.0,
        "gain {}",
        fit.gain_us
    );
    // Every generation's pulse counter restarted: the last pulse seen is small.
    assert!(last.last_pulse.unwrap() < 200);
}
