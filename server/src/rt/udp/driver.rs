//! The host side of the UDP hardware-in-the-loop protocol (docs/HARDWARE.md): a
//! [`Backend`] whose clock is the target's. `read` waits (socket timeout: the plant URI's
//! `timeout_ms`, default [`DEFAULT_TARGET_TIMEOUT_MS`]) for the target's next measurement;
//! `write` answers it.
//!
//! Thread and timing contract: `read`/`write` are called by the worker once per tick; they
//! use stack buffers and the socket only (no allocation, no lock); the read timeout is set
//! once, at the end of `arm` (the handshakes bound each of their receives by the time they
//! have left: arming takes at most 5 × 100 ms, disarming 50 ms, whatever `timeout_ms`).

use super::protocol::{Packet, DEFAULT_TARGET_TIMEOUT_MS, MAX_LEN, TARGET_TIMEOUT_MS_RANGE};
use crate::rt::backend::{ArmConfig, Backend, BackendCounters, BackendFault, SafeOutput};
use std::io::ErrorKind;
use std::net::{ToSocketAddrs, UdpSocket};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// A UDP target as a plant URI names it: what follows `udp://`, `HOST:PORT` and optional
/// parameters, `HOST:PORT?timeout_ms=N`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UdpTarget {
    /// `HOST:PORT`.
    pub addr: String,
    /// No measurement for this long is a fault, "hardware silent" (ms).
    pub timeout_ms: u32,
}

impl UdpTarget {
    /// Parse `HOST:PORT[?timeout_ms=N]`: a non-empty host, a port 1–65535, and `timeout_ms`
    /// an integer within [`TARGET_TIMEOUT_MS_RANGE`] (default [`DEFAULT_TARGET_TIMEOUT_MS`]);
    /// any other parameter, or one given twice, is refused.
    pub fn parse(s: &str) -> Result<Self, String> {
        let err = |why: String| format!("plant udp://{s}: {why}");
        let (addr, query) = match s.split_once('?') {
            Some((a, q)) => (a, Some(q)),
            None => (s, None),
        };
        let port_ok = addr.rsplit_once(':').is_some_and(|(host, port)| {
            !host.is_empty() && port.parse::<u16>().is_ok_and(|p| p > 0)
        });
        if !port_ok {
            return Err(err("expected udp://HOST:PORT[?timeout_ms=N]".into()));
        }
        let mut timeout_ms = None;
        for param in query.into_iter().flat_map(|q| q.split('&')) {
            match param.split_once('=') {
                Some(("timeout_ms", _)) if timeout_ms.is_some() => {
                    return Err(err("timeout_ms given twice".into()))
                }
                Some(("timeout_ms", v)) => {
                    let n = v
                        .parse::<u32>()
                        .ok()
                        .filter(|n| TARGET_TIMEOUT_MS_RANGE.contains(n))
                        .ok_or_else(|| {
                            err(format!(
                                "timeout_ms must be an integer from {} to {} (ms), got {v:?}",
                                TARGET_TIMEOUT_MS_RANGE.start(),
                                TARGET_TIMEOUT_MS_RANGE.end()
                            ))
                        })?;
                    timeout_ms = Some(n);
                }
                _ => {
                    return Err(err(format!(
                        "unknown parameter {param:?}: the one parameter is timeout_ms=N"
                    )))
                }
            }
        }
        Ok(Self {
            addr: addr.to_string(),
            timeout_ms: timeout_ms.unwrap_or(DEFAULT_TARGET_TIMEOUT_MS),
        })
    }
}

/// The UDP driver.
pub struct UdpBackend {
    sock: UdpSocket,
    safe: Arc<UdpSafe>,
    armed: bool,
    handshake: u32,
    next_k: u32,
    last_k: u32,
    lost: u64,
    late: u64,
    fault: Option<BackendFault>,
    timeout_ms: u32,
}

/// The watchdog's way to the target: a clone of the socket that sends `Safe`.
struct UdpSafe(UdpSocket);

impl SafeOutput for UdpSafe {
    fn force_safe(&self) {
        let mut buf = [0u8; MAX_LEN];
        let n = Packet::Safe.encode(&mut buf);
        let _ = self.0.send(&buf[..n]);
    }
}

impl UdpBackend {
    /// A driver for the target a plant URI names after `udp://` (`HOST:PORT[?timeout_ms=N]`,
    /// see [`UdpTarget::parse`]). Nothing is sent before `arm`.
    pub fn connect(uri: &str) -> std::io::Result<Self> {
        let target =
            UdpTarget::parse(uri).map_err(|e| std::io::Error::new(ErrorKind::InvalidInput, e))?;
        Self::connect_to(&target)
    }

    /// A driver for `target`. Nothing is sent before `arm`.
    pub fn connect_to(target: &UdpTarget) -> std::io::Result<Self> {
        let peer = target
            .addr
            .to_socket_addrs()?
            .next()
            .ok_or_else(|| std::io::Error::other("no address"))?;
        let local = if peer.is_ipv4() {
            "0.0.0.0:0"
        } else {
            "[::]:0"
        };
        let sock = UdpSocket::bind(local)?;
        sock.connect(peer)?;
        let safe = Arc::new(UdpSafe(sock.try_clone()?));
        Ok(Self {
            sock,
            safe,
            armed: false,
            handshake: 0,
            next_k: 0,
            last_k: 0,
            lost: 0,
            late: 0,
            fault: None,
            timeout_ms: target.timeout_ms,
        })
    }

    fn io(&self, e: &std::io::Error) -> BackendFault {
        match e.kind() {
            ErrorKind::WouldBlock | ErrorKind::TimedOut => BackendFault::Timeout(self.timeout_ms),
            _ => BackendFault::Io(e.raw_os_error().unwrap_or(0)),
        }
    }

    fn send(&self, p: Packet) -> Result<(), BackendFault> {
        let mut buf = [0u8; MAX_LEN];
        let n = p.encode(&mut buf);
        self.sock
            .send(&buf[..n])
            .map(|_| ())
            .map_err(|e| self.io(&e))
    }

    /// Wait up to `within` for a packet matching `want`, discarding others. Each receive is
    /// bounded by the time left (not by the tick's read timeout, which may be longer), and
    /// leaves the socket's read timeout changed: `arm` sets the tick's again.
    fn await_packet(
        &self,
        within: Duration,
        want: impl Fn(&Packet) -> bool,
    ) -> Result<(), BackendFault> {
        let end = Instant::now() + within;
        let mut buf = [0u8; MAX_LEN];
        while let Some(left) = end
            .checked_duration_since(Instant::now())
            .filter(|d| !d.is_zero())
        {
            self.sock
                .set_read_timeout(Some(left))
                .map_err(|e| self.io(&e))?;
            match self.sock.recv(&mut buf) {
                Ok(n) => {
                    if Packet::decode(&buf[..n]).is_some_and(|p| want(&p)) {
                        return Ok(());
                    }
                }
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
                Err(e) => return Err(self.io(&e)),
            }
        }
        Err(BackendFault::Timeout(within.as_millis() as u32))
    }
}

impl Backend for UdpBackend {
    fn name(&self) -> &'static str {
        "udp"
    }

    /// The arming handshake: `Arm` (repeated every 100 ms, 5 tries) until `Armed` echoes it.
    fn arm(&mut self, cfg: &ArmConfig) -> Result<(), BackendFault> {
        self.fault = None;
        let mut last = Err(BackendFault::Timeout(500));
        for _ in 0..5 {
            self.handshake = self.handshake.wrapping_add(1);
            let seq = self.handshake;
            self.send(Packet::Arm {
                seq,
                rate_hz: cfg.rate_hz,
                safe_v: cfg.safe_v,
                seed: cfg.seed,
            })?;
            last = self.await_packet(Duration::from_millis(100), |p| *p == Packet::Armed { seq });
            if last.is_ok() {
                break;
            }
        }
        last?;
        self.sock
            .set_read_timeout(Some(self.read_timeout()))
            .map_err(|e| self.io(&e))?;
        self.armed = true;
        self.next_k = 0;
        self.lost = 0;
        self.late = 0;
        Ok(())
    }

    fn disarm(&mut self) {
        if self.armed {
            self.armed = false;
            if self.send(Packet::Disarm).is_ok() {
                let _ = self.await_packet(Duration::from_millis(50), |p| *p == Packet::Disarmed);
            }
        }
    }

    #[inline]
    fn read(&mut self) -> Result<f64, BackendFault> {
        if !self.armed {
            return Err(BackendFault::NotArmed);
        }
        let mut buf = [0u8; MAX_LEN];
        loop {
            let n = self.sock.recv(&mut buf).map_err(|e| self.io(&e))?;
            let Some(Packet::Meas {
                seq,
                y_um,
                faults,
                missed,
                ..
            }) = Packet::decode(&buf[..n])
            else {
                continue;
            };
            if seq < self.next_k {
                continue; // a duplicate or reordered old measurement
            }
            self.lost += u64::from(seq - self.next_k);
            self.next_k = seq + 1;
            self.last_k = seq;
            self.late = u64::from(missed);
            if faults != 0 {
                let f = BackendFault::Target(faults);
                self.fault = Some(f);
                return Err(f);
            }
            return Ok(y_um);
        }
    }

    #[inline]
    fn write(&mut self, u_v: f64) -> Result<(), BackendFault> {
        if !self.armed {
            return Err(BackendFault::NotArmed);
        }
        self.send(Packet::Cmd {
            seq: self.last_k,
            u_v,
        })
    }

    fn paces_itself(&self) -> bool {
        true
    }

    fn fault(&self) -> Option<BackendFault> {
        self.fault
    }

    fn counters(&self) -> BackendCounters {
        BackendCounters {
            lost: self.lost,
            late: self.late,
        }
    }

    fn safe_output(&self) -> Arc<dyn SafeOutput> {
        self.safe.clone()
    }

    fn read_timeout(&self) -> Duration {
        Duration::from_millis(self.timeout_ms.into())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_timeout_is_a_validated_uri_parameter() {
        let t = |s: &str| UdpTarget::parse(s);
        assert_eq!(
            t("127.0.0.1:5555"),
            Ok(UdpTarget {
                addr: "127.0.0.1:5555".into(),
                timeout_ms: DEFAULT_TARGET_TIMEOUT_MS
            })
        );
        assert_eq!(t("lab-daq:5555?timeout_ms=1").unwrap().timeout_ms, 1);
        assert_eq!(t("[::1]:5555?timeout_ms=1000").unwrap().timeout_ms, 1000);
        for bad in [
            "",
            "127.0.0.1",
            ":5555",
            "127.0.0.1:0",
            "127.0.0.1:65536",
            "127.0.0.1:5555?",
            "127.0.0.1:5555?timeout_ms=0",
            "127.0.0.1:5555?timeout_ms=1001",
            "127.0.0.1:5555?timeout_ms=2.5",
            "127.0.0.1:5555?timeout_ms=",
            "127.0.0.1:5555?timeout_ms=5&timeout_ms=6",
            "127.0.0.1:5555?timeout=5",
        ] {
            let e = t(bad).unwrap_err();
            assert!(e.starts_with(&format!("plant udp://{bad}: ")), "{bad}: {e}");
        }
    }
}
