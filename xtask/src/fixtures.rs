//! `cargo xtask fixtures [--check]`: regenerates every generated file under `fixtures/`, or
//! checks that the committed ones are fresh. The generators are pure (path and bytes); only
//! this command reads and writes the repository.
//!
//! `fixtures/vectors/*.json` are verbatim copies of published vectors (inputs to the tests, not
//! generated) and are not listed here.

use crate::cli::{self, CONTROL_LIFTING, CONTROL_MODEL_PATH};
use anyhow::Context;
use experiments::control_model::{CONTROL_SEED, fit_control_model_with_residuals};
use experiments::models::largest_relative_difference;
use std::path::{Path, PathBuf};
use tracking::dataset_csv::{write_atomically, write_dataset_to};
use tracking::koopman_edmd::KoopmanModel;
use tracking::vehicle_sim::{DataConfig, Preset, Profile, generate};

/// Arguments of the command.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Compare the generated files with the committed ones instead of writing them.
    #[arg(long)]
    check: bool,
    /// Repository root (default: the workspace this xtask was built from).
    #[arg(long)]
    root: Option<PathBuf>,
}

/// How a committed fixture is compared with a regenerated one.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Freshness {
    /// Byte for byte.
    Exact,
    /// A model file whose matrices agree to this relative tolerance: a least-squares fit's
    /// last bits depend on the SIMD path the linear-algebra kernels pick on a given processor.
    ModelWithin(f64),
}

/// One generated file.
struct Fixture {
    /// Path relative to the repository root, `/`-separated.
    path: String,
    /// Its exact contents.
    bytes: Vec<u8>,
    /// How a committed copy is judged fresh.
    freshness: Freshness,
}

/// The small data sets: `car` with each profile, 4 runs x 2 s at 0.02 s, seed 1.
fn data_set_configs() -> Vec<(String, DataConfig)> {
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

/// Every generated fixture: the small data sets and the control model of the `car` preset
/// (the default model of `cargo xtask track` and `sweep`).
fn all_fixtures() -> anyhow::Result<Vec<Fixture>> {
    let mut fixtures = Vec::new();
    for (path, config) in data_set_configs() {
        let data = generate(&config).with_context(|| format!("fixture {path}"))?;
        let mut bytes = Vec::new();
        write_dataset_to(&mut bytes, &data).with_context(|| format!("fixture {path}"))?;
        fixtures.push(Fixture {
            path,
            bytes,
            freshness: Freshness::Exact,
        });
    }
    let lifting = cli::built_in_spec(CONTROL_LIFTING, "control")?;
    // The residual covariance of the held-out runs goes into the file's reserved field: the
    // process noise of the `kf-*` controllers' filter.
    let (model, residuals) = fit_control_model_with_residuals(CONTROL_SEED, &lifting)
        .with_context(|| format!("fixture {CONTROL_MODEL_PATH}"))?;
    eprintln!(
        "control model: residual covariance from {} held-out pairs, trace {:.3e}",
        residuals.samples,
        (0..residuals.covariance.nrows())
            .map(|i| residuals.covariance[(i, i)])
            .sum::<f64>()
    );
    fixtures.push(Fixture {
        path: CONTROL_MODEL_PATH.to_owned(),
        bytes: model
            .to_bytes_with_residual_covariance(Some(residuals.covariance.as_ref()))
            .with_context(|| format!("fixture {CONTROL_MODEL_PATH}"))?,
        freshness: Freshness::ModelWithin(1e-9),
    });
    Ok(fixtures)
}

/// Whether the committed copy under `root` is missing or differs from `fixture`.
fn is_stale(root: &Path, fixture: &Fixture) -> bool {
    let Ok(committed) = std::fs::read(root.join(&fixture.path)) else {
        return true;
    };
    match fixture.freshness {
        Freshness::Exact => committed != fixture.bytes,
        Freshness::ModelWithin(tolerance) => {
            let decoded = KoopmanModel::from_bytes_with_residual_covariance(&committed)
                .ok()
                .zip(KoopmanModel::from_bytes_with_residual_covariance(&fixture.bytes).ok());
            let Some(((old, old_covariance), (new, new_covariance))) = decoded else {
                return true;
            };
            let covariance_stale = match (old_covariance, new_covariance) {
                (None, None) => false,
                (Some(old), Some(new)) if old.shape() == new.shape() => {
                    let scale = (0..new.nrows())
                        .map(|i| new[(i, i)].abs())
                        .fold(f64::MIN_POSITIVE, f64::max);
                    (0..new.nrows()).any(|i| {
                        (0..new.ncols())
                            .any(|j| (old[(i, j)] - new[(i, j)]).abs() > tolerance * scale)
                    })
                }
                _ => true,
            };
            covariance_stale
                || largest_relative_difference(&old, &new)
                    .is_none_or(|difference| difference > tolerance)
        }
    }
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let root = args.root.unwrap_or_else(cli::workspace_root);
    let fixtures = all_fixtures()?;
    let stale: Vec<&Fixture> = fixtures.iter().filter(|f| is_stale(&root, f)).collect();
    if args.check {
        if stale.is_empty() {
            eprintln!("{} fixtures are fresh", fixtures.len());
            return Ok(());
        }
        let names: Vec<&str> = stale.iter().map(|f| f.path.as_str()).collect();
        anyhow::bail!(
            "stale fixtures (run `cargo xtask fixtures`): {}",
            names.join(", ")
        );
    }
    for fixture in &stale {
        let path = root.join(&fixture.path);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("cannot create {}", parent.display()))?;
        }
        write_atomically(&path, &fixture.bytes, true)?;
        eprintln!("wrote {}", fixture.path);
    }
    eprintln!("{} fixtures, {} rewritten", fixtures.len(), stale.len());
    Ok(())
}
