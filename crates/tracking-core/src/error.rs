//! Error type of the shared crate, and the boxed error used at trait boundaries.

/// The error returned through the shared traits. Each crate keeps its own typed error enum;
/// at a trait boundary it is boxed so that the traits stay object safe. Callers that need the
/// variant can `downcast_ref` to the implementing crate's error type.
pub type DynError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Errors raised by the helpers of this crate.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CoreError {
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
    /// A parameter is outside its valid range.
    #[error("invalid parameter {name} = {value}: {reason}")]
    InvalidParameter {
        /// Parameter name.
        name: &'static str,
        /// Offending value.
        value: f64,
        /// Why it is invalid.
        reason: &'static str,
    },
    /// A data set or run does not have enough samples.
    #[error("{what}: {reason}")]
    InvalidData {
        /// What was being checked.
        what: &'static str,
        /// Why it is invalid.
        reason: String,
    },
}

/// Checks that every value of `values` is finite.
///
/// # Errors
/// [`CoreError::NonFinite`] naming the first offending value.
pub fn check_finite(what: &'static str, values: &[f64]) -> Result<(), CoreError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(CoreError::NonFinite {
            what,
            index,
            value: values[index],
        }),
        None => Ok(()),
    }
}
