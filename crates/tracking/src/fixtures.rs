//! Generators of the files under `fixtures/`: pure functions returning `(relative path,
//! bytes)`, so that `cargo xtask fixtures` can write them and a test can check that the
//! committed files are fresh.
//!
//! `fixtures/vectors/*.json` are verbatim copies of published vectors (inputs to the tests, not
//! generated) and are not listed here.

use crate::dataset_csv::{DatasetCsvError, write_dataset_to};
use std::path::Path;
use vehicle_sim::{DataConfig, Preset, Profile, VehicleError, generate};

/// One generated file.
#[derive(Debug, Clone, PartialEq)]
pub struct Fixture {
    /// How a committed copy is judged fresh.
    pub freshness: Freshness,
    /// Path relative to the repository root, `/`-separated.
    pub path: String,
    /// Its exact contents.
    pub bytes: Vec<u8>,
}

/// Errors while generating or checking fixtures.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FixtureError {
    /// The simulator failed.
    #[error("fixture {path}: {source}")]
    Vehicle {
        /// The fixture.
        path: String,
        /// The cause.
        source: VehicleError,
    },
    /// The control model could not be fitted or encoded.
    #[error("fixture {path}: {reason}")]
    Model {
        /// The fixture.
        path: String,
        /// What failed.
        reason: String,
    },
    /// A data set could not be written.
    #[error("fixture {path}: {source}")]
    Csv {
        /// The fixture.
        path: String,
        /// The cause.
        source: DatasetCsvError,
    },
}

/// The small data sets: `car` with each profile, 4 runs x 2 s at 0.02 s, seed 1.
pub fn data_set_configs() -> Vec<(String, DataConfig)> {
    [Profile::Wide, Profile::Operation]
        .into_iter()
        .map(|profile| {
            (
                format!("fixtures/data/car_{}_small.csv", profile.name()),
                DataConfig {
                    preset: Preset::Car,
                    profile,
                    runs: 4,
                    duration: 2.0,
                    dt: 0.02,
                    seed: 1,
                    ..DataConfig::default()
                },
            )
        })
        .collect()
}

/// The data-set fixtures of `vehicle-sim`.
///
/// # Errors
/// [`FixtureError`] when generation or formatting fails.
pub fn vehicle_fixtures() -> Result<Vec<Fixture>, FixtureError> {
    data_set_configs()
        .into_iter()
        .map(|(path, config)| {
            let data = generate(&config).map_err(|source| FixtureError::Vehicle {
                path: path.clone(),
                source,
            })?;
            let mut bytes = Vec::new();
            write_dataset_to(&mut bytes, &data).map_err(|source| FixtureError::Csv {
                path: path.clone(),
                source,
            })?;
            Ok(Fixture {
                path,
                bytes,
                freshness: Freshness::Exact,
            })
        })
        .collect()
}

/// Every generated fixture of the repository.
///
/// # Errors
/// [`FixtureError`] from any generator.
pub fn all_fixtures() -> Result<Vec<Fixture>, FixtureError> {
    let mut fixtures = vehicle_fixtures()?;
    fixtures.extend(model_fixtures()?);
    Ok(fixtures)
}

/// Path of the committed control model.
pub const CONTROL_MODEL_PATH: &str = "fixtures/models/control_car.bin";

/// How a committed fixture is compared with a regenerated one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Freshness {
    /// Byte for byte.
    Exact,
    /// A model file whose matrices agree to this relative tolerance: a least-squares fit's
    /// last bits depend on the SIMD path the linear-algebra kernels pick on a given processor.
    ModelWithin(f64),
}

/// The control model of the `car` preset ([`crate::control_model::fit_control_model`] with
/// [`crate::control_model::CONTROL_SEED`]), the default model of `cargo xtask track` and
/// `sweep`.
///
/// # Errors
/// [`FixtureError::Model`] when the fit or the encoding fails.
pub fn model_fixtures() -> Result<Vec<Fixture>, FixtureError> {
    let model = crate::control_model::fit_control_model(crate::control_model::CONTROL_SEED)
        .map_err(|source| FixtureError::Model {
            path: CONTROL_MODEL_PATH.to_owned(),
            reason: source.to_string(),
        })?;
    let bytes = model.to_bytes().map_err(|source| FixtureError::Model {
        path: CONTROL_MODEL_PATH.to_owned(),
        reason: source.to_string(),
    })?;
    Ok(vec![Fixture {
        path: CONTROL_MODEL_PATH.to_owned(),
        bytes,
        freshness: Freshness::ModelWithin(1e-9),
    }])
}

/// Largest relative difference between the A, B and C matrices of two model files; `None`
/// when either does not decode or the shapes differ.
fn model_difference(committed: &[u8], fresh: &[u8]) -> Option<f64> {
    use tracking_core::LiftedModel;
    let a = koopman_edmd::KoopmanModel::from_bytes(committed).ok()?;
    let b = koopman_edmd::KoopmanModel::from_bytes(fresh).ok()?;
    let mut worst: f64 = 0.0;
    for (x, y) in [(a.a(), b.a()), (a.b(), b.b()), (a.c(), b.c())] {
        if x.nrows() != y.nrows() || x.ncols() != y.ncols() {
            return None;
        }
        let scale = (0..x.nrows())
            .flat_map(|i| (0..x.ncols()).map(move |j| (i, j)))
            .map(|(i, j)| x[(i, j)].abs())
            .fold(1e-12, f64::max);
        for i in 0..x.nrows() {
            for j in 0..x.ncols() {
                worst = worst.max((x[(i, j)] - y[(i, j)]).abs() / scale);
            }
        }
    }
    Some(worst)
}

/// The fixtures whose committed copy under `root` is missing or differs from `fixtures`.
pub fn stale_fixtures<'a>(root: &Path, fixtures: &'a [Fixture]) -> Vec<&'a Fixture> {
    fixtures
        .iter()
        .filter(|fixture| {
            let committed = std::fs::read(root.join(&fixture.path)).ok();
            match (fixture.freshness, committed) {
                (_, None) => true,
                (Freshness::Exact, Some(bytes)) => bytes != fixture.bytes,
                (Freshness::ModelWithin(tolerance), Some(bytes)) => {
                    model_difference(&bytes, &fixture.bytes).is_none_or(|d| d > tolerance)
                }
            }
        })
        .collect()
}
