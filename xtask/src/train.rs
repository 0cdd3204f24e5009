//! `cargo xtask train`: fits a Koopman model to a CSV data set and writes `MODEL.bin` and
//! `MODEL.json`, printing the fit diagnostics.

use anyhow::Context;
use std::path::{Path, PathBuf};
use tracking::dataset_csv::{read_dataset, write_atomically};
use tracking::koopman_edmd::{Augmentation, KoopmanModel, Mirror, ModelSpec, augment_dataset};
use tracking_core::Dataset;

/// Arguments of the command.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Training data set (CSV `run,t,x,y,yaw,v,delta`).
    #[arg(long)]
    pub data: PathBuf,
    /// Model spec (TOML, e.g. `fixtures/liftings/control.toml`); without it the crate's
    /// default lifting (`fixtures/liftings/default.toml`).
    #[arg(long)]
    pub lifting: Option<PathBuf>,
    /// Ridge lambda, overriding the spec's.
    #[arg(long)]
    pub ridge: Option<f64>,
    /// Augment the data by this many extra rotations of the world, evenly spaced over 2 pi.
    #[arg(long, default_value_t = 0)]
    pub rotations: usize,
    /// Augment the data by its mirror image (y -> -y, yaw -> -yaw, delta -> -delta).
    #[arg(long)]
    pub mirror: bool,
    /// Output model file (`.bin`); the JSON form is written next to it (`.json`).
    #[arg(long)]
    pub out: PathBuf,
    /// Overwrite existing output files.
    #[arg(long)]
    pub force: bool,
}

/// Reads a model spec from a TOML file, or the default spec when `path` is `None`.
///
/// # Errors
/// When the file cannot be read or parsed, or the spec is invalid.
pub fn load_spec(path: Option<&Path>) -> anyhow::Result<ModelSpec> {
    let Some(path) = path else {
        return Ok(ModelSpec::car_default());
    };
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read lifting spec {}", path.display()))?;
    parse_spec_toml(&text).with_context(|| format!("lifting spec {}", path.display()))
}

/// Parses and validates a model spec in TOML.
///
/// # Errors
/// When the text is not a valid spec, naming the problem.
pub fn parse_spec_toml(text: &str) -> anyhow::Result<ModelSpec> {
    Ok(tracking::control_model::parse_model_spec(text)?)
}

/// The training data with the symmetry copies asked for.
///
/// # Errors
/// When the data set is not poses and `(v, delta)` commands.
pub fn augmented(data: Dataset, rotations: usize, mirror: bool) -> anyhow::Result<Dataset> {
    if rotations == 0 && !mirror {
        return Ok(data);
    }
    let augmentation = Augmentation {
        rotations: (1..=rotations)
            .map(|i| 2.0 * std::f64::consts::PI * i as f64 / (rotations + 1) as f64)
            .collect(),
        translations: Vec::new(),
        mirror: if mirror {
            Mirror::With
        } else {
            Mirror::Without
        },
    };
    Ok(augment_dataset(&data, &augmentation)?)
}

/// Fits a model and returns it with a multi-line report of its diagnostics.
///
/// # Errors
/// The fit's error (bad data, too few samples, rank deficiency, ...).
pub fn train_model(data: &Dataset, spec: &ModelSpec) -> anyhow::Result<(KoopmanModel, String)> {
    let model = KoopmanModel::fit(data, spec).context("fit failed")?;
    let report = describe(&model);
    Ok((model, report))
}

/// A multi-line report of a fitted model's diagnostics.
pub fn describe(model: &KoopmanModel) -> String {
    let t = model.training();
    let mut report = format!(
        "lifted dimension {} (history {} steps), {} snapshot pairs from {} runs, dt {} s\n\
         regressor {} columns, rank {}, condition number {}\n\
         ridge {:e}, relative one-step residual {:.3e}, spectral radius of A {:.6}",
        model.lifted_dim(),
        model.lifting().history(),
        t.samples,
        t.runs,
        t.dt,
        t.columns,
        t.rank,
        t.condition_number
            .map_or_else(|| "infinite".to_owned(), |c| format!("{c:.3e}")),
        t.ridge,
        t.residual,
        t.spectral_radius,
    );
    for warning in &t.warnings {
        report.push_str(&format!("\nwarning: {warning}"));
    }
    report
}

/// Writes `path` (binary) and `path` with extension `json`.
///
/// # Errors
/// When a file exists and `force` is not set, or cannot be written.
pub fn save_model(model: &KoopmanModel, path: &Path, force: bool) -> anyhow::Result<PathBuf> {
    let json_path = path.with_extension("json");
    if !force {
        for p in [path, json_path.as_path()] {
            if p.exists() {
                anyhow::bail!("output file {} already exists (pass --force)", p.display());
            }
        }
    }
    write_atomically(path, &model.to_bytes()?, true)
        .with_context(|| format!("cannot write {}", path.display()))?;
    write_atomically(&json_path, model.to_json()?.as_bytes(), true)
        .with_context(|| format!("cannot write {}", json_path.display()))?;
    Ok(json_path)
}

/// Reads a binary (`.bin`) or JSON (`.json`) model file.
///
/// # Errors
/// When the file cannot be read or decoded.
pub fn load_model(path: &Path) -> anyhow::Result<KoopmanModel> {
    let bytes =
        std::fs::read(path).with_context(|| format!("cannot read model {}", path.display()))?;
    let model = if path.extension().is_some_and(|e| e == "json") {
        let text = String::from_utf8(bytes).context("model JSON is not UTF-8")?;
        KoopmanModel::from_json(&text)
    } else {
        KoopmanModel::from_bytes(&bytes)
    };
    model.with_context(|| format!("cannot load model {}", path.display()))
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut spec = load_spec(args.lifting.as_deref())?;
    if let Some(ridge) = args.ridge {
        spec.ridge = ridge;
        spec.validate()?;
    }
    let data = read_dataset(&args.data)
        .with_context(|| format!("cannot read data set {}", args.data.display()))?;
    let data = augmented(data, args.rotations, args.mirror)?;
    let (model, report) = train_model(&data, &spec)?;
    let json = save_model(&model, &args.out, args.force)?;
    println!("{report}");
    println!("wrote {} and {}", args.out.display(), json.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixture(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../fixtures/liftings")
            .join(name)
    }

    #[test]
    fn default_fixture_is_the_library_default() {
        let spec = load_spec(Some(&fixture("default.toml"))).expect("default spec");
        assert_eq!(spec, ModelSpec::car_default());
    }

    #[test]
    fn every_shipped_spec_parses() {
        for entry in std::fs::read_dir(fixture("")).expect("fixtures") {
            let path = entry.expect("entry").path();
            if path.extension().is_some_and(|e| e == "toml") {
                load_spec(Some(&path)).unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
            }
        }
    }
}
