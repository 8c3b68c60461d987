//! ARX least squares of a discrete model `A(q) y = B(q) x` and its conversion to continuous
//! time by the inverse Tustin map `s = c (z − 1)/(z + 1)` (c = 2 fs, or pre-warped): the
//! starting point of the output-error fit of D̂ (Sec. II-C-2 uses ARMAX; the output-error
//! refinement that follows removes the equation-error bias of plain ARX).

use nalgebra::{Complex, DMatrix, DVector, Schur, SVD};

/// Iteration cap of the SVD and Schur decompositions: a bound instead of nalgebra's
/// unlimited default, so that no input can make them spin.
pub(crate) const MAX_ITERATIONS: usize = 10_000;

/// A discrete model `Σ_i b_i z^{−i} / Σ_i a_i z^{−i}` with `a_0 = 1`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct DiscreteModel {
    /// `a_0 = 1, a_1, …, a_n`.
    pub a: Vec<f64>,
    /// `b_0, …, b_n`.
    pub b: Vec<f64>,
}

/// Least squares of the equation error
/// `y[k] + a_1 y[k−1] + … + a_n y[k−n] = b_0 x[k] + … + b_n x[k−n]` over every k, with
/// `y[k] = x[k] = 0` for k < 0 (the system at rest before the record). Solved by SVD.
/// None when the regression is degenerate.
pub(crate) fn fit(y: &[f64], x: &[f64], order: usize) -> Option<DiscreteModel> {
    let m = y.len().min(x.len());
    if m <= 2 * order + 1 {
        return None;
    }
    let cols = 2 * order + 1;
    let at = |v: &[f64], k: usize, lag: usize| if k >= lag { v[k - lag] } else { 0.0 };
    let phi = DMatrix::from_fn(m, cols, |k, c| {
        if c < order {
            -at(y, k, c + 1)
        } else {
            at(x, k, c - order)
        }
    });
    if phi.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let rhs = DVector::from_column_slice(&y[..m]);
    let svd = SVD::try_new(phi, true, true, f64::EPSILON, MAX_ITERATIONS)?;
    let eps = 1e-12 * svd.singular_values.max();
    let theta = svd.solve(&rhs, eps).ok()?;
    if theta.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let (a_tail, b) = theta.as_slice().split_at(order);
    let mut a = vec![1.0];
    a.extend_from_slice(a_tail);
    Some(DiscreteModel { a, b: b.to_vec() })
}

/// A continuous model as zeros, poles (rad/s) and its DC gain.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ContinuousRoots {
    pub zeros: Vec<Complex<f64>>,
    pub poles: Vec<Complex<f64>>,
    pub dc_gain: f64,
}

/// Map a discrete model to continuous time: every root `z` goes to `s = c (z − 1)/(z + 1)`
/// (the inverse of Tustin's `z = (c + s)/(c − s)`), and the DC gain is `H(z = 1)`. A root
/// at z = −1 (Tustin's image of s = ∞) is dropped.
pub(crate) fn to_continuous(d: &DiscreteModel, c: f64) -> Option<ContinuousRoots> {
    let map = |roots: Vec<Complex<f64>>| -> Vec<Complex<f64>> {
        roots
            .into_iter()
            .filter(|z| (z + 1.0).norm() > 1e-9)
            .map(|z| (z - 1.0) / (z + 1.0) * c)
            .collect()
    };
    // Σ a_i z^{−i} = z^{−n} Σ a_i z^{n−i}: the coefficients, highest power of z first.
    let dc_gain = d.b.iter().sum::<f64>() / d.a.iter().sum::<f64>();
    Some(ContinuousRoots {
        zeros: map(roots(&d.b)?),
        poles: map(roots(&d.a)?),
        dc_gain,
    })
}

/// Roots of `c_0 x^n + … + c_n` (leading zeros dropped), as the eigenvalues of the
/// companion matrix. None when the coefficients are not finite or the decomposition does
/// not converge.
pub(crate) fn roots(c: &[f64]) -> Option<Vec<Complex<f64>>> {
    if c.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let scale = c.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let first = c.iter().position(|v| v.abs() > 1e-14 * scale);
    let Some(first) = first else {
        return Some(vec![]);
    };
    let c = &c[first..];
    let n = c.len() - 1;
    if n == 0 {
        return Some(vec![]);
    }
    let mut m = DMatrix::<f64>::zeros(n, n);
    for j in 0..n {
        m[(0, j)] = -c[j + 1] / c[0];
    }
    for i in 1..n {
        m[(i, i - 1)] = 1.0;
    }
    if m.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let schur = Schur::try_new(m, f64::EPSILON, MAX_ITERATIONS)?;
    Some(schur.complex_eigenvalues().iter().copied().collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lti::{Discretisation, Filter, TransferFunction};

    #[test]
    fn roots_of_a_known_cubic() {
        // (x − 1)(x + 2)(x − 3) = x³ − 2x² − 5x + 6.
        let mut r: Vec<f64> = roots(&[1.0, -2.0, -5.0, 6.0])
            .unwrap()
            .iter()
            .map(|z| z.re)
            .collect();
        r.sort_by(f64::total_cmp);
        for (a, b) in r.iter().zip([-2.0, 1.0, 3.0]) {
            assert!((a - b).abs() < 1e-12);
        }
        assert!(roots(&[0.0, 0.0]).unwrap().is_empty());
        assert_eq!(roots(&[0.0, 2.0, 4.0]).unwrap().len(), 1);
        assert!(roots(&[1.0, f64::NAN]).is_none());
    }

    #[test]
    fn arx_and_inverse_tustin_recover_a_tustin_filter() {
        // A Tustin-discretised second-order system is exactly a 2/2 ARX model; mapping it
        // back gives the continuous poles and DC gain.
        let fs = 20_000.0;
        let wn = 2.0 * std::f64::consts::PI * 500.0;
        let h = TransferFunction::from_coeffs(&[3.0 * wn * wn], &[1.0, 0.2 * wn, wn * wn]).unwrap();
        let mut f = Filter::new(&h, Discretisation::tustin(fs)).unwrap();
        let x = vec![1.0; 400];
        let y: Vec<f64> = x.iter().map(|v| f.step(*v)).collect();
        let d = fit(&y, &x, 2).unwrap();
        let c = to_continuous(&d, 2.0 * fs).unwrap();
        assert!((c.dc_gain - 3.0).abs() < 1e-9, "{}", c.dc_gain);
        for p in &c.poles {
            assert!((p.norm() - wn).abs() < 1e-6 * wn, "{p}");
        }
        // Tustin puts both zeros of this all-pole system at z = −1. The regression finds
        // them there to rounding (a double root, so to √ε): they map beyond 100 · 2fs, or
        // are dropped, and leave the band untouched.
        assert!(
            c.zeros.iter().all(|z| z.norm() > 100.0 * 2.0 * fs),
            "{:?}",
            c.zeros
        );
    }
}
