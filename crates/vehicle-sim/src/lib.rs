//! Vehicle simulator standing in for CarSim: the paper's kinematic bicycle, the CommonRoad KS
//! and ST models with actuator layers, presets, disturbances and measurement noise, reference
//! trajectories, the local-linearization baseline of Table 1, and training-data generation.
//!
//! The crate depends on `tracking-core` only and never touches files.

mod data;
mod disturbance;
mod error;
mod integrate;
mod linearization;
mod models;
mod parameters;
mod plant;
mod reference;
mod vehicle;

pub use data::{DataConfig, generate, generate_run};
pub use disturbance::{
    Disturbance, DisturbanceChannel, DisturbanceConfig, DisturbanceTerm, DisturbanceValue,
    MeasurementNoise, NoiseGenerator, Signal,
};
pub use error::VehicleError;
pub use integrate::{integrate, rk4_step};
pub use linearization::{FixedPointLinearization, LocalLinearization};
pub use models::{
    BodyForces, GRAVITY, KinematicBicycle, KinematicSingleTrack, ModelKind, ST_KINEMATIC_SPEED, SingleTrack,
};
pub use parameters::{LongitudinalLimits, SteeringLimits, VehicleParameters};
pub use plant::{PlantConfig, VehiclePlant};
pub use reference::{Reference, ReferenceConfig, TurnDirection, double_shift_y};
pub use vehicle::{
    ActuatorLags, ActuatorLayer, DataRanges, MAX_INTERNAL_STEP, MIN_INTERNAL_STEP, Preset,
    Profile, STIFF_STEP_PER_SPEED, State, Vehicle, VehicleDynamics, pose_of,
};
