//! Shared vocabulary of the workspace: the traits `Model`, `LiftedModel`, `Planner`,
//! `Controller`, `Observer` and `Plant`, the plain data they exchange, the mechanics of a
//! lifted model (`LiftedMatrices`: validated `A`, `B`, `C`, `N_i`, step and rollout;
//! `MatrixModel`: a lifted model given by its matrices and its lift), and the one
//! receding-horizon controller ([`RecedingHorizon`]) with its [`SolveSchedule`] seam.
//!
//! Every leaf crate depends on this crate and on no other workspace crate, so that the
//! controller side (`koopman-edmd`, `rbf-observer`, `mpc-qp`, `event-trigger`) can be composed
//! with any plant without knowing its equations, and `vehicle-sim` can be driven by any
//! controller. Only the `tracking` facade composes concrete types.
//!
//! Conventions used throughout the workspace:
//! - The robot's measured output is the pose `y = (x, y, yaw)` in metres and radians, in that
//!   order. Yaw is kept continuous (unwrapped) in trajectories; errors are wrapped to (-pi, pi].
//! - The physical input is the command `u = (v, delta)`: speed in m/s and front steering angle
//!   in rad. A model may work with transformed inputs `u'` (see [`InputTransform`]).
//! - Vectors at trait boundaries are plain `&[f64]` / `Vec<f64>` so that generic crates
//!   (the Koopman fit, the QP) work for any dimension; [`Pose`] and [`Command`] convert.

mod data;
mod error;
mod frame_map;
mod gaussian;
mod input;
mod lifted;
mod matrix_model;
mod pose;
mod receding;
mod shrinkage;
mod third_difference;
mod traits;

pub use data::{Dataset, Run, Window};
pub use error::{CoreError, DynError, ReadableNumber, check_finite, check_len};
pub use frame_map::{FrameEntry, FrameMap};
pub use gaussian::erfc;
pub use input::{Command, InputBounds, InputTransform, LinearInputConstraint};
pub use lifted::{LiftedMatrices, LiftedState, output_covariance};
pub use matrix_model::{LiftFn, MatrixModel};
pub use pose::{Pose, PoseFrame, unwrap_angle, wrap_angle};
pub use receding::{
    Compensator, EveryStep, RecedingHorizon, ScheduleContext, ScheduleDecision, SolveSchedule,
    StateEstimator, StoredPlan,
};
pub use shrinkage::firm_threshold;
pub use third_difference::{
    PoseNoiseSpread, PoseThirdDifferences, THIRD_DIFFERENCE_MAD_SCALE, median_in,
};
pub use traits::{
    BetweenSolves, ControlContext, ControlOutput, Controller, Fallback, FallbackCause,
    LOCAL_LAW_LOOKAHEAD_S, LOCAL_LAW_MIN_LOOKAHEAD_M, LiftedModel, Model, ObservedStep, Observer,
    Plan, PlanRequest, PlanStatus, Planner, Plant, PlantStep, ReferenceSample, SharedError,
    SolveFailure, SolveInfo, SolveMethod, SolveReason, StateEstimate, saturated_local_law,
};

/// The README's examples, compiled and run as doctests so that they stay true to the API.
#[doc = include_str!("../README.md")]
#[cfg(doctest)]
pub struct ReadmeDoctests;
