//! Event-triggered MPC with an adaptive prediction horizon (APET-MPC, paper Section 4.2,
//! eqs. 34-40, Algorithm 1, Remark 1), around any `tracking_core::Planner`.
//!
//! - [`TriggerThreshold`]: the threshold `(L_f^T - 1) / (L_f - 1) epsilon_bar` of eq. (37),
//!   with [`fit_error_growth`] and [`prediction_error_curves`] to estimate `L_f` and
//!   `epsilon_bar` from a model's prediction errors;
//! - [`DeviationMeasure`]: the distance between the measured pose and the stored prediction
//!   (Euclidean, weighted, lateral and heading in the path frame, or those normalised by
//!   their noise-only covariance);
//! - [`ThresholdRule`]: a chi-square quantile for the normalised deviation (default) or the
//!   paper's eq. (37); [`PredictionNoise`],
//!   [`normalised_deviation`], [`chi_square_quantile`]: the noise statistics behind it, also
//!   for an estimator's innovation test;
//! - [`HorizonPolicy`]: the horizon update of eqs. (35), (38), (39), with a floor and growth
//!   back towards `N_0`;
//! - [`ApetSchedule`]: Algorithm 1 as a `tracking_core::SolveSchedule`, with a trigger log
//!   ([`TriggerRecord`]); [`ApetMpc`] ([`apet_mpc`]) is `tracking_core::RecedingHorizon` with it;
//! - [`cost_decrease`]: how often `V(k_{j+1}) < V(k_j)` (eq. 50) held over a log.
//!
//! The crate depends on `tracking-core` only.
//!
//! ```
//! use event_trigger::{HorizonPolicy, TerminalRegion, TriggerThreshold};
//!
//! // Eq. (37) with L_f = 1: the threshold grows linearly with the interval T.
//! let threshold = TriggerThreshold { lipschitz: 1.0, epsilon_bar: 5e-4 };
//! assert!((threshold.at(4) - 2e-3).abs() < 1e-15);
//!
//! // Eq. (38): the stored prediction reached the terminal region at step 3 of 20 and the
//! // trigger fired after T = 6 steps, so L = min(T - 1, N - N_hat) = 5.
//! // The paper's N_0 = 20, P = diag(0.5, 0.5, 0.5) and lambda = 0.05; floor 10.
//! let terminal = TerminalRegion { weight: [0.5; 3], radius: 0.05 };
//! let policy = HorizonPolicy { initial: 20, floor: 10, terminal, growth_step: 1 };
//! let mut errors = vec![[1.0, 0.0, 0.0]; 2];
//! errors.extend(vec![[0.0; 3]; 18]);
//! let update = policy.next(20, 6, &errors, [0.0; 3]);
//! assert_eq!((update.n_hat, update.horizon), (Some(3), 15));
//! ```

mod controller;
mod deviation;
mod error;
mod horizon;
mod noise;
mod stability;
mod threshold;

pub use controller::{
    ApetConfig, ApetMpc, ApetSchedule, TriggerRecord, apet_mpc, apet_mpc_with_noise,
};
pub use deviation::DeviationMeasure;
pub use error::TriggerError;
pub use horizon::{HorizonPolicy, HorizonUpdate, TerminalRegion};
pub use noise::{
    Covariance3, DEFAULT_SPREAD_WINDOW, MAX_CHI_SQUARE_DOF, MAX_NORMALISED_DIM, MeasurementNoise,
    PredictionNoise, chi_square_quantile, chi_square_survival, measurement_block,
    normalised_deviation, path_frame_deviation,
};
pub use stability::{CostDecrease, cost_decrease};
pub use threshold::{
    DEFAULT_FALSE_ALARM, ErrorGrowth, ThresholdRule, TriggerThreshold, fit_error_growth,
    prediction_error_curves,
};

/// The README's examples, compiled and run as doctests so that they stay true to the API.
#[doc = include_str!("../README.md")]
#[cfg(doctest)]
pub struct ReadmeDoctests;
