//! Error type of the event-trigger crate.

use tracking_core::{CoreError, DynError};

/// Errors of the trigger configuration, the horizon policy and the `L_f` estimate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TriggerError {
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
    /// Data that cannot support the estimate (too short, all zero).
    #[error("{what}: {reason}")]
    InvalidData {
        /// What was being checked.
        what: &'static str,
        /// Why it is invalid.
        reason: String,
    },
    /// The model failed to predict while error curves were being collected.
    #[error("model prediction failed: {0}")]
    Model(DynError),
    /// A helper of the shared crate rejected its input.
    #[error(transparent)]
    Core(#[from] CoreError),
}

pub(crate) fn positive_finite(name: &'static str, value: f64) -> Result<(), TriggerError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(TriggerError::InvalidParameter {
            name,
            value,
            reason: "must be positive and finite",
        })
    }
}

pub(crate) fn non_negative_finite(name: &'static str, value: f64) -> Result<(), TriggerError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(TriggerError::InvalidParameter {
            name,
            value,
            reason: "must be non-negative and finite",
        })
    }
}
