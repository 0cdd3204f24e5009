//! Vehicle simulator standing in for CarSim: the paper's kinematic bicycle, the CommonRoad KS
//! and ST models with actuator layers, presets, plant variations (mass, friction, actuators,
//! steering bias, measurement delay), disturbances and measurement noise, reference
//! trajectories, the local-linearization baseline of Table 1, and training-data generation.
//!
//! The crate depends on `tracking-core` only and never touches files.
//!
//! ```
//! use tracking_core::{Command, Plant, Pose};
//! use vehicle_sim::{PlantConfig, Preset, ReferenceConfig, VehiclePlant};
//!
//! // The paper's reproduction plant, moving at 5 m/s along +x, steered towards y = 5.
//! let mut plant = VehiclePlant::new(PlantConfig { preset: Preset::Car, ..PlantConfig::default() })?;
//! plant.reset(Pose::default(), 5.0);
//! let step = plant.step(Command::new(5.0, 0.1), 0.1)?;
//! assert!(step.true_pose.x > 0.49 && step.true_pose.yaw > 0.0);
//!
//! let line = ReferenceConfig::default().build(Preset::Car.wheelbase())?;
//! assert_eq!(line.sample(2.0).pose, Pose::new(10.0, 5.0, 0.0));
//! # Ok::<(), Box<dyn std::error::Error + Send + Sync>>(())
//! ```

mod data;
mod disturbance;
mod dynamics;
mod error;
mod integrate;
mod linearization;
mod models;
mod parameters;
mod plant;
mod reference;
mod variation;
mod vehicle;

pub use data::{
    DataConfig, MAX_DATA_RUN_TRANSITIONS, MAX_DATA_TRANSITIONS, generate, generate_run,
};
pub use disturbance::{
    Disturbance, DisturbanceChannel, DisturbanceConfig, DisturbanceTerm, DisturbanceValue,
    MeasurementNoise, NoiseGenerator, Signal,
};
pub use dynamics::{
    MAX_INPUT_DIM, MAX_INTERNAL_STEP, ModelConstructor, ModelOptions, ModelRegistry, PlantModel,
    VehicleModel, advance, undisturbed,
};
pub use error::VehicleError;
pub use integrate::{
    MAX_STATE_DIM, MAX_SUBSTEPS, SUBSTEP_TOLERANCE, State, integrate, rk4_step, substep_count,
};
pub use linearization::{FixedPointLinearization, LocalLinearization};
pub use models::{
    BodyForces, GRAVITY, KinematicBicycle, KinematicSingleTrack, MIN_INTERNAL_STEP,
    ST_KINEMATIC_SPEED, STIFF_STEP_PER_SPEED, SingleTrack, single_track_max_step,
};
pub use parameters::{LongitudinalLimits, SteeringLimits, VehicleParameters};
pub use plant::{PlantConfig, VehiclePlant};
pub use reference::{
    MAX_DOUBLE_SHIFT_CELLS, Reference, ReferenceConfig, TurnDirection, double_shift_y,
};
pub use variation::{MAX_MEASUREMENT_DELAY, PlantVariation};
pub use vehicle::{
    ActuatedSingleTrack, ActuatorLags, ActuatorLayer, DataRanges, LaggedBicycle, Preset, Profile,
    Vehicle,
};

/// The README's examples, compiled and run as doctests so that they stay true to the API.
#[doc = include_str!("../README.md")]
#[cfg(doctest)]
pub struct ReadmeDoctests;
