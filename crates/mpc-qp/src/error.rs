//! The error type of the crate: bad configurations, requests and models, and solver failures.

use tracking_core::CoreError;

/// Everything that can go wrong when building or running the condensed MPC.
///
/// Bad input (wrong lengths, NaN/inf, weights that are not positive (semi)definite, horizons out
/// of range) is reported before any work is done. A numerical outcome that still gives a control
/// (the terminal slack, an inaccurate solve) is a [`tracking_core::PlanStatus`], not an error;
/// only outcomes that give no usable control are errors here.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum MpcError {
    /// A vector or matrix had the wrong size.
    #[error("{what}: expected dimension {expected}, got {got}")]
    Dimension {
        /// What was being checked.
        what: &'static str,
        /// The size required.
        expected: usize,
        /// The size given.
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
    /// A scalar parameter is outside its valid range.
    #[error("invalid parameter {name} = {value}: {reason}")]
    InvalidParameter {
        /// Parameter name.
        name: &'static str,
        /// Offending value.
        value: f64,
        /// Why it is invalid.
        reason: &'static str,
    },
    /// A weight matrix is not symmetric.
    #[error("weight {what} is not symmetric: |w_ij - w_ji| = {asymmetry}")]
    NotSymmetric {
        /// Which weight.
        what: &'static str,
        /// Largest absolute asymmetry found.
        asymmetry: f64,
    },
    /// A weight matrix is not positive definite (or semidefinite, where that is enough).
    #[error("weight {what} must be positive {required}: smallest eigenvalue {min_eigenvalue}")]
    NotPositiveDefinite {
        /// Which weight.
        what: &'static str,
        /// `"definite"` or `"semidefinite"`.
        required: &'static str,
        /// The smallest eigenvalue found.
        min_eigenvalue: f64,
    },
    /// The requested horizon is 0 or above the configured maximum.
    #[error("horizon {horizon} outside 1..={max_horizon}")]
    HorizonOutOfRange {
        /// Requested horizon.
        horizon: usize,
        /// Largest horizon the planner was built for.
        max_horizon: usize,
    },
    /// The reference does not cover the horizon.
    #[error("reference has {got} samples, the horizon needs {needed}")]
    ReferenceTooShort {
        /// Samples needed (`horizon + 1`).
        needed: usize,
        /// Samples given.
        got: usize,
    },
    /// The model failed to lift the window.
    #[error("lifting failed: {0}")]
    Lift(String),
    /// clarabel refused the problem data at setup or update.
    #[error("solver setup failed: {0}")]
    SolverSetup(String),
    /// clarabel reported infeasibility: its point is a certificate, not a control.
    #[error("problem reported {status}: no control returned")]
    Infeasible {
        /// clarabel's status, e.g. `PrimalInfeasible`.
        status: String,
    },
    /// clarabel stopped without a usable solution.
    #[error("solver stopped with status {status} after {iterations} iterations")]
    SolverFailed {
        /// clarabel's status, e.g. `MaxIterations`.
        status: String,
        /// Iterations performed.
        iterations: u32,
    },
    /// A check of the shared crate failed.
    #[error(transparent)]
    Core(#[from] CoreError),
}

/// Checks that every value of `values` is finite.
pub(crate) fn check_finite(what: &'static str, values: &[f64]) -> Result<(), MpcError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(MpcError::NonFinite {
            what,
            index,
            value: values[index],
        }),
        None => Ok(()),
    }
}
