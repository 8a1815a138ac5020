//! The host side of the triggerbox link: opens the serial device, checks the
//! firmware version, sets the rate, starts a synchronised acquisition
//! (`S0`, a gap for every camera to drain, `S1`), queries the device clock
//! periodically into the [`ClockModel`], and reconnects with backoff when the
//! device goes away, stalls or resets. The current state is published on a
//! `watch` channel ([`LinkStatus`]); every anomaly is counted in
//! [`LinkCounters`] and logged once per episode.

use super::clock::{ClockFit, ClockModel, ClockSample};
use crate::clock::now_us;
use serde::Serialize;
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::sync::watch;
use voxcap_core::triggerbox::{
    Command, Decoded, FIRMWARE_VERSION, IssueKind, Period, Reply, ReplyDecoder,
};

/// Adaptive round-trip filter: the midpoint of a query's send and receive
/// times is only as good as the round trip is short, and a round trip much
/// longer than usual means the host (not the device) was late. A sample is
/// kept when its round trip is at most three times the median of the last
/// 31 (or under 1 ms, which a USB serial link always allows).
#[derive(Default)]
struct RoundTrips {
    recent: std::collections::VecDeque<f64>,
}

impl RoundTrips {
    fn accept(&mut self, rtt_us: f64) -> bool {
        let mut sorted: Vec<f64> = self.recent.iter().copied().collect();
        sorted.sort_by(f64::total_cmp);
        let median = sorted.get(sorted.len() / 2).copied();
        if self.recent.len() == 31 {
            self.recent.pop_front();
        }
        self.recent.push_back(rtt_us);
        match median {
            Some(m) if sorted.len() >= 5 => rtt_us <= (3.0 * m).max(1000.0),
            _ => true,
        }
    }
}

/// Link settings (from `[trigger]`).
#[derive(Clone, Debug)]
pub struct LinkSettings {
    pub device: PathBuf,
    pub rate_hz: f64,
    /// Pause between `S0` and `S1`.
    pub start_gap: Duration,
    pub clock_query: Duration,
    /// Clock samples with a longer round trip are discarded, µs.
    pub max_round_trip_us: f64,
    /// Wait after opening before the first `V?` (a Nano resets on open).
    pub open_wait: Duration,
    /// `V?` retries (about one a second) before the port is reopened.
    pub version_tries: u32,
    /// No byte from the device for this long: the link has stalled.
    pub stall_after: Duration,
    /// Reconnect backoff, doubling from `backoff_min` to `backoff_max`.
    pub backoff_min: Duration,
    pub backoff_max: Duration,
    /// Clock samples in the least-squares window.
    pub clock_window: usize,
    /// What the run's first `S1` waits for, after the gap: every camera
    /// open and armed. `None`: nothing (the gap alone).
    pub arm_gate: Option<ArmGate>,
}

/// The cameras a run's first pulse waits for. A pulse fired before a
/// camera is armed is a pulse that camera misses, and its frameset goes out
/// without it; so the pulses start when every camera is armed, or after
/// `timeout` without the cameras still missing (named in a warning).
#[derive(Clone)]
pub struct ArmGate {
    /// The cameras not yet armed (empty: all are).
    pub unarmed: Arc<dyn Fn() -> Vec<String> + Send + Sync>,
    /// The longest wait.
    pub timeout: Duration,
}

impl std::fmt::Debug for ArmGate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ArmGate")
            .field("unarmed", &(self.unarmed)())
            .field("timeout", &self.timeout)
            .finish()
    }
}

impl ArmGate {
    /// How often the wait looks again.
    pub const POLL: Duration = Duration::from_millis(10);

    /// Whether the wait is over at `waited` into it: every camera armed, or
    /// the timeout reached (then logged with the cameras still missing,
    /// naming `who` starts the pulses).
    pub fn done(&self, waited: Duration, who: &str) -> bool {
        let unarmed = (self.unarmed)();
        if unarmed.is_empty() {
            if waited >= Self::POLL {
                tracing::info!(
                    waited_ms = waited.as_millis() as u64,
                    "{who}: every camera armed; starting the pulses"
                );
            }
            return true;
        }
        if waited >= self.timeout {
            tracing::warn!(
                cameras = ?unarmed,
                waited_ms = waited.as_millis() as u64,
                "{who}: cameras still not armed; starting the pulses without them (their framesets go out incomplete until they arm)"
            );
            return true;
        }
        false
    }
}

impl LinkSettings {
    pub fn new(device: PathBuf, rate_hz: f64) -> Self {
        Self {
            device,
            rate_hz,
            start_gap: Duration::from_millis(1000),
            clock_query: Duration::from_millis(100),
            max_round_trip_us: 10_000.0,
            open_wait: Duration::from_millis(500),
            version_tries: 10,
            stall_after: Duration::from_millis(1500),
            backoff_min: Duration::from_millis(100),
            backoff_max: Duration::from_secs(2),
            clock_window: 100,
            arm_gate: None,
        }
    }

    pub fn from_config(t: &voxcap_core::config::TriggerConfig, rig_rate_hz: f64) -> Option<Self> {
        let mut s = Self::new(t.device.clone()?, t.rate_hz.unwrap_or(rig_rate_hz));
        s.start_gap = Duration::from_millis(t.start_gap_ms);
        s.clock_query = Duration::from_millis(t.clock_query_ms.max(10));
        s.max_round_trip_us = t.max_round_trip_ms * 1000.0;
        s.open_wait = Duration::from_millis(t.open_wait_ms);
        Some(s)
    }
}

/// What the link knows now.
#[derive(Clone, Debug, Default, Serialize)]
pub struct LinkStatus {
    pub connected: bool,
    /// Pulses are running (after `S1`).
    pub running: bool,
    /// Increments at every `S1`: pulse numbers restart from 1 with each.
    pub generation: u64,
    /// Host time the current generation's `S1` was sent, µs.
    pub started_us: Option<u64>,
    /// Host time the pulses of the current generation stopped (`S0` sent at
    /// shutdown, or the serial link lost), µs; `None` while they run. Frames
    /// of pulses fired before it are still on their way and still belong to
    /// the generation.
    pub stopped_us: Option<u64>,
    pub rate_hz: Option<f64>,
    pub fit: Option<ClockFit>,
    /// Latest pulse number the device reported.
    pub last_pulse: Option<u32>,
    pub firmware: Option<u8>,
}

impl LinkStatus {
    /// The pulses stopped at host time `at_us` (`S0` sent, or the link
    /// lost): the generation stays, with its stop time.
    pub fn mark_stopped(&mut self, at_us: u64) {
        if self.running {
            self.stopped_us = Some(at_us);
        }
        self.running = false;
    }
}

/// Anomalies, counted (each also logged once per episode).
#[derive(Debug, Default)]
pub struct LinkCounters {
    pub connects: AtomicU64,
    pub disconnects: AtomicU64,
    pub open_failures: AtomicU64,
    pub garbage_bytes: AtomicU64,
    pub checksum_errors: AtomicU64,
    pub bad_lengths: AtomicU64,
    pub clock_samples: AtomicU64,
    pub slow_round_trips: AtomicU64,
    pub unanswered_queries: AtomicU64,
    pub stalls: AtomicU64,
    pub device_resets: AtomicU64,
}

#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct LinkCounts {
    pub connects: u64,
    pub disconnects: u64,
    pub open_failures: u64,
    pub garbage_bytes: u64,
    pub checksum_errors: u64,
    pub bad_lengths: u64,
    pub clock_samples: u64,
    pub slow_round_trips: u64,
    pub unanswered_queries: u64,
    pub stalls: u64,
    pub device_resets: u64,
}

impl LinkCounters {
    pub fn snapshot(&self) -> LinkCounts {
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        LinkCounts {
            connects: g(&self.connects),
            disconnects: g(&self.disconnects),
            open_failures: g(&self.open_failures),
            garbage_bytes: g(&self.garbage_bytes),
            checksum_errors: g(&self.checksum_errors),
            bad_lengths: g(&self.bad_lengths),
            clock_samples: g(&self.clock_samples),
            slow_round_trips: g(&self.slow_round_trips),
            unanswered_queries: g(&self.unanswered_queries),
            stalls: g(&self.stalls),
            device_resets: g(&self.device_resets),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error(
        "{device}: triggerbox firmware version {found}, expected {FIRMWARE_VERSION} (the only protocol version voxcap speaks); update the firmware"
    )]
    Version { device: String, found: u8 },
    #[error(
        "trigger rate {0} Hz cannot be set: no timer TOP in 1..=65535 reaches it with prescaler 8 or 64"
    )]
    Rate(f64),
}

/// Why a connection ended.
enum End {
    Shutdown,
    /// Reconnect (the reason was counted and logged).
    Reconnect,
    Fatal(LinkError),
}

/// Runs the link until `shutdown` resolves (then stops the pulses with `S0`)
/// or a fatal error (a wrong firmware version).
pub async fn run(
    settings: LinkSettings,
    shutdown: impl std::future::Future<Output = ()>,
    status: watch::Sender<LinkStatus>,
    counters: Arc<LinkCounters>,
) -> Result<(), LinkError> {
    let period = Period::for_rate(settings.rate_hz).ok_or(LinkError::Rate(settings.rate_hz))?;
    tokio::pin!(shutdown);
    let mut backoff = settings.backoff_min;
    let mut generation = 0u64;
    let mut outage_logged = false;
    loop {
        let port = tokio_serial::new(
            settings.device.to_string_lossy(),
            voxcap_core::triggerbox::BAUD,
        )
        .timeout(Duration::from_millis(100));
        let opened = tokio_serial::SerialStream::open(&port);
        let mut stream = match opened {
            Ok(s) => s,
            Err(e) => {
                counters.open_failures.fetch_add(1, Ordering::Relaxed);
                if !outage_logged {
                    tracing::warn!(device = %settings.device.display(), error = %e, "triggerbox: cannot open the serial device; retrying with backoff");
                    outage_logged = true;
                }
                tokio::select! {
                    _ = &mut shutdown => return Ok(()),
                    _ = tokio::time::sleep(backoff) => {}
                }
                backoff = (backoff * 2).min(settings.backoff_max);
                continue;
            }
        };
        outage_logged = false;
        counters.connects.fetch_add(1, Ordering::Relaxed);
        tracing::info!(device = %settings.device.display(), "triggerbox: serial device open");
        status.send_modify(|s| {
            s.connected = true;
            s.running = false;
        });
        let end = session(
            &settings,
            period,
            &mut stream,
            &mut shutdown,
            &status,
            &counters,
            &mut generation,
        )
        .await;
        status.send_modify(|s| {
            s.mark_stopped(now_us());
            s.connected = false;
        });
        match end {
            End::Shutdown => return Ok(()),
            End::Fatal(e) => return Err(e),
            End::Reconnect => {
                counters.disconnects.fetch_add(1, Ordering::Relaxed);
                backoff = settings.backoff_min;
                tokio::select! {
                    _ = &mut shutdown => return Ok(()),
                    _ = tokio::time::sleep(backoff) => {}
                }
            }
        }
    }
}

/// Reads whatever arrives within `wait`, decoding into `out`; `Err` when the port failed.
async fn read_for(
    stream: &mut tokio_serial::SerialStream,
    dec: &mut ReplyDecoder,
    wait: Duration,
    out: &mut Vec<Decoded<Reply>>,
) -> std::io::Result<usize> {
    let mut buf = [0u8; 256];
    match tokio::time::timeout(wait, stream.read(&mut buf)).await {
        Err(_) => Ok(0),
        Ok(Ok(0)) => Err(std::io::Error::new(
            std::io::ErrorKind::UnexpectedEof,
            "serial device closed",
        )),
        Ok(Ok(n)) => {
            dec.push(&buf[..n], out);
            Ok(n)
        }
        Ok(Err(e)) => Err(e),
    }
}

fn count_issues(items: &[Decoded<Reply>], counters: &LinkCounters, logged: &mut bool) {
    for d in items {
        if let Decoded::Issue(i) = d {
            match i.kind {
                IssueKind::Checksum { .. } => {
                    counters.checksum_errors.fetch_add(1, Ordering::Relaxed)
                }
                IssueKind::BadLength(_) => counters.bad_lengths.fetch_add(1, Ordering::Relaxed),
                _ => counters
                    .garbage_bytes
                    .fetch_add(i.len as u64, Ordering::Relaxed),
            };
            if !*logged {
                tracing::warn!(
                    "triggerbox: {i}; resynchronising (further decode errors are counted, not logged)"
                );
                *logged = true;
            }
        }
    }
}

async fn send(stream: &mut tokio_serial::SerialStream, c: Command) -> std::io::Result<()> {
    stream.write_all(&c.to_bytes()).await?;
    stream.flush().await
}

#[allow(clippy::too_many_arguments)]
async fn session(
    settings: &LinkSettings,
    period: Period,
    stream: &mut tokio_serial::SerialStream,
    shutdown: &mut std::pin::Pin<&mut impl std::future::Future<Output = ()>>,
    status: &watch::Sender<LinkStatus>,
    counters: &LinkCounters,
    generation: &mut u64,
) -> End {
    let mut dec = ReplyDecoder::new();
    let mut items = Vec::new();
    let mut decode_logged = false;
    let io_end = |e: std::io::Error| {
        tracing::warn!(error = %e, "triggerbox: serial link lost; reconnecting");
        End::Reconnect
    };
    // A Nano resets when the port opens: bytes sent during its handshake are lost.
    tokio::select! {
        _ = shutdown.as_mut() => return End::Shutdown,
        _ = tokio::time::sleep(settings.open_wait) => {}
    }
    // Version handshake: `V?` about once a second until it answers.
    let mut version = None;
    'hs: for _ in 0..settings.version_tries {
        if let Err(e) = send(stream, Command::VersionQuery).await {
            return io_end(e);
        }
        let until = tokio::time::Instant::now() + Duration::from_secs(1);
        while tokio::time::Instant::now() < until {
            items.clear();
            let r = tokio::select! {
                _ = shutdown.as_mut() => return End::Shutdown,
                r = read_for(stream, &mut dec, until - tokio::time::Instant::now(), &mut items) => r,
            };
            if let Err(e) = r {
                return io_end(e);
            }
            count_issues(&items, counters, &mut decode_logged);
            if let Some(v) = items.iter().find_map(|d| {
                if let Decoded::Item(Reply::Version { version, .. }) = d {
                    Some(*version)
                } else {
                    None
                }
            }) {
                version = Some(v);
                break 'hs;
            }
        }
    }
    let Some(version) = version else {
        tracing::warn!(device = %settings.device.display(), tries = settings.version_tries, "triggerbox: no answer to V?; reopening the port");
        return End::Reconnect;
    };
    if version != FIRMWARE_VERSION {
        return End::Fatal(LinkError::Version {
            device: settings.device.display().to_string(),
            found: version,
        });
    }
    status.send_modify(|s| s.firmware = Some(version));

    // (Re)start pulses: rate, stop-and-reset, a gap for every camera to drain, start.
    'start: loop {
        for c in [Command::SetPeriod(period), Command::Stop] {
            if let Err(e) = send(stream, c).await {
                return io_end(e);
            }
        }
        let gap_end = tokio::time::Instant::now() + settings.start_gap;
        while tokio::time::Instant::now() < gap_end {
            items.clear();
            let r = tokio::select! {
                _ = shutdown.as_mut() => return End::Shutdown,
                r = read_for(stream, &mut dec, gap_end - tokio::time::Instant::now(), &mut items) => r,
            };
            if let Err(e) = r {
                return io_end(e);
            }
            count_issues(&items, counters, &mut decode_logged);
        }
        // The run's first start also waits for the cameras to arm (the
        // device's replies still read meanwhile).
        if *generation == 0
            && let Some(gate) = &settings.arm_gate
        {
            let since = tokio::time::Instant::now();
            while !gate.done(since.elapsed(), "triggerbox") {
                items.clear();
                let r = tokio::select! {
                    _ = shutdown.as_mut() => return End::Shutdown,
                    r = read_for(stream, &mut dec, ArmGate::POLL, &mut items) => r,
                };
                if let Err(e) = r {
                    return io_end(e);
                }
                count_issues(&items, counters, &mut decode_logged);
            }
        }
        if let Err(e) = send(stream, Command::Start).await {
            return io_end(e);
        }
        let started = now_us();
        *generation += 1;
        let gen_now = *generation;
        status.send_modify(|s| {
            s.running = true;
            s.generation = gen_now;
            s.started_us = Some(started);
            s.stopped_us = None;
            s.rate_hz = Some(period.rate_hz());
            s.fit = None;
            s.last_pulse = None;
        });
        tracing::info!(
            generation = gen_now,
            rate_hz = period.rate_hz(),
            "triggerbox: pulses started (S1)"
        );

        let mut model = ClockModel::new(settings.clock_window);
        let mut pending: HashMap<u8, u64> = HashMap::new();
        let mut rtts = RoundTrips::default();
        let mut qi: u8 = 0;
        let mut last_rx = tokio::time::Instant::now();
        let mut stalled = false;
        let mut last_pulse: Option<f64> = None;
        let mut ticker = tokio::time::interval(settings.clock_query);
        ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut buf = [0u8; 256];
        loop {
            tokio::select! {
                _ = shutdown.as_mut() => {
                    let _ = send(stream, Command::Stop).await;
                    return End::Shutdown;
                }
                _ = ticker.tick() => {
                    // Queries older than a second will not be answered.
                    let now = now_us();
                    let before = pending.len();
                    pending.retain(|_, t0| now - *t0 < 1_000_000);
                    counters.unanswered_queries.fetch_add((before - pending.len()) as u64, Ordering::Relaxed);
                    qi = qi.wrapping_add(1);
                    pending.insert(qi, now_us());
                    if let Err(e) = send(stream, Command::ClockQuery(qi)).await {
                        return io_end(e);
                    }
                    let silent = last_rx.elapsed();
                    if silent > settings.stall_after && !stalled {
                        stalled = true;
                        counters.stalls.fetch_add(1, Ordering::Relaxed);
                        tracing::warn!(silent_ms = silent.as_millis() as u64, "triggerbox: no reply from the device; link stalled");
                    }
                    if silent > settings.stall_after * 4 {
                        tracing::warn!("triggerbox: still stalled; reopening the port");
                        return End::Reconnect;
                    }
                }
                r = stream.read(&mut buf) => {
                    let n = match r {
                        Ok(0) => return io_end(std::io::Error::new(std::io::ErrorKind::UnexpectedEof, "serial device closed")),
                        Ok(n) => n,
                        Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
                        Err(e) => return io_end(e),
                    };
                    let t1 = now_us();
                    last_rx = tokio::time::Instant::now();
                    if stalled {
                        stalled = false;
                        tracing::info!("triggerbox: device answering again");
                    }
                    items.clear();
                    dec.push(&buf[..n], &mut items);
                    count_issues(&items, counters, &mut decode_logged);
                    for d in &items {
                        let (reply_qi, pulse, count) = match d {
                            Decoded::Item(Reply::Clock { qi, pulse, count }) => (*qi, *pulse, *count),
                            _ => continue,
                        };
                        let Some(t0) = pending.remove(&reply_qi) else { continue };
                        let device = pulse as f64 + count as f64 / period.top as f64;
                        // A counter that went backwards: the device reset itself.
                        if last_pulse.is_some_and(|p| device + 0.5 < p) {
                            counters.device_resets.fetch_add(1, Ordering::Relaxed);
                            tracing::warn!(was = last_pulse.unwrap_or(0.0), now = device, "triggerbox: pulse counter went backwards (device reset); restarting the acquisition");
                            continue 'start;
                        }
                        last_pulse = Some(device);
                        let rtt = (t1 - t0) as f64;
                        if rtt > settings.max_round_trip_us || !rtts.accept(rtt) {
                            counters.slow_round_trips.fetch_add(1, Ordering::Relaxed);
                            continue;
                        }
                        counters.clock_samples.fetch_add(1, Ordering::Relaxed);
                        let fit = model.add(ClockSample { device_pulses: device, host_us: (t0 + t1) as f64 / 2.0 });
                        status.send_modify(|s| {
                            s.fit = fit;
                            s.last_pulse = Some(pulse);
                        });
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::RoundTrips;

    #[test]
    fn round_trip_filter_drops_samples_far_slower_than_usual() {
        let mut f = RoundTrips::default();
        // The first few are always taken (nothing to compare against yet).
        for rtt in [400.0, 420.0, 380.0, 410.0, 390.0] {
            assert!(f.accept(rtt));
        }
        assert!(f.accept(900.0), "under 1 ms is always fine");
        assert!(
            !f.accept(8000.0),
            "a 8 ms round trip against a 0.4 ms median"
        );
        // Median of the seven seen so far is 410 µs: 1.15 ms passes, 1.3 ms not.
        assert!(f.accept(1150.0));
        assert!(!f.accept(1300.0));
    }
}
