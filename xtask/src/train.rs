//! `cargo xtask train`: fits a Koopman model to a CSV data set and writes `MODEL.bin` and
//! `MODEL.json`, printing the fit diagnostics.

use anyhow::Context;
use std::path::{Path, PathBuf};
use tracking::dataset_csv::{read_dataset, write_atomically};
use tracking::koopman_edmd::{
    Augmentation, KoopmanModel, Mirror, ModelSpec, RateScore, RateSelection, augment_dataset,
    select_rate_limit,
};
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
    /// Choose the rate limit of one command component from the data, `INPUT:RATE,RATE,...`
    /// (e.g. `1:0.2,0.3,0.4,0.5` for the steering, rad/s): one fit per candidate (and one
    /// without a limit) on all but the validation runs, scored by the mean skill of 2 s
    /// predictions of those; the best goes into the spec for the final fit on all the data.
    #[arg(long, value_name = "INPUT:RATES")]
    pub select_rate_limit: Option<String>,
    /// Runs held out by `--select-rate-limit` (the last ones of the data set, before any
    /// augmentation); default a quarter of the runs.
    #[arg(long)]
    pub validation_runs: Option<usize>,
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
        "lifted dimension {} (history {} steps{}), {} snapshot pairs from {} runs, dt {} s\n\
         regressor {} columns, rank {}, condition number {}\n\
         ridge {:e}, relative one-step residual {:.3e}, spectral radius of A {:.6}",
        model.lifted_dim(),
        model.lifting().history(),
        if t.rate_limit_warmup > 0 {
            format!(" + {} for the input rate limiter", t.rate_limit_warmup)
        } else {
            String::new()
        },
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

/// Parses `INPUT:RATE,RATE,...`.
///
/// # Errors
/// Naming the part that is not a component index or a number.
pub fn parse_rate_candidates(text: &str) -> anyhow::Result<(usize, Vec<f64>)> {
    let (input, rates) = text.split_once(':').with_context(|| {
        format!("--select-rate-limit {text:?}: expected INPUT:RATE,RATE,... (e.g. 1:0.2,0.4)")
    })?;
    let input = input
        .trim()
        .parse::<usize>()
        .with_context(|| format!("--select-rate-limit: {input:?} is not a command index"))?;
    let rates = rates
        .split(',')
        .map(|rate| {
            rate.trim()
                .parse::<f64>()
                .with_context(|| format!("--select-rate-limit: {rate:?} is not a rate"))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok((input, rates))
}

/// Chooses the rate limit of command `input` among `candidates` by the skill of 2 s
/// predictions of the last `validation_runs` runs (default a quarter of them), returning the
/// spec with the chosen limit and a report of every candidate's score.
///
/// # Errors
/// The selection's error (bad candidates, too few runs, a failed fit).
pub fn choose_rate_limit(
    data: &Dataset,
    spec: &ModelSpec,
    input: usize,
    candidates: Vec<f64>,
    validation_runs: Option<usize>,
) -> anyhow::Result<(ModelSpec, String)> {
    let dt = data.runs.first().map_or(1.0, |run| run.dt) * spec.stride as f64;
    let selection = RateSelection {
        input,
        candidates,
        validation_runs: validation_runs.unwrap_or_else(|| (data.runs.len() / 4).max(1)),
        horizon: ((2.0 / dt).round() as usize).max(1),
    };
    let choice =
        select_rate_limit(data, spec, &selection).context("rate limit selection failed")?;
    let chosen = choice
        .spec
        .input_rate_limits
        .iter()
        .find(|limit| limit.input == input)
        .map(|limit| limit.rate);
    let report = rate_report(&choice.scores, &selection, chosen);
    Ok((choice.spec, report))
}

/// The candidates' scores as lines of text, the chosen rate (`None`: no limit) marked.
fn rate_report(scores: &[RateScore], selection: &RateSelection, chosen: Option<f64>) -> String {
    let mut text = format!(
        "rate limit of input {} chosen on {} held-out runs (mean skill at {} steps):\n",
        selection.input, selection.validation_runs, selection.horizon
    );
    for score in scores {
        let rate = score
            .rate
            .map_or_else(|| "none".to_owned(), |r| format!("{r}"));
        let mark = if score.rate == chosen {
            "  <- chosen"
        } else {
            ""
        };
        text.push_str(&format!(
            "  rate {rate:>6}: skill {:7.2} %, one-step residual {:.3e}{mark}\n",
            score.skill, score.residual
        ));
    }
    text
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
    let mut selection_report = String::new();
    if let Some(text) = &args.select_rate_limit {
        let (input, candidates) = parse_rate_candidates(text)?;
        (spec, selection_report) =
            choose_rate_limit(&data, &spec, input, candidates, args.validation_runs)?;
    }
    let data = augmented(data, args.rotations, args.mirror)?;
    let (model, report) = train_model(&data, &spec)?;
    let json = save_model(&model, &args.out, args.force)?;
    print!("{selection_report}");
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
    fn rate_candidates_parse_or_name_the_bad_part() {
        let (input, rates) = parse_rate_candidates("1:0.2, 0.4,0.5").expect("valid");
        assert_eq!((input, rates), (1, vec![0.2, 0.4, 0.5]));
        for (text, named) in [
            ("0.2,0.4", "expected INPUT:RATE"),
            ("x:0.2", "\"x\" is not a command index"),
            ("1:0.2,fast", "\"fast\" is not a rate"),
        ] {
            let error = parse_rate_candidates(text).expect_err(text).to_string();
            assert!(error.contains(named), "{text}: {error}");
        }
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
