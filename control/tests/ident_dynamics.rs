//! Dynamics identification on the simulated plants: the 10 V open-loop step of Fig. 3(b),
//! a 50 ms window.

mod common;

use common::{rel_err, step, FS_HZ};
use piezo_control::ident::{fit_dynamics, DynamicsConfig};
use piezo_control::presets;

const STEP_INDEX: usize = 200;

fn true_resonance(tf: &piezo_control::lti::TransferFunction) -> (f64, f64) {
    let m = tf.modes().into_iter().find(|m| m.damping < 0.1).unwrap();
    (m.frequency_hz, m.damping)
}

#[test]
fn nominal_plant_gives_back_normalised_eq3() {
    // The nominal plant is the controller's Tustin model: fit it as Tustin.
    let m = presets::nominal_plant();
    let y = step(&m, 10.0, STEP_INDEX, 0.05, 1);
    let tustin = DynamicsConfig {
        exact_zoh: false,
        ..DynamicsConfig::default()
    };
    let fit = fit_dynamics(&y, FS_HZ, STEP_INDEX, tustin).unwrap();
    let (f0, zeta) = true_resonance(&m.dynamics);
    assert!((f0 - 779.7).abs() < 0.1);
    assert!(
        rel_err(fit.resonance_hz, f0) < 0.005,
        "{} Hz",
        fit.resonance_hz
    );
    assert!(rel_err(fit.damping, zeta) < 0.2, "ζ = {}", fit.damping);
    assert!(fit.fit_rms_pct < 2.0, "{}", fit.fit_rms_pct);
    // D̂(0) = 1, invertible like Eq. 3, and its response matches Eq. 3's below 2 kHz.
    assert!((fit.tf.dc_gain().unwrap() - 1.0).abs() < 1e-12);
    assert!(fit.tf.is_invertible() && fit.tf.is_stable());
    for f in [10.0, 100.0, 500.0, 2000.0] {
        let (a, b) = (fit.tf.response_hz(f), m.dynamics.response_hz(f));
        assert!((a - b).norm() < 0.01 * b.norm(), "{f} Hz: {a} vs {b}");
    }
}

#[test]
fn paper_plant_with_its_sensor_known() {
    let m = presets::paper_plant();
    let y = step(&m, 10.0, STEP_INDEX, 0.05, 2);
    let config = DynamicsConfig {
        sensor_bandwidth_hz: m.sensor.bandwidth_hz,
        ..DynamicsConfig::default()
    };
    let fit = fit_dynamics(&y, FS_HZ, STEP_INDEX, config).unwrap();
    let (f0, zeta) = true_resonance(&m.dynamics);
    assert!(
        rel_err(fit.resonance_hz, f0) < 0.01,
        "{} Hz vs {f0}",
        fit.resonance_hz
    );
    assert!(rel_err(fit.damping, zeta) < 0.2, "ζ = {}", fit.damping);
    assert!(fit.fit_rms_pct < 2.0, "{}", fit.fit_rms_pct);
    // The real pole of the paper plant (1529 rad/s, not Eq. 3's 2197) is found too.
    let real = fit.tf.poles().iter().find(|p| p.im == 0.0).unwrap();
    assert!(
        rel_err(-real.re, presets::PAPER_REAL_POLE_RAD_S) < 0.02,
        "{real}"
    );
}

#[test]
fn paper_plant_discretisation_explains_the_remaining_resonance_error() {
    // The paper plant is the exact ZOH discretisation of its D; simulating candidates by
    // Tustin instead reads that resonance with Tustin's frequency warping (≈ 0.5 % at
    // 780 Hz and 20 kHz), simulating them by exact ZOH removes the error.
    let m = presets::paper_plant();
    let y = step(&m, 10.0, STEP_INDEX, 0.05, 2);
    let (f0, _) = true_resonance(&m.dynamics);
    let tustin = DynamicsConfig {
        sensor_bandwidth_hz: m.sensor.bandwidth_hz,
        exact_zoh: false,
        ..DynamicsConfig::default()
    };
    let warped = fit_dynamics(&y, FS_HZ, STEP_INDEX, tustin).unwrap();
    assert!(
        rel_err(warped.resonance_hz, f0) > 0.002,
        "{} Hz vs {f0}",
        warped.resonance_hz
    );
    let config = DynamicsConfig {
        sensor_bandwidth_hz: m.sensor.bandwidth_hz,
        ..DynamicsConfig::default()
    };
    let fit = fit_dynamics(&y, FS_HZ, STEP_INDEX, config).unwrap();
    let (f0, _) = true_resonance(&m.dynamics);
    assert!(
        rel_err(fit.resonance_hz, f0) < 0.001,
        "{} Hz vs {f0}",
        fit.resonance_hz
    );
}

#[test]
fn paper_plant_with_the_sensor_taken_as_ideal() {
    // Without the sensor model its 5 kHz lag is absorbed into D̂: still a close fit.
    let m = presets::paper_plant();
    let y = step(&m, 10.0, STEP_INDEX, 0.05, 3);
    let fit = fit_dynamics(&y, FS_HZ, STEP_INDEX, DynamicsConfig::default()).unwrap();
    let (f0, _) = true_resonance(&m.dynamics);
    assert!(
        rel_err(fit.resonance_hz, f0) < 0.01,
        "{} Hz vs {f0}",
        fit.resonance_hz
    );
    assert!(fit.fit_rms_pct < 2.0, "{}", fit.fit_rms_pct);
    assert!(fit.tf.is_invertible());
}

#[test]
fn step_amplitude_and_sign_do_not_matter() {
    let m = presets::nominal_plant();
    let a = fit_dynamics(
        &step(&m, 10.0, STEP_INDEX, 0.05, 1),
        FS_HZ,
        STEP_INDEX,
        DynamicsConfig::default(),
    )
    .unwrap();
    let b = fit_dynamics(
        &step(&m, -4.0, STEP_INDEX, 0.05, 1),
        FS_HZ,
        STEP_INDEX,
        DynamicsConfig::default(),
    )
    .unwrap();
    assert!(rel_err(a.resonance_hz, b.resonance_hz) < 1e-6);
    assert!(a.steady_state_um > 0.0 && b.steady_state_um < 0.0);
}
