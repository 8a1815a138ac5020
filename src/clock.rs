//! The host clock every stage timestamps with: microseconds on the
//! monotonic clock (`CLOCK_MONOTONIC`, which never jumps), so that frames,
//! pulses and poses from different tasks and processes compare directly.

use nix::time::{ClockId, clock_gettime};

/// Microseconds on the host's monotonic clock.
pub fn now_us() -> u64 {
    let ts = clock_gettime(ClockId::CLOCK_MONOTONIC)
        .expect("CLOCK_MONOTONIC is always available on Linux");
    ts.tv_sec() as u64 * 1_000_000 + ts.tv_nsec() as u64 / 1_000
}

#[cfg(test)]
mod tests {
    #[test]
    fn monotonic_and_in_microseconds() {
        let a = super::now_us();
        std::thread::sleep(std::time::Duration::from_millis(20));
        let b = super::now_us();
        let d = b - a;
        assert!(
            (15_000..2_000_000).contains(&d),
            "20 ms sleep measured as {d} µs"
        );
    }
}
