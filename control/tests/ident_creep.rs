//! Creep identification on the simulated plants: the 10 V open-loop step of Fig. 3(c),
//! 120 s instead of the paper's 600 s to keep the test fast.

mod common;

use common::{rel_err, step, FS_HZ};
use piezo_control::ident::{fit_creep, CreepConfig};
use piezo_control::presets;

const STEP_INDEX: usize = 100;

#[test]
fn paper_plant_120_s() {
    let m = presets::paper_plant();
    let y = step(&m, 10.0, STEP_INDEX, 120.0, 5);
    let fit = fit_creep(&y, FS_HZ, STEP_INDEX, 10.0, CreepConfig::default()).unwrap();
    let dc = presets::PAPER_CREEP_SCALE * 0.15625;
    assert!(
        rel_err(fit.dc_gain_um_per_v, dc) < 0.1,
        "DC {} vs {dc}",
        fit.dc_gain_um_per_v
    );
    let [fast, slow] = fit.time_constants_s;
    assert!(rel_err(slow, 250.0) < 0.2, "slow τ = {slow}");
    assert!(rel_err(fast, 1.0 / 0.12) < 0.2, "fast τ = {fast}");
    // P's share of the instantaneous response is the plant's loading curve at 10 V.
    let phi = m.hysteresis.loading_curve(10.0);
    assert!(
        rel_err(fit.instantaneous_um, phi) < 0.01,
        "{} vs {phi}",
        fit.instantaneous_um
    );
    assert!(fit.fit_rms_pct < 1.0, "{}", fit.fit_rms_pct);
    // Ĉr has Eq. 4's structure: two stable real poles, two zeros.
    assert!(fit.tf.is_stable() && fit.tf.poles().len() == 2 && fit.tf.zeros().len() == 2);
}

#[test]
fn nominal_plant_gives_back_eq4() {
    let m = presets::nominal_plant();
    let y = step(&m, 10.0, STEP_INDEX, 120.0, 1);
    let fit = fit_creep(&y, FS_HZ, STEP_INDEX, 10.0, CreepConfig::default()).unwrap();
    assert!(
        rel_err(fit.dc_gain_um_per_v, 0.15625) < 0.01,
        "{}",
        fit.dc_gain_um_per_v
    );
    let [fast, slow] = fit.time_constants_s;
    assert!(
        rel_err(slow, 250.0) < 0.01 && rel_err(fast, 1.0 / 0.12) < 0.01,
        "{fast} {slow}"
    );
    // Eq. 4's zeros at −25 and −0.01 rad/s come back with k fixed at Eq. 4's 3e-4.
    let mut z: Vec<f64> = fit.tf.zeros().iter().map(|z| z.re).collect();
    z.sort_by(f64::total_cmp);
    assert!(
        rel_err(z[0], -25.0) < 0.02 && rel_err(z[1], -0.01) < 0.02,
        "{z:?}"
    );
}
