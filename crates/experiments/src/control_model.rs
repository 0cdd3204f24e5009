//! The recipe of the model the controllers use, for any car-like robot: data at the control
//! rate (0.1 s), mirrored, fitted with a lifting the caller passes in (the repository's is
//! `fixtures/liftings/control.toml`, which `cargo xtask` reads) under the stability
//! constraint (`rho(A) <= 1`); and the committed control model of the `car` preset, fitted
//! by the same recipe on generated near-operation data.

use crate::ExperimentsError;
use crate::models::{SymmetryCopies, with_symmetry_copies};
use tracking::koopman_edmd::{KoopmanModel, ModelSpec, ResidualStatistics, Stability};
use tracking::tracking_core::Dataset;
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

/// Generates the control data for `seed` and fits the control model to it with `lifting` by
/// the control recipe ([`fit_control_model_to`]).
///
/// # Errors
/// The wrapped error of data generation or of the fit.
pub fn fit_control_model(seed: u64, lifting: &ModelSpec) -> Result<KoopmanModel, ExperimentsError> {
    fit_control_model_to(generate(&control_data_config(seed))?, lifting)
}

/// Model sample time of the controllers' model, s (horizon 20 = 2 s).
pub const CONTROL_DT: f64 = 0.1;

/// Relative tolerance on a data step that divides [`CONTROL_DT`] (a logged 0.02 s is
/// 0.019999... after the subtraction of stamps).
const STRIDE_TOLERANCE: f64 = 1e-6;

/// Stability option of the control recipe (`cargo xtask train --for-control`): `rho(A) <= 1`
/// by the constrained least squares over the whole `[A B]`, continued past the first stable
/// iterate to the optimum over the stable set. The least-squares fit of the control lifting
/// has `rho(A)` 1.011 on the `car` preset and 1.029 on `hunter`. Chosen because it is what the
/// held-out 2 s skill picks on all 15 data sets (three presets, five seeds) and because its
/// closed loop stays with the unconstrained fit's: on the robustness suite, car, within +5 %
/// on 101 of 102 case-controller pairs (median ratio 1.000);
/// docs/notes/koopman-edmd-stable-fits.md, "The optimum over the stable set". The clusters option
/// (`ConstrainedLeastSquaresOptimumClusters`, a second linearisation of the descent) lowers
/// the objective on 4 of the 5 hunter data sets but its held-out 2 s skill is worse on 3, so
/// it is not the recipe (same note, "Clusters of two eigenvalues").
pub const CONTROL_STABILITY: Stability = Stability::ConstrainedLeastSquaresOptimum;

/// The control recipe applied to a lifting for data sampled at `data_dt`: the stride that
/// brings the data to [`CONTROL_DT`] (the inputs averaged over each block) and the stability
/// option. The data step must divide the control step.
///
/// # Errors
/// [`ExperimentsError::SampleTime`] when `data_dt` does not divide [`CONTROL_DT`], and the
/// spec's validation error.
pub fn control_spec(
    lifting: &ModelSpec,
    data_dt: f64,
    stability: Stability,
) -> Result<ModelSpec, ExperimentsError> {
    let ratio = CONTROL_DT / data_dt;
    let stride = ratio.round();
    if !(data_dt.is_finite() && data_dt > 0.0)
        || stride < 1.0
        || (ratio - stride).abs() > STRIDE_TOLERANCE * ratio
    {
        return Err(ExperimentsError::SampleTime {
            model_dt: CONTROL_DT,
            data_dt,
        });
    }
    let spec = ModelSpec {
        stride: stride as usize,
        stability,
        ..lifting.clone()
    };
    spec.validate()?;
    Ok(spec)
}

/// Fits a controller model to a robot's data by the control recipe: [`control_spec`] with
/// [`CONTROL_STABILITY`], and [`CONTROL_SYMMETRY`] (the mirror image, for a left-right
/// symmetric robot).
///
/// # Errors
/// As [`control_spec`], and the wrapped error of the augmentation or the fit.
pub fn fit_control_model_to(
    data: Dataset,
    lifting: &ModelSpec,
) -> Result<KoopmanModel, ExperimentsError> {
    fit_control_model_with(data, lifting, CONTROL_STABILITY)
}

/// [`fit_control_model_to`] with another stability option.
///
/// # Errors
/// As [`fit_control_model_to`].
pub fn fit_control_model_with(
    data: Dataset,
    lifting: &ModelSpec,
    stability: Stability,
) -> Result<KoopmanModel, ExperimentsError> {
    let data_dt = data.runs.first().map_or(CONTROL_DT, |run| run.dt);
    let spec = control_spec(lifting, data_dt, stability)?;
    let data = with_symmetry_copies(data, CONTROL_SYMMETRY)?;
    Ok(KoopmanModel::fit(&data, &spec)?)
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

/// The committed control model's file: [`fit_control_model_with_residuals`] with the residual
/// covariance in the file's reserved field (the process noise of the `kf-*` controllers'
/// filter), and a line saying what the covariance was measured on.
///
/// # Errors
/// As [`fit_control_model_with_residuals`], or when the model cannot be encoded.
pub fn control_model_file(
    seed: u64,
    lifting: &ModelSpec,
) -> Result<(Vec<u8>, String), ExperimentsError> {
    let (model, residuals) = fit_control_model_with_residuals(seed, lifting)?;
    control_model_file_of(&model, &residuals)
}

/// [`control_model_file`] of a model already fitted, with its residual statistics.
///
/// # Errors
/// When the model cannot be encoded.
pub fn control_model_file_of(
    model: &KoopmanModel,
    residuals: &ResidualStatistics,
) -> Result<(Vec<u8>, String), ExperimentsError> {
    let covariance = &residuals.covariance;
    let note = format!(
        "control model: residual covariance from {} held-out pairs, trace {:.3e}",
        residuals.samples,
        (0..covariance.nrows())
            .map(|i| covariance[(i, i)])
            .sum::<f64>()
    );
    let bytes = model.to_bytes_with_residual_covariance(Some(covariance.as_ref()))?;
    Ok((bytes, note))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_spec_strides_to_the_control_rate_and_refuses_other_steps() {
        let lifting = ModelSpec::default();
        let constrained = Stability::Constrained;
        let spec = control_spec(&lifting, 0.02, constrained).expect("0.02 divides 0.1");
        assert_eq!((spec.stride, spec.stability), (5, Stability::Constrained));
        let same_rate = control_spec(&lifting, 0.1, constrained).expect("same rate");
        assert_eq!(same_rate.stride, 1);
        // 0.1 - 0.08 in floating point is not exactly 0.02.
        let round_off = control_spec(&lifting, 0.1 - 0.08, constrained).expect("round-off");
        assert_eq!(round_off.stride, 5);
        for bad in [0.03, 0.2, 0.0, -0.1, f64::NAN] {
            assert!(
                matches!(
                    control_spec(&lifting, bad, constrained),
                    Err(ExperimentsError::SampleTime { .. })
                ),
                "{bad}"
            );
        }
    }
}
