//! The generated files under `fixtures/`, as pure generators (path and bytes) and the rule by
//! which a committed copy is fresh: the small data sets and the control model of the `car`
//! preset, and the QPs `mpc-qp`'s tests and bench read (`crates/mpc-qp/tests/fixtures/`). Only
//! `cargo xtask fixtures` reads and writes the repository.
//!
//! `fixtures/vectors/*.json` are verbatim copies of published vectors (inputs to the tests, not
//! generated) and are not listed here.

use crate::captured_qps::{EQ41_QPS_PATH, eq41_qps_file};
use crate::control_model::{CONTROL_SEED, control_model_file_of, fit_control_model_with_residuals};
use crate::models::model_files_agree;
use crate::{ExperimentsError, StepContext};
use std::sync::Arc;
use tracking::Scenario;
use tracking::dataset_csv::write_dataset_to;
use tracking::koopman_edmd::ModelSpec;
use tracking::tracking_core::LiftedModel;
use tracking::vehicle_sim::{DataConfig, Preset, Profile, generate};

/// Path of the committed control model, relative to the repository root.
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

impl Freshness {
    /// Whether `committed` is a fresh copy of `generated`.
    pub fn is_fresh(self, committed: &[u8], generated: &[u8]) -> bool {
        match self {
            Self::Exact => committed == generated,
            Self::ModelWithin(tolerance) => model_files_agree(committed, generated, tolerance),
        }
    }
}

/// One generated file.
#[derive(Debug, Clone, PartialEq)]
pub struct Fixture {
    /// Path relative to the repository root, `/`-separated.
    pub path: String,
    /// Its exact contents.
    pub bytes: Vec<u8>,
    /// How a committed copy is judged fresh.
    pub freshness: Freshness,
}

/// The small data sets: `car` with each profile, 4 runs x 2 s at 0.02 s, seed 1.
pub fn data_set_configs() -> Vec<(String, DataConfig)> {
    [Profile::Wide, Profile::Operation]
        .into_iter()
        .map(|profile| {
            let config = DataConfig {
                preset: Preset::Car,
                profile,
                runs: 4,
                duration: 2.0,
                dt: 0.02,
                seed: 1,
                ..DataConfig::default()
            };
            (
                format!("fixtures/data/car_{}_small.csv", profile.name()),
                config,
            )
        })
        .collect()
}

/// Every generated fixture: the small data sets, the control model of the `car` preset
/// fitted with `control_lifting` (the default model of `cargo xtask track` and `sweep`, and the
/// one `cargo xtask reproduce` fits), and the QPs of `eq41_scenario` (the reproduction's
/// `line_disturbed`) captured on that model ([`crate::captured_qps`]), with the notes of the
/// control model (what its residual covariance was measured on) and of the capture.
///
/// # Errors
/// The generation's, the fit's or the run's error, naming the fixture.
pub fn all_fixtures(
    control_lifting: &ModelSpec,
    eq41_scenario: &Scenario,
) -> Result<(Vec<Fixture>, String), ExperimentsError> {
    let mut fixtures = Vec::new();
    for (path, config) in data_set_configs() {
        let data = generate(&config).step(|| format!("fixture {path}"))?;
        let mut bytes = Vec::new();
        write_dataset_to(&mut bytes, &data).step(|| format!("fixture {path}"))?;
        fixtures.push(Fixture {
            path,
            bytes,
            freshness: Freshness::Exact,
        });
    }
    let fixture_step = || format!("fixture {CONTROL_MODEL_PATH}");
    let (model, residuals) =
        fit_control_model_with_residuals(CONTROL_SEED, control_lifting).step(fixture_step)?;
    let (bytes, note) = control_model_file_of(&model, &residuals).step(fixture_step)?;
    fixtures.push(Fixture {
        path: CONTROL_MODEL_PATH.to_owned(),
        bytes,
        freshness: Freshness::ModelWithin(1e-9),
    });
    // The reproduction's control model: the fit with its residual covariance.
    let model: Arc<dyn LiftedModel> = Arc::new(
        model
            .with_residual_covariance(residuals.covariance)
            .step(fixture_step)?,
    );
    let (bytes, capture_note) =
        eq41_qps_file(eq41_scenario, &model).step(|| format!("fixture {EQ41_QPS_PATH}"))?;
    // Byte for byte: the run is deterministic. A processor whose kernels round the fit's last
    // bits otherwise (what the model file's tolerance allows) makes another diverging run, and
    // so another file.
    fixtures.push(Fixture {
        path: EQ41_QPS_PATH.to_owned(),
        bytes,
        freshness: Freshness::Exact,
    });
    Ok((fixtures, format!("{note}\n{capture_note}")))
}
