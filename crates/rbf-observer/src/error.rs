//! Error type of the observer crate.

use tracking_core::{CoreError, DynError};

/// The workspace's one finiteness check, re-exported for the crate's modules.
pub(crate) use tracking_core::check_finite;

/// Errors of the RBF observer, the residual of eq. (23), the compensation and the metrics.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ObserverError {
    /// The lifted model does not fit the robot: `B` does not take the command `(v, delta)` or
    /// `C` gives fewer than three outputs (matrices that do not fit together are
    /// [`CoreError::Dimension`]).
    #[error("lifted model shapes: {0}")]
    ModelShape(String),
    /// The lifted model failed to lift the window.
    #[error("lifting the window failed: {0}")]
    Lift(DynError),
    /// The singular value decomposition of `C B` failed.
    #[error("singular value decomposition of C B failed: {0}")]
    Decomposition(String),
    /// A shape, finiteness or range check failed (wrong lengths, NaN/inf, a bad parameter, too
    /// little data).
    #[error(transparent)]
    Core(#[from] CoreError),
}

/// Checks a length, as the core's [`tracking_core::check_len`], in this crate's error.
pub(crate) fn check_len(
    what: &'static str,
    expected: usize,
    got: usize,
) -> Result<(), ObserverError> {
    Ok(tracking_core::check_len(what, expected, got)?)
}
