//! Non-negative least squares `min ‖A x − b‖₂ subject to x ≥ 0` by the active-set method of
//! Lawson and Hanson (*Solving Least Squares Problems*, 1974, ch. 23, algorithm NNLS).

use super::error::IdentError;
use nalgebra::{DMatrix, DVector, SVD};

/// Iteration cap of the SVD (nalgebra's default is unlimited).
const MAX_SVD_ITERATIONS: usize = 10_000;

/// The solution of an NNLS problem.
#[derive(Debug, Clone, PartialEq)]
pub struct NnlsSolution {
    /// The minimiser x ≥ 0.
    pub x: DVector<f64>,
    /// Outer iterations (variables moved into the passive set).
    pub iterations: usize,
}

/// Solve `min ‖A x − b‖₂, x ≥ 0` (Lawson–Hanson).
///
/// The passive set P holds the variables free to be positive, Z the ones held at zero.
/// Each outer step moves into P the variable of Z with the largest gradient component
/// `w = Aᵀ(b − A x)`; the inner loop solves the unconstrained least squares on P (by SVD)
/// and, while that solution has non-positive entries, steps from x towards it as far as
/// feasibility allows and returns the variables that reach zero to Z. It stops when every
/// `w_j ≤ tol` on Z (the KKT conditions), with `tol = 10 ε max(m, n) ‖A‖₁ ‖b‖`, or after
/// `3 n` outer steps. Deterministic (ties go to the lowest index).
pub fn nnls(a: &DMatrix<f64>, b: &DVector<f64>) -> Result<NnlsSolution, IdentError> {
    let (m, n) = a.shape();
    if m == 0 || n == 0 {
        return Err(IdentError::Empty("a"));
    }
    if b.len() != m {
        return Err(IdentError::Length("a rows and b"));
    }
    if a.iter().chain(b.iter()).any(|v| !v.is_finite()) {
        return Err(IdentError::NonFinite("a or b"));
    }
    let norm1 = (0..n).map(|j| a.column(j).abs().sum()).fold(0.0, f64::max);
    let tol = 10.0 * f64::EPSILON * (m.max(n) as f64) * norm1 * b.norm().max(1.0);
    let mut x = DVector::zeros(n);
    let mut passive = vec![false; n];
    let mut iterations = 0;
    while iterations < 3 * n {
        let w = a.tr_mul(&(b - a * &x));
        let Some(t) = (0..n)
            .filter(|&j| !passive[j] && w[j] > tol)
            .max_by(|&i, &j| w[i].total_cmp(&w[j]).then(j.cmp(&i)))
        else {
            break;
        };
        passive[t] = true;
        iterations += 1;
        loop {
            let s = passive_least_squares(a, b, &passive).ok_or(IdentError::NoFit(
                "the least-squares subproblem of NNLS did not converge",
            ))?;
            let blocking: Vec<usize> = (0..n).filter(|&j| passive[j] && s[j] <= 0.0).collect();
            if blocking.is_empty() {
                x = s;
                break;
            }
            // The step towards s that keeps x ≥ 0; the variable that limits it leaves P
            // exactly (rounding must not keep it at 1e-17 and loop forever).
            let (alpha, limiting) = blocking.iter().map(|&j| (x[j] / (x[j] - s[j]), j)).fold(
                (f64::INFINITY, n),
                |best, c| if c.0 < best.0 { c } else { best },
            );
            x += (&s - &x) * alpha;
            x[limiting] = 0.0;
            for j in 0..n {
                if passive[j] && x[j] <= tol {
                    passive[j] = false;
                    x[j] = 0.0;
                }
            }
        }
    }
    Ok(NnlsSolution { x, iterations })
}

/// The unconstrained least-squares solution on the passive columns, zero elsewhere; None
/// when the SVD does not converge within its iteration cap.
fn passive_least_squares(
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    passive: &[bool],
) -> Option<DVector<f64>> {
    let cols: Vec<usize> = (0..passive.len()).filter(|&j| passive[j]).collect();
    let sub = a.select_columns(cols.iter());
    let svd = SVD::try_new(sub, true, true, f64::EPSILON, MAX_SVD_ITERATIONS)?;
    let eps = f64::EPSILON * svd.singular_values.max() * a.nrows().max(cols.len()) as f64;
    let z = svd.solve(b, eps).ok()?;
    let mut s = DVector::zeros(passive.len());
    for (k, &j) in cols.iter().enumerate() {
        s[j] = z[k];
    }
    s.iter().all(|v| v.is_finite()).then_some(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn interior_solution_is_ordinary_least_squares() {
        let a = DMatrix::from_row_slice(4, 2, &[1.0, 0.0, 0.0, 1.0, 1.0, 1.0, 2.0, 1.0]);
        let x_true = DVector::from_vec(vec![0.5, 2.0]);
        let b = &a * &x_true;
        let s = nnls(&a, &b).unwrap();
        assert!((s.x - x_true).norm() < 1e-12);
    }

    #[test]
    fn bound_is_active_when_the_unconstrained_optimum_is_negative() {
        // Unconstrained optimum of min (x1 − 1)² + (x2 + 1)² is (1, −1); NNLS gives (1, 0).
        let a = DMatrix::identity(2, 2);
        let b = DVector::from_vec(vec![1.0, -1.0]);
        let s = nnls(&a, &b).unwrap();
        assert_eq!(s.x, DVector::from_vec(vec![1.0, 0.0]));
    }

    #[test]
    fn lawson_hanson_textbook_case() {
        // Correlated columns where the first variable enters and must later leave.
        let a = DMatrix::from_row_slice(3, 3, &[1.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 1.0]);
        let b = DVector::from_vec(vec![2.0, -1.0, 1.0]);
        let s = nnls(&a, &b).unwrap();
        // Check the KKT conditions directly.
        let w = a.tr_mul(&(&b - &a * &s.x));
        for j in 0..3 {
            assert!(s.x[j] >= 0.0);
            if s.x[j] > 0.0 {
                assert!(w[j].abs() < 1e-12, "{w}");
            } else {
                assert!(w[j] <= 1e-12, "{w}");
            }
        }
    }

    #[test]
    fn bad_shapes_are_named() {
        let a = DMatrix::identity(2, 2);
        assert_eq!(
            nnls(&a, &DVector::zeros(3)),
            Err(IdentError::Length("a rows and b"))
        );
        assert_eq!(
            nnls(&DMatrix::zeros(0, 2), &DVector::zeros(0)),
            Err(IdentError::Empty("a"))
        );
        let mut b = DVector::zeros(2);
        b[1] = f64::NAN;
        assert_eq!(nnls(&a, &b), Err(IdentError::NonFinite("a or b")));
    }

    proptest! {
        /// The KKT conditions hold for random problems: x ≥ 0, w = Aᵀ(b − Ax) ≤ 0 on the
        /// zero set and w = 0 on the positive set (to rounding).
        #[test]
        fn kkt_conditions_hold(v in prop::collection::vec(-3.0f64..3.0, 24), rhs in prop::collection::vec(-5.0f64..5.0, 6)) {
            let a = DMatrix::from_row_slice(6, 4, &v);
            let b = DVector::from_vec(rhs);
            let s = nnls(&a, &b).unwrap();
            let w = a.tr_mul(&(&b - &a * &s.x));
            let scale = 1e-9 * (1.0 + a.norm() * b.norm());
            for j in 0..4 {
                prop_assert!(s.x[j] >= 0.0);
                if s.x[j] > 0.0 {
                    prop_assert!(w[j].abs() <= scale, "w = {}", w);
                } else {
                    prop_assert!(w[j] <= scale, "w = {}", w);
                }
            }
        }
    }
}
