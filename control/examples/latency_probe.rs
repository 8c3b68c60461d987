//! Scratch: one closed loop vs two independent ones interleaved (latency- or throughput-bound?).
use piezo_control::controller::{Controller, CreepCompensation, Imc, ImcDesign};
use piezo_control::limits::{Limiter, OutputLimits};
use piezo_control::plant::Plant;
use piezo_control::presets;
use std::time::Instant;

fn parts() -> (Controller, Limiter, Plant) {
    let fs = 20_000.0;
    let design = ImcDesign {
        tr_s: Some(0.015),
        dynamics: presets::dhat().0,
        hysteresis: Some(presets::pi_model()),
        linear_gain_um_per_v: 2.8,
        creep: Some((presets::crhat(), CreepCompensation::Input)),
        sample_rate_hz: fs,
        prewarp_hz: None,
    };
    let ctl = Controller::Imc(Box::new(Imc::new(&design).unwrap()));
    let lim = Limiter::new(
        OutputLimits {
            min_v: -15.0,
            max_v: 15.0,
            max_slew_v_per_s: 2e5,
            safe_v: 0.0,
        },
        fs,
    )
    .unwrap();
    (
        ctl,
        lim,
        Plant::new(&presets::paper_plant(), fs, 1).unwrap(),
    )
}

fn main() {
    let n = 6_000_000u64;
    for _ in 0..3 {
        let (mut c, mut l, mut p) = parts();
        let t0 = Instant::now();
        for k in 0..n {
            let yr = if k > 100 { 23.0 } else { 0.0 };
            let u = l.apply(c.compute(yr, p.read()));
            c.commit(u);
            p.write(u);
        }
        let one = t0.elapsed().as_secs_f64();
        let (mut c1, mut l1, mut p1) = parts();
        let (mut c2, mut l2, mut p2) = parts();
        let t0 = Instant::now();
        for k in 0..n {
            let yr = if k > 100 { 23.0 } else { 0.0 };
            let u1 = l1.apply(c1.compute(yr, p1.read()));
            let u2 = l2.apply(c2.compute(yr * 0.5, p2.read()));
            c1.commit(u1);
            c2.commit(u2);
            p1.write(u1);
            p2.write(u2);
        }
        let two = t0.elapsed().as_secs_f64();
        println!("one loop {:.1} ns/tick, two interleaved {:.1} ns per tick-pair ({:.2}x) y={:.3} {:.3} {:.3}",
            one / n as f64 * 1e9, two / n as f64 * 1e9, two / one, p.read(), p1.read(), p2.read());
    }
}
