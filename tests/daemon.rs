//! `voxcap run` as a user runs it: the real binary on a simulated room
//! (virtual cameras on the software trigger), checked through its HTTP
//! endpoints, its WebSocket stream, its pose files and its signals.

mod common;

use common::{bvh_frame_counts, free_udp_port, http_get, repo};
use futures_util::StreamExt;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::io::{BufRead, BufReader, Read};
use std::net::SocketAddr;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message;

/// Live runs are real-time work on 2 cores: one at a time.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn health(addr: SocketAddr) -> Option<voxcap::metrics::Health> {
    let (status, body) = http_get(addr, "/health");
    (status == 200).then(|| serde_json::from_str(&body).unwrap())
}

/// Waits until `/health` satisfies `ok`.
fn wait_health(
    addr: SocketAddr,
    what: &str,
    ok: impl Fn(&voxcap::metrics::Health) -> bool,
) -> voxcap::metrics::Health {
    let t0 = Instant::now();
    loop {
        if let Some(h) = health(addr)
            && ok(&h)
        {
            return h;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(90),
            "timed out waiting for {what}: {:?}",
            health(addr)
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// Starts `voxcap run`; returns it, where it serves, and its stdout.
fn start(config: &Path) -> (Child, SocketAddr) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_voxcap"))
        .args(["run", "--http", "127.0.0.1:0", "--config"])
        .arg(config)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    while !line.contains("http://") {
        line.clear();
        assert!(
            err.read_line(&mut line).unwrap() > 0,
            "voxcap run exited before serving"
        );
    }
    let addr = line
        .split("http://")
        .nth(1)
        .unwrap()
        .split('/')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    std::thread::spawn(move || {
        let mut sink = String::new();
        let _ = err.read_to_string(&mut sink);
    });
    (child, addr)
}

#[test]
fn run_serves_poses_metrics_and_health_and_handles_its_signals() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let jsonl = dir.path().join("poses.jsonl");
    let bvh = dir.path().join("poses.bvh");
    let config = dir.path().join("voxcap.toml");
    // The lab8 rig at 10 mm voxels keeps up with 30 Hz on 2 cores.
    std::fs::write(
        &config,
        format!(
            "[rig]\nfile = {:?}\n\n[volume]\nmin_mm = [-1000.0, -1000.0, 0.0]\nmax_mm = [1000.0, 1000.0, 2200.0]\nvoxel_mm = 10.0\n\n\
             [trigger]\nmode = \"software\"\n\n[acquisition]\nbackend = \"sim\"\n\n[sync]\ndeadline_ms = 60.0\n\n\
             [outputs]\nfiles = [{{ format = \"jsonl\", path = {:?} }}, {{ format = \"bvh\", path = {:?} }}]\n\n\
             [simulate]\nmotion = \"builtin:walk\"\nwire = \"127.0.0.1:{}\"\n",
            repo().join("config/rigs/lab8.toml").display().to_string(),
            jsonl.display().to_string(),
            bvh.display().to_string(),
            free_udp_port()
        ),
    )
    .unwrap();
    let (child, addr) = start(&config);
    let pid = Pid::from_raw(child.id() as i32);

    // Poses flow: /health says so, with every camera live.
    let h = wait_health(addr, "30 poses", |h| h.poses >= 30);
    assert_eq!(h.status, "ok", "{h:?}");
    assert_eq!((h.cameras.live, h.cameras.total), (8, 8));
    assert!(h.fps > 0.0 && h.latency_ms.p99 > 0.0, "{h:?}");
    assert!(["tracking", "lost"].contains(&h.tracking.as_str()), "{h:?}");

    // /metrics: Prometheus text with the per-camera, per-stage and pose counters.
    let (status, text) = http_get(addr, "/metrics");
    assert_eq!(status, 200);
    for family in [
        "voxcap_camera_frames_total{camera=\"cam00\"}",
        "voxcap_framesets_total{completeness=\"complete\"}",
        "voxcap_stage_ms{stage=\"carve\",quantile=\"0.99\"}",
        "voxcap_latency_ms{quantile=\"0.99\"}",
        "voxcap_queue_depth",
        "voxcap_framesets_dropped_total",
        "voxcap_poses_total",
        "voxcap_tracks_total{event=\"started\"} 1",
        "voxcap_tracking_state{state=\"waiting-for-t-pose\"} 0",
    ] {
        assert!(text.contains(family), "no {family} in /metrics:\n{text}");
    }
    let poses_total: f64 = text
        .lines()
        .find_map(|l| l.strip_prefix("voxcap_poses_total "))
        .unwrap()
        .parse()
        .unwrap();
    assert!(poses_total >= 30.0);

    // The WebSocket stream: hello, then poses in increasing pulse order.
    let rt = tokio::runtime::Runtime::new().unwrap();
    let pulses: Vec<u64> = rt.block_on(async {
        let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/ws"))
            .await
            .unwrap();
        let hello = ws.next().await.unwrap().unwrap();
        assert!(hello.to_text().unwrap().contains("\"type\":\"hello\""));
        let mut out = Vec::new();
        while out.len() < 20 {
            if let Some(Ok(Message::Text(t))) = ws.next().await {
                let v: serde_json::Value = serde_json::from_str(t.as_str()).unwrap();
                out.push(v["pulse"].as_u64().unwrap());
            }
        }
        out
    });
    assert!(pulses.windows(2).all(|w| w[1] > w[0]), "{pulses:?}");

    // SIGHUP reopens the pose files (log rotation): move them away, signal,
    // and poses go on in new files while the old ones are finished.
    let rotated = dir.path().join("poses.1.jsonl");
    std::fs::rename(&jsonl, &rotated).unwrap();
    kill(pid, Signal::SIGHUP).unwrap();
    let t0 = Instant::now();
    while std::fs::read_to_string(&jsonl)
        .map(|t| t.lines().count())
        .unwrap_or(0)
        < 10
    {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "no new pose file after SIGHUP"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let old = voxcap::export::read_jsonl(&rotated).unwrap();

    // SIGTERM: a clean stop, files finished, the report on stdout.
    kill(pid, Signal::SIGTERM).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{:?}", out.status);
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["stopped_by"], "signal");
    let new = voxcap::export::read_jsonl(&jsonl).unwrap();
    assert!(new[0].pulse > old.last().unwrap().pulse);
    assert!(report["poses"].as_u64().unwrap() >= (old.len() + new.len()) as u64);
    // The BVH was not moved: it stayed open through SIGHUP, one frame per
    // pulse from the first pose to the last.
    let text = std::fs::read_to_string(&bvh).unwrap();
    let (frames, motion) = bvh_frame_counts(&text);
    assert_eq!(frames, motion);
    assert_eq!(frames, new.last().unwrap().pulse - old[0].pulse + 1);
}

/// The value of one metric line (`name{labels} value`) in Prometheus text.
#[cfg(feature = "gige")]
fn metric(addr: SocketAddr, series: &str) -> f64 {
    let (_, text) = http_get(addr, "/metrics");
    text.lines()
        .find_map(|l| l.strip_prefix(series).and_then(|r| r.strip_prefix(' ')))
        .unwrap_or_else(|| panic!("no {series} in /metrics"))
        .parse()
        .unwrap()
}

#[cfg(feature = "gige")]
#[test]
fn a_camera_and_the_triggerbox_lost_mid_run_are_survived_and_recovered() {
    use common::{Peer, simcams_bin};
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // The lab8 room: seven virtual cameras and one Aravis fake GigE camera
    // (cam03, at 127.0.0.2), all on the simulated triggerbox in a process of
    // its own. The fake camera shows a test pattern, not the room, so the
    // hull keeps voxels outside at most one silhouette (tolerate_misses = 1).
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("ttyTB");
    let wire = free_udp_port();
    let config = dir.path().join("voxcap.toml");
    std::fs::write(
        &config,
        format!(
            "[rig]\nfile = {:?}\n\n[volume]\nmin_mm = [-1000.0, -1000.0, 0.0]\nmax_mm = [1000.0, 1000.0, 2200.0]\nvoxel_mm = 10.0\n\n\
             [trigger]\nmode = \"triggerbox\"\ndevice = {:?}\nstart_gap_ms = 300\nopen_wait_ms = 50\n\n\
             [acquisition]\nbackend = \"sim\"\n\n[[acquisition.camera]]\nid = \"cam03\"\nbackend = \"gige\"\n\
             device_id = \"Aravis-Fake-VXC01\"\ntrigger_source = \"Software\"\n\n\
             [sync]\ndeadline_ms = 60.0\n\n[carve]\ntolerate_misses = 1\n\n\
             [simulate]\nmotion = \"builtin:walk\"\nwire = \"127.0.0.1:{wire}\"\n",
            repo().join("config/rigs/lab8.toml").display().to_string(),
            link.display().to_string(),
        ),
    )
    .unwrap();
    let triggerbox = || {
        let mut c = Command::new(simcams_bin());
        c.arg("triggerbox")
            .arg("--link")
            .arg(&link)
            .args(["--gige", "VXC01", "--wire"])
            .arg(format!("127.0.0.1:{wire}"));
        Peer::start(c).0
    };
    let camera = || {
        let mut c = Command::new(simcams_bin());
        c.args(["fake-gige", "--count", "1"]);
        Peer::start(c).0
    };
    let cam = camera();
    let tb = triggerbox();
    let (child, addr) = start(&config);
    let pid = Pid::from_raw(child.id() as i32);
    let h = wait_health(addr, "poses from 8 cameras", |h| {
        h.poses >= 30 && h.cameras.live == 8
    });
    assert_eq!(h.status, "ok", "{h:?}");
    let frames_before = metric(addr, "voxcap_camera_frames_total{camera=\"cam03\"}");
    assert!(frames_before > 0.0);

    // The fake camera dies: the others go on, carving skips it, /health says degraded.
    drop(cam);
    let h = wait_health(addr, "the camera counted down", |h| h.cameras.live == 7);
    assert_eq!(h.status, "degraded");
    let poses_down = h.poses;
    wait_health(addr, "poses while a camera is down", |h| {
        h.poses >= poses_down + 30
    });
    let incomplete_down = metric(addr, "voxcap_framesets_total{completeness=\"incomplete\"}");
    assert!(incomplete_down > 0.0);
    // It comes back: reopened, re-added, delivering again.
    let _cam = camera();
    wait_health(addr, "the camera back", |h| h.cameras.live == 8);
    let t0 = Instant::now();
    while metric(addr, "voxcap_camera_frames_total{camera=\"cam03\"}") < frames_before + 30.0 {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "cam03 delivers no frames after its return"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(metric(addr, "voxcap_camera_reopens_total{camera=\"cam03\"}") >= 2.0);

    // The triggerbox dies (its pty closes): alarm, then reconnect and resync.
    let connects = metric(addr, "voxcap_trigger_reconnects_total");
    drop(tb);
    let h = wait_health(addr, "the trigger link down", |h| {
        h.trigger_connected == Some(false)
    });
    assert_eq!(h.status, "degraded");
    let _tb = triggerbox();
    let h = wait_health(addr, "the trigger link back", |h| {
        h.trigger_connected == Some(true)
    });
    let poses_back = h.poses;
    let h = wait_health(addr, "poses after the trigger came back", |h| {
        h.poses >= poses_back + 30
    });
    assert_eq!(h.status, "ok", "{h:?}");
    assert!(metric(addr, "voxcap_trigger_reconnects_total") > connects);

    kill(pid, Signal::SIGTERM).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
}
