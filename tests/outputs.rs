//! Live outputs of a replayed session, through the real binary: a WebSocket
//! client and a VMC (OSC/UDP) listener receive every pose in order, pose
//! files are written as poses come, and a client that stops reading for 5 s
//! delays no one and grows no memory.

mod common;

use common::{bvh_frame_counts, http_get, repo};
use futures_util::StreamExt;
use std::io::{BufRead, BufReader, Read};
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message;
use voxcap::output::osc::{self, Arg};
use voxcap::pose::Pose;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// The lab8 rig at 10 mm voxels: replays in real time on 2 cores with every
/// frameset processed, so nearly every frameset yields a pose.
fn write_config(dir: &Path, outputs: &str) -> PathBuf {
    let p = dir.join("voxcap.toml");
    std::fs::write(
        &p,
        format!(
            "[rig]\nfile = {:?}\n\n[volume]\nmin_mm = [-1000.0, -1000.0, 0.0]\nmax_mm = [1000.0, 1000.0, 2200.0]\nvoxel_mm = 10.0\n\n{outputs}",
            repo().join("config/rigs/lab8.toml").display().to_string()
        ),
    )
    .unwrap();
    p
}

fn render(dir: &Path, frames: usize) -> PathBuf {
    let rig = voxcap_core::rig::Rig::load(&repo().join("config/rigs/lab8.toml")).unwrap();
    let job = simcams::session::RenderJob {
        motion: "builtin:walk".into(),
        frames,
        background_frames: 10,
        masks: false,
        codec: voxcap_core::session::Codec::Raw,
        settings: Default::default(),
        volume: voxcap_core::config::Config::embedded().volume,
    };
    let s = dir.join("session");
    simcams::session::render_session(&rig, &job, &s).unwrap();
    s
}

/// Starts `voxcap replay --serve 127.0.0.1:0 ...`; returns it and where it serves.
fn serve(session: &Path, config: &Path, poses: &Path, extra: &[&str]) -> (Child, SocketAddr) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_voxcap"))
        .arg("replay")
        .arg(session)
        .arg("--config")
        .arg(config)
        .arg("--poses")
        .arg(poses)
        .args(["--serve", "127.0.0.1:0"])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    err.read_line(&mut line).unwrap();
    let addr = line
        .split("http://")
        .nth(1)
        .and_then(|r| r.split('/').next())
        .unwrap_or_else(|| panic!("voxcap did not say where it serves: {line:?}"))
        .parse()
        .unwrap();
    // Keep draining stderr so the child never blocks on it.
    std::thread::spawn(move || {
        let mut sink = String::new();
        let _ = err.read_to_string(&mut sink);
    });
    (child, addr)
}

fn read_poses(path: &Path) -> Vec<Pose> {
    voxcap::export::read_jsonl(path).unwrap()
}

/// Every message of one WebSocket client until the server closes.
async fn collect(addr: SocketAddr, query: &str) -> Vec<serde_json::Value> {
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/ws{query}"))
        .await
        .unwrap();
    let mut out = Vec::new();
    while let Some(Ok(m)) = ws.next().await {
        if let Message::Text(t) = m {
            out.push(serde_json::from_str(t.as_str()).unwrap());
        }
    }
    out
}

fn pose_pulses(msgs: &[serde_json::Value]) -> Vec<u64> {
    msgs.iter()
        .filter(|m| m["type"] == "pose")
        .map(|m| m["pulse"].as_u64().unwrap())
        .collect()
}

#[test]
fn websocket_and_vmc_receive_every_pose_in_order_and_files_are_written_live() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let session = render(dir.path(), 120);
    let udp = UdpSocket::bind("127.0.0.1:0").unwrap();
    udp.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let bvh = dir.path().join("live.bvh");
    let config = write_config(
        dir.path(),
        &format!(
            "[outputs]\nosc = [{{ target = \"{}\" }}]\nfiles = [{{ format = \"bvh\", path = {:?} }}]\n",
            udp.local_addr().unwrap(),
            bvh.display().to_string()
        ),
    );
    let poses_path = dir.path().join("poses.jsonl");
    let (mut child, addr) = serve(&session, &config, &poses_path, &["--wait-clients", "1"]);
    let listener = std::thread::spawn(move || {
        let mut packets = Vec::new();
        let mut buf = vec![0u8; 65536];
        let mut idle_since = Instant::now();
        while idle_since.elapsed() < Duration::from_secs(3) {
            if let Ok(n) = udp.recv(&mut buf) {
                packets.push(buf[..n].to_vec());
                idle_since = Instant::now();
            }
        }
        packets
    });
    let rt = tokio::runtime::Runtime::new().unwrap();
    let msgs = rt.block_on(collect(addr, ""));
    assert!(child.wait().unwrap().success());
    let poses = read_poses(&poses_path);
    assert!(poses.len() > 60, "{} poses", poses.len());

    // WebSocket: hello, then every pose in pulse order, as published.
    assert_eq!(msgs[0]["type"], "hello");
    assert_eq!(msgs[0]["version"], 1);
    assert_eq!(msgs[0]["cameras"].as_array().unwrap().len(), 8);
    let want: Vec<u64> = poses.iter().map(|p| p.pulse).collect();
    assert_eq!(pose_pulses(&msgs), want);
    let first: Pose = serde_json::from_value(msgs[1].clone()).unwrap();
    assert_eq!(first, poses[0]);

    // VMC: one bundle per pose, in order, each with the root, 19 bones, OK and T.
    let packets = listener.join().unwrap();
    assert_eq!(packets.len(), poses.len());
    for (pkt, pose) in packets.iter().zip(&poses) {
        let m = osc::decode(pkt).unwrap();
        assert_eq!(m[0].address, "/VMC/Ext/Root/Pos");
        let bones: Vec<&osc::Message> = m
            .iter()
            .filter(|x| x.address == "/VMC/Ext/Bone/Pos")
            .collect();
        assert_eq!(bones.len(), 19);
        assert_eq!(bones[0].args[0], Arg::Str("Hips".into()));
        // Hips position: the root in Unity metres (x → −x, z up → y).
        let root = pose.joints.get(voxcap_core::skeleton::Joint::Root);
        let f = |a: &Arg| match a {
            Arg::F32(v) => *v as f64,
            other => panic!("{other:?}"),
        };
        assert!((f(&bones[0].args[1]) + root.x / 1000.0).abs() < 1e-4);
        assert!((f(&bones[0].args[2]) - root.z / 1000.0).abs() < 1e-4);
        let t = m.iter().find(|x| x.address == "/VMC/Ext/T").unwrap();
        assert!((f(&t.args[0]) - pose.t_us as f64 / 1e6).abs() < 1e-3);
        for b in &bones {
            let q: Vec<f64> = b.args[4..8].iter().map(f).collect();
            let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            assert!((norm - 1.0).abs() < 1e-3, "{:?}", b.args);
        }
    }

    // The live BVH has one frame per pulse from the first pose to the last.
    let text = std::fs::read_to_string(&bvh).unwrap();
    let (frames, motion) = bvh_frame_counts(&text);
    assert_eq!(frames, want.last().unwrap() - want[0] + 1);
    assert_eq!(motion, frames);
}

fn rss_kb(pid: u32) -> u64 {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap()
}

#[test]
fn a_client_that_stops_reading_delays_no_one_and_grows_no_memory() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let session = render(dir.path(), 330);
    let config = write_config(dir.path(), "");
    let poses_path = dir.path().join("poses.jsonl");
    let (mut child, addr) = serve(
        &session,
        &config,
        &poses_path,
        &["--wait-clients", "2", "--linger-s", "3"],
    );
    let pid = child.id();
    let rt = tokio::runtime::Runtime::new().unwrap();
    let (reader, stuck) = rt.block_on(async {
        let reader = tokio::spawn(collect(addr, ""));
        // The stuck client asks for the voxels too (~90 kB a pose) through a
        // small receive buffer, so the server's writes to it block soon.
        let sock = tokio::net::TcpSocket::new_v4().unwrap();
        sock.set_recv_buffer_size(16 * 1024).unwrap();
        let stream = sock.connect(addr).await.unwrap();
        let (mut ws, _) =
            tokio_tungstenite::client_async(format!("ws://{addr}/ws?voxels=1"), stream)
                .await
                .unwrap();
        let hello = ws.next().await.unwrap().unwrap();
        assert!(hello.to_text().unwrap().contains("\"hello\""));
        // Stop reading for 8 s (some 240 poses); sample the server's memory
        // meanwhile. Before it is skipped, the stuck client holds the bus's
        // 64 poses and what the kernel buffers for it (a send buffer of up
        // to 4 MB, tcp_wmem's default, some 100 poses): in one CI run 5 s
        // (150 poses) did not outrun that and nothing was skipped.
        tokio::time::sleep(Duration::from_secs(1)).await;
        let rss_1s = rss_kb(pid);
        tokio::time::sleep(Duration::from_secs(7)).await;
        let rss_8s = rss_kb(pid);
        // Then read what is left (until the replay ends and the server closes).
        let mut rest = Vec::new();
        while let Some(Ok(m)) = ws.next().await {
            if let Message::Text(t) = m {
                rest.push(serde_json::from_str::<serde_json::Value>(t.as_str()).unwrap());
            }
        }
        // A consumer finds out what it missed when it reads again: counted now.
        // (The server lingers 3 s after the end.)
        let stats: voxcap::output::StatsSnapshot =
            serde_json::from_str(&http_get(addr, "/stats").1).unwrap();
        (reader.await.unwrap(), (rss_1s, rss_8s, stats, rest))
    });
    assert!(child.wait().unwrap().success());
    let poses = read_poses(&poses_path);
    let want: Vec<u64> = poses.iter().map(|p| p.pulse).collect();
    assert!(poses.len() > 150, "{} poses", poses.len());
    // The reading client got every pose, in order.
    assert_eq!(pose_pulses(&reader), want);
    let (rss_1s, rss_8s, stats, rest) = stuck;
    // The stuck client was skipped forward, not buffered for.
    assert!(stats.skipped > 0, "{stats:?}");
    assert!(
        rss_8s < rss_1s + 20 * 1024,
        "RSS grew from {rss_1s} kB to {rss_8s} kB while a client was stuck"
    );
    // After it resumed it got the newest poses, ending with the last one.
    let got = pose_pulses(&rest);
    assert_eq!(got.last(), want.last());
    assert!(
        got.len() < want.len(),
        "the stuck client got {} of {} poses",
        got.len(),
        want.len()
    );
}
