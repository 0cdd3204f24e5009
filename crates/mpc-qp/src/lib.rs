//! Condensed model predictive control on a lifted (Koopman) model: the prediction of eq. (32),
//! the cost of eq. (33) and the problem of eq. (36), solved as a quadratic program with a
//! second-order-cone terminal set by clarabel, with an unconstrained fast path.
//!
//! - [`Prediction`]: `F` and `Theta` of eq. (32), built once per model at the longest horizon.
//! - [`CondensedQp`]: the QP of one horizon (`m N` variables whatever the lifted size), its
//!   Cholesky fast path, a complete dual active-set solver (terminal cone exact, warm-started
//!   from the previous solve or a stored [`ActiveSet`]) that certifies its optimum, and a
//!   clarabel solver updated in place as the last resort.
//! - [`LiftedMpc`]: the [`tracking_core::Planner`] that turns a [`tracking_core::PlanRequest`]
//!   into a [`tracking_core::Plan`]: lifting, frames, yaw unwrapping, disturbance offsets,
//!   physical commands.
//! - [`PeriodicMpc`] ([`periodic_mpc`]): the standard MPC, `tracking_core::RecedingHorizon` solving
//!   at every step.
//!
//! The crate depends on the shared traits only: it never sees the plant's equations.

mod active_set;
mod config;
mod controller;
mod dense;
mod error;
mod feedback;
mod planner;
mod prediction;
mod qp;

pub use active_set::ActiveSetStop;
pub use config::{
    BetweenSolvesMode, DisturbanceResponse, MAX_HORIZON_LIMIT, MpcConfig, SlackPenalty,
    SolverSettings, Weight,
};
pub use controller::{PeriodicMpc, periodic_mpc};
pub use error::{LiftFailure, MpcError};
pub use planner::{LiftedMpc, SolveRecord, SolveRecorder};
pub use prediction::Prediction;
pub use qp::{
    ActiveConstraint, ActiveSet, CondensedQp, ConstraintLayout, OwnedQpParameters, QpInput,
    QpParameters, QpSolution, SolvePath, StepRow, TerminalSet,
};

/// The README's examples, compiled and run as doctests so that they stay true to the API.
#[doc = include_str!("../README.md")]
#[cfg(doctest)]
pub struct ReadmeDoctests;
