//! `piezo-lab sim-target`: the simulated plant on its own clock behind the UDP protocol, a
//! separate process, so that the host side is exactly what real firmware would talk to.
//!
//! Per target tick k (deadline `t0 + k·T`, spin-waited while polling the socket): apply the
//! command that answered measurement k−1 if it arrived in time (else hold the previous
//! output and count it missed), advance the plant one period, send measurement k. No
//! command for `host_timeout_ms` (default
//! [`super::protocol::DEFAULT_HOST_TIMEOUT_MS`], counted in the target's own ticks): the
//! target goes to its safe output by itself,
//! sends a last measurement with [`FAULT_HOST_TIMEOUT`] and waits for a new `Arm`.
//!
//! Each session's end (disarmed, or stopped by fault bits) is one line on stderr with the
//! output the plant then holds: what a test of the host reads to see the target go safe.

use super::protocol::{fault_names, Packet, FAULT_HOST_TIMEOUT, FAULT_SAFE_REQUESTED, MAX_LEN};
use crate::rt::pacer::now_ns;
use piezo_control::plant::{Plant, PlantModel};
use std::net::{SocketAddr, UdpSocket};

/// Serve forever on `listen`; a host silent for `host_timeout_ms` makes the target go safe.
pub fn serve(listen: &str, model: PlantModel, host_timeout_ms: u32) -> std::io::Result<()> {
    let sock = UdpSocket::bind(listen)?;
    eprintln!("sim-target listening on {}", sock.local_addr()?);
    let mut buf = [0u8; MAX_LEN];
    loop {
        sock.set_nonblocking(false)?;
        let (n, from) = sock.recv_from(&mut buf)?;
        if let Some(Packet::Arm {
            seq,
            rate_hz,
            safe_v,
            seed,
        }) = Packet::decode(&buf[..n])
        {
            let Ok(plant) = Plant::new(&model, rate_hz, seed) else {
                continue;
            };
            send(&sock, from, Packet::Armed { seq })?;
            let host_timeout_ticks = (f64::from(host_timeout_ms) * 1e-3 * rate_hz).ceil() as u64;
            eprintln!("sim-target: armed at {rate_hz} Hz, safe value {safe_v} V");
            run(
                &sock,
                from,
                plant,
                rate_hz,
                safe_v,
                host_timeout_ticks.max(1),
            )?;
        }
    }
}

fn send(sock: &UdpSocket, to: SocketAddr, p: Packet) -> std::io::Result<()> {
    let mut buf = [0u8; MAX_LEN];
    let n = p.encode(&mut buf);
    // A host that went away is the host-timeout's business, not an error here.
    let _ = sock.send_to(&buf[..n], to);
    Ok(())
}

fn run(
    sock: &UdpSocket,
    host: SocketAddr,
    mut plant: Plant,
    rate_hz: f64,
    safe_v: f64,
    host_timeout_ticks: u64,
) -> std::io::Result<()> {
    sock.set_nonblocking(true)?;
    let period = (1e9 / rate_hz) as u64;
    let mut u = safe_v;
    let mut applied = plant.write(u);
    let (mut k, mut late, mut missed, mut faults) = (0u32, 0u32, 0u32, 0u32);
    let mut pending: Option<f64> = None;
    let mut silent = 0u64;
    let t0 = now_ns();
    let mut buf = [0u8; MAX_LEN];
    let meas = |k, y, u, faults, late, missed| Packet::Meas {
        seq: k,
        y_um: y,
        u_applied_v: u,
        faults,
        late,
        missed,
    };
    send(
        sock,
        host,
        meas(k, plant.read(), applied, faults, late, missed),
    )?;
    loop {
        let deadline = t0 + (u64::from(k) + 1) * period;
        while now_ns() < deadline {
            let Ok((n, from)) = sock.recv_from(&mut buf) else {
                std::hint::spin_loop();
                continue;
            };
            if from != host {
                continue;
            }
            match Packet::decode(&buf[..n]) {
                Some(Packet::Cmd { seq, u_v }) if seq == k => {
                    pending = Some(u_v);
                    silent = 0;
                }
                Some(Packet::Cmd { .. }) => {
                    late += 1;
                    silent = 0;
                }
                Some(Packet::Disarm) => {
                    let held = plant.write(safe_v);
                    eprintln!("sim-target: disarmed; output {held} V, safe value {safe_v} V");
                    return send(sock, host, Packet::Disarmed);
                }
                Some(Packet::Safe) => faults |= FAULT_SAFE_REQUESTED,
                _ => {}
            }
        }
        if faults != 0 {
            let held = plant.write(safe_v);
            eprintln!(
                "sim-target: stopped ({}); output {held} V, safe value {safe_v} V",
                fault_names(faults)
            );
            return send(
                sock,
                host,
                meas(k, plant.read(), safe_v, faults, late, missed),
            );
        }
        match pending.take() {
            Some(v) => u = v.clamp(-1e3, 1e3),
            None => {
                missed += 1;
                silent += 1;
            }
        }
        if silent >= host_timeout_ticks {
            faults |= FAULT_HOST_TIMEOUT;
            let held = plant.write(safe_v);
            eprintln!(
                "sim-target: stopped ({}); output {held} V, safe value {safe_v} V",
                fault_names(faults)
            );
            return send(
                sock,
                host,
                meas(k, plant.read(), safe_v, faults, late, missed),
            );
        }
        applied = plant.write(u);
        k += 1;
        // Deadlines this process missed: the plant moves on with the held output (as a
        // real one would), no measurement is sent for them (the host counts them lost).
        let behind = now_ns().saturating_sub(t0 + u64::from(k) * period) / period;
        for _ in 0..behind {
            applied = plant.write(u);
            k += 1;
            missed += 1;
        }
        send(
            sock,
            host,
            meas(k, plant.read(), applied, faults, late, missed),
        )?;
    }
}
