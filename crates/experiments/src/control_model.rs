//! The recipe of the model the controllers use on the `car` preset: near-operation data at
//! the control rate, mirrored, fitted with a lifting the caller passes in (the repository's is
//! `fixtures/liftings/control.toml`, which `cargo xtask` reads).

use crate::ExperimentsError;
use crate::models::{SymmetryCopies, with_symmetry_copies};
use tracking::koopman_edmd::{KoopmanModel, ModelSpec, ResidualStatistics};
use tracking::vehicle_sim::{DataConfig, Preset, Profile, generate};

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

/// The symmetry copies of the control data: the mirror image (the plant is symmetric).
pub const CONTROL_SYMMETRY: SymmetryCopies = SymmetryCopies {
    rotations: 0,
    mirrored: true,
};

/// Generates the control data for `seed`, adds [`CONTROL_SYMMETRY`] and fits the control
/// model with `lifting`.
///
/// # Errors
/// The wrapped error of data generation or of the fit.
pub fn fit_control_model(seed: u64, lifting: &ModelSpec) -> Result<KoopmanModel, ExperimentsError> {
    let data = generate(&control_data_config(seed))?;
    let data = with_symmetry_copies(data, CONTROL_SYMMETRY)?;
    Ok(KoopmanModel::fit(&data, lifting)?)
}

/// Seed offset of the held-out runs the control model's residual covariance is measured on:
/// runs the fit never sees.
pub const HELD_OUT_SEED_OFFSET: u64 = 1_000;

/// Held-out runs of the control data: 10 runs of [`control_data_config`] with the seed
/// `seed + HELD_OUT_SEED_OFFSET` (not mirrored: they are measured, not fitted).
pub fn held_out_data_config(seed: u64) -> DataConfig {
    DataConfig {
        runs: 10,
        ..control_data_config(seed + HELD_OUT_SEED_OFFSET)
    }
}

/// [`fit_control_model`] and the model's lifted one-step residual statistics on the held-out
/// runs of [`held_out_data_config`]: the covariance is the process noise `Q` of a Kalman
/// filter on the model, stored in the model file.
///
/// # Errors
/// The wrapped error of data generation, of the fit or of the residual statistics.
pub fn fit_control_model_with_residuals(
    seed: u64,
    lifting: &ModelSpec,
) -> Result<(KoopmanModel, ResidualStatistics), ExperimentsError> {
    let model = fit_control_model(seed, lifting)?;
    let held_out = generate(&held_out_data_config(seed))?;
    let statistics = model.one_step_residual_statistics(&held_out)?;
    Ok((model, statistics))
}
