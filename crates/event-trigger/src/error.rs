//! Error type of the event-trigger crate.

use tracking_core::{CoreError, DynError};

/// Errors of the trigger configuration, the horizon policy and the `L_f` estimate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TriggerError {
    /// The model failed to predict while error curves were being collected.
    #[error("model prediction failed: {0}")]
    Model(DynError),
    /// The deviation measure and the threshold do not go together.
    #[error(
        "trigger deviation {deviation} does not go with threshold kind {threshold}: use deviation = \"normalised\" with kind = \"chi_square\", a metric deviation with kind = \"lipschitz\""
    )]
    Mismatch {
        /// The deviation measure's kind.
        deviation: &'static str,
        /// The threshold's kind.
        threshold: &'static str,
    },
    /// A shape, finiteness or range check failed (wrong lengths, NaN/inf, a bad parameter,
    /// data that cannot support an estimate).
    #[error(transparent)]
    Core(#[from] CoreError),
}

pub(crate) fn positive_finite(name: &'static str, value: f64) -> Result<(), TriggerError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(CoreError::InvalidParameter {
            name,
            value,
            reason: "must be positive and finite",
        }
        .into())
    }
}

pub(crate) fn non_negative_finite(name: &'static str, value: f64) -> Result<(), TriggerError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(CoreError::InvalidParameter {
            name,
            value,
            reason: "must be non-negative and finite",
        }
        .into())
    }
}
