//! Helpers shared by the integration tests: paths, rendered sessions, free
//! ports, peers (simulated devices in processes of their own) and a tiny
//! HTTP client.
#![allow(dead_code)] // each test binary uses its own subset

use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

/// Renders `frames` framesets of `motion` through `rig` into `out`, after
/// 10 of the empty room: raw frames, no masks, default render noise.
pub fn render(
    rig: &voxcap_core::rig::Rig,
    motion: &str,
    frames: usize,
    volume: voxcap_core::config::Volume,
    out: &Path,
) {
    let job = simcams::session::RenderJob {
        motion: motion.into(),
        frames,
        background_frames: 10,
        masks: false,
        codec: voxcap_core::session::Codec::Raw,
        settings: Default::default(),
        volume,
    };
    simcams::session::render_session(rig, &job, out).unwrap();
}

/// The simcams binary, built next to voxcap's.
pub fn simcams_bin() -> PathBuf {
    let voxcap = PathBuf::from(env!("CARGO_BIN_EXE_voxcap"));
    let p = voxcap.with_file_name("simcams");
    assert!(
        p.exists(),
        "{} missing: build the workspace (cargo test --workspace)",
        p.display()
    );
    p
}

/// A UDP port that was free a moment ago (for the trigger wire of virtual cameras).
pub fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A child process that is interrupted (SIGINT) and reaped when dropped.
pub struct Peer(Child);

impl Peer {
    /// Spawns `cmd` and waits for a line `ready` on its stdout; returns the lines before it.
    pub fn start(mut cmd: Command) -> (Peer, Vec<String>) {
        let mut child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let out = child.stdout.take().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            // Keeps draining after the caller stops listening, so the peer
            // never writes into a closed pipe.
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        let mut lines = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match rx.recv_timeout(left) {
                Ok(l) if l == "ready" => break,
                Ok(l) => lines.push(l),
                Err(e) => panic!("peer never printed ready ({e}); it said {lines:?}"),
            }
        }
        (Peer(child), lines)
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        let pid = nix::unistd::Pid::from_raw(self.0.id() as i32);
        let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGINT);
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(10) {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `GET path` over HTTP/1.0: (status, body).
pub fn http_get(addr: std::net::SocketAddr, path: &str) -> (u16, String) {
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    write!(s, "GET {path} HTTP/1.0\r\nHost: {addr}\r\n\r\n").unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    let status = out
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    (
        status,
        out.split("\r\n\r\n").nth(1).unwrap_or("").to_string(),
    )
}

/// A BVH file's frame counts: what its `Frames:` line says, and how many
/// motion lines follow `Frame Time:`.
pub fn bvh_frame_counts(text: &str) -> (u64, u64) {
    let declared = text
        .lines()
        .find_map(|l| l.strip_prefix("Frames:"))
        .expect("a Frames: line")
        .trim()
        .parse()
        .expect("a frame count");
    let motion = text
        .lines()
        .skip_while(|l| !l.starts_with("Frame Time"))
        .skip(1)
        .filter(|l| !l.is_empty())
        .count() as u64;
    (declared, motion)
}
