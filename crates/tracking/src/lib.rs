//! Facade of the workspace: re-exports the crates and composes them into closed-loop runs.
//!
//! This is the only crate that depends on every other one, and (with `xtask`) the only one
//! that reads and writes files.

pub use event_trigger;
pub use koopman_edmd;
pub use mpc_qp;
pub use rbf_observer;
pub use tracking_core as core;
pub use vehicle_sim;

pub mod dataset_csv;
pub mod metrics;
pub mod runner;
pub mod plot;
