//! State estimation on a lifted (Koopman) model: [`LiftedKalmanFilter`], a Kalman filter on
//! `z+ = A z + B u' (+ sum_i u'_i N_i z)`, `y = C z + v`, augmented with the offset-free
//! disturbance state `z+ = A z + B u' + B_d d`, `d+ = d`, `y = C z + C_d d` (Pannocchia and
//! Rawlings 2003; Maeder, Borrelli and Morari 2009).
//!
//! - [`LiftedSystem`], [`DisturbanceModel`]: plain matrices, checked for shape, finiteness and
//!   the detectability condition `rank [I - A, -B_d; C, C_d] = n + n_d`;
//! - [`FilterSettings`], [`MeasurementNoise`]: `Q`, `Q_d`, `R` fixed or estimated from the
//!   residuals with forgetting, starting covariances, angle outputs;
//! - [`LiftedKalmanFilter::predict`] and [`LiftedKalmanFilter::update`] (returns the
//!   [`Innovation`] and its NIS `nu' S^-1 nu`), allocation-free after construction.
//!
//! The filter takes plain matrices and does not know frames. For a model that predicts in
//! the pose frame of the lift (`tracking_core::Lifted::frame = Some(origin)`), keep `origin`
//! for as long as the filter runs from that lift and give `update` the measured world pose
//! mapped into it, `Pose::from_slice(y).to_frame(origin)`; map estimates back with
//! `from_frame(origin)`. The yaw innovation is wrapped, so the mapped yaw need not be.
//!
//! The crate depends on `tracking-core`, `faer` and `thiserror` only.
//!
//! ```
//! use faer::Mat;
//! use lifted_estimator::{
//!     DisturbanceModel, FilterSettings, LiftedKalmanFilter, LiftedSystem, MeasurementNoise,
//! };
//!
//! // A scalar random walk x+ = x + w, y = x + v with Q = 1, R = 1: the steady-state prior
//! // variance solves P = P - P^2 / (P + 1) + 1, so P = (1 + sqrt 5) / 2.
//! let system = LiftedSystem {
//!     a: Mat::identity(1, 1),
//!     b: Mat::zeros(1, 1),
//!     c: Mat::identity(1, 1),
//!     bilinear: Vec::new(),
//! };
//! let settings = FilterSettings {
//!     process_noise: Mat::identity(1, 1),
//!     disturbance_noise: Mat::zeros(0, 0),
//!     disturbance_adaptation: None,
//!     measurement_noise: MeasurementNoise::Fixed(Mat::identity(1, 1)),
//!     initial_state_covariance: Mat::identity(1, 1),
//!     initial_disturbance_covariance: Mat::zeros(0, 0),
//!     wrapped_outputs: Vec::new(),
//! };
//! let mut filter =
//!     LiftedKalmanFilter::new(system, DisturbanceModel::none(1, 1), settings, &[0.0])?;
//! for _ in 0..50 {
//!     filter.predict(&[0.0])?;
//!     filter.update(&[0.0])?;
//! }
//! filter.predict(&[0.0])?;
//! let golden = (1.0 + 5.0_f64.sqrt()) / 2.0;
//! assert!((filter.covariance()[(0, 0)] - golden).abs() < 1e-12);
//! # Ok::<(), lifted_estimator::EstimatorError>(())
//! ```

mod deviation;
mod error;
mod filter;
mod linalg;
mod model;

pub use error::EstimatorError;
pub use filter::{
    DeviationSource, DisturbanceAdaptation, FilterSettings, Innovation, LiftedKalmanFilter,
    MeasurementNoise,
};
pub use model::{DisturbanceModel, LiftedSystem};

/// The README's examples, compiled and run as doctests so that they stay true to the API.
#[doc = include_str!("../README.md")]
#[cfg(doctest)]
pub struct ReadmeDoctests;
