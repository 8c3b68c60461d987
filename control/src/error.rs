//! The one error type of `piezo-control`: small, `Copy`, naming the parameter that is wrong.

/// What is wrong with a parameter handed to a constructor. Per-tick methods never fail;
/// everything they need is validated here, once, off the realtime thread.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum Error {
    /// A parameter is NaN or infinite.
    #[error("{0} must be finite")]
    NonFinite(&'static str),
    /// A parameter is outside the range it must lie in.
    #[error("{0} is out of range")]
    OutOfRange(&'static str),
    /// Two parameters that must have the same length do not.
    #[error("{0} have mismatched lengths")]
    Length(&'static str),
    /// A transfer function cannot be realised or inverted as asked.
    #[error("{0}")]
    Unrealisable(&'static str),
}

/// Check that `value` is finite, naming it otherwise.
pub fn finite(value: f64, name: &'static str) -> Result<f64, Error> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(Error::NonFinite(name))
    }
}

/// Check that `value` is finite and strictly positive.
pub fn positive(value: f64, name: &'static str) -> Result<f64, Error> {
    finite(value, name)?;
    if value > 0.0 {
        Ok(value)
    } else {
        Err(Error::OutOfRange(name))
    }
}
