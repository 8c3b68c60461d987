//! The error of system identification, naming the argument that is wrong, and the checks
//! every fit runs on its inputs before any arithmetic.

/// Why a fit could not be made. The payload names the offending argument (or, for
/// [`IdentError::NoFit`], what the data failed to determine). Small and `Copy`, like
/// [`crate::Error`].
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum IdentError {
    /// The argument has no samples.
    #[error("`{0}` is empty")]
    Empty(&'static str),
    /// The argument contains NaN or an infinity.
    #[error("`{0}` contains a non-finite value")]
    NonFinite(&'static str),
    /// The argument has fewer samples than the fit needs.
    #[error("`{name}` is too short: {needed} samples needed, {got} given")]
    TooShort {
        /// The argument.
        name: &'static str,
        /// Samples the fit needs.
        needed: usize,
        /// Samples it was given.
        got: usize,
    },
    /// Two arguments that must have the same length do not.
    #[error("`{0}` have mismatched lengths")]
    Length(&'static str),
    /// The argument is outside the range it must lie in, or degenerate.
    #[error("`{0}` is out of range")]
    OutOfRange(&'static str),
    /// The data do not determine the model, or the optimiser failed on them.
    #[error("no fit: {0}")]
    NoFit(&'static str),
    /// The fitted parameters do not make a valid model.
    #[error(transparent)]
    Model(#[from] crate::Error),
}

/// A sampled signal that is non-empty, finite and at least `needed` samples long.
pub(crate) fn check_series(x: &[f64], needed: usize, name: &'static str) -> Result<(), IdentError> {
    if x.is_empty() {
        return Err(IdentError::Empty(name));
    }
    if x.iter().any(|v| !v.is_finite()) {
        return Err(IdentError::NonFinite(name));
    }
    if x.len() < needed {
        return Err(IdentError::TooShort {
            name,
            needed,
            got: x.len(),
        });
    }
    Ok(())
}

/// A finite, strictly positive scalar.
pub(crate) fn check_positive(x: f64, name: &'static str) -> Result<f64, IdentError> {
    if !x.is_finite() {
        Err(IdentError::NonFinite(name))
    } else if x <= 0.0 {
        Err(IdentError::OutOfRange(name))
    } else {
        Ok(x)
    }
}

/// A finite, non-negative scalar.
pub(crate) fn check_non_negative(x: f64, name: &'static str) -> Result<f64, IdentError> {
    if !x.is_finite() {
        Err(IdentError::NonFinite(name))
    } else if x < 0.0 {
        Err(IdentError::OutOfRange(name))
    } else {
        Ok(x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn series_checks_name_the_argument() {
        assert_eq!(check_series(&[], 1, "y_um"), Err(IdentError::Empty("y_um")));
        assert_eq!(
            check_series(&[1.0, f64::NAN], 1, "y_um"),
            Err(IdentError::NonFinite("y_um"))
        );
        assert_eq!(
            check_series(&[1.0, 2.0], 3, "u_v"),
            Err(IdentError::TooShort {
                name: "u_v",
                needed: 3,
                got: 2
            })
        );
        assert_eq!(check_series(&[1.0, 2.0], 2, "u_v"), Ok(()));
        assert_eq!(
            check_positive(0.0, "fs_hz"),
            Err(IdentError::OutOfRange("fs_hz"))
        );
        assert_eq!(
            check_non_negative(f64::INFINITY, "k"),
            Err(IdentError::NonFinite("k"))
        );
    }
}
