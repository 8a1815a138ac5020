//! Fake GigE Vision cameras for tests: Aravis's own fake camera
//! (`ArvGvFakeCamera`, the device behind `arv-fake-gv-camera-0.8`), run
//! in-process so that the simulated trigger wire can reach it.
//!
//! Why not the `arv-fake-gv-camera-0.8` binary itself: a GigE Vision device
//! ignores register writes from anyone but its controller, so a second
//! process (our triggerbox) cannot fire its software trigger while voxcap
//! controls it; and the binary polls its trigger at its built-in 25 Hz, so it
//! cannot follow a 30 Hz trigger. Here the camera is the same Aravis code on
//! the same GVCP/GVSP wire protocol, with its trigger sampled at 1 kHz, and a
//! UDP port next to its GVCP port ([`WIRE_PORT`]) standing in for its trigger
//! input: every wire datagram there writes its `TriggerSoftware` register
//! (voxcap configures the camera with `TriggerSource = Software`).
//!
//! Each camera listens on a loopback address of its own (`127.0.0.2`, …),
//! added to `lo` when missing (that needs root or CAP_NET_ADMIN).

use aravis::GvFakeCamera;
use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

/// UDP port of a fake camera's trigger input (GVCP is 3956).
pub const WIRE_PORT: u16 = 3957;
/// `TriggerSoftware` register of Aravis's fake camera.
const TRIGGER_SOFTWARE_REGISTER: u32 = 0x30c;
/// How often the fake camera looks at its trigger register, Hz.
const TRIGGER_POLL_HZ: f64 = 1000.0;

/// Makes sure `addr` is on an interface, adding it to `lo` if not.
pub fn ensure_loopback_address(addr: Ipv4Addr) -> anyhow::Result<()> {
    // Binding would succeed for any 127/8 address; Aravis looks the address up on the interfaces.
    let assigned = nix::ifaddrs::getifaddrs()?
        .any(|i| i.address.and_then(|a| a.as_sockaddr_in().map(|s| s.ip())) == Some(addr));
    if assigned {
        return Ok(());
    }
    let out = std::process::Command::new("ip")
        .args(["addr", "add", &format!("{addr}/8"), "dev", "lo"])
        .output();
    match out {
        Ok(o) if o.status.success() => Ok(()),
        Ok(o) => anyhow::bail!(
            "{addr} is on no interface and `ip addr add {addr}/8 dev lo` failed: {} (run as root, or add the address first)",
            String::from_utf8_lossy(&o.stderr).trim()
        ),
        Err(e) => anyhow::bail!("{addr} is on no interface and `ip` could not run: {e}"),
    }
}

/// One running fake camera.
pub struct FakeGige {
    pub serial: String,
    pub address: Ipv4Addr,
    _gv: GvFakeCamera,
    stop: Arc<AtomicBool>,
    wire: Option<std::thread::JoinHandle<()>>,
    pub triggers: Arc<AtomicU64>,
}

impl FakeGige {
    /// Starts the camera on `address` (GVCP on port 3956, trigger input on [`WIRE_PORT`]).
    pub fn start(serial: &str, address: Ipv4Addr) -> anyhow::Result<FakeGige> {
        ensure_loopback_address(address)?;
        let gv = GvFakeCamera::new_full(Some(&address.to_string()), Some(serial), None);
        if !gv.is_running() {
            anyhow::bail!(
                "fake camera {serial}: cannot listen on {address}:3956 (another camera there?)"
            );
        }
        let fake = gv
            .fake_camera()
            .ok_or_else(|| anyhow::anyhow!("fake camera {serial}: no device"))?;
        fake.set_trigger_frequency(TRIGGER_POLL_HZ);
        let sock = UdpSocket::bind(SocketAddr::from((address, WIRE_PORT))).map_err(|e| {
            anyhow::anyhow!("fake camera {serial}: trigger input {address}:{WIRE_PORT}: {e}")
        })?;
        sock.set_read_timeout(Some(Duration::from_millis(50)))?;
        let stop = Arc::new(AtomicBool::new(false));
        let triggers = Arc::new(AtomicU64::new(0));
        let (s2, t2) = (stop.clone(), triggers.clone());
        let wire = std::thread::Builder::new()
            .name(format!("wire-{serial}"))
            .spawn(move || {
                let mut buf = [0u8; 64];
                while !s2.load(Ordering::Relaxed) {
                    let Ok((n, _)) = sock.recv_from(&mut buf) else {
                        continue;
                    };
                    // A camera that is not acquiring ignores trigger edges (the fake
                    // camera would latch the register and fire late when started).
                    if crate::triggerbox::parse_wire(&buf[..n]).is_some()
                        && fake.acquisition_status() != 0
                    {
                        // The register the camera's TriggerSoftware command writes; the
                        // camera's own thread reads and clears it on its next poll.
                        fake.write_register(TRIGGER_SOFTWARE_REGISTER, 1);
                        t2.fetch_add(1, Ordering::Relaxed);
                    }
                }
            })?;
        Ok(FakeGige {
            serial: serial.into(),
            address,
            _gv: gv,
            stop,
            wire: Some(wire),
            triggers,
        })
    }

    /// The Aravis device id voxcap opens it by.
    pub fn device_id(&self) -> String {
        format!("Aravis-Fake-{}", self.serial)
    }
}

impl Drop for FakeGige {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.wire.take() {
            let _ = t.join();
        }
    }
}

/// The `i`-th fake camera's serial and address: `VXC01` at `127.0.0.2`, …
pub fn nth(i: usize) -> (String, Ipv4Addr) {
    (
        format!("VXC{:02}", i + 1),
        Ipv4Addr::new(127, 0, 0, 2 + i as u8),
    )
}
