//! Identification of the Prandtl-Ishlinskii hysteresis P̂ (Eq. 2, Sec. II-C-1) from a
//! measured loop: the paper's (α, β, γ) family by constrained nonlinear least squares, or
//! free weights over fixed thresholds by non-negative least squares.

use super::error::{check_positive, IdentError};
use super::lm::{minimise, Residuals};
use super::nnls::nnls;
use super::pi_guess::initial_family;
use super::playback::{check_loop, compress, pi_output, rms_error, run_plays};
use super::playback::{PiStart, Record, MAX_FIT_SAMPLES};
use crate::hysteresis::{PiFamily, PiModel};
use nalgebra::{DMatrix, DVector};
use serde::Serialize;

/// Fewest samples a loop record must have.
const MIN_LOOP_SAMPLES: usize = 8;
/// Largest number of play operators (as [`PiModel::from_family`] accepts).
const MAX_OPERATORS: usize = 1000;
/// Levenberg–Marquardt evaluation budget factor (`patience · (n + 1)` evaluations).
const LM_PATIENCE: usize = 200;

/// An identified hysteresis model and how well it reproduces the record.
///
/// The fitted output is `P̂[u] + offset_um`: the additive offset absorbs what the PI model
/// cannot represent and a loop record contains anyway, the creep's slow drift (Eq. 1's
/// `Cr·u`, nearly constant over a cycle) and any sensor zero. It is a nuisance parameter:
/// `model` alone is P̂.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PiFit {
    /// The identified P̂.
    pub model: PiModel,
    /// Its (α, β, γ, J) when the family was fitted.
    pub family: Option<PiFamily>,
    /// The fitted additive offset (µm).
    pub offset_um: f64,
    /// RMS of `P̂[u] + offset − y` over every sample of the record (µm).
    pub rms_um: f64,
    /// `rms_um` as a percentage of `max y − min y`.
    pub fit_rms_pct: f64,
    /// Levenberg–Marquardt residual evaluations (family) or NNLS outer iterations (weights).
    pub iterations: usize,
}

/// Fit the paper's family `ρ_j = α j`, `g_j = β e^{−γ ρ_j}`, j = 0..J−1 (Eq. 2, J =
/// `operators`) to a loop record: `min Σ_k (P̂[u]_k + c − y_k)²` over α, β, γ > 0 and the
/// offset c (see [`PiFit`]), by Levenberg–Marquardt on `(ln α, ln β, ln γ, c)`; the
/// logarithms keep α, β, γ positive, as the paper's constraints demand. The Jacobian is
/// analytic: `∂P/∂β = P/β`, `∂P/∂γ = −Σ ρ_j g_j w_j`, `∂P/∂α = Σ j g_j (∂w_j/∂ρ − γ w_j)`.
///
/// `y_um[k]` must be the response to `u_v[..=k]`; align a loop record with
/// [`super::align`] first. `start` says what state the record starts from. Long records
/// are compressed to at most ~5000 samples plus the turning points of u, which leaves
/// the PI output at the kept samples unchanged (rate independence).
///
/// `initial`: the starting point; None derives one from the loop: α = (half the input
/// range)/J, γ such that the family's loop-width ratio `1 − 2φ(A/2)/φ(A)` equals the
/// measured largest vertical width over the output range, and β such that `2φ(A)` is the
/// output range.
pub fn fit_pi_family(
    u_v: &[f64],
    y_um: &[f64],
    start: PiStart,
    operators: usize,
    initial: Option<PiFamily>,
) -> Result<PiFit, IdentError> {
    check_loop(u_v, y_um, MIN_LOOP_SAMPLES)?;
    if operators == 0 || operators > MAX_OPERATORS {
        return Err(IdentError::OutOfRange("operators"));
    }
    let rec = compress(u_v, y_um, start, MAX_FIT_SAMPLES);
    let guess = match initial {
        Some(f) => check_initial(f, operators)?,
        None => initial_family(&rec, operators)?,
    };
    let problem = FamilyProblem {
        rec: &rec,
        operators,
    };
    let p0 = [
        guess.alpha_v.ln(),
        guess.beta.ln(),
        guess.gamma_per_v.ln(),
        problem.best_offset(&guess),
    ];
    let out = minimise(
        &problem,
        &p0,
        LM_PATIENCE,
        "the PI family fit did not converge",
    )?;
    let family = PiFamily {
        alpha_v: out.params[0].exp(),
        beta: out.params[1].exp(),
        gamma_per_v: out.params[2].exp(),
        operators,
    };
    let model = PiModel::from_family(family)?;
    let full = pi_output(u_v, model.thresholds(), model.weights(), start);
    let (rms_um, fit_rms_pct) = rms_error(&full, out.params[3], y_um);
    Ok(PiFit {
        model,
        family: Some(family),
        offset_um: out.params[3],
        rms_um,
        fit_rms_pct,
        iterations: out.evaluations,
    })
}

/// Fit free weights `g_j ≥ 0` over the fixed thresholds `thresholds_v` (V, ascending, ≥ 0;
/// start at 0 for the exact inverse of Eq. 5 to exist) and a free offset c:
/// `min ‖W g + c − y‖₂, g ≥ 0`, with `W_kj = Q_{r_j}[u]_k`. The offset is eliminated
/// exactly by centring W's columns and y, the rest is solved by Lawson–Hanson NNLS
/// ([`super::nnls`]). Same record conventions as [`fit_pi_family`]. A zero first weight
/// (the loading curve flat at every turning point) is refused: P̂ would not be invertible.
pub fn fit_pi_weights(
    u_v: &[f64],
    y_um: &[f64],
    start: PiStart,
    thresholds_v: &[f64],
) -> Result<PiFit, IdentError> {
    check_loop(u_v, y_um, MIN_LOOP_SAMPLES)?;
    check_thresholds(thresholds_v)?;
    let rec = compress(u_v, y_um, start, MAX_FIT_SAMPLES);
    let (m, n) = (rec.u_v.len(), thresholds_v.len());
    let mut w = DMatrix::zeros(m, n);
    run_plays(&rec.u_v, thresholds_v, rec.start, |k, out, _| {
        for (j, v) in out.iter().enumerate() {
            w[(k, j)] = *v;
        }
    });
    let means: Vec<f64> = (0..n).map(|j| w.column(j).mean()).collect();
    let y_mean = rec.y_um.iter().sum::<f64>() / m as f64;
    let mut centred = w;
    for (j, mean) in means.iter().enumerate() {
        centred.column_mut(j).add_scalar_mut(-mean);
    }
    let b = DVector::from_iterator(m, rec.y_um.iter().map(|y| y - y_mean));
    let sol = nnls(&centred, &b)?;
    let weights: Vec<f64> = sol.x.iter().copied().collect();
    if weights[0] <= 0.0 {
        return Err(IdentError::NoFit(
            "the first PI weight is zero: the model would not be invertible",
        ));
    }
    let offset_um = y_mean - weights.iter().zip(&means).map(|(g, m)| g * m).sum::<f64>();
    let model = PiModel::new(thresholds_v.to_vec(), weights)?;
    let full = pi_output(u_v, model.thresholds(), model.weights(), start);
    let (rms_um, fit_rms_pct) = rms_error(&full, offset_um, y_um);
    Ok(PiFit {
        model,
        family: None,
        offset_um,
        rms_um,
        fit_rms_pct,
        iterations: sol.iterations,
    })
}

fn check_thresholds(r: &[f64]) -> Result<(), IdentError> {
    if r.is_empty() {
        return Err(IdentError::Empty("thresholds_v"));
    }
    if r.len() > MAX_OPERATORS {
        return Err(IdentError::OutOfRange("thresholds_v (too many)"));
    }
    if r.iter().any(|x| !x.is_finite()) {
        return Err(IdentError::NonFinite("thresholds_v"));
    }
    if r[0] < 0.0 || r.windows(2).any(|p| p[1] <= p[0]) {
        return Err(IdentError::OutOfRange(
            "thresholds_v (must be ascending, >= 0)",
        ));
    }
    Ok(())
}

fn check_initial(f: PiFamily, operators: usize) -> Result<PiFamily, IdentError> {
    check_positive(f.alpha_v, "initial.alpha_v")?;
    check_positive(f.beta, "initial.beta")?;
    check_positive(f.gamma_per_v, "initial.gamma_per_v")?;
    if f.operators != operators {
        return Err(IdentError::OutOfRange(
            "initial.operators (differs from `operators`)",
        ));
    }
    Ok(f)
}

/// Residuals `P̂[u] + c − y` of the family on a compressed record; parameters
/// `(ln α, ln β, ln γ, c)`.
struct FamilyProblem<'a> {
    rec: &'a Record,
    operators: usize,
}

impl FamilyProblem<'_> {
    fn parts(&self, p: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let (alpha, beta, gamma) = (p[0].exp(), p[1].exp(), p[2].exp());
        let r = (0..self.operators).map(|j| alpha * j as f64).collect();
        let g = (0..self.operators)
            .map(|j| beta * (-gamma * alpha * j as f64).exp())
            .collect();
        (r, g)
    }

    /// The offset that minimises the residuals for a given family: `mean(y − P̂[u])`.
    fn best_offset(&self, f: &PiFamily) -> f64 {
        let p = [f.alpha_v.ln(), f.beta.ln(), f.gamma_per_v.ln()];
        let (r, g) = self.parts(&p);
        let out = pi_output(&self.rec.u_v, &r, &g, self.rec.start);
        let n = out.len() as f64;
        self.rec
            .y_um
            .iter()
            .zip(&out)
            .map(|(y, o)| y - o)
            .sum::<f64>()
            / n
    }
}

impl Residuals for FamilyProblem<'_> {
    fn count(&self) -> usize {
        self.rec.u_v.len()
    }

    fn residuals(&self, p: &[f64], out: &mut [f64]) -> bool {
        let (r, g) = self.parts(p);
        let y = pi_output(&self.rec.u_v, &r, &g, self.rec.start);
        for ((o, m), y) in out.iter_mut().zip(&y).zip(&self.rec.y_um) {
            *o = m + p[3] - y;
        }
        true
    }

    fn jacobian(&self, p: &[f64], jac: &mut DMatrix<f64>) -> bool {
        let (alpha, gamma) = (p[0].exp(), p[2].exp());
        let (r, g) = self.parts(p);
        run_plays(&self.rec.u_v, &r, self.rec.start, |k, w, dw| {
            let (mut out, mut d_alpha, mut d_gamma) = (0.0, 0.0, 0.0);
            for j in 0..w.len() {
                let jf = j as f64;
                out += g[j] * w[j];
                d_alpha += jf * g[j] * (dw[j] - gamma * w[j]);
                d_gamma -= r[j] * g[j] * w[j];
            }
            jac[(k, 0)] = alpha * d_alpha;
            jac[(k, 1)] = out;
            jac[(k, 2)] = gamma * d_gamma;
            jac[(k, 3)] = 1.0;
        });
        true
    }
}

#[cfg(test)]
mod tests {
    use super::super::pi_guess::min_max;
    use super::*;
    use std::f64::consts::PI;

    /// A sine from rest whose amplitude decays from `amp` to `amp/2` over `cycles`: inner
    /// loops on every cycle, the richest excitation a sine gives.
    fn decaying_sine(n: usize, cycles: f64, amp: f64) -> Vec<f64> {
        (0..n)
            .map(|k| {
                let x = k as f64 / n as f64;
                amp * (1.0 - 0.5 * x) * (2.0 * PI * cycles * x).sin()
            })
            .collect()
    }

    fn truth() -> PiFamily {
        PiFamily {
            alpha_v: 0.7,
            beta: 2.1,
            gamma_per_v: 0.3,
            operators: 10,
        }
    }

    fn record(f: PiFamily, start: PiStart) -> (Vec<f64>, Vec<f64>) {
        let p = PiModel::from_family(f).unwrap();
        let u = decaying_sine(4000, 3.0, 8.0);
        let y = pi_output(&u, p.thresholds(), p.weights(), start)
            .iter()
            .map(|y| y + 1.5)
            .collect();
        (u, y)
    }

    fn assert_family(fit: &PiFit, f: PiFamily, rtol: f64) {
        let g = fit.family.unwrap();
        for (a, b, name) in [
            (g.alpha_v, f.alpha_v, "alpha"),
            (g.beta, f.beta, "beta"),
            (g.gamma_per_v, f.gamma_per_v, "gamma"),
            (fit.offset_um, 1.5, "offset"),
        ] {
            assert!((a - b).abs() <= rtol * b.abs(), "{name}: {a} vs {b}");
        }
    }

    #[test]
    fn family_fit_recovers_a_noise_free_pi_model() {
        let (u, y) = record(truth(), PiStart::Rest);
        let fit = fit_pi_family(&u, &y, PiStart::Rest, 10, None).unwrap();
        assert_family(&fit, truth(), 1e-9);
        assert!(fit.fit_rms_pct < 1e-6, "{}", fit.fit_rms_pct);
    }

    #[test]
    fn family_fit_from_a_distant_initial_guess() {
        let (u, y) = record(truth(), PiStart::Periodic);
        let far = PiFamily {
            alpha_v: 2.0,
            beta: 0.5,
            gamma_per_v: 1.5,
            operators: 10,
        };
        let fit = fit_pi_family(&u, &y, PiStart::Periodic, 10, Some(far)).unwrap();
        assert_family(&fit, truth(), 1e-9);
    }

    #[test]
    fn nnls_fit_recovers_known_weights() {
        let r = vec![0.0, 0.5, 1.2, 2.0, 3.1, 4.5];
        let g = vec![1.2, 0.0, 0.8, 0.45, 0.0, 0.3];
        let p = PiModel::new(r.clone(), g.clone()).unwrap();
        let u = decaying_sine(3000, 4.0, 7.0);
        let y: Vec<f64> = pi_output(&u, &r, &g, PiStart::Rest)
            .iter()
            .map(|y| y - 0.25)
            .collect();
        let fit = fit_pi_weights(&u, &y, PiStart::Rest, &r).unwrap();
        for (a, b) in fit.model.weights().iter().zip(p.weights()) {
            assert!((a - b).abs() < 1e-9, "{:?}", fit.model.weights());
        }
        assert!((fit.offset_um + 0.25).abs() < 1e-9);
        assert!(fit.family.is_none() && fit.rms_um < 1e-9);
    }

    #[test]
    fn initial_guess_matches_the_loop_it_came_from() {
        // The guess alone reproduces height and width of a family loop to within a few %.
        let (u, y) = record(truth(), PiStart::Periodic);
        let rec = compress(&u, &y, PiStart::Periodic, MAX_FIT_SAMPLES);
        let g = initial_family(&rec, 10).unwrap();
        let p = PiModel::from_family(g).unwrap();
        let out = pi_output(&u, p.thresholds(), p.weights(), PiStart::Periodic);
        let (lo, hi) = min_max(&out);
        let (ylo, yhi) = min_max(&y);
        assert!(((hi - lo) - (yhi - ylo)).abs() < 0.05 * (yhi - ylo));
    }

    #[test]
    fn bad_arguments_are_named() {
        let (u, y) = record(truth(), PiStart::Rest);
        assert_eq!(
            fit_pi_family(&u, &y, PiStart::Rest, 0, None),
            Err(IdentError::OutOfRange("operators"))
        );
        let wrong = PiFamily {
            operators: 5,
            ..truth()
        };
        assert!(matches!(
            fit_pi_family(&u, &y, PiStart::Rest, 10, Some(wrong)),
            Err(IdentError::OutOfRange(_))
        ));
        assert!(matches!(
            fit_pi_weights(&u, &y, PiStart::Rest, &[0.0, 2.0, 1.0]),
            Err(IdentError::OutOfRange(_))
        ));
        assert_eq!(
            fit_pi_weights(&u, &y, PiStart::Rest, &[]),
            Err(IdentError::Empty("thresholds_v"))
        );
        let flat = vec![3.0; u.len()];
        assert!(matches!(
            fit_pi_family(&flat, &y, PiStart::Rest, 10, None),
            Err(IdentError::OutOfRange(_))
        ));
    }
}
