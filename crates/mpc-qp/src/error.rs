//! The error type of the crate: bad configurations, requests and models, and solver failures.

use std::sync::Arc;
use tracking_core::{CoreError, DynError};

/// The workspace's one finiteness check, re-exported for the crate's modules.
pub(crate) use tracking_core::check_finite;

/// Everything that can go wrong when building or running the condensed MPC.
///
/// Bad input (wrong lengths, NaN/inf, weights that are not positive (semi)definite, horizons out
/// of range) is reported before any work is done. A numerical outcome that still gives a control
/// (the terminal slack, an inaccurate solve) is a [`tracking_core::PlanStatus`], not an error;
/// only outcomes that give no usable control are errors here.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum MpcError {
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
    /// The model failed to lift the window; [`LiftFailure::error`] is the model's own error.
    #[error("lifting failed: {0}")]
    Lift(LiftFailure),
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
    /// The active-set solver stopped without its certificate and
    /// [`crate::SolverSettings::interior_point_fallback`] is off: no control returned.
    #[error("active-set solver stopped ({stop:?}) within {limit} iterations; clarabel is off")]
    ActiveSetStopped {
        /// Why it stopped.
        stop: crate::ActiveSetStop,
        /// [`crate::SolverSettings::active_set_steps`].
        limit: u32,
    },
    /// A setting given by name has a value the crate does not know.
    #[error("{key} must be one of {expected}; got \"{value}\"")]
    UnknownSetting {
        /// The setting's key, as a configuration file names it.
        key: &'static str,
        /// The value given.
        value: String,
        /// The values accepted, quoted and comma-separated.
        expected: &'static str,
    },
    /// A shape, finiteness or range check failed (wrong lengths, NaN/inf, a bad scalar).
    #[error(transparent)]
    Core(#[from] CoreError),
}

/// The error a model's [`tracking_core::LiftedModel::lift_into`] returned, shared so that
/// [`MpcError`] stays `Clone`: [`Self::error`] hands it out for a downcast to the model crate's
/// own error type.
#[derive(Debug, Clone)]
pub struct LiftFailure(Arc<dyn std::error::Error + Send + Sync>);

impl LiftFailure {
    /// The model's error.
    pub fn error(&self) -> &(dyn std::error::Error + Send + Sync + 'static) {
        &*self.0
    }
}

impl From<DynError> for LiftFailure {
    fn from(error: DynError) -> Self {
        Self(Arc::from(error))
    }
}

impl std::fmt::Display for LiftFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.fmt(f)
    }
}

/// Two failures are equal when they are the same error or say the same thing (the model's
/// error types need not be comparable).
impl PartialEq for LiftFailure {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.0, &other.0) || self.0.to_string() == other.0.to_string()
    }
}
