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
const TRIGGER_POLL_HZ: f64 = 100.0;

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

/// Stamp of the priming frame (no pulse).
pub const PRIMING_STAMP: u32 = u32::MAX;

/// The triggers fired into the camera, oldest first, as (pulse, host µs of
/// the edge): each trigger makes exactly one frame, and the fill-pattern
/// callback stamps that frame with the front pulse and gives it the edge's
/// time as its exposure timestamp (a real camera timestamps the exposure,
/// which starts at the edge; the fake one would stamp when its thread got
/// round to the frame).
#[derive(Default)]
struct Stamps {
    fired: std::sync::Mutex<std::collections::VecDeque<(u32, u64)>>,
}

impl Stamps {
    fn fire(&self, pulse: u32, edge_us: u64) {
        if let Ok(mut q) = self.fired.lock() {
            q.push_back((pulse, edge_us));
        }
    }
    fn clear(&self) {
        if let Ok(mut q) = self.fired.lock() {
            q.clear();
        }
    }
    fn take(&self) -> (u32, u64) {
        self.fired
            .lock()
            .ok()
            .and_then(|mut q| q.pop_front())
            .unwrap_or((PRIMING_STAMP, 0))
    }
}

/// The fake camera's image: a gradient that moves with the pulse, with the
/// pulse number stamped into its first 8 pixels ([`crate::stamp`]), so a test
/// can check that every frame landed in the frameset of its own pulse.
unsafe extern "C" fn fill_stamped(
    buffer: *mut aravis_sys::ArvBuffer,
    data: *mut std::ffi::c_void,
    _exposure_us: u32,
    _gain: u32,
    _format: aravis_sys::ArvPixelFormat,
) {
    if buffer.is_null() || data.is_null() {
        return;
    }
    // SAFETY: `data` is the `Stamps` registered with this callback in
    // `install_stamped_pattern`; the `FakeGige` owning it keeps it alive until
    // after its `GvFakeCamera` (whose thread calls us) is dropped. `buffer` is
    // the live buffer Aravis is filling. Its width and height are set before
    // the callback, and `arv_fake_camera_fill_buffer` has checked that the
    // buffer holds at least `width * height` bytes (its Mono8 payload) before
    // calling us, so we write only that many. (`arv_buffer_get_data` reports
    // the *received* size, still 0 here, so its size is not used.)
    unsafe {
        let stamps = &*(data as *const Stamps);
        let (pulse, edge_us) = stamps.take();
        if edge_us != 0 {
            aravis_sys::arv_buffer_set_timestamp(buffer, edge_us * 1000);
        }
        let ptr = aravis_sys::arv_buffer_get_data(buffer, std::ptr::null_mut());
        let width = aravis_sys::arv_buffer_get_image_width(buffer);
        let height = aravis_sys::arv_buffer_get_image_height(buffer);
        if ptr.is_null() || width <= 0 || height <= 0 {
            return;
        }
        let (width, height) = (width as usize, height as usize);
        let px = std::slice::from_raw_parts_mut(ptr, width * height);
        crate::stamp::fill(px, width, pulse);
    }
}

/// Replaces the fake camera's fill pattern with [`fill_stamped`].
fn install_stamped_pattern(fake: &aravis::FakeCamera, stamps: &Arc<Stamps>) {
    use aravis::glib::translate::ToGlibPtr;
    let cam: *mut aravis_sys::ArvFakeCamera = fake.to_glib_none().0;
    // SAFETY: `cam` is a valid fake camera (borrowed from `fake` for this
    // call); the data pointer stays valid as long as the camera can call back
    // (see `fill_stamped`).
    unsafe {
        aravis_sys::arv_fake_camera_set_fill_pattern(
            cam,
            Some(fill_stamped),
            Arc::as_ptr(stamps) as *mut std::ffi::c_void,
        );
    }
}

/// The camera's trigger input: every wire datagram is one trigger edge.
///
/// Aravis's fake camera latches a software trigger in one register, sampled
/// every 1/[`TRIGGER_POLL_HZ`] s; two edges before a sample would make one
/// frame. A real trigger input never sees that (edges are a period apart),
/// but the simulated wire can bunch them when the host is busy, so edges the
/// camera has not yet taken wait here, in order, and none is lost.
///
/// The fake camera also samples its trigger only every 100 ms until it has
/// sent its first frame after `AcquisitionStart`. So when acquisition starts
/// this input fires one priming trigger at once and ignores edges until the
/// camera has taken it (the camera "arming"); the priming frame comes before
/// the triggerbox's `S1` and voxcap discards it as stale.
///
/// While a trigger waits in the register it also pokes the camera's GVCP
/// port with a discovery command every 2 ms. The camera thread computes its
/// poll timeout from an unsigned difference: when the clock passes its
/// sampling instant between its loop check and that computation (which
/// happens while it spins out the last millisecond) the timeout clamps to
/// 100 ms and the trigger waits that long (seen as 3–4 late frames every few
/// seconds per camera). An incoming packet ends the poll early; the camera
/// answers the discovery, and we ignore the answer.
fn trigger_input(
    fake: &aravis::FakeCamera,
    sock: &UdpSocket,
    gvcp: SocketAddr,
    stamps: &Stamps,
    stop: &AtomicBool,
    taken: &AtomicU64,
) {
    let mut buf = [0u8; 600];
    let poke = |id: u16| {
        let [hi, lo] = id.to_be_bytes();
        // GVCP header: key 0x42, flags, DISCOVERY_CMD (0x0002), length 0, request id.
        let _ = sock.send_to(&[0x42, 0x00, 0x00, 0x02, 0x00, 0x00, hi, lo], gvcp);
    };
    let mut poke_id = 1u16;
    let mut poked = std::time::Instant::now();
    // (pulse, host µs) of the edges the camera has not taken yet.
    let mut pending = std::collections::VecDeque::<(u32, u64)>::new();
    let mut acquiring = false;
    let mut armed = false;
    while !stop.load(Ordering::Relaxed) {
        let edge = match sock.recv_from(&mut buf) {
            Ok((n, _)) => crate::triggerbox::parse_wire(&buf[..n]),
            Err(_) => None,
        };
        let now_acquiring = fake.acquisition_status() != 0;
        let latched = fake.read_register(TRIGGER_SOFTWARE_REGISTER).unwrap_or(0) != 0;
        if latched && poked.elapsed() >= Duration::from_millis(2) {
            poke_id = poke_id.wrapping_add(1).max(1);
            poke(poke_id);
            poked = std::time::Instant::now();
        }
        if now_acquiring && !acquiring {
            // Timestamped like every other frame (host µs of its trigger),
            // not by the fake camera's own wall clock.
            stamps.fire(PRIMING_STAMP, crate::triggerbox::monotonic_us());
            fake.write_register(TRIGGER_SOFTWARE_REGISTER, 1);
            poke(0);
            armed = false;
            pending.clear();
        } else if !now_acquiring {
            // A camera that is not acquiring ignores trigger edges.
            pending.clear();
            stamps.clear();
            if latched {
                fake.write_register(TRIGGER_SOFTWARE_REGISTER, 0);
            }
        } else if !armed {
            armed = !latched;
        }
        acquiring = now_acquiring;
        if !(acquiring && armed) {
            continue;
        }
        if let Some(edge) = edge {
            pending.push_back(edge);
            taken.fetch_add(1, Ordering::Relaxed);
        }
        // The register the camera's TriggerSoftware command writes; the
        // camera's own thread reads and clears it on its next sample.
        if !pending.is_empty() && fake.read_register(TRIGGER_SOFTWARE_REGISTER).unwrap_or(1) == 0 {
            let (pulse, edge_us) = pending.pop_front().unwrap_or((PRIMING_STAMP, 0));
            stamps.fire(pulse, edge_us);
            fake.write_register(TRIGGER_SOFTWARE_REGISTER, 1);
            poke_id = poke_id.wrapping_add(1).max(1);
            poke(poke_id);
            poked = std::time::Instant::now();
        }
    }
}

/// One running fake camera.
pub struct FakeGige {
    pub serial: String,
    pub address: Ipv4Addr,
    _gv: GvFakeCamera,
    /// Declared after `_gv`: the camera thread that reads it stops first.
    _stamps: Arc<Stamps>,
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
        let stamps = Arc::new(Stamps::default());
        install_stamped_pattern(&fake, &stamps);
        let sock = UdpSocket::bind(SocketAddr::from((address, WIRE_PORT))).map_err(|e| {
            anyhow::anyhow!("fake camera {serial}: trigger input {address}:{WIRE_PORT}: {e}")
        })?;
        sock.set_read_timeout(Some(Duration::from_millis(2)))?;
        let stop = Arc::new(AtomicBool::new(false));
        let triggers = Arc::new(AtomicU64::new(0));
        let (s2, t2, q2) = (stop.clone(), triggers.clone(), stamps.clone());
        let wire = std::thread::Builder::new()
            .name(format!("wire-{serial}"))
            .spawn(move || {
                trigger_input(
                    &fake,
                    &sock,
                    SocketAddr::from((address, 3956)),
                    &q2,
                    &s2,
                    &t2,
                )
            })?;
        Ok(FakeGige {
            serial: serial.into(),
            address,
            _gv: gv,
            _stamps: stamps.clone(),
            stop,
            wire: Some(wire),
            triggers,
        })
    }

    /// Makes the camera drop each stream packet with probability `ratio`
    /// (Aravis's fake camera does not resend them): lossy wire for tests.
    pub fn set_lost_packet_ratio(&self, ratio: f64) {
        self._gv.set_gvsp_lost_ratio(ratio);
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
