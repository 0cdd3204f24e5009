//! RBF neural-network disturbance observer (paper Section 3, eqs. 23-28) with a projected
//! normalised-gradient weight update, the one-step residual it learns from, and disturbance
//! compensation on the input side (eqs. 29, 30, 41) and in the prediction.
//!
//! The pieces, in the order the closed-loop runner uses them at step `k + 1`:
//! 1. [`one_step_residual`] gives `d(k) = y(k+1) - C (A z(k) + B u'(k))` (eq. 23) in the
//!    world frame for any [`tracking_core::LiftedModel`];
//! 2. [`FeatureMap::features`] gives the network input `xi(k)` from the pose, the reference
//!    and the command of step `k`;
//! 3. [`RbfObserver`] learns `d(k)` at `xi(k)` and estimates
//!    `d_hat(k+1) = W_hat' gamma(xi(k+1))` (eqs. 26, 27), weights projected onto
//!    `||w_j|| <= M_w` (Assumption 2);
//! 4. [`DisturbanceCompensator`] (a `tracking_core::Compensator`) hands `d_hat` to the
//!    controller's prediction and/or subtracts `(C B)^+ d_hat` from its command
//!    ([`Compensation`]);
//!
//! [`RbfDisturbanceObserver`] chains 1 to 3 as the [`tracking_core::Observer`] the runner
//! drives, with a dead-zone in the adaptation and a significance test on the estimate, both
//! sized from the residual's measured noise spread ([`NoiseBand`]); [`observer_accuracy`] scores the estimate against the true disturbance.
//!
//! The crate depends on `tracking-core` (and faer for the SVD) only; the update law and its
//! convergence are derived in the crate README.
//!
//! ```
//! use rbf_observer::{RbfObserver, RbfObserverConfig};
//!
//! // Paper centres [-0.5, 0, 0.5] on a 2-D input, width 0.2, bias neuron: 10 neurons.
//! let mut observer = RbfObserver::new(RbfObserverConfig::default())?;
//! let xi = [0.0, 0.0];
//! for _ in 0..100 {
//!     observer.try_update(&xi, &[0.03, -0.02, 0.005])?;
//! }
//! let d_hat = observer.try_estimate(&xi)?;
//! assert!((d_hat[0] - 0.03).abs() < 3e-4);
//! # Ok::<(), rbf_observer::ObserverError>(())
//! ```

mod compensation;
mod error;
mod features;
mod metrics;
mod noise_band;
mod observer;
mod rbf;
mod residual;

pub use compensation::{
    Compensation, CompensationConfig, DisturbanceCompensator, compensated_command,
    damped_pseudo_inverse, input_correction,
};
pub use error::ObserverError;
pub use features::{FEATURE_CLIP, FeatureMap};
pub use metrics::observer_accuracy;
pub use noise_band::{NoiseBand, NoiseSource, ResidualSpread, pose_std_devs};
pub use observer::{RbfDisturbanceObserver, RbfObserver, RbfObserverConfig, UpdateLaw};
pub use rbf::{RbfCentres, RbfLayer, RbfWidths};
pub use residual::{one_step_prediction, one_step_residual};

/// The README's examples, compiled and run as doctests so that they stay true to the API.
#[doc = include_str!("../README.md")]
#[cfg(doctest)]
pub struct ReadmeDoctests;
