//! The error type of the vehicle simulator.

use tracking_core::CoreError;

/// Errors raised by `vehicle-sim`: unknown names, invalid parameters or configurations, and
/// simulations whose state became non-finite.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum VehicleError {
    /// A preset name that is not `car`, `hunter` or `kinematic`.
    #[error("unknown preset {name:?}: expected one of car, hunter, kinematic")]
    UnknownPreset {
        /// The name given.
        name: String,
    },
    /// A CommonRoad vehicle name that is not `ford_escort`, `bmw_320i` or `vw_vanagon`.
    #[error("unknown vehicle {name:?}: expected one of ford_escort, bmw_320i, vw_vanagon")]
    UnknownVehicle {
        /// The name given.
        name: String,
    },
    /// A model name the model registry does not hold.
    #[error("unknown model {name:?}: expected one of {known}")]
    UnknownModel {
        /// The name given.
        name: String,
        /// The registered names, comma-separated.
        known: String,
    },
    /// An option given to a model that does not use it.
    #[error("model {model} does not take the option {option}")]
    UnusedOption {
        /// The model's name.
        model: &'static str,
        /// The option's name.
        option: &'static str,
    },
    /// A model state longer than the integrator's fixed capacity.
    #[error("state of length {len} exceeds the largest supported length {max}")]
    StateTooLong {
        /// The state's length.
        len: usize,
        /// `MAX_STATE_DIM`.
        max: usize,
    },
    /// A data-generation profile name that is not `wide` or `operation`.
    #[error("unknown profile {name:?}: expected one of wide, operation")]
    UnknownProfile {
        /// The name given.
        name: String,
    },
    /// A reference path that cannot be built (too few points, repeated points).
    #[error("invalid path: {reason}")]
    InvalidPath {
        /// Why the path is invalid.
        reason: String,
    },
    /// A disturbance channel the chosen model cannot take (forces need the single-track model).
    #[error("disturbance channel {channel} is not supported by preset {preset}")]
    UnsupportedDisturbance {
        /// The channel.
        channel: &'static str,
        /// The preset.
        preset: &'static str,
    },
    /// A plant variation option the preset has no part for (mass and friction need the
    /// single-track model, actuator time constants an actuator model).
    #[error("plant variation {option} is not supported by preset {preset}")]
    UnsupportedVariation {
        /// The option.
        option: &'static str,
        /// The preset.
        preset: &'static str,
    },
    /// The integrated state became non-finite.
    #[error("simulation diverged at t = {t} s")]
    Diverged {
        /// Simulation time, s.
        t: f64,
    },
    /// A shape, finiteness or range check failed (wrong lengths, NaN/inf, a bad parameter,
    /// data-set validation).
    #[error(transparent)]
    Core(#[from] CoreError),
}

/// Returns `value` if it is finite, else [`CoreError::NonFinite`] (index 0).
pub(crate) fn finite(what: &'static str, value: f64) -> Result<f64, VehicleError> {
    tracking_core::check_finite(what, &[value])?;
    Ok(value)
}

/// Returns `value` if it is positive and finite, else [`CoreError::InvalidParameter`].
pub(crate) fn positive(name: &'static str, value: f64) -> Result<f64, VehicleError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(CoreError::InvalidParameter {
            name,
            value,
            reason: "must be positive and finite",
        }
        .into())
    }
}
