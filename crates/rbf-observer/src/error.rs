//! Error type of the observer crate.

use tracking_core::{CoreError, DynError};

/// Errors of the RBF observer, the residual of eq. (23), the compensation and the metrics.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ObserverError {
    /// A vector had the wrong length.
    #[error("{what}: expected length {expected}, got {got}")]
    Dimension {
        /// What was being checked.
        what: &'static str,
        /// The length required.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// A value was NaN or infinite.
    #[error("{what}: non-finite value {value} at index {index}")]
    NonFinite {
        /// What was being checked.
        what: &'static str,
        /// Position of the offending value.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// A configuration parameter is outside its valid range.
    #[error("invalid parameter {name} = {value}: {reason}")]
    InvalidParameter {
        /// Parameter name.
        name: &'static str,
        /// Offending value.
        value: f64,
        /// Why it is invalid.
        reason: &'static str,
    },
    /// A metric or fit was given data it cannot use (empty, zero norm).
    #[error("{what}: {reason}")]
    InvalidData {
        /// What was being checked.
        what: &'static str,
        /// Why it is invalid.
        reason: String,
    },
    /// The lifted model's matrices do not fit together (`A` not square, `B` or `C` of the wrong
    /// size, fewer than three outputs).
    #[error("lifted model shapes: {0}")]
    ModelShape(String),
    /// The lifted model failed to lift the window.
    #[error("lifting the window failed: {0}")]
    Lift(DynError),
    /// The singular value decomposition of `C B` failed.
    #[error("singular value decomposition of C B failed: {0}")]
    Decomposition(String),
    /// A helper of the shared crate rejected its input.
    #[error(transparent)]
    Core(#[from] CoreError),
}

/// Checks that every value is finite, naming the first that is not.
pub(crate) fn check_finite(what: &'static str, values: &[f64]) -> Result<(), ObserverError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(ObserverError::NonFinite {
            what,
            index,
            value: values[index],
        }),
        None => Ok(()),
    }
}

/// Checks a length.
pub(crate) fn check_len(
    what: &'static str,
    expected: usize,
    got: usize,
) -> Result<(), ObserverError> {
    if expected == got {
        Ok(())
    } else {
        Err(ObserverError::Dimension {
            what,
            expected,
            got,
        })
    }
}
