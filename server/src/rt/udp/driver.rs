//! The host side of the UDP hardware-in-the-loop protocol (docs/HARDWARE.md): a
//! [`Backend`] whose clock is the target's. `read` waits (socket timeout
//! [`TARGET_TIMEOUT_MS`]) for the target's next measurement; `write` answers it.
//!
//! Thread and timing contract: `read`/`write` are called by the worker once per tick; they
//! use stack buffers and the socket only (no allocation, no lock); the read timeout is set
//! once, at `arm`.

use super::protocol::{Packet, MAX_LEN, TARGET_TIMEOUT_MS};
use crate::rt::backend::{ArmConfig, Backend, BackendCounters, BackendFault, SafeOutput};
use std::io::ErrorKind;
use std::net::{ToSocketAddrs, UdpSocket};
use std::sync::Arc;
use std::time::{Duration, Instant};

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

fn io(e: &std::io::Error) -> BackendFault {
    match e.kind() {
        ErrorKind::WouldBlock | ErrorKind::TimedOut => BackendFault::Timeout(TARGET_TIMEOUT_MS),
        _ => BackendFault::Io(e.raw_os_error().unwrap_or(0)),
    }
}

impl UdpBackend {
    /// A driver for the target at `addr` (HOST:PORT). Nothing is sent before `arm`.
    pub fn connect(addr: &str) -> std::io::Result<Self> {
        let target = addr
            .to_socket_addrs()?
            .next()
            .ok_or_else(|| std::io::Error::other("no address"))?;
        let local = if target.is_ipv4() {
            "0.0.0.0:0"
        } else {
            "[::]:0"
        };
        let sock = UdpSocket::bind(local)?;
        sock.connect(target)?;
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
        })
    }

    fn send(&self, p: Packet) -> Result<(), BackendFault> {
        let mut buf = [0u8; MAX_LEN];
        let n = p.encode(&mut buf);
        self.sock.send(&buf[..n]).map(|_| ()).map_err(|e| io(&e))
    }

    /// Wait up to `within` for a packet matching `want`, discarding others.
    fn await_packet(
        &self,
        within: Duration,
        want: impl Fn(&Packet) -> bool,
    ) -> Result<(), BackendFault> {
        let end = Instant::now() + within;
        let mut buf = [0u8; MAX_LEN];
        while Instant::now() < end {
            match self.sock.recv(&mut buf) {
                Ok(n) => {
                    if Packet::decode(&buf[..n]).is_some_and(|p| want(&p)) {
                        return Ok(());
                    }
                }
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
                Err(e) => return Err(io(&e)),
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
        self.sock
            .set_read_timeout(Some(Duration::from_millis(TARGET_TIMEOUT_MS as u64)))
            .map_err(|e| io(&e))?;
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
            let n = self.sock.recv(&mut buf).map_err(|e| io(&e))?;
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
}
