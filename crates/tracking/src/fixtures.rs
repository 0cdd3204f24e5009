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
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Fixture {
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
    /// Writing the CSV failed.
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
            Ok(Fixture { path, bytes })
        })
        .collect()
}

/// Every generated fixture of the repository.
///
/// # Errors
/// [`FixtureError`] from any generator.
pub fn all_fixtures() -> Result<Vec<Fixture>, FixtureError> {
    vehicle_fixtures()
}

/// The fixtures whose committed copy under `root` is missing or differs from `fixtures`.
pub fn stale_fixtures<'a>(root: &Path, fixtures: &'a [Fixture]) -> Vec<&'a Fixture> {
    fixtures
        .iter()
        .filter(|fixture| {
            std::fs::read(root.join(&fixture.path)).ok().as_ref() != Some(&fixture.bytes)
        })
        .collect()
}
