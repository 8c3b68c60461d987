//! What the paper's own equations predict, computed by the instrument from the models in
//! closed form (no simulation): Eq. 3's DC gain and normalised step overshoot, Eq. 4's creep
//! for the 10 V step, and the gabarit W's (Eq. 13) settling, bandwidth and loop width.
//! Every prediction applies the same metric definitions (API.md) as the measurements.

use piezo_control::controller::gabarit;
use piezo_control::lti::TransferFunction;
use piezo_control::metrics;
use piezo_control::presets;
use serde::Serialize;
use std::f64::consts::PI;

/// Rate at which closed forms are sampled to apply the metric definitions (Hz).
pub const ORACLE_RATE_HZ: f64 = 200_000.0;

/// Step response of a stable proper H(s) with simple poles, in closed form
/// (`TransferFunction::step_response`).
pub fn step_response(h: &TransferFunction, t_s: f64) -> f64 {
    h.step_response(t_s)
}

/// The step metrics (API.md) of H's closed-form unit step over `window_s`.
fn step_metrics_of(h: &TransferFunction, window_s: f64) -> Option<metrics::StepMetrics> {
    let n = (window_s * ORACLE_RATE_HZ).round() as usize;
    let mut y = vec![0.0];
    y.extend((0..=n).map(|k| step_response(h, k as f64 / ORACLE_RATE_HZ)));
    metrics::step_metrics(&y, ORACLE_RATE_HZ, 1, Some(1.0)).ok()
}

/// −3 dB frequency of |H(j2πf)| relative to |H(0)|, by bisection between `lo` and `hi` Hz
/// (the gain must cross −3 dB once there).
pub fn bandwidth_hz(h: &TransferFunction, lo: f64, hi: f64) -> Option<f64> {
    let dc = h.dc_gain()?.abs();
    let db = |f: f64| 20.0 * (h.response_hz(f).norm() / dc).log10() + 3.0;
    let (mut a, mut b) = (lo, hi);
    if db(a) < 0.0 || db(b) > 0.0 {
        return None;
    }
    for _ in 0..200 {
        let m = (a * b).sqrt();
        if db(m) > 0.0 {
            a = m;
        } else {
            b = m;
        }
    }
    Some((a * b).sqrt())
}

/// The predictions of the paper's equations.
#[derive(Debug, Clone, Serialize)]
pub struct Predictions {
    /// Eq. 3 as printed, at s = 0.
    pub dhat_dc_gain: f64,
    /// Resonance of Eq. 3 (Hz).
    pub dhat_resonance_hz: f64,
    /// Overshoot of normalised Eq. 3's step over 50 ms (%).
    pub dhat_overshoot_pct: f64,
    /// Eq. 4's creep for a 10 V step over the creep window, as % of the stated 28 µm.
    pub eq4_creep_pct: f64,
    /// Eq. 4's creep in µm for a 10 V step (from 0.5 s to the end of the window).
    pub eq4_creep_um: f64,
    /// W's 5 % settling time (s).
    pub w_settling_time_s: f64,
    /// W's overshoot (%).
    pub w_overshoot_pct: f64,
    /// W's −3 dB bandwidth (Hz).
    pub w_bandwidth_hz: f64,
    /// W's largest gain from 1 Hz to 2 kHz relative to 1 Hz (dB), as the Bode metric.
    pub w_peak_gain_db: f64,
    /// The loop width of y = W·yr at 0.1 Hz: sin(−arg W) (%).
    pub w_hysteresis_pct: f64,
    /// Eq. 6 (`output`) on the paper's models: the modelled creep left in y over the creep
    /// window for a 23 µm step (%).
    pub eq6_output_creep_pct: f64,
}

/// Compute the predictions for the gabarit's `tr_s`, a creep window of `creep_s` seconds, a
/// closed-loop step of `step_um` and the stated open-loop amplitude `stated_amplitude_um`.
pub fn predictions(tr_s: f64, creep_s: f64, step_um: f64, stated_amplitude_um: f64) -> Predictions {
    let printed = presets::dhat_as_printed();
    let (dhat, _) = presets::dhat();
    let cr = presets::crhat();
    let w = gabarit(tr_s).expect("valid tr");
    let res = dhat
        .modes()
        .into_iter()
        .filter(|m| m.damping < 1.0)
        .map(|m| m.frequency_hz)
        .next()
        .unwrap_or(f64::NAN);
    let ds = step_metrics_of(&dhat, 0.05);
    let ws = step_metrics_of(&w, 10.0 * tr_s);
    let creep = |a: f64| a * (step_response(&cr, creep_s) - step_response(&cr, 0.5));
    // Eq. 6: the IMC holds o = y − Ĉr·u at the reference, u → P̂⁻¹(step) (nominal models).
    let u_ss = presets::pi_model()
        .inverse()
        .map(|inv| inv.loading_curve(step_um))
        .unwrap_or(f64::NAN);
    let y_half = step_um + u_ss * step_response(&cr, 0.5);
    let phase = w.response_hz(0.1).arg();
    // Relative to the sweep's first point (1 Hz), as the Bode metric defines it.
    let g1 = w.response_hz(1.0).norm();
    let peak = (0..=4000)
        .map(|k| 10f64.powf(3.3 * k as f64 / 4000.0))
        .map(|f| 20.0 * (w.response_hz(f).norm() / g1).log10())
        .fold(f64::MIN, f64::max);
    Predictions {
        dhat_dc_gain: printed.dc_gain().unwrap_or(f64::NAN),
        dhat_resonance_hz: res,
        dhat_overshoot_pct: ds.map_or(f64::NAN, |m| m.overshoot_pct),
        eq4_creep_pct: creep(10.0) / stated_amplitude_um * 100.0,
        eq4_creep_um: creep(10.0),
        w_settling_time_s: ws.and_then(|m| m.settling_time_s).unwrap_or(f64::NAN),
        w_overshoot_pct: ws.map_or(f64::NAN, |m| m.overshoot_pct),
        w_bandwidth_hz: bandwidth_hz(&w, 0.01, 1e5).unwrap_or(f64::NAN),
        w_peak_gain_db: peak,
        w_hysteresis_pct: (-phase).sin() * 100.0,
        eq6_output_creep_pct: creep(u_ss) / y_half * 100.0,
    }
}

/// `2π f`.
pub fn rad_s(f_hz: f64) -> f64 {
    2.0 * PI * f_hz
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_response_of_a_first_order_lag() {
        let h = TransferFunction::first_order_lowpass(0.01).unwrap();
        for t in [0.0, 0.005, 0.01, 0.05] {
            let want: f64 = 1.0 - (-t / 0.01f64).exp();
            assert!((step_response(&h, t) - want).abs() < 1e-12);
        }
    }

    const TR: f64 = 0.015;

    fn preds() -> Predictions {
        predictions(TR, 600.0, 23.0, 28.0)
    }

    #[test]
    fn eq3_dc_gain_and_w_closed_forms() {
        let p = preds();
        // Eq. 3 at s = 0, by hand.
        let dc = 0.35684 * 4005.0 * 3.4e7 / (2197.0 * 2.4e7);
        assert!((p.dhat_dc_gain - dc).abs() < 1e-12 && (dc - 0.9215).abs() < 1e-4);
        // W = 1/(1 + τs), τ = tr/3: |W|² = 1/2 at 10^0.3 − 1 = (ωτ)².
        let tau = TR / 3.0;
        let f3 = (10f64.powf(0.3) - 1.0).sqrt() / (2.0 * PI * tau);
        assert!(
            (p.w_bandwidth_hz - f3).abs() < 1e-6,
            "{} vs {f3}",
            p.w_bandwidth_hz
        );
        assert!((p.w_bandwidth_hz - 31.75).abs() < 0.01);
        // 5 % settling τ ln 20, to one oracle sample.
        assert!((p.w_settling_time_s - tau * 20f64.ln()).abs() <= 1.0 / ORACLE_RATE_HZ);
        assert!(p.w_overshoot_pct.abs() < 1e-6 && p.w_peak_gain_db.abs() < 1e-6);
        // The ellipse y = |W| sin(ωt − φ) against sin(ωt): width/height = sin φ.
        let phi = (2.0 * PI * 0.1 * tau).atan();
        assert!((p.w_hysteresis_pct - phi.sin() * 100.0).abs() < 1e-9);
    }

    /// Eq. 4's unit step by partial fractions, by hand: K0 + A e^{−0.12t} + B e^{−0.004t}.
    fn eq4_step(t: f64) -> f64 {
        let k = 3e-4;
        let n = |s: f64| k * (s + 25.0) * (s + 0.01);
        let k0 = n(0.0) / (0.12 * 0.004);
        let a = n(-0.12) / ((-0.12 + 0.004) * -0.12);
        let b = n(-0.004) / ((-0.004 + 0.12) * -0.004);
        k0 + a * (-0.12 * t).exp() + b * (-0.004 * t).exp()
    }

    #[test]
    fn eq4_creep_is_a_quarter_of_the_stated() {
        let p = preds();
        let want = 10.0 * (eq4_step(600.0) - eq4_step(0.5));
        assert!(
            (p.eq4_creep_um - want).abs() < 1e-9,
            "{} vs {want}",
            p.eq4_creep_um
        );
        assert!((p.eq4_creep_pct - want / 28.0 * 100.0).abs() < 1e-9);
        let ratio = p.eq4_creep_pct / 22.5;
        assert!((0.2..0.3).contains(&ratio), "ratio {ratio}");
        // Eq. 6: u solves φ̂(u) = 23 µm (bisection on the loading curve), y = 23 + Ĉr·u.
        let pi = presets::pi_model();
        let (mut lo, mut hi) = (0.0, 15.0);
        for _ in 0..100 {
            let m = 0.5 * (lo + hi);
            if pi.loading_curve(m) < 23.0 {
                lo = m
            } else {
                hi = m
            }
        }
        let u = 0.5 * (lo + hi);
        let want = u * (eq4_step(600.0) - eq4_step(0.5)) / (23.0 + u * eq4_step(0.5)) * 100.0;
        assert!(
            (p.eq6_output_creep_pct - want).abs() < 1e-6,
            "{} vs {want}",
            p.eq6_output_creep_pct
        );
    }

    #[test]
    fn normalised_eq3_overshoots_about_50_pct() {
        // Independent oracle: RK4 on the controllable canonical form of normalised Eq. 3.
        let (d, _) = presets::dhat();
        let (num, den) = (d.numerator(), d.denominator());
        let (a0, n0) = (den[0], num[0]);
        let a: Vec<f64> = den.iter().map(|x| x / a0).collect();
        let b: Vec<f64> = num.iter().map(|x| x / a0).collect();
        // y = b0·u + Σ (b_i − b0 a_i) x-terms; states x1' = x2, x2' = x3, x3' = u − a3 x1 − a2 x2 − a1 x3.
        let c = [b[3] - b[0] * a[3], b[2] - b[0] * a[2], b[1] - b[0] * a[1]];
        let f = |x: [f64; 3]| [x[1], x[2], 1.0 - a[3] * x[0] - a[2] * x[1] - a[1] * x[2]];
        let (dt, n) = (1e-6, 50_000);
        let mut x = [0.0; 3];
        let mut y = Vec::with_capacity(n);
        for _ in 0..n {
            let k1 = f(x);
            let add = |x: [f64; 3], k: [f64; 3], h: f64| {
                [x[0] + h * k[0], x[1] + h * k[1], x[2] + h * k[2]]
            };
            let k2 = f(add(x, k1, dt / 2.0));
            let k3 = f(add(x, k2, dt / 2.0));
            let k4 = f(add(x, k3, dt));
            for i in 0..3 {
                x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
            y.push(b[0] + c[0] * x[0] + c[1] * x[1] + c[2] * x[2]);
        }
        let _ = n0;
        let tail = &y[n - n / 10..];
        let yf = tail.iter().sum::<f64>() / tail.len() as f64;
        let peak = y.iter().copied().fold(f64::MIN, f64::max);
        let want = (peak - yf) / yf * 100.0;
        let got = preds().dhat_overshoot_pct;
        // The two samplings (5 µs vs 1 µs) see the 780 Hz peak within (ωT)²/8 ≈ 0.03 %.
        assert!((got - want).abs() < 0.1, "{got} vs RK4 {want}");
        assert!((49.0..52.0).contains(&got), "{got}");
    }
}
