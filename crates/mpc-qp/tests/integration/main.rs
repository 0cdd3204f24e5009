//! The integration tests of `mpc-qp`, one binary: a module per area (the public API: the QP
//! and the planner; the KKT certificate; the feedback between solves; the captured QPs).

mod between_solves;
mod capture;
mod public_api;
mod qp_certificate;
#[path = "../support/mod.rs"]
mod support;
