//! Error type of the lifted-estimator crate.

/// Errors of the filter's construction and of its steps. A step that returns an error leaves
/// the estimate as it was before the call.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum EstimatorError {
    /// A shared check failed: a wrong length, a non-finite value or an invalid parameter.
    #[error(transparent)]
    Core(#[from] tracking_core::CoreError),
    /// A matrix had the wrong shape.
    #[error("{what} is {got_rows} x {got_cols}, expected {expected_rows} x {expected_cols}")]
    Shape {
        /// Which matrix.
        what: &'static str,
        /// Rows required.
        expected_rows: usize,
        /// Columns required.
        expected_cols: usize,
        /// Rows given.
        got_rows: usize,
        /// Columns given.
        got_cols: usize,
    },
    /// A covariance that must be symmetric positive (semi-)definite is not.
    #[error("{what} is not {requirement} (at index {index})")]
    NotPositiveDefinite {
        /// Which covariance.
        what: &'static str,
        /// "symmetric", "positive semidefinite" or "positive definite".
        requirement: &'static str,
        /// The diagonal index where the factorisation failed, or the row of the asymmetry.
        index: usize,
    },
    /// More disturbance channels than measured outputs: the augmented state cannot be
    /// detectable.
    #[error(
        "{disturbances} disturbance channels with {outputs} outputs: at most {outputs} are detectable"
    )]
    TooManyDisturbances {
        /// Disturbance channels `n_d`.
        disturbances: usize,
        /// Measured outputs `p`.
        outputs: usize,
    },
    /// The augmented pair fails `rank [I - A, -B_d; C, C_d] = n + n_d`.
    #[error(
        "the disturbance model is not detectable: rank [I - A, -B_d; C, C_d] = {rank}, needs {needed} (smallest singular value {smallest_singular_value:e})"
    )]
    NotDetectable {
        /// The numerical rank found.
        rank: usize,
        /// `n + n_d`.
        needed: usize,
        /// The smallest singular value of the test matrix.
        smallest_singular_value: f64,
    },
    /// An output index to wrap as an angle is out of range or repeated.
    #[error("wrapped output index {index} is out of range or repeated ({outputs} outputs)")]
    WrappedOutput {
        /// The offending index.
        index: usize,
        /// Number of outputs.
        outputs: usize,
    },
    /// A coordinate declared known (carried outside the covariance) cannot be: out of range,
    /// repeated, or moved by the disturbance or a coordinate map through an estimated one.
    #[error("known coordinate {index}: {reason}")]
    KnownCoordinate {
        /// The lifted coordinate.
        index: usize,
        /// Why it cannot be known.
        reason: &'static str,
    },
    /// A numerical step failed (SVD did not converge, the estimate became non-finite).
    #[error("numerical failure: {reason}")]
    Numerical {
        /// What failed.
        reason: String,
    },
}
