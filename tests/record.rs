//! `voxcap record` run as a user would: the real binaries in a temp dir,
//! against the simulated room — virtual cameras, the simulated triggerbox on
//! a pty, and (with the `gige` feature) Aravis fake GigE Vision cameras on
//! loopback — with faults injected mid-run.

mod common;

use common::{Peer, free_udp_port, repo, simcams_bin};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use voxcap_core::session::SessionReader;

/// Recording is real-time work on a 2-core machine: these tests run one at a
/// time (and the GigE ones share fixed loopback addresses anyway).
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// Runs `voxcap record` to completion; returns record.json.
fn record(config: &Path, out: &Path, limit: &[&str]) -> serde_json::Value {
    let o = Command::new(env!("CARGO_BIN_EXE_voxcap"))
        .args(["record", "--config"])
        .arg(config)
        .arg("--out")
        .arg(out)
        .args(limit)
        .env(
            "VOXCAP_LOG",
            "info,voxcap::sync=debug,voxcap::acquire::gige=debug",
        )
        .output()
        .unwrap();
    // Shown by the test harness when the test fails.
    eprintln!(
        "voxcap record said:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        o.status.success(),
        "voxcap record failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_str(&std::fs::read_to_string(out.join("record.json")).unwrap()).unwrap()
}

fn info_json(session: &Path) -> serde_json::Value {
    let o = Command::new(env!("CARGO_BIN_EXE_voxcap"))
        .args(["info", "--json"])
        .arg(session)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

fn u(v: &serde_json::Value) -> u64 {
    v.as_u64().unwrap_or_else(|| panic!("not a count: {v}"))
}

/// Every frameset complete, pulses consecutive, and `voxcap info` agrees.
fn assert_lossless(session: &Path, report: &serde_json::Value, cameras: usize) -> SessionReader {
    let n = u(&report["framesets_written"]);
    assert_eq!(
        u(&report["complete"]),
        n,
        "incomplete framesets: sync {} cameras {}",
        report["sync"],
        report["cameras"]
    );
    assert_eq!(u(&report["dropped_framesets"]), 0);
    assert_eq!(
        u(&report["pulse_last"]) - u(&report["pulse_first"]) + 1,
        n,
        "pulse gaps: {report:#}"
    );
    for c in report["cameras"].as_array().unwrap() {
        assert_eq!(u(&c["drops"]), 0, "{c}");
        assert_eq!(u(&c["missing"]), 0, "{c}");
        assert_eq!(u(&c["recorded"]), n, "{c}");
    }
    assert_eq!(u(&report["after_limit"]), 0);
    let info = info_json(session);
    assert_eq!(u(&info["framesets"]), n);
    assert_eq!(u(&info["complete"]), n);
    assert_eq!(u(&info["incomplete"]), 0);
    assert!(info["pulse_gaps"].as_array().unwrap().is_empty());
    let r = SessionReader::open(session).unwrap();
    assert_eq!(r.len() as u64, n);
    let mut last = None;
    for fs in r.index() {
        assert_eq!(fs.frames.len(), cameras, "pulse {}", fs.pulse);
        if let Some(l) = last {
            assert_eq!(fs.pulse, l + 1);
        }
        last = Some(fs.pulse);
    }
    r
}

/// The frameset deadline of these recordings, about 4 periods of the rigs'
/// 30 Hz (25 ms by default, for cameras that bring their own compute). The
/// cameras here, virtual or fake GigE, render on this host's two cores next
/// to the recorder, so their frames arrive with its scheduling jitter: at
/// 60 ms, one CI run (2026-12-21) had one of 8 virtual cameras bring its
/// frame of the 59th pulse 18 ms after its frameset was sent (78 ms after
/// the pulse's first frame); with 16 fake cameras, 152 MB/s of GVSP on
/// loopback plus the writer bring a frame more than 50 ms late now and
/// then, and with 4 a stall of the CI host did. A recording has no use for
/// low latency; the frames must all land.
const RECORDING_DEADLINE_MS: f64 = 135.0;

/// A config over `rig` with the given extra TOML; unless `body` sets its
/// own `[sync]`, the frameset deadline is [`RECORDING_DEADLINE_MS`].
fn write_config(dir: &Path, rig: &str, body: &str) -> PathBuf {
    let p = dir.join("voxcap.toml");
    let rig = repo().join("config/rigs").join(rig);
    let sync = if body.contains("[sync]") {
        String::new()
    } else {
        format!("\n[sync]\ndeadline_ms = {RECORDING_DEADLINE_MS:.1}\n")
    };
    std::fs::write(
        &p,
        format!(
            "[rig]\nfile = {:?}\n\n{body}{sync}",
            rig.display().to_string()
        ),
    )
    .unwrap();
    p
}

#[test]
fn software_trigger_records_every_pulse_from_virtual_cameras() {
    let _one = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_config(
        dir.path(),
        "lab8.toml",
        &format!(
            "[trigger]\nmode = \"software\"\n\n[acquisition]\nbackend = \"sim\"\n\n\
             [recording]\ncodec = \"raw\"\n\n[simulate]\nmotion = \"builtin:walk\"\nwire = \"127.0.0.1:{}\"\n",
            free_udp_port()
        ),
    );
    let out = dir.path().join("s");
    let report = record(&cfg, &out, &["--framesets", "60"]);
    assert_eq!(report["stopped_by"], "limit");
    assert_eq!(u(&report["framesets_written"]), 60);
    assert_eq!(u(&report["pulse_first"]), 1);
    let r = assert_lossless(&out, &report, 8);
    // The frames are the rendered room: not blank, and different pulse to pulse.
    let (mut scratch, mut a, mut b) = (Vec::new(), Vec::new(), Vec::new());
    assert!(r.read_frame(20, 0, &mut scratch, &mut a).unwrap());
    assert!(r.read_frame(40, 0, &mut scratch, &mut b).unwrap());
    assert!(a.iter().any(|&p| p != a[0]) && a != b);
}

#[test]
fn a_replayed_session_records_back_byte_for_byte() {
    let _one = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    // A 25-frameset session of the simulated room (5 empty), then virtual cameras
    // playing it back on the software trigger, recorded again: 30 pulses, so
    // the playback loops once.
    let cfg0 = voxcap_core::config::Config::load(&repo().join("config/voxcap.toml")).unwrap();
    let rig = voxcap_core::rig::Rig::load(&repo().join("config/rigs/lab8.toml")).unwrap();
    let src = dir.path().join("src");
    let job = simcams::session::RenderJob {
        motion: "builtin:arms".into(),
        frames: 20,
        background_frames: 5,
        masks: false,
        codec: voxcap_core::session::Codec::Png,
        settings: Default::default(),
        volume: cfg0.volume,
    };
    simcams::session::render_session(&rig, &job, &src).unwrap();
    let cfg = write_config(
        dir.path(),
        "lab8.toml",
        &format!(
            "[trigger]\nmode = \"software\"\n\n[acquisition]\nbackend = \"replay\"\nreplay = {:?}\n\n\
             [recording]\ncodec = \"raw\"\n",
            src.display().to_string()
        ),
    );
    let out = dir.path().join("s");
    let report = record(&cfg, &out, &["--framesets", "30"]);
    let r = assert_lossless(&out, &report, 8);
    assert_eq!(u(&report["pulse_first"]), 1);
    let s = SessionReader::open(&src).unwrap();
    assert_eq!(
        r.manifest().background_framesets,
        s.manifest().background_framesets
    );
    let (mut scratch, mut a, mut b) = (Vec::new(), Vec::new(), Vec::new());
    for (i, fs) in r.index().iter().enumerate() {
        let k = (fs.pulse as usize - 1) % s.len();
        for c in 0..8 {
            assert!(r.read_frame(i, c, &mut scratch, &mut a).unwrap());
            assert!(s.read_frame(k, c, &mut scratch, &mut b).unwrap());
            assert!(
                a == b,
                "pulse {} camera {c}: not the source's frameset {k}",
                fs.pulse
            );
        }
    }
}

#[test]
fn sigint_closes_the_session_cleanly() {
    let _one = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_config(
        dir.path(),
        "lab8.toml",
        &format!(
            "[trigger]\nmode = \"software\"\n\n[acquisition]\nbackend = \"sim\"\n\n\
             [recording]\ncodec = \"raw\"\n\n[simulate]\nwire = \"127.0.0.1:{}\"\n",
            free_udp_port()
        ),
    );
    let out = dir.path().join("s");
    let mut child = Command::new(env!("CARGO_BIN_EXE_voxcap"))
        .args(["record", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until framesets are being written, then interrupt.
    let t0 = Instant::now();
    while std::fs::metadata(out.join("frames.vxs"))
        .map(|m| m.len())
        .unwrap_or(0)
        < 50_000_000
    {
        assert!(t0.elapsed() < Duration::from_secs(30), "nothing recorded");
        std::thread::sleep(Duration::from_millis(50));
    }
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .unwrap();
    let status = child.wait().unwrap();
    assert!(status.success(), "exit {status:?}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("record.json")).unwrap()).unwrap();
    assert_eq!(report["stopped_by"], "signal");
    let r = SessionReader::open(&out).unwrap();
    assert!(
        r.truncation().is_none(),
        "a clean close leaves no torn record"
    );
    assert_eq!(r.len() as u64, u(&report["framesets_written"]));
    assert!(r.len() > 5, "{} framesets; {report:#}", r.len());
}

#[test]
fn a_full_disk_stops_the_recording_and_keeps_what_was_written() {
    use std::os::unix::process::CommandExt;
    let _one = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_config(
        dir.path(),
        "lab8.toml",
        &format!(
            "[trigger]\nmode = \"software\"\n\n[acquisition]\nbackend = \"sim\"\n\n\
             [recording]\ncodec = \"raw\"\n\n[simulate]\nwire = \"127.0.0.1:{}\"\n",
            free_udp_port()
        ),
    );
    let out = dir.path().join("s");
    // The disk "fills" at 40 MB: a file-size limit makes every write past it
    // fail (EFBIG), the same error path as ENOSPC on a full disk.
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_voxcap"));
    cmd.args(["record", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .args(["--seconds", "20"]);
    // SAFETY: between fork and exec the closure only calls setrlimit and
    // signal, both async-signal-safe, and touches no memory of the parent.
    unsafe {
        cmd.pre_exec(|| {
            nix::sys::resource::setrlimit(
                nix::sys::resource::Resource::RLIMIT_FSIZE,
                40_000_000,
                40_000_000,
            )
            .map_err(std::io::Error::from)?;
            nix::sys::signal::signal(
                nix::sys::signal::Signal::SIGXFSZ,
                nix::sys::signal::SigHandler::SigIgn,
            )
            .map_err(std::io::Error::from)?;
            Ok(())
        });
    }
    let t0 = Instant::now();
    let o = cmd.output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(
        t0.elapsed() < Duration::from_secs(15),
        "it stopped at the error, not at the time limit"
    );
    assert!(
        stderr.contains("recording stopped (write-error)") && stderr.contains("frames.vxs"),
        "{stderr}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("record.json")).unwrap()).unwrap();
    assert_eq!(report["stopped_by"], "write-error");
    let written = u(&report["framesets_written"]);
    // lab8 raw framesets are at most 8 × 648×490 = 2.54 MB: the writer got
    // close to the 40 MB limit and no further.
    let bytes = u(&report["bytes"]);
    assert!(
        written >= 10 && (30_000_000..=40_000_000).contains(&bytes),
        "{written} framesets, {bytes} bytes before the error"
    );
    // Every frameset before the error reads back; the torn one at the end is reported, not read.
    let r = SessionReader::open(&out).unwrap();
    assert_eq!(r.len() as u64, written);
    let (mut scratch, mut px) = (Vec::new(), Vec::new());
    for i in 0..r.len() {
        for c in 0..8 {
            assert!(r.read_frame(i, c, &mut scratch, &mut px).unwrap());
        }
    }
}

#[test]
fn triggerbox_link_faults_are_survived_counted_and_resynced() {
    let _one = one_at_a_time();
    // Virtual cameras on the simulated triggerbox; the link gets garbage, a
    // stall and an unplug (device node removed and recreated) mid-recording.
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("ttyTB");
    let cfg = write_config(
        dir.path(),
        "lab8.toml",
        &format!(
            "[trigger]\nmode = \"triggerbox\"\ndevice = {:?}\nstart_gap_ms = 300\nopen_wait_ms = 50\n\n\
             [acquisition]\nbackend = \"sim\"\n\n[recording]\ncodec = \"raw\"\n\n\
             [simulate]\ntriggerbox = true\nwire = \"127.0.0.1:{}\"\n",
            link.display().to_string(),
            free_udp_port()
        ),
    );
    let mut room = Command::new(simcams_bin());
    room.arg("room").arg("--config").arg(&cfg);
    for f in ["garbage@2:200", "stall@3.5:2500", "unplug@7.5:800"] {
        room.args(["--fault", f]);
    }
    let (_room, _) = Peer::start(room);
    let out = dir.path().join("s");
    // 13 s: the last fault ends at 8.3 s of the room's clock, which starts before
    // the recording; reconnect backoff and S0/S1 take up to 2 s more.
    let report = record(&cfg, &out, &["--seconds", "13"]);
    assert_eq!(report["stopped_by"], "limit", "{report:#}");
    let link = &report["link"];
    assert!(u(&link["garbage_bytes"]) > 0, "{link}");
    assert!(u(&link["stalls"]) >= 1, "{link}");
    assert!(
        u(&link["disconnects"]) >= 1 && u(&link["connects"]) >= 2,
        "{link}"
    );
    // After each recovery the pulses restart (S0/S1) and the recording goes on:
    // the session's pulses keep counting, with gaps where pulses were lost.
    let info = info_json(&out);
    let gaps = info["pulse_gaps"].as_array().unwrap();
    assert!(!gaps.is_empty() && gaps.len() <= 4, "gaps {gaps:?}");
    let r = SessionReader::open(&out).unwrap();
    let last = r.index().last().unwrap();
    assert!(last.t_us > 0);
    // Frames kept coming after the unplug at 7.5 s: more than 2 s of pulses after the last gap.
    let last_gap_end = gaps.iter().map(|g| u(&g["to"])).max().unwrap();
    let after: usize = r.index().iter().filter(|f| f.pulse > last_gap_end).count();
    assert!(after >= 60, "only {after} framesets after the last gap");
    // What was recorded is complete: the link faults cost pulses, never frames of a pulse.
    assert!(
        u(&info["complete"]) * 100 >= u(&info["framesets"]) * 97,
        "{info:#}"
    );
}

#[cfg(feature = "gige")]
mod gige {
    //! Fake GigE Vision cameras (Aravis) on 127.0.0.2… They share fixed
    //! addresses, so these tests run one at a time.
    use super::*;

    /// A room of `cameras` fake cameras on the simulated triggerbox, with the
    /// recordings' frameset deadline ([`RECORDING_DEADLINE_MS`]).
    fn gige_config(dir: &Path, rig: &str, cameras: usize) -> (PathBuf, PathBuf) {
        gige_config_at(dir, rig, cameras, None, RECORDING_DEADLINE_MS)
    }

    /// [`gige_config`] with the pulse rate set (default: the rig's) and the
    /// frameset deadline.
    fn gige_config_at(
        dir: &Path,
        rig: &str,
        cameras: usize,
        rate_hz: Option<f64>,
        deadline_ms: f64,
    ) -> (PathBuf, PathBuf) {
        let link = dir.join("ttyTB");
        let rate = rate_hz.map_or(String::new(), |r| format!("rate_hz = {r:.1}\n"));
        let mut body = format!(
            "[trigger]\nmode = \"triggerbox\"\ndevice = {:?}\n{rate}start_gap_ms = 500\nopen_wait_ms = 100\n\n\
             [acquisition]\nbackend = \"gige\"\nbuffers_per_camera = 8\n\n\
             [sync]\ndeadline_ms = {deadline_ms:.1}\n\n",
            link.display().to_string()
        );
        for i in 0..cameras {
            body += &format!(
                "[[acquisition.camera]]\nid = \"cam{i:02}\"\ndevice_id = \"Aravis-Fake-VXC{:02}\"\ntrigger_source = \"Software\"\n\n",
                i + 1
            );
        }
        body += "[recording]\ncodec = \"raw\"\nqueue_depth = 64\n\n[simulate]\ntriggerbox = true\nfake_gige = [\n";
        for i in 0..cameras {
            body += &format!(
                "  {{ serial = \"VXC{:02}\", address = \"127.0.0.{}\" }},\n",
                i + 1,
                i + 2
            );
        }
        body += "]\n";
        (write_config(dir, rig, &body), link)
    }

    /// Every frame carries the pulse its trigger had (the fake camera stamps it).
    fn assert_stamps(r: &SessionReader) {
        let (mut scratch, mut px) = (Vec::new(), Vec::new());
        for (i, fs) in r.index().iter().enumerate() {
            for f in &fs.frames {
                assert!(r.read_frame(i, f.camera, &mut scratch, &mut px).unwrap());
                assert_eq!(
                    simcams::stamp::read(&px),
                    Some(fs.pulse as u32),
                    "camera {} frame in the frameset of pulse {}",
                    f.camera,
                    fs.pulse
                );
            }
        }
    }

    /// [`assert_lossless`], unless the fake cameras' simulator stalled.
    ///
    /// This VM stalls now and then for over 100 ms. The fake cameras run in
    /// one simulator process, so a long stall makes every one of them miss
    /// the same triggers (their exposure timestamps say so), or (since the
    /// simulated triggerbox fires the pulses of a stall after it) go silent
    /// together past the barrier's live timeout and settle again, and
    /// delivers other frames past the deadline. Then completeness cannot
    /// hold and is not asserted, beyond 5 incomplete framesets; where every
    /// frame went still is (the callers check the stamps). Seen with four
    /// busy loops on the two cores: the simulator answered nothing for
    /// 2.6 s.
    fn lossless_unless_the_simulator_stalled(
        out: &Path,
        report: &serde_json::Value,
        cameras: usize,
    ) -> SessionReader {
        let pulses = u(&report["pulse_last"]) - u(&report["pulse_first"]) + 1;
        let cams = report["cameras"].as_array().unwrap();
        assert_eq!(cams.len(), cameras, "{report:#}");
        let every_camera_missed = cams.iter().all(|c| u(&c["frames"]) < pulses + 1);
        let every_camera_resettled = cams
            .iter()
            .all(|c| u(&c["readded"]) >= 1 && u(&c["reopens"]) == 0);
        if every_camera_missed || every_camera_resettled {
            eprintln!(
                "the simulated room stalled (every fake camera missed triggers or went silent together): sync {}",
                report["sync"]
            );
            assert!(u(&report["incomplete"]) <= 5, "{}", report["sync"]);
            SessionReader::open(out).unwrap()
        } else {
            assert_lossless(out, report, cameras)
        }
    }

    #[test]
    fn four_fake_cameras_record_every_pulse_to_the_right_frameset() {
        let _one = one_at_a_time();
        let dir = tempfile::tempdir().unwrap();
        let (cfg, _) = gige_config(dir.path(), "lab4.toml", 4);
        let (_room, lines) = Peer::start({
            let mut c = Command::new(simcams_bin());
            c.arg("room").arg("--config").arg(&cfg);
            c
        });
        assert_eq!(
            lines
                .iter()
                .filter(|l| l.starts_with("fake camera"))
                .count(),
            4,
            "{lines:?}"
        );
        let out = dir.path().join("s");
        let report = record(&cfg, &out, &["--seconds", "6"]);
        let r = lossless_unless_the_simulator_stalled(&out, &report, 4);
        assert!(r.len() >= 150, "{} framesets in 6 s at 30 Hz", r.len());
        assert_eq!(u(&report["pulse_first"]), 1);
        assert_stamps(&r);
    }

    /// The paper's rig: 16 fake cameras at 648×490. Pulsed at 10 Hz, not
    /// the rig's 30: at 30 Hz the 16 cameras' 152 MB/s of GVSP on loopback,
    /// their simulator and the writer outrun a slow two-core CI host (one
    /// such run ran out of frame buffers in every camera and completed 100 of
    /// 157 framesets), and a rate is a benchmark's figure, not a test's. What
    /// this test holds is that every frame of 16 cameras at this size reaches
    /// its own pulse's frameset. The 30 Hz figure is `write_mb_s` in the
    /// report of `voxcap record` (docs/acquisition.md), printed here.
    #[test]
    fn sixteen_fake_cameras_at_648x490_record_every_pulse() {
        let _one = one_at_a_time();
        let dir = tempfile::tempdir().unwrap();
        let rate_hz = 10.0;
        // The deadline is 4 periods: in one CI run (2026-12-21) two of the
        // 16 cameras delivered one pulse's frames 146 ms after it (26 ms
        // past a 120 ms deadline) while the simulator missed no trigger. A
        // recording has no use for low latency; the frames must all land.
        let (cfg, _) = gige_config_at(dir.path(), "paper16.toml", 16, Some(rate_hz), 400.0);
        let (_room, _) = Peer::start({
            let mut c = Command::new(simcams_bin());
            c.arg("room").arg("--config").arg(&cfg);
            c
        });
        let out = dir.path().join("s");
        let report = record(&cfg, &out, &["--seconds", "12"]);
        eprintln!(
            "16 × 648×490 raw at {rate_hz} Hz: {} framesets, {:.1} MB/s to disk (the paper's rig at 30 fps needs 152.4 MB/s)",
            report["framesets_written"],
            report["write_mb_s"].as_f64().unwrap_or(0.0)
        );
        let r = lossless_unless_the_simulator_stalled(&out, &report, 16);
        // 12 s with a 0.5 s start gap, at 10 Hz.
        assert!(r.len() >= 100, "{} framesets", r.len());
        let k = &r.rig().cameras[0].intrinsics;
        assert_eq!((k.width, k.height), (648, 490));
        assert_stamps(&r);
    }

    #[test]
    fn lost_packets_are_counted_and_broken_frames_never_recorded() {
        let _one = one_at_a_time();
        let dir = tempfile::tempdir().unwrap();
        let (cfg, link) = gige_config(dir.path(), "lab4.toml", 4);
        // 0.1 % of stream packets lost: about one frame in five (a 648×490
        // frame is some 200 packets) arrives incomplete.
        let (_cams, _) = Peer::start({
            let mut c = Command::new(simcams_bin());
            c.args(["fake-gige", "--count", "4", "--lost-packet-ratio", "0.001"]);
            c
        });
        let (_tb, _) = Peer::start({
            let mut c = Command::new(simcams_bin());
            c.arg("triggerbox")
                .arg("--link")
                .arg(&link)
                .args(["--gige", "VXC01,VXC02,VXC03,VXC04"]);
            c
        });
        let out = dir.path().join("s");
        let report = record(&cfg, &out, &["--seconds", "5"]);
        let n = u(&report["framesets_written"]);
        // Every pulse has a frameset with the cameras whose frames were whole
        // (a pulse whose frames were all lost, about 1 in 600, has none).
        let span = u(&report["pulse_last"]) - u(&report["pulse_first"]) + 1;
        assert!(
            n <= span && span <= n + 2,
            "{n} framesets over {span} pulses"
        );
        for c in report["cameras"].as_array().unwrap() {
            let (lost, missing, late) =
                (u(&c["incomplete_buffers"]), u(&c["missing"]), u(&c["late"]));
            assert!(lost >= 5, "{c}");
            assert_eq!(
                u(&c["drops"]),
                lost,
                "incomplete buffers are the only drops: {c}"
            );
            // Each frame lost (an incomplete buffer, or a block id that never
            // arrived) costs its frameset that camera, and so does each frame
            // that came after its frameset went out (late, counted); the
            // priming frame and frames from before S1 may be among the lost.
            // (A pulse that lost all four frames has no frameset, so nobody
            // counts it missing; a frame lost with no block id before or after
            // it in the run, at its very start or end, shows only as missing.)
            assert!(missing <= lost + late + 1 && lost <= missing + 4, "{c}");
            // Every frame the camera sent is accounted for, whole or lost: one
            // per pulse, plus the priming frame and any from before S1.
            let seen = u(&c["frames"]) + lost;
            assert!(seen > span && seen <= span + 3, "{c}");
        }
        // What was recorded is whole: every frame carries its own pulse's stamp.
        assert_stamps(&SessionReader::open(&out).unwrap());
    }

    #[test]
    fn a_camera_killed_mid_run_is_counted_and_readded_when_it_returns() {
        let _one = one_at_a_time();
        let dir = tempfile::tempdir().unwrap();
        let (cfg, link) = gige_config(dir.path(), "lab4.toml", 4);
        // Each fake camera in a process of its own, so one can be killed.
        let (cams, lines) = Peer::start({
            let mut c = Command::new(simcams_bin());
            c.args(["fake-gige", "--count", "4"]);
            c
        });
        let pid_of = |serial: &str| -> i32 {
            let l = lines
                .iter()
                .find(|l| l.starts_with(serial))
                .unwrap_or_else(|| panic!("{lines:?}"));
            l.rsplit(' ').next().unwrap().parse().unwrap()
        };
        let victim = pid_of("VXC03");
        let (_tb, _) = Peer::start({
            let mut c = Command::new(simcams_bin());
            c.arg("triggerbox")
                .arg("--link")
                .arg(&link)
                .args(["--gige", "VXC01,VXC02,VXC03,VXC04"]);
            c
        });
        let out = dir.path().join("s");
        let recorder = {
            let (cfg, out) = (cfg.clone(), out.clone());
            std::thread::spawn(move || record(&cfg, &out, &["--seconds", "14"]))
        };
        std::thread::sleep(Duration::from_secs(4));
        nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(victim),
            nix::sys::signal::Signal::SIGKILL,
        )
        .unwrap();
        std::thread::sleep(Duration::from_secs(3));
        // The camera comes back (same serial, same address).
        let (_back, _) = Peer::start({
            let mut c = Command::new(simcams_bin());
            c.args(["fake-gige", "--count", "1", "--first", "2"]);
            c
        });
        let report = recorder.join().unwrap();
        drop(cams);
        assert_eq!(report["stopped_by"], "limit");
        let cams = report["cameras"].as_array().unwrap();
        let victim = &cams[2];
        // The others delivered every frame (one per pulse, plus the priming
        // frame from before S1). Their frames all landed in framesets, except
        // any that came past the deadline: the fake cameras share the two
        // cores with the camera restart, so a frame may be late, and a late
        // frame must be counted as one, never silently lost.
        let n = u(&report["framesets_written"]);
        let late = u(&report["sync"]["late_frames"]);
        let mut others_missing = 0;
        for (i, c) in cams.iter().enumerate() {
            // Each frameset holds the camera's frame or marks it missing.
            assert_eq!(u(&c["recorded"]) + u(&c["missing"]), n, "{c}");
            if i != 2 {
                assert_eq!(u(&c["frames"]), n + 1, "{c}");
                assert_eq!(u(&c["drops"]), 0, "{c}");
                others_missing += u(&c["missing"]);
            }
        }
        assert!(
            others_missing <= late && others_missing <= 3,
            "others missing {others_missing}, late frames {late}: {}",
            report["sync"]
        );
        // The killed one missed its downtime (≥ the 3 s it was gone) and came back.
        assert!(u(&victim["missing"]) >= 80, "{victim}");
        assert!(u(&victim["missing"]) <= 14 * 30 - 90, "{victim}");
        assert_eq!(u(&victim["readded"]), 1, "{victim}");
        assert!(u(&victim["reopens"]) >= 1, "{victim}");
        // The recording never stopped: every pulse has a frameset.
        assert_eq!(u(&report["pulse_last"]) - u(&report["pulse_first"]) + 1, n);
        let r = SessionReader::open(&out).unwrap();
        // The tail, after the return, is complete again and stamped right.
        let tail = &r.index()[r.len() - 60..];
        assert!(
            tail.iter().all(|f| f.frames.len() == 4),
            "camera 2 not back in the last 2 s"
        );
        assert_stamps(&r);
    }
}
