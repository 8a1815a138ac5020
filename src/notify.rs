//! systemd's notification protocol (`sd_notify`): datagrams such as
//! `READY=1`, `STATUS=…`, `WATCHDOG=1` and `STOPPING=1` to the socket in
//! `$NOTIFY_SOCKET` (a path, or `@name` in the abstract namespace). Without
//! the variable (not run by systemd) every call is a no-op.

use std::os::unix::net::UnixDatagram;

pub struct Notifier {
    sock: Option<(UnixDatagram, std::os::unix::net::SocketAddr)>,
    /// Half of `$WATCHDOG_USEC`: how often to ping, when systemd asks.
    pub watchdog: Option<std::time::Duration>,
}

impl Notifier {
    pub fn from_env() -> Self {
        let watchdog = std::env::var("WATCHDOG_USEC")
            .ok()
            .and_then(|v| v.parse::<u64>().ok())
            .filter(|us| *us > 0)
            .map(|us| std::time::Duration::from_micros(us / 2));
        let sock = std::env::var_os("NOTIFY_SOCKET").and_then(|p| {
            let p = p.to_string_lossy().into_owned();
            let addr = if let Some(name) = p.strip_prefix('@') {
                use std::os::linux::net::SocketAddrExt;
                std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes()).ok()?
            } else {
                std::os::unix::net::SocketAddr::from_pathname(&p).ok()?
            };
            let s = UnixDatagram::unbound().ok()?;
            Some((s, addr))
        });
        Self { sock, watchdog }
    }

    /// Sends one notification (several `KEY=value` lines); errors are ignored
    /// (systemd may be gone while we stop).
    pub fn send(&self, state: &str) {
        if let Some((s, addr)) = &self.sock {
            let _ = s.send_to_addr(state.as_bytes(), addr);
        }
    }

    pub fn enabled(&self) -> bool {
        self.sock.is_some()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sends_to_the_socket_in_the_environment() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify");
        let rx = UnixDatagram::bind(&path).unwrap();
        let n = Notifier {
            sock: Some((
                UnixDatagram::unbound().unwrap(),
                std::os::unix::net::SocketAddr::from_pathname(&path).unwrap(),
            )),
            watchdog: None,
        };
        n.send("READY=1\nSTATUS=30.0 fps");
        let mut buf = [0u8; 64];
        let k = rx.recv(&mut buf).unwrap();
        assert_eq!(&buf[..k], b"READY=1\nSTATUS=30.0 fps");
    }
}
