//! Hysteresis identification on the simulated plants: the 0.1 Hz, 10 V open-loop sine of
//! Fig. 3(a), two cycles from rest, the last cycle fitted.

mod common;

use common::{rel_err, sine};
use piezo_control::ident::{align, fit_pi_family, fit_pi_weights, PiStart};
use piezo_control::presets;

/// The last of two cycles, aligned for the loop's one-sample delay.
fn last_cycle(model: &piezo_control::plant::PlantModel) -> (Vec<f64>, Vec<f64>) {
    let (u, y) = sine(model, 0.1, 10.0, 2, 11);
    let (u, y) = align(&u, &y, 1).unwrap();
    let half = u.len() / 2;
    (u[half..].to_vec(), y[half..].to_vec())
}

#[test]
fn family_fit_on_the_paper_plant() {
    let m = presets::paper_plant();
    let (u, y) = last_cycle(&m);
    let fit = fit_pi_family(&u, &y, PiStart::Periodic, 10, None).unwrap();
    assert!(fit.fit_rms_pct < 1.0, "fit_rms_pct = {}", fit.fit_rms_pct);
    // The loading curve at 10 V: the identified one against the plant's own.
    let phi = fit.model.loading_curve(10.0);
    let truth = m.hysteresis.loading_curve(10.0);
    assert!(rel_err(phi, truth) < 0.02, "φ(10 V) = {phi} vs {truth}");
    // And over the whole range the loading curves agree to a few percent of φ(10 V).
    for k in 1..=20 {
        let v = 0.5 * k as f64;
        let e = (fit.model.loading_curve(v) - m.hysteresis.loading_curve(v)).abs();
        assert!(e < 0.03 * truth, "φ({v} V) off by {e} µm");
    }
    // The identified model is invertible (ρ_0 = 0) and its inverse is exact.
    assert!(fit.model.inverse().is_ok());
}

#[test]
fn weight_fit_on_the_paper_plant_over_the_preset_thresholds() {
    let m = presets::paper_plant();
    let (u, y) = last_cycle(&m);
    let fit = fit_pi_weights(&u, &y, PiStart::Periodic, m.hysteresis.thresholds()).unwrap();
    assert!(fit.fit_rms_pct < 1.0, "fit_rms_pct = {}", fit.fit_rms_pct);
    let phi = fit.model.loading_curve(10.0);
    let truth = m.hysteresis.loading_curve(10.0);
    assert!(rel_err(phi, truth) < 0.02, "φ(10 V) = {phi} vs {truth}");
    assert!(fit.model.weights().iter().all(|g| *g >= 0.0));
}

#[test]
fn family_fit_on_the_nominal_plant_from_rest() {
    // The whole record from rest (initial loading curve included), no noise.
    let m = presets::nominal_plant();
    let (u, y) = sine(&m, 0.1, 10.0, 2, 1);
    let (u, y) = align(&u, &y, 1).unwrap();
    let fit = fit_pi_family(u, y, PiStart::Rest, 10, None).unwrap();
    assert!(fit.fit_rms_pct < 1.0, "fit_rms_pct = {}", fit.fit_rms_pct);
    let phi = fit.model.loading_curve(10.0);
    let truth = m.hysteresis.loading_curve(10.0);
    assert!(rel_err(phi, truth) < 0.02, "φ(10 V) = {phi} vs {truth}");
}
