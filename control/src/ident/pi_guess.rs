//! The automatic starting point of the PI family fit: (α, β, γ) from the amplitude, height
//! and width of the measured loop.

use super::error::IdentError;
use super::playback::Record;
use crate::hysteresis::PiFamily;

/// Bins of u used to measure the loop's width.
const WIDTH_BINS: usize = 20;

/// `f(x) = Σ_j e^{−γ α j} max(x − α j, 0)`: the loading curve per unit β.
fn unit_loading(x: f64, alpha: f64, gamma: f64, operators: usize) -> f64 {
    (0..operators)
        .map(|j| {
            let r = alpha * j as f64;
            (-gamma * r).exp() * (x - r).max(0.0)
        })
        .sum()
}

/// The automatic starting point of [`super::pi::fit_pi_family`] (see there).
pub(crate) fn initial_family(rec: &Record, operators: usize) -> Result<PiFamily, IdentError> {
    let (u_lo, u_hi) = min_max(&rec.u_v);
    let (y_lo, y_hi) = min_max(&rec.y_um);
    let half = 0.5 * (u_hi - u_lo);
    let height = y_hi - y_lo;
    if half <= 0.0 {
        return Err(IdentError::OutOfRange("u_v (the input is constant)"));
    }
    if height <= 0.0 {
        return Err(IdentError::OutOfRange("y_um (the output is constant)"));
    }
    let ratio = (loop_width(rec, u_lo, u_hi) / height).clamp(0.0, 0.45);
    let alpha = half / operators as f64;
    let model_ratio = |g: f64| {
        1.0 - 2.0 * unit_loading(half / 2.0, alpha, g, operators)
            / unit_loading(half, alpha, g, operators)
    };
    // The ratio falls monotonically from its γ → 0 value to 0 as γ grows: bisect on ln γ.
    let (mut lo, mut hi) = ((1e-3 / half).ln(), (1e2 / half).ln());
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if model_ratio(mid.exp()) > ratio {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let gamma = (0.5 * (lo + hi)).exp();
    let beta = 0.5 * height / unit_loading(half, alpha, gamma, operators);
    Ok(PiFamily {
        alpha_v: alpha,
        beta,
        gamma_per_v: gamma,
        operators,
    })
}

pub(crate) fn min_max(x: &[f64]) -> (f64, f64) {
    x.iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(*v), hi.max(*v))
        })
}

/// The largest difference, over bins of u, between the mean output on falling and on
/// rising input: the loop's vertical width (0 for a record without both branches).
fn loop_width(rec: &Record, u_lo: f64, u_hi: f64) -> f64 {
    let mut sums = [[0.0f64; 2]; WIDTH_BINS];
    let mut counts = [[0usize; 2]; WIDTH_BINS];
    let mut direction = 0usize;
    for k in 1..rec.u_v.len() {
        let d = rec.u_v[k] - rec.u_v[k - 1];
        if d != 0.0 {
            direction = usize::from(d < 0.0);
        }
        let x = (rec.u_v[k] - u_lo) / (u_hi - u_lo);
        let bin = ((x * WIDTH_BINS as f64) as usize).min(WIDTH_BINS - 1);
        sums[bin][direction] += rec.y_um[k];
        counts[bin][direction] += 1;
    }
    (0..WIDTH_BINS)
        .filter(|&b| counts[b][0] > 0 && counts[b][1] > 0)
        .map(|b| sums[b][1] / counts[b][1] as f64 - sums[b][0] / counts[b][0] as f64)
        .fold(0.0, f64::max)
}
