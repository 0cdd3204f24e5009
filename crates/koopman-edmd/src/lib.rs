//! Koopman lifted linear models fitted from data (EDMD with inputs, section 2 of the paper):
//! composable, serialisable liftings; QR, ridge and streaming fits with diagnostics; linear and
//! bilinear models implementing [`tracking_core::Model`] and [`tracking_core::LiftedModel`];
//! model files; evaluation against baselines; data resampling and symmetry augmentation.
//!
//! The crate learns from data only: it never depends on a plant's equations, and it never
//! touches files (models go to and from bytes and JSON strings).
//!
//! ```
//! use koopman_edmd::{KoopmanModel, ModelSpec, Observable, Scaling};
//! use tracking_core::{Dataset, Run};
//!
//! // x+ = 0.9 x + 0.5 u, identified from one run.
//! let inputs: Vec<Vec<f64>> = (0..50).map(|k| vec![((k * 7) % 5) as f64 - 2.0]).collect();
//! let mut outputs = vec![vec![1.0]];
//! for u in &inputs {
//!     let x = outputs.last().unwrap()[0];
//!     outputs.push(vec![0.9 * x + 0.5 * u[0]]);
//! }
//! let data = Dataset { runs: vec![Run { dt: 0.1, outputs, inputs }] };
//! let spec = ModelSpec { scaling: Scaling::None, ..ModelSpec::with_observables(vec![Observable::Output]) };
//! let model = KoopmanModel::fit(&data, &spec)?;
//! let y = model.predict_outputs(&[vec![2.0]], &[], &[vec![1.0]])?;
//! assert!((y[0][0] - 2.3).abs() < 1e-12);
//! # Ok::<(), koopman_edmd::KoopmanError>(())
//! ```

mod data;
mod error;
mod evaluation;
mod lifting;
mod model;
mod model_file;
mod rate_limit;
mod regression;
mod residual_covariance;
mod selection;
mod spec;
mod stability;

pub use data::{Augmentation, augment_dataset, resample_dataset};
pub use error::KoopmanError;
pub use evaluation::{
    ComponentScore, EvaluationConfig, HorizonScores, ResponseCase, h_step_predictions,
    h_step_scores, h_step_scores_per_run, input_response_error, input_response_error_per_case,
};
pub use lifting::{Lifting, MAX_HISTORY_STEPS};
pub use model::{KoopmanModel, Persistence, SPECTRAL_RADIUS_WARNING, TrainingMetadata};
pub use model_file::{DECODE_LIMIT, FORMAT_VERSION, MAGIC};
pub use rate_limit::InputRateLimit;
pub use regression::{NormalEquations, Regression, solve_qr, spectral_radius};
pub use residual_covariance::ResidualStatistics;
pub use selection::{
    RateChoice, RateScore, RateSelection, StabilityChoice, StabilityScore, select_rate_limit,
    select_stability,
};
pub use spec::{
    CentreSelection, Frame, InputRows, ModelSpec, Observable, OutputMap, RbfKernel, Scaling,
    Solver, Stability, Structure,
};
pub use stability::{
    CONSTRAINED_LS_MARGIN, GainConstraint, MAX_GAIN_CONSTRAINTS, MAX_LINEARISED_STEPS,
    MAX_PARTNERS, PartialSchur, STABILITY_SHIFTS, StabilityReport, constrained_optimum,
    constrained_optimum_clusters, constrained_state_matrix, constraint_generation,
    gain_constrained_least_squares, partial_schur, stable_projection,
};

/// The README's examples, compiled and run as doctests so that they stay true to the API.
#[doc = include_str!("../README.md")]
#[cfg(doctest)]
pub struct ReadmeDoctests;
