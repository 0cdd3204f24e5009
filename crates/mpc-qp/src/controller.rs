//! Periodic MPC: the workspace's [`RecedingHorizon`] controller solving at every step with a
//! fixed horizon ([`EveryStep`]).

use crate::error::MpcError;
use tracking_core::{EveryStep, Planner, RecedingHorizon};

/// Periodic (standard) MPC over a [`Planner`]: one solve per control step with a fixed
/// horizon, the first command of the plan applied; on a failed solve the rest of the last
/// plan, then the saturated local law (see [`RecedingHorizon`]).
pub type PeriodicMpc<P> = RecedingHorizon<P, EveryStep>;

/// A periodic MPC solving with `horizon` steps; `history` is the number of past samples the
/// planner's model needs in a window (for [`crate::LiftedMpc`], its `history()`).
///
/// # Errors
/// [`MpcError::HorizonOutOfRange`] when `horizon` is 0 or above the planner's maximum.
pub fn periodic_mpc<P: Planner>(
    planner: P,
    horizon: usize,
    history: usize,
) -> Result<PeriodicMpc<P>, MpcError> {
    if horizon == 0 || horizon > planner.max_horizon() {
        return Err(MpcError::HorizonOutOfRange {
            horizon,
            max_horizon: planner.max_horizon(),
        });
    }
    Ok(RecedingHorizon::new(
        planner,
        EveryStep::new(horizon),
        history,
    ))
}
