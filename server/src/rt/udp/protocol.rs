//! The UDP hardware-in-the-loop wire protocol, version 1 (docs/HARDWARE.md).

/// Fault bit: the host fell silent (no command for the host timeout).
pub const FAULT_HOST_TIMEOUT: u32 = 1 << 0;
/// Fault bit: the target's own output limit was hit.
pub const FAULT_OUTPUT_LIMIT: u32 = 1 << 1;
/// Fault bit: the target's sensor failed.
pub const FAULT_SENSOR: u32 = 1 << 2;
/// Fault bit: the target was told to go safe (watchdog or e-stop).
pub const FAULT_SAFE_REQUESTED: u32 = 1 << 3;
/// Fault bit: the target's tick overran.
pub const FAULT_OVERRUN: u32 = 1 << 4;

/// The names of the fault bits set in `bits`.
pub fn fault_names(bits: u32) -> String {
    let names = [
        (FAULT_HOST_TIMEOUT, "host timeout"),
        (FAULT_OUTPUT_LIMIT, "output limit"),
        (FAULT_SENSOR, "sensor"),
        (FAULT_SAFE_REQUESTED, "safe requested"),
        (FAULT_OVERRUN, "target overrun"),
    ];
    let v: Vec<&str> = names
        .iter()
        .filter(|(b, _)| bits & b != 0)
        .map(|(_, n)| *n)
        .collect();
    if v.is_empty() {
        format!("bits {bits:#x}")
    } else {
        v.join(", ")
    }
}

/// The first four bytes of every packet.
pub const MAGIC: [u8; 4] = *b"PZLB";
/// Protocol version.
pub const VERSION: u16 = 1;
/// Header length: magic, version, kind, sequence.
pub const HEADER_LEN: usize = 12;
/// Largest packet.
pub const MAX_LEN: usize = 64;
/// The host's timeout on the target by default: no measurement for this long is a fault
/// (ms). 5 ms is 100 periods at 20 kHz: firmware on a dedicated microcontroller or DAQ
/// sends one every period and never comes near it; a plant URI can set another
/// (`udp://HOST:PORT?timeout_ms=N`, [`TARGET_TIMEOUT_MS_RANGE`]; docs/HARDWARE.md).
pub const DEFAULT_TARGET_TIMEOUT_MS: u32 = 5;
/// The host timeouts a plant URI may set (ms): at least one, at most a second (a silent
/// target always ends the run within a second).
pub const TARGET_TIMEOUT_MS_RANGE: std::ops::RangeInclusive<u32> = 1..=1000;
/// The target's timeout on the host by default (`sim-target --host-timeout-ms`): no
/// command for this long → the target goes to its safe output on its own (ms).
pub const DEFAULT_HOST_TIMEOUT_MS: u32 = 20;

/// Packet kinds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Packet {
    /// host → target: get ready (seq: the host's handshake number).
    Arm {
        /// Sequence number echoed by `Armed`.
        seq: u32,
        /// Loop rate (Hz).
        rate_hz: f64,
        /// Safe output (V).
        safe_v: f64,
        /// Seed of a simulated plant's noise (real hardware ignores it).
        seed: u64,
    },
    /// target → host: ready; measurements follow from tick 0.
    Armed {
        /// The `Arm`'s sequence number.
        seq: u32,
    },
    /// target → host, once per target tick.
    Meas {
        /// The target's tick number k.
        seq: u32,
        /// Displacement measured at tick k (µm).
        y_um: f64,
        /// Output held during the tick before (V).
        u_applied_v: f64,
        /// Fault bits (`FAULT_*`).
        faults: u32,
        /// Commands that arrived after their tick, since arming.
        late: u32,
        /// Ticks at which no command for the previous measurement had arrived.
        missed: u32,
    },
    /// host → target: the output to apply at tick `seq + 1`.
    Cmd {
        /// The measurement's tick this answers.
        seq: u32,
        /// Output (V).
        u_v: f64,
    },
    /// host → target: ramp to the safe output, stop streaming.
    Disarm,
    /// target → host: disarmed.
    Disarmed,
    /// host → target (watchdog): safe output now, latch `FAULT_SAFE_REQUESTED`.
    Safe,
}

const ARM: u16 = 1;
const ARMED: u16 = 2;
const MEAS: u16 = 3;
const CMD: u16 = 4;
const DISARM: u16 = 5;
const DISARMED: u16 = 6;
const SAFE: u16 = 7;

impl Packet {
    /// Encode into `buf`; the length written.
    pub fn encode(&self, buf: &mut [u8; MAX_LEN]) -> usize {
        let (kind, seq) = match *self {
            Packet::Arm { seq, .. } => (ARM, seq),
            Packet::Armed { seq } => (ARMED, seq),
            Packet::Meas { seq, .. } => (MEAS, seq),
            Packet::Cmd { seq, .. } => (CMD, seq),
            Packet::Disarm => (DISARM, 0),
            Packet::Disarmed => (DISARMED, 0),
            Packet::Safe => (SAFE, 0),
        };
        buf[0..4].copy_from_slice(&MAGIC);
        buf[4..6].copy_from_slice(&VERSION.to_le_bytes());
        buf[6..8].copy_from_slice(&kind.to_le_bytes());
        buf[8..12].copy_from_slice(&seq.to_le_bytes());
        let mut w = Writer {
            buf,
            at: HEADER_LEN,
        };
        match *self {
            Packet::Arm {
                rate_hz,
                safe_v,
                seed,
                ..
            } => {
                w.put(&rate_hz.to_le_bytes());
                w.put(&safe_v.to_le_bytes());
                w.put(&seed.to_le_bytes());
            }
            Packet::Meas {
                y_um,
                u_applied_v,
                faults,
                late,
                missed,
                ..
            } => {
                w.put(&y_um.to_le_bytes());
                w.put(&u_applied_v.to_le_bytes());
                w.put(&faults.to_le_bytes());
                w.put(&late.to_le_bytes());
                w.put(&missed.to_le_bytes());
            }
            Packet::Cmd { u_v, .. } => w.put(&u_v.to_le_bytes()),
            _ => {}
        }
        w.at
    }

    /// Decode a datagram; None if it is not a valid version-1 packet.
    pub fn decode(b: &[u8]) -> Option<Packet> {
        if b.len() < HEADER_LEN || b[0..4] != MAGIC || u16_at(b, 4) != VERSION {
            return None;
        }
        let seq = u32_at(b, 8);
        let need = |n: usize| (b.len() >= HEADER_LEN + n).then_some(());
        Some(match u16_at(b, 6) {
            ARM => {
                need(24)?;
                Packet::Arm {
                    seq,
                    rate_hz: f64_at(b, 12),
                    safe_v: f64_at(b, 20),
                    seed: u64_at(b, 28),
                }
            }
            ARMED => Packet::Armed { seq },
            MEAS => {
                need(28)?;
                Packet::Meas {
                    seq,
                    y_um: f64_at(b, 12),
                    u_applied_v: f64_at(b, 20),
                    faults: u32_at(b, 28),
                    late: u32_at(b, 32),
                    missed: u32_at(b, 36),
                }
            }
            CMD => {
                need(8)?;
                Packet::Cmd {
                    seq,
                    u_v: f64_at(b, 12),
                }
            }
            DISARM => Packet::Disarm,
            DISARMED => Packet::Disarmed,
            SAFE => Packet::Safe,
            _ => return None,
        })
    }
}

struct Writer<'a> {
    buf: &'a mut [u8; MAX_LEN],
    at: usize,
}
impl Writer<'_> {
    fn put(&mut self, b: &[u8]) {
        self.buf[self.at..self.at + b.len()].copy_from_slice(b);
        self.at += b.len();
    }
}

fn u16_at(b: &[u8], i: usize) -> u16 {
    u16::from_le_bytes([b[i], b[i + 1]])
}
fn u32_at(b: &[u8], i: usize) -> u32 {
    u32::from_le_bytes(b[i..i + 4].try_into().expect("4 bytes"))
}
fn u64_at(b: &[u8], i: usize) -> u64 {
    u64::from_le_bytes(b[i..i + 8].try_into().expect("8 bytes"))
}
fn f64_at(b: &[u8], i: usize) -> f64 {
    f64::from_bits(u64_at(b, i))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_refuses_garbage() {
        let all = [
            Packet::Arm {
                seq: 7,
                rate_hz: 20_000.0,
                safe_v: 0.0,
                seed: 42,
            },
            Packet::Armed { seq: 7 },
            Packet::Meas {
                seq: 9,
                y_um: 1.5,
                u_applied_v: -2.0,
                faults: 3,
                late: 1,
                missed: 2,
            },
            Packet::Cmd { seq: 9, u_v: 4.25 },
            Packet::Disarm,
            Packet::Disarmed,
            Packet::Safe,
        ];
        let mut buf = [0u8; MAX_LEN];
        for p in all {
            let n = p.encode(&mut buf);
            assert_eq!(Packet::decode(&buf[..n]), Some(p));
            assert_eq!(Packet::decode(&buf[..n - 1]), None);
        }
        let n = Packet::Disarm.encode(&mut buf);
        buf[4] = 2; // version 2
        assert_eq!(Packet::decode(&buf[..n]), None);
        assert_eq!(Packet::decode(b"hello world!"), None);
        // Layout: a command is 20 bytes, little-endian.
        let n = Packet::Cmd { seq: 1, u_v: 1.0 }.encode(&mut buf);
        assert_eq!(n, 20);
        assert_eq!(&buf[..12], b"PZLB\x01\x00\x04\x00\x01\x00\x00\x00");
    }
}
