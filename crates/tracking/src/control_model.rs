//! The recipe of the model the controllers use on the `car` preset: near-operation data at
//! the control rate, mirrored, fitted with the lifting of `fixtures/liftings/control.toml`.

use crate::error::TrackingError;
use koopman_edmd::{Augmentation, KoopmanModel, Mirror, ModelSpec, augment_dataset};
use vehicle_sim::{DataConfig, Preset, Profile, generate};

/// The control lifting (`fixtures/liftings/control.toml`), built in.
pub const CONTROL_LIFTING: &str = include_str!("../../../fixtures/liftings/control.toml");

/// Seed of the committed control model `fixtures/models/control_car.bin` (the reproduction
/// with its default seed 1 uses seed + 2 = 3 too, so both fit the same model).
pub const CONTROL_SEED: u64 = 3;

/// The data the control model is fitted on: 40 runs x 45 s at 0.1 s of the `car` preset near
/// its operating point (speeds within 20 % of 5 m/s, steering within 0.15 rad, commands
/// rate-limited as the controller's are).
pub fn control_data_config(seed: u64) -> DataConfig {
    DataConfig {
        preset: Preset::Car,
        runs: 40,
        duration: 45.0,
        dt: 0.1,
        seed,
        profile: Profile::Operation,
        ..DataConfig::default()
    }
}

/// Parses and checks a lifting spec written in TOML (the Koopman crate reads JSON only).
///
/// # Errors
/// [`TrackingError::ModelSpec`] naming the problem, or the Koopman crate's error for a spec
/// that parses but is invalid.
pub fn parse_model_spec(text: &str) -> Result<ModelSpec, TrackingError> {
    let spec: ModelSpec = toml::from_str(text).map_err(|error| TrackingError::ModelSpec {
        reason: error.message().trim().replace('\n', " "),
    })?;
    spec.validate()?;
    Ok(spec)
}

/// The control lifting, parsed and checked.
///
/// # Errors
/// As [`parse_model_spec`] (a build defect for the built-in spec).
pub fn control_spec() -> Result<ModelSpec, TrackingError> {
    parse_model_spec(CONTROL_LIFTING)
}

/// Generates the control data for `seed`, adds its mirror image (y -> -y, yaw -> -yaw,
/// delta -> -delta: the plant is symmetric) and fits the control model.
///
/// # Errors
/// The wrapped error of data generation or of the fit.
pub fn fit_control_model(seed: u64) -> Result<KoopmanModel, TrackingError> {
    let data = generate(&control_data_config(seed))?;
    let augmentation = Augmentation {
        rotations: Vec::new(),
        translations: Vec::new(),
        mirror: Mirror::With,
    };
    let data = augment_dataset(&data, &augmentation)?;
    Ok(KoopmanModel::fit(&data, &control_spec()?)?)
}
