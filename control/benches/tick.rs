//! Per-tick costs: the NR-IMC controller tick, the `paper` plant tick, and closed-loop fast
//! simulation throughput with full-rate recording (docs/PERFORMANCE.md).

use criterion::{black_box, criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use piezo_control::controller::{Controller, CreepCompensation, Imc, ImcDesign};
use piezo_control::limits::{Limiter, OutputLimits};
use piezo_control::plant::Plant;
use piezo_control::presets;
use piezo_control::reference::{Reference, Shape};

const FS: f64 = 20_000.0;

fn nrimc() -> Controller {
    let design = ImcDesign {
        tr_s: Some(0.015),
        dynamics: presets::dhat().0,
        hysteresis: Some(presets::pi_model()),
        linear_gain_um_per_v: 2.8,
        creep: Some((presets::crhat(), CreepCompensation::Input)),
        sample_rate_hz: FS,
        prewarp_hz: None,
    };
    Controller::Imc(Box::new(Imc::new(&design).unwrap()))
}

fn limiter() -> Limiter {
    Limiter::new(
        OutputLimits {
            min_v: -15.0,
            max_v: 15.0,
            max_slew_v_per_s: 2e5,
            safe_v: 0.0,
        },
        FS,
    )
    .unwrap()
}

fn controller_tick(c: &mut Criterion) {
    let mut ctl = nrimc();
    let mut k = 0u64;
    c.bench_function("nrimc_tick", |b| {
        b.iter(|| {
            k += 1;
            let y = 10.0 + (k % 7) as f64 * 1e-3;
            let u = ctl.compute(black_box(12.0), black_box(y));
            ctl.commit(u);
            u
        })
    });
}

fn plant_tick(c: &mut Criterion) {
    let mut plant = Plant::new(&presets::paper_plant(), FS, 1).unwrap();
    let mut k = 0u64;
    c.bench_function("paper_plant_tick", |b| {
        b.iter(|| {
            k += 1;
            plant.write(black_box((k % 100) as f64 * 0.1));
            plant.read()
        })
    });
}

fn closed_loop(c: &mut Criterion) {
    let n: u64 = 200_000;
    let mut g = c.benchmark_group("closed_loop_fast");
    g.throughput(Throughput::Elements(n));
    g.sample_size(20);
    g.bench_function("nrimc_paper_recorded", |b| {
        b.iter_batched(
            || {
                let p = Plant::new(&presets::paper_plant(), FS, 1).unwrap();
                let r = Reference::new(0.0, 23.0, Shape::Step { at_tick: 100 }, FS).unwrap();
                (
                    p,
                    nrimc(),
                    limiter(),
                    r,
                    Vec::<[f64; 3]>::with_capacity(n as usize),
                )
            },
            |(mut plant, mut ctl, mut lim, mut r, mut rec)| {
                for k in 0..n {
                    let y = plant.read();
                    let yr = r.at(k);
                    let u = lim.apply(ctl.compute(yr, y));
                    ctl.commit(u);
                    plant.write(u);
                    rec.push([yr, y, u]);
                }
                rec
            },
            BatchSize::LargeInput,
        )
    });
    g.finish();
}

criterion_group!(benches, controller_tick, plant_tick, closed_loop);
criterion_main!(benches);
