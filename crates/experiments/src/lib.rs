//! The paper's experiments as a library: model fits and their diagnostics, the Table 1
//! evaluation against baselines, the reproduction pipeline, Monte Carlo sweeps and the report
//! built from their results. `cargo xtask` parses arguments and calls these.
//!
//! Nothing here reads repository files: the lifting specs and scenarios are passed in.

pub mod captured_qps;
pub mod control_model;
mod error;
pub mod evaluation;
pub mod fixtures;
pub mod import;
pub mod models;
pub mod open_loop;
pub mod outputs;
pub mod own_robot;
pub mod report;
pub mod reproduce;
pub mod reproduction_figures;
pub mod robustness;
pub mod simulate;
pub mod suite_comparison;
pub mod summary;
pub mod sweep;

pub use error::{ExperimentsError, StepContext};

/// The README's examples, compiled and run as doctests so that they stay true to the API.
#[doc = include_str!("../README.md")]
#[cfg(doctest)]
pub struct ReadmeDoctests;
