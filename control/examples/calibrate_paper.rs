//! Calibrates the `paper` plant: runs the open-loop experiments of Fig. 3 on it and adjusts
//! one parameter per stated figure (β → ±28 µm, γ → 14.3 % hysteresis, the real pole of D →
//! 35 % overshoot, the creep factor → 22.5 % creep over 10 min) by secant iteration, in
//! Gauss-Seidel rounds, then prints the constants for `presets.rs`.
//!
//! `cargo run -p piezo-control --release --example calibrate_paper`
//!
//! The experiments are those of the instrument's specs (API.md): a 0.1 Hz, 10 V sine over two
//! cycles (metrics on the last), a 10 V step observed for 50 ms after a 5 ms pre-roll, and a
//! 10 V step observed for 600 s after a 10 ms pre-roll, all at 20 kHz with seed 1.

use piezo_control::metrics::{creep_pct, sine_metrics, step_metrics};
use piezo_control::plant::Plant;
use piezo_control::presets::{paper_plant_with, PaperParams};

const FS: f64 = 20_000.0;

fn open_loop(p: PaperParams, u: impl Fn(usize) -> f64, n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut plant = Plant::new(&paper_plant_with(p), FS, 1).expect("valid plant");
    let (mut us, mut ys) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for k in 0..n {
        ys.push(plant.read());
        us.push(plant.write(u(k)));
    }
    (us, ys)
}

fn sine(p: PaperParams) -> (f64, f64) {
    let n = (2.0 * FS / 0.1) as usize;
    let (u, y) = open_loop(
        p,
        |k| 10.0 * (std::f64::consts::TAU * 0.1 * k as f64 / FS).sin(),
        n,
    );
    let m = sine_metrics(&y, &u, None, FS, 0.1).expect("sine metrics");
    (m.amplitude_um, m.hysteresis_pct)
}

fn step(p: PaperParams, pre_s: f64, dur_s: f64) -> (Vec<f64>, usize) {
    let at = (pre_s * FS).round() as usize;
    let n = at + (dur_s * FS).round() as usize;
    let (_, y) = open_loop(p, |k| if k >= at { 10.0 } else { 0.0 }, n);
    (y, at)
}

fn overshoot(p: PaperParams) -> f64 {
    let (y, at) = step(p, 0.005, 0.05);
    step_metrics(&y, FS, at, None)
        .expect("step metrics")
        .overshoot_pct
}

fn creep(p: PaperParams) -> f64 {
    let (y, at) = step(p, 0.01, 600.0);
    creep_pct(&y, FS, at).expect("creep metric")
}

/// One secant solve of `f(x) = target` starting from x0, x1.
fn secant(mut f: impl FnMut(f64) -> f64, target: f64, x0: f64, x1: f64) -> f64 {
    let (mut a, mut b) = (x0, x1);
    let (mut fa, mut fb) = (f(a) - target, f(b) - target);
    for _ in 0..30 {
        if fb.abs() < 1e-4 * target.abs() || fb == fa {
            break;
        }
        let c = b - fb * (b - a) / (fb - fa);
        a = b;
        fa = fb;
        b = c;
        fb = f(b) - target;
    }
    b
}

fn main() {
    let mut p = PaperParams::CALIBRATED;
    for round in 0..4 {
        p.beta = secant(
            |x| sine(PaperParams { beta: x, ..p }).0,
            28.0,
            p.beta,
            p.beta * 1.01,
        );
        p.gamma_per_v = secant(
            |x| {
                sine(PaperParams {
                    gamma_per_v: x,
                    ..p
                })
                .1
            },
            14.3,
            p.gamma_per_v,
            p.gamma_per_v * 1.02,
        );
        p.real_pole_rad_s = secant(
            |x| {
                overshoot(PaperParams {
                    real_pole_rad_s: x,
                    ..p
                })
            },
            35.0,
            p.real_pole_rad_s,
            p.real_pole_rad_s * 1.02,
        );
        p.creep_scale = secant(
            |x| {
                creep(PaperParams {
                    creep_scale: x,
                    ..p
                })
            },
            22.5,
            p.creep_scale,
            p.creep_scale * 1.02,
        );
        let (a, h) = sine(p);
        println!("round {round}: {p:?}\n  amplitude {a:.4} µm, hysteresis {h:.4} %, overshoot {:.4} %, creep {:.4} %", overshoot(p), creep(p));
    }
    println!("\npub const PAPER_PI_BETA: f64 = {:.6};", p.beta);
    println!("pub const PAPER_PI_GAMMA: f64 = {:.6};", p.gamma_per_v);
    println!("pub const PAPER_CREEP_SCALE: f64 = {:.5};", p.creep_scale);
    println!(
        "pub const PAPER_REAL_POLE_RAD_S: f64 = {:.3};",
        p.real_pole_rad_s
    );
}
