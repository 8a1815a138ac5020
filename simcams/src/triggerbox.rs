//! A simulated Braid triggerbox: the device side of the serial protocol on
//! a pseudo-terminal, and a pulse generator whose every pulse goes down the
//! "trigger wire" to the cameras.
//!
//! The pty's slave end is symlinked at the configured path, so voxcap opens
//! it exactly as it opens `/dev/ttyUSB0`. The device behaves as firmware 14
//! does, as far as a host can tell: it answers `V?` and `P`, obeys `T=`,
//! `S0`, `S1`, `S2`, starts pulsing at 25 Hz after a reset, and keeps its own
//! pulse counter (the first pulse after `S0`/`S1` is pulse 1) and timer count.
//!
//! The wire is a UDP datagram per pulse to each target (virtual cameras and
//! fake GigE cameras listen for it: see `wire`): `VXTR`, the pulse number
//! (u32 LE) and the host time it fired (u64 LE, µs on CLOCK_MONOTONIC). A
//! camera uses it as an edge on its trigger input: it exposes and stamps the
//! frame with its own counter and clock; the pulse number only tells a
//! simulated camera which instant of the scene to show.
//!
//! Faults, each on a schedule in seconds since start: garbage bytes on the
//! line, dropped and garbled reply bytes, stalls (no replies and no pulses),
//! a reset (the counter restarts and the rate falls back to 25 Hz), and
//! unplugging (the pty and its link vanish for a while and come back as a
//! new device node).

use nix::fcntl::OFlag;
use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
use nix::pty::{OpenptyResult, openpty};
use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::{AsFd, AsRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};
use voxcap_core::triggerbox::{Command, CommandDecoder, Decoded, FIRMWARE_VERSION, Period, Reply};

/// Message magic of a trigger-wire datagram.
pub const WIRE_MAGIC: &[u8; 4] = b"VXTR";
/// Bytes in a trigger-wire datagram.
pub const WIRE_LEN: usize = 16;

/// Encodes a wire datagram.
pub fn wire_message(pulse: u32, host_us: u64) -> [u8; WIRE_LEN] {
    let mut m = [0u8; WIRE_LEN];
    m[..4].copy_from_slice(WIRE_MAGIC);
    m[4..8].copy_from_slice(&pulse.to_le_bytes());
    m[8..16].copy_from_slice(&host_us.to_le_bytes());
    m
}

/// Decodes a wire datagram: `(pulse, host_us)`.
pub fn parse_wire(b: &[u8]) -> Option<(u32, u64)> {
    if b.len() != WIRE_LEN || &b[..4] != WIRE_MAGIC {
        return None;
    }
    Some((
        u32::from_le_bytes(b[4..8].try_into().ok()?),
        u64::from_le_bytes(b[8..16].try_into().ok()?),
    ))
}

/// Microseconds on CLOCK_MONOTONIC (the clock voxcap timestamps with).
pub fn monotonic_us() -> u64 {
    let ts =
        nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC).expect("CLOCK_MONOTONIC");
    ts.tv_sec() as u64 * 1_000_000 + ts.tv_nsec() as u64 / 1_000
}

/// A scheduled fault.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Fault {
    /// Write `bytes` of garbage onto the line.
    Garbage { at_s: f64, bytes: usize },
    /// Answer nothing and fire no pulse for `ms` (the device hangs).
    Stall { at_s: f64, ms: u64 },
    /// The host stalls the simulator's thread for `ms`; the device's timer,
    /// being hardware, keeps running, so the pulses of that time still fire
    /// (late on the wire, each with its own instant).
    Freeze { at_s: f64, ms: u64 },
    /// Reset: counter to 0, rate back to 25 Hz, pulsing on its own.
    Reset { at_s: f64 },
    /// Remove the device node for `ms`, then create a new one at the same path.
    Unplug { at_s: f64, ms: u64 },
}

impl Fault {
    fn at(&self) -> f64 {
        match *self {
            Fault::Garbage { at_s, .. }
            | Fault::Stall { at_s, .. }
            | Fault::Freeze { at_s, .. }
            | Fault::Reset { at_s }
            | Fault::Unplug { at_s, .. } => at_s,
        }
    }

    /// Parses `garbage@T:N`, `stall@T:MS`, `freeze@T:MS`, `reset@T`, `unplug@T:MS`.
    pub fn parse(s: &str) -> Result<Fault, String> {
        let (kind, rest) = s
            .split_once('@')
            .ok_or_else(|| format!("fault {s:?}: expected KIND@SECONDS[:ARG]"))?;
        let (t, arg) = match rest.split_once(':') {
            Some((t, a)) => (t, Some(a)),
            None => (rest, None),
        };
        let at_s: f64 = t
            .parse()
            .map_err(|_| format!("fault {s:?}: {t:?} is not a time in seconds"))?;
        let num = |what: &str| -> Result<u64, String> {
            arg.ok_or_else(|| format!("fault {s:?}: {kind} needs :{what}"))?
                .parse()
                .map_err(|_| format!("fault {s:?}: {what} is not a whole number"))
        };
        match kind {
            "garbage" => Ok(Fault::Garbage {
                at_s,
                bytes: num("BYTES")? as usize,
            }),
            "stall" => Ok(Fault::Stall {
                at_s,
                ms: num("MS")?,
            }),
            "freeze" => Ok(Fault::Freeze {
                at_s,
                ms: num("MS")?,
            }),
            "reset" => Ok(Fault::Reset { at_s }),
            "unplug" => Ok(Fault::Unplug {
                at_s,
                ms: num("MS")?,
            }),
            _ => Err(format!(
                "fault {s:?}: unknown kind {kind:?}, expected garbage, stall, freeze, reset or unplug"
            )),
        }
    }
}

/// Settings of the simulated device.
#[derive(Clone, Debug)]
pub struct DeviceOptions {
    /// Where the pty's slave is symlinked.
    pub link: PathBuf,
    /// Start pulsing at this rate right away (as if a host had set it and
    /// sent `S1`): for a wire with no host. `None`: wait for a host.
    pub autostart_hz: Option<f64>,
    /// Firmware version to report (14; anything else tests the host's refusal).
    pub version: u8,
    /// Wire targets.
    pub wire: Vec<SocketAddr>,
    /// Probability that a reply byte is dropped, and that one is flipped.
    pub drop_ratio: f64,
    pub garble_ratio: f64,
    pub faults: Vec<Fault>,
    pub seed: u64,
}

impl DeviceOptions {
    pub fn new(link: PathBuf) -> Self {
        Self {
            link,
            autostart_hz: None,
            version: FIRMWARE_VERSION,
            wire: Vec::new(),
            drop_ratio: 0.0,
            garble_ratio: 0.0,
            faults: Vec::new(),
            seed: 1,
        }
    }
}

/// Counters the device keeps (for tests and its own log).
#[derive(Debug, Default)]
pub struct DeviceStats {
    pub pulses: AtomicU64,
    pub commands: AtomicU64,
    pub replies: AtomicU64,
    pub bad_command_bytes: AtomicU64,
    pub generations: AtomicU64,
}

/// A running simulated triggerbox.
pub struct SimTriggerbox {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<anyhow::Result<()>>>,
    pub stats: Arc<DeviceStats>,
    link: PathBuf,
}

impl SimTriggerbox {
    /// Creates the pty, links it and starts the device thread.
    pub fn start(opts: DeviceOptions) -> anyhow::Result<SimTriggerbox> {
        let pty = open_pty(&opts.link)?;
        let stop = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(DeviceStats::default());
        let (s2, st2) = (stop.clone(), stats.clone());
        let link = opts.link.clone();
        let thread = std::thread::Builder::new()
            .name("sim-triggerbox".into())
            .spawn(move || Device::new(opts, pty, st2).run(&s2))?;
        Ok(SimTriggerbox {
            stop,
            thread: Some(thread),
            stats,
            link,
        })
    }

    pub fn link(&self) -> &Path {
        &self.link
    }

    /// Stops the device and removes its link.
    pub fn stop(mut self) -> anyhow::Result<()> {
        self.stop.store(true, Ordering::Relaxed);
        let r = self
            .thread
            .take()
            .map(|t| {
                t.join()
                    .map_err(|_| anyhow::anyhow!("triggerbox thread panicked"))?
            })
            .unwrap_or(Ok(()));
        let _ = std::fs::remove_file(&self.link);
        r
    }
}

impl Drop for SimTriggerbox {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
            let _ = std::fs::remove_file(&self.link);
        }
    }
}

/// A pty whose slave is raw and linked at `link`. The master is kept; the
/// slave fd is kept open too, so the master never sees a hang-up while no
/// host has the device open.
struct Pty {
    master: OwnedFd,
    _slave: OwnedFd,
}

fn open_pty(link: &Path) -> anyhow::Result<Pty> {
    let OpenptyResult { master, slave } = openpty(None, None)?;
    let mut t = tcgetattr(slave.as_fd())?;
    cfmakeraw(&mut t);
    tcsetattr(slave.as_fd(), SetArg::TCSANOW, &t)?;
    // Non-blocking master: the device thread polls it.
    let flags = nix::fcntl::fcntl(master.as_fd(), nix::fcntl::FcntlArg::F_GETFL)?;
    nix::fcntl::fcntl(
        master.as_fd(),
        nix::fcntl::FcntlArg::F_SETFL(OFlag::from_bits_truncate(flags) | OFlag::O_NONBLOCK),
    )?;
    let name = std::fs::read_link(format!("/proc/self/fd/{}", slave.as_raw_fd()))?;
    let _ = std::fs::remove_file(link);
    if let Some(dir) = link.parent()
        && !dir.as_os_str().is_empty()
    {
        std::fs::create_dir_all(dir)?;
    }
    std::os::unix::fs::symlink(&name, link).map_err(|e| {
        anyhow::anyhow!(
            "{}: cannot link the pty {}: {e}",
            link.display(),
            name.display()
        )
    })?;
    Ok(Pty {
        master,
        _slave: slave,
    })
}

struct Device {
    opts: DeviceOptions,
    pty: Option<Pty>,
    stats: Arc<DeviceStats>,
    dec: CommandDecoder,
    period: Period,
    /// `T=` waiting for the next `S1`.
    pending_period: Option<Period>,
    running: bool,
    pulse: u32,
    /// When the current period began (the last pulse, or the start).
    period_start: Instant,
    next_pulse: Instant,
    wire: Option<UdpSocket>,
    rng: voxcap_core::rng::Rng,
    out: Vec<u8>,
    t0: Instant,
    faults: Vec<Fault>,
    stalled_until: Option<Instant>,
    unplugged_until: Option<Instant>,
    /// An instant and its CLOCK_MONOTONIC µs, read together.
    clock_base: (Instant, u64),
}

impl Device {
    fn new(opts: DeviceOptions, pty: Pty, stats: Arc<DeviceStats>) -> Self {
        let now = Instant::now();
        let mut faults = opts.faults.clone();
        faults.sort_by(|a, b| b.at().total_cmp(&a.at()));
        let wire = if opts.wire.is_empty() {
            None
        } else {
            UdpSocket::bind("127.0.0.1:0").ok()
        };
        let mut d = Device {
            rng: voxcap_core::rng::Rng::new(opts.seed),
            opts,
            pty: Some(pty),
            stats,
            dec: CommandDecoder::new(),
            period: Period::RESET,
            pending_period: None,
            running: false,
            pulse: 0,
            period_start: now,
            next_pulse: now,
            wire,
            out: Vec::new(),
            t0: now,
            faults,
            stalled_until: None,
            unplugged_until: None,
            clock_base: (Instant::now(), monotonic_us()),
        };
        if let Some(hz) = d.opts.autostart_hz {
            d.period = Period::for_rate(hz).unwrap_or(Period::RESET);
            d.start_pulses(now);
        }
        d
    }

    fn start_pulses(&mut self, now: Instant) {
        self.running = true;
        self.period_start = now;
        self.next_pulse = now + Duration::from_secs_f64(self.period.seconds());
        self.stats.generations.fetch_add(1, Ordering::Relaxed);
    }

    /// The timer value inside the current period.
    fn count(&self, now: Instant) -> u16 {
        if !self.running {
            return 0;
        }
        let f = now
            .saturating_duration_since(self.period_start)
            .as_secs_f64()
            / self.period.seconds();
        ((f.clamp(0.0, 1.0)) * self.period.top as f64) as u16
    }

    fn handle(&mut self, c: Command, now: Instant) {
        self.stats.commands.fetch_add(1, Ordering::Relaxed);
        match c {
            Command::VersionQuery => {
                let count = self.count(now);
                Reply::Version {
                    version: self.opts.version,
                    pulse: self.pulse,
                    count,
                }
                .encode(&mut self.out);
            }
            Command::ClockQuery(qi) => {
                let count = self.count(now);
                Reply::Clock {
                    qi,
                    pulse: self.pulse,
                    count,
                }
                .encode(&mut self.out);
            }
            Command::Stop => {
                self.running = false;
                self.pulse = 0;
            }
            Command::Start => {
                if let Some(p) = self.pending_period.take() {
                    self.period = p;
                }
                self.start_pulses(now);
            }
            Command::Pause => self.running = false,
            Command::SetPeriod(p) => self.pending_period = Some(p),
            // Name handshakes and analog outputs: accepted, nothing to simulate.
            Command::NameQuery | Command::SetName(_) | Command::SetAnalog { .. } => {}
        }
    }

    /// `at` on CLOCK_MONOTONIC, µs (`Instant` reads the same clock).
    fn host_us(&self, at: Instant) -> u64 {
        let (base, base_us) = self.clock_base;
        base_us + at.saturating_duration_since(base).as_micros() as u64
    }

    /// Fires the pulse due at `at` (now, or earlier when catching up).
    fn fire(&mut self, at: Instant) {
        self.pulse = self.pulse.wrapping_add(1);
        self.stats.pulses.fetch_add(1, Ordering::Relaxed);
        self.period_start = at;
        if let Some(sock) = &self.wire {
            let msg = wire_message(self.pulse, self.host_us(at));
            for t in &self.opts.wire {
                let _ = sock.send_to(&msg, t);
            }
        }
    }

    fn write_out(&mut self) {
        if self.out.is_empty() {
            return;
        }
        let Some(pty) = &self.pty else {
            self.out.clear();
            return;
        };
        let mut bytes = std::mem::take(&mut self.out);
        if self.opts.drop_ratio > 0.0 || self.opts.garble_ratio > 0.0 {
            let mut kept = Vec::with_capacity(bytes.len());
            for b in bytes.drain(..) {
                if self.rng.next_f64() < self.opts.drop_ratio {
                    continue;
                }
                kept.push(if self.rng.next_f64() < self.opts.garble_ratio {
                    b ^ (1 << self.rng.below(8))
                } else {
                    b
                });
            }
            bytes = kept;
        }
        self.stats.replies.fetch_add(1, Ordering::Relaxed);
        // A full pty buffer (no host reading) drops the bytes, as a real UART would.
        let _ = nix::unistd::write(&pty.master, &bytes);
    }

    fn apply_due_faults(&mut self, now: Instant) -> anyhow::Result<()> {
        let t = now.duration_since(self.t0).as_secs_f64();
        while self.faults.last().is_some_and(|f| f.at() <= t) {
            let f = self.faults.pop().expect("checked");
            tracing::info!(?f, "simulated triggerbox: injecting fault");
            match f {
                Fault::Garbage { bytes, .. } => {
                    for _ in 0..bytes {
                        // Bytes that start no packet, and some that do.
                        let b = self.rng.below(256) as u8;
                        self.out.push(b);
                    }
                    self.write_out();
                }
                Fault::Stall { ms, .. } => {
                    self.stalled_until = Some(now + Duration::from_millis(ms))
                }
                Fault::Freeze { ms, .. } => std::thread::sleep(Duration::from_millis(ms)),
                Fault::Reset { .. } => {
                    self.pulse = 0;
                    self.period = Period::RESET;
                    self.pending_period = None;
                    self.dec = CommandDecoder::new();
                    self.start_pulses(now);
                }
                Fault::Unplug { ms, .. } => {
                    self.pty = None;
                    let _ = std::fs::remove_file(&self.opts.link);
                    self.unplugged_until = Some(now + Duration::from_millis(ms));
                    self.running = false;
                }
            }
        }
        if let Some(u) = self.unplugged_until
            && now >= u
        {
            self.unplugged_until = None;
            self.pty = Some(open_pty(&self.opts.link)?);
            self.dec = CommandDecoder::new();
            // Plugged back in: a fresh device, as after power-on.
            self.pulse = 0;
            self.period = Period::RESET;
            self.start_pulses(now);
        }
        if self.stalled_until.is_some_and(|s| now >= s) {
            self.stalled_until = None;
        }
        Ok(())
    }

    fn run(mut self, stop: &AtomicBool) -> anyhow::Result<()> {
        let mut buf = [0u8; 256];
        let mut items = Vec::new();
        while !stop.load(Ordering::Relaxed) {
            let now = Instant::now();
            self.apply_due_faults(now)?;
            let stalled = self.stalled_until.is_some();
            if self.running && !stalled && now >= self.next_pulse {
                // The device's timer is hardware: it never waits for this
                // thread. When the host stalled the simulator past one or
                // more pulse instants, each of those pulses still fires, late
                // on the wire but with its own instant, counter and time.
                let p = Duration::from_secs_f64(self.period.seconds());
                while self.next_pulse <= now {
                    self.fire(self.next_pulse);
                    self.next_pulse += p;
                }
            } else if self.running && stalled && now >= self.next_pulse {
                self.next_pulse += Duration::from_secs_f64(self.period.seconds());
            }
            // Wait for host bytes until the next pulse (at most 5 ms, for faults).
            let wait = if self.running {
                self.next_pulse
                    .saturating_duration_since(Instant::now())
                    .min(Duration::from_millis(5))
            } else {
                Duration::from_millis(5)
            };
            let Some(pty) = &self.pty else {
                std::thread::sleep(wait);
                continue;
            };
            let mut fds = [PollFd::new(pty.master.as_fd(), PollFlags::POLLIN)];
            let ms = PollTimeout::from(wait.as_millis().min(5) as u16);
            let ready = poll(&mut fds, ms).unwrap_or(0);
            if ready == 0 {
                continue;
            }
            match nix::unistd::read(&pty.master, &mut buf) {
                Ok(0) => {}
                Ok(n) => {
                    if stalled {
                        continue;
                    }
                    items.clear();
                    self.dec.push(&buf[..n], &mut items);
                    let now = Instant::now();
                    for d in std::mem::take(&mut items) {
                        match d {
                            Decoded::Item(c) => self.handle(c, now),
                            Decoded::Issue(_) => {
                                self.stats.bad_command_bytes.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                    }
                    self.write_out();
                }
                // EIO: no host has the slave open right now; EAGAIN: nothing to read.
                Err(_) => std::thread::sleep(Duration::from_millis(2)),
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faults_parse_with_clear_errors() {
        assert_eq!(
            Fault::parse("garbage@2.5:40").unwrap(),
            Fault::Garbage {
                at_s: 2.5,
                bytes: 40
            }
        );
        assert_eq!(Fault::parse("reset@4").unwrap(), Fault::Reset { at_s: 4.0 });
        assert_eq!(
            Fault::parse("unplug@1:800").unwrap(),
            Fault::Unplug { at_s: 1.0, ms: 800 }
        );
        assert!(Fault::parse("stall@1").unwrap_err().contains("needs :MS"));
        assert!(Fault::parse("melt@1").unwrap_err().contains("unknown kind"));
    }

    /// A host stall of the simulator (`freeze`) delays the pulses on the
    /// wire but loses none: a hardware timer does not wait for its host.
    #[test]
    fn pulses_missed_while_the_simulator_was_frozen_still_fire_with_their_own_times() {
        let dir = tempfile::tempdir().unwrap();
        let wire = UdpSocket::bind("127.0.0.1:0").unwrap();
        wire.set_read_timeout(Some(Duration::from_millis(500)))
            .unwrap();
        let mut opts = DeviceOptions::new(dir.path().join("tty"));
        opts.autostart_hz = Some(30.0);
        opts.wire = vec![wire.local_addr().unwrap()];
        opts.faults = vec![Fault::Freeze { at_s: 0.2, ms: 400 }];
        let tb = SimTriggerbox::start(opts).unwrap();
        let mut buf = [0u8; 64];
        let mut edges = Vec::new();
        while edges.len() < 40 {
            let (n, _) = wire.recv_from(&mut buf).expect("a pulse within 0.5 s");
            edges.push(parse_wire(&buf[..n]).unwrap());
        }
        tb.stop().unwrap();
        // 40 pulses span 1.3 s, the 0.4 s freeze among them.
        let period_us = Period::for_rate(30.0).unwrap().seconds() * 1e6;
        for w in edges.windows(2) {
            let ((p0, t0), (p1, t1)) = (w[0], w[1]);
            assert_eq!(p1, p0 + 1, "{edges:?}");
            // Each edge carries its own instant, not when the wire sent it
            // (whole microseconds: the two clock readings round apart).
            let dt = t1 as f64 - t0 as f64;
            assert!(
                (dt - period_us).abs() <= 2.0,
                "{dt} µs between pulses {p0} and {p1}"
            );
        }
    }

    #[test]
    fn wire_messages_round_trip() {
        let m = wire_message(77, 123_456_789);
        assert_eq!(parse_wire(&m), Some((77, 123_456_789)));
        assert_eq!(parse_wire(&m[..15]), None);
    }
}
