//! The integration tests of `lifted-estimator`, one binary: a module per area (the filter,
//! known coordinates, the deviation covariance, structured products).

mod deviation;
mod kalman;
mod known_coordinates;
mod structured_products;
