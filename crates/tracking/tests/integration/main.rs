//! The integration tests of `tracking`, one binary (a module per area) but for
//! `step_allocations`, whose counting global allocator would see every other test's
//! allocations.

mod dataset_csv;
mod end_to_end;
mod estimated_residual;
mod kalman;
mod live;
mod live_stream;
mod mpc_closed_loop;
mod own_loop;
mod plot;
mod repository;
mod scenario;
mod trigger_covariance;
