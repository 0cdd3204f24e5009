//! Facade of the workspace: re-exports the crates and composes them into closed-loop runs.
//!
//! This is the only crate that depends on every leaf; it, `experiments` and `xtask` are the
//! only ones that read and write files.

pub use event_trigger;
pub use koopman_edmd;
pub use lifted_estimator;
pub use mpc_qp;
pub use rbf_observer;
pub use recording;
pub use tracking_core;
pub use vehicle_sim;

pub mod auto_residual;
pub mod compose;
pub mod dataset_csv;
mod error;
pub mod estimated_residual;
pub mod figures;
pub mod kalman;
pub mod live;
pub mod metrics;
pub mod output;
pub mod plot;
pub mod runner;
pub mod scenario;

pub use compose::{
    CONTROLLERS, ControllerEntry, ControllerKind, OBSERVERS, ObserverEntry, build_controller,
    run_scenario,
};
pub use error::TrackingError;
pub use live::{
    LiveConfig, LiveController, LiveOutput, LiveReference, LiveStatus, Measurement, RestartCause,
};
pub use scenario::Scenario;

/// The README's examples, compiled and run as doctests so that they stay true to the API.
#[doc = include_str!("../README.md")]
#[cfg(doctest)]
pub struct ReadmeDoctests;
