//! Koopman model fits as the commands run them: lifting specs from TOML, symmetry copies of
//! the training data, the fit with a report of its diagnostics, the data-driven choice of a
//! steering-rate limit, and model files.

use crate::{ExperimentsError, StepContext};
use std::path::{Path, PathBuf};
use tracking::dataset_csv::write_atomically;
use tracking::koopman_edmd::{
    Augmentation, KoopmanModel, ModelSpec, RateScore, RateSelection, ResidualStatistics, Stability,
    augment_dataset, select_rate_limit, select_stability,
};
use tracking::tracking_core::{Dataset, LiftedModel};

/// Parses and validates a lifting spec written in TOML (the Koopman crate reads JSON only).
///
/// # Errors
/// [`ExperimentsError::ModelSpec`] naming the problem, or the Koopman crate's error for a
/// spec that parses but is invalid.
pub fn parse_spec_toml(text: &str) -> Result<ModelSpec, ExperimentsError> {
    let spec: ModelSpec = toml::from_str(text).map_err(|error| ExperimentsError::ModelSpec {
        reason: error.message().trim().replace('\n', " "),
    })?;
    spec.validate()?;
    Ok(spec)
}

/// Reads a lifting spec from a TOML file.
///
/// # Errors
/// When the file cannot be read, or as [`parse_spec_toml`] after the file's name.
pub fn read_spec_file(path: &Path) -> Result<ModelSpec, ExperimentsError> {
    let text = std::fs::read_to_string(path).map_err(|source| ExperimentsError::CannotAccess {
        action: "read lifting spec",
        path: path.to_owned(),
        source,
    })?;
    parse_spec_toml(&text).step(|| format!("lifting spec {}", path.display()))
}

/// Symmetry copies added to training data: the plant is invariant under rotations of the
/// world and under mirroring.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SymmetryCopies {
    /// Extra rotations of the world, evenly spaced over 2 pi.
    pub rotations: usize,
    /// Whether the mirror image (y -> -y, yaw -> -yaw, delta -> -delta) is added.
    pub mirrored: bool,
}

/// The most extra rotations [`with_symmetry_copies`] adds: one copy a degree. Each copy is the
/// whole data set again, so more only multiplies the fit's memory by copies less than a
/// degree apart.
pub const MAX_ROTATIONS: usize = 359;

/// The training data with the symmetry copies asked for.
///
/// # Errors
/// When the data set is not poses and `(v, delta)` commands, or for more than
/// [`MAX_ROTATIONS`] rotations.
pub fn with_symmetry_copies(
    data: Dataset,
    copies: SymmetryCopies,
) -> Result<Dataset, ExperimentsError> {
    if copies.rotations == 0 && !copies.mirrored {
        return Ok(data);
    }
    let rotations = copies.rotations;
    if rotations > MAX_ROTATIONS {
        return Err(ExperimentsError::InvalidParameter {
            name: "rotations",
            expected: "at most 359 (MAX_ROTATIONS)",
            value: rotations as f64,
        });
    }
    let augmentation = Augmentation {
        rotations: (1..=rotations)
            .map(|i| 2.0 * std::f64::consts::PI * i as f64 / (rotations + 1) as f64)
            .collect(),
        translations: Vec::new(),
        mirrored_copies: copies.mirrored,
    };
    Ok(augment_dataset(&data, &augmentation)?)
}

/// Fits a model and returns it with a multi-line report of its diagnostics.
///
/// # Errors
/// The fit's error (bad data, too few samples, rank deficiency, ...).
pub fn train_model(
    data: &Dataset,
    spec: &ModelSpec,
) -> Result<(KoopmanModel, String), ExperimentsError> {
    let model = KoopmanModel::fit(data, spec).step(|| "fit failed".to_owned())?;
    let report = fit_diagnostics(&model);
    Ok((model, report))
}

/// A multi-line report of a fitted model's diagnostics.
pub fn fit_diagnostics(model: &KoopmanModel) -> String {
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
    if let Some(stability) = &t.stability {
        let how = if stability.constraints > 0 {
            let steps = if stability.linearised_steps > 0 {
                format!(" and {} linearised steps", stability.linearised_steps)
            } else {
                String::new()
            };
            format!("{} gain constraints{steps}, margin", stability.constraints)
        } else {
            format!(
                "{} unstable and {} partner eigenvalues moved to 1 - shift,",
                stability.unstable_moved, stability.partners
            )
        };
        report.push_str(&format!(
            "\nstability constrained: spectral radius {:.6} -> {:.9} ({how} {:e}), one-step \
             residual {:.3e} -> {:.3e} ({:+.1} %)",
            stability.radius_before,
            stability.radius_after,
            stability.shift,
            stability.residual_before,
            stability.residual_after,
            100.0 * (stability.residual_after / stability.residual_before - 1.0),
        ));
    }
    if t.exact_rows > 0 {
        report.push_str(&format!(
            "\ninput rows exact: {} of {} rows of [A B] (the constant and the input delays) set, \
             not fitted; the fit{} acts on the other {} coordinates' block, the exact block's \
             eigenvalues being the constant's 1 and the delays' 0",
            t.exact_rows,
            model.lifted_dim(),
            if t.stability.is_some() {
                " with its stability constraint"
            } else {
                ""
            },
            model.lifted_dim() - t.exact_rows,
        ));
    }
    for warning in &t.warnings {
        report.push_str(&format!("\nwarning: {warning}"));
    }
    report
}

/// How `cargo xtask train` fits a model beyond its lifting spec.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TrainRecipe {
    /// The control recipe: the data brought to the 0.1 s control step by a stride, the
    /// mirror image added, `rho(A) <= 1` (unless `stability` says otherwise).
    pub for_control: bool,
    /// Stability option overriding the spec's (and the recipe's).
    pub stability: Option<Stability>,
    /// Extra rotations of the world added to the data.
    pub rotations: usize,
    /// Whether the mirror image is added.
    pub mirror: bool,
    /// A rate limit chosen from the data among candidates, `INPUT:RATE,RATE,...`
    /// ([`RateCandidates`]).
    pub select_rate_limit: Option<String>,
    /// Runs held out by the rate-limit choice (default a quarter).
    pub validation_runs: Option<usize>,
    /// Stability options to choose among by the skill of 2 s predictions of held-out runs
    /// ([`choose_stability`]); empty: no choice, the recipe's or `stability`'s option.
    pub select_stability: Vec<Stability>,
}

/// A stability option by name: `constrained` (`rho(A) <= 1`) or `unconstrained` (plain
/// least squares).
///
/// # Errors
/// [`ExperimentsError::UnknownOption`] for another name.
pub fn parse_stability(text: &str) -> Result<Stability, ExperimentsError> {
    match text {
        "constrained" => Ok(Stability::Constrained),
        "unconstrained" => Ok(Stability::Unconstrained),
        "constrained_least_squares" => Ok(Stability::ConstrainedLeastSquares),
        "constrained_least_squares_keep_inputs" => Ok(Stability::ConstrainedLeastSquaresKeepInputs),
        "constrained_least_squares_optimum" => Ok(Stability::ConstrainedLeastSquaresOptimum),
        "constrained_least_squares_optimum_keep_inputs" => {
            Ok(Stability::ConstrainedLeastSquaresOptimumKeepInputs)
        }
        "constrained_least_squares_optimum_clusters" => {
            Ok(Stability::ConstrainedLeastSquaresOptimumClusters)
        }
        other => Err(ExperimentsError::UnknownOption {
            option: "stability option",
            value: other.to_owned(),
            expected: "constrained, constrained_least_squares, constrained_least_squares_keep_inputs, constrained_least_squares_optimum, constrained_least_squares_optimum_keep_inputs, constrained_least_squares_optimum_clusters or unconstrained",
        }),
    }
}

/// Fits `spec` to `data` by `recipe`; returns the model with the report of the rate-limit
/// choice (if any) followed by the fit's diagnostics.
///
/// # Errors
/// A data step that does not divide the control step, malformed rate candidates, or the
/// fit's error.
pub fn train_by_recipe(
    data: Dataset,
    mut spec: ModelSpec,
    recipe: &TrainRecipe,
) -> Result<(KoopmanModel, String), ExperimentsError> {
    use crate::control_model::{CONTROL_DT, CONTROL_STABILITY, CONTROL_SYMMETRY, control_spec};
    if recipe.for_control {
        let data_dt = data.runs.first().map_or(CONTROL_DT, |run| run.dt);
        spec = control_spec(&spec, data_dt, CONTROL_STABILITY)?;
    }
    if let Some(stability) = recipe.stability {
        spec.stability = stability;
    }
    let mut selection_report = String::new();
    if let Some(text) = &recipe.select_rate_limit {
        let candidates: RateCandidates = text.parse().step(|| "--select-rate-limit".to_owned())?;
        (spec, selection_report) = choose_rate_limit(
            &data,
            &spec,
            candidates.input,
            candidates.rates,
            recipe.validation_runs,
        )?;
    }
    let copies = SymmetryCopies {
        rotations: recipe.rotations,
        mirrored: recipe.mirror || (recipe.for_control && CONTROL_SYMMETRY.mirrored),
    };
    if !recipe.select_stability.is_empty() {
        let (chosen, report) = choose_stability(
            &data,
            &spec,
            &recipe.select_stability,
            copies,
            recipe.validation_runs,
        )?;
        spec = chosen;
        selection_report.push_str(&report);
    }
    let residual = if recipe.for_control {
        Some(held_out_residual_covariance(
            &data,
            &spec,
            copies,
            recipe.validation_runs,
        )?)
    } else {
        None
    };
    let data = with_symmetry_copies(data, copies)?;
    let (mut model, mut report) = train_model(&data, &spec)?;
    if let Some((statistics, line)) = residual {
        model = model.with_residual_covariance(statistics.covariance)?;
        report.push('\n');
        report.push_str(&line);
    }
    Ok((model, format!("{selection_report}{report}")))
}

/// A data set split into the runs a fit sees (with their symmetry copies) and the last
/// `held_out` runs it is scored on (no copies, so no mirror image of a training run is scored).
struct HeldOutSplit {
    training: Dataset,
    validation: Dataset,
    /// What was held out and what was fitted, for the report: "the last 10 runs" and "the
    /// other 30", or the parts of a lone run.
    held_out_words: String,
    fitted_words: String,
}

/// Parts a lone run is cut into for a held-out split: a recording without gaps imports as one
/// run, and its last quarter is held out as the last quarter of the runs would be.
const LONE_RUN_PARTS: usize = 4;

/// `data` itself, or its lone run cut into [`LONE_RUN_PARTS`] runs when it has one run long
/// enough, so that a held-out split has a part to hold out.
fn parted_lone_run(data: &Dataset) -> std::borrow::Cow<'_, Dataset> {
    match data.runs.as_slice() {
        [run] if run.inputs.len() >= LONE_RUN_PARTS => std::borrow::Cow::Owned(Dataset {
            runs: cut_run(run, LONE_RUN_PARTS),
        }),
        _ => std::borrow::Cow::Borrowed(data),
    }
}

/// `run` cut into `parts` consecutive runs of (nearly) equal length, each ending on the
/// sample the next starts on, so that no transition is lost.
fn cut_run(run: &tracking::tracking_core::Run, parts: usize) -> Vec<tracking::tracking_core::Run> {
    let steps = run.inputs.len();
    (0..parts)
        .map(|part| {
            let (start, end) = (part * steps / parts, (part + 1) * steps / parts);
            tracking::tracking_core::Run {
                dt: run.dt,
                outputs: run.outputs[start..=end].to_vec(),
                inputs: run.inputs[start..end].to_vec(),
            }
        })
        .collect()
}

impl HeldOutSplit {
    /// The last `validation_runs` runs held out (default a quarter, at least one); `setting`
    /// names the option in the error.
    fn new(
        data: &Dataset,
        copies: SymmetryCopies,
        validation_runs: Option<usize>,
        setting: &'static str,
    ) -> Result<Self, ExperimentsError> {
        let lone = data.runs.len() == 1;
        let data = &*parted_lone_run(data);
        let runs = data.runs.len();
        let held_out = validation_runs.unwrap_or_else(|| (runs / 4).max(1));
        if runs < 2 {
            // Whatever the option says: a held-out run needs another to fit on.
            return Err(ExperimentsError::from(
                tracking::tracking_core::CoreError::InvalidData {
                    what: "training data",
                    reason: format!(
                        "{runs} run of {} steps, but the {setting} need a part held out and another to fit on",
                        data.runs.first().map_or(0, |run| run.inputs.len())
                    ),
                },
            ));
        }
        if held_out == 0 || held_out >= runs {
            return Err(ExperimentsError::InvalidParameter {
                name: setting,
                expected: if lone {
                    "at least 1 and fewer than the 4 equal parts a lone run is cut into"
                } else {
                    "at least 1 and fewer than the runs"
                },
                value: held_out as f64,
            });
        }
        let split = runs - held_out;
        let training = with_symmetry_copies(
            Dataset {
                runs: data.runs[..split].to_vec(),
            },
            copies,
        )?;
        let validation = Dataset {
            runs: data.runs[split..].to_vec(),
        };
        let (held_out_words, fitted_words) = if lone {
            (
                format!("the last {held_out} of {runs} equal parts of the one run"),
                format!("the other {split}"),
            )
        } else {
            (
                format!("the last {held_out} runs"),
                format!("the other {split}"),
            )
        };
        Ok(Self {
            held_out_words,
            fitted_words,
            training,
            validation,
        })
    }
}

/// The lifted one-step residual covariance the control recipe stores with the model (the
/// process noise `Q` of the `kf-*` filters): measured on the last `validation_runs` runs
/// (default a quarter) by a fit of `spec` to the other runs with their symmetry `copies`, so
/// that it is the error on runs the fit has not seen. The final model is fitted on all runs;
/// its error on unseen runs is at most this one's, so the stored `Q` errs on the side of
/// trusting the model less. Returns the statistics and a line saying what they were measured
/// on.
///
/// # Errors
/// A split that leaves no run on either side, and the wrapped error of the fit or of the
/// residual statistics.
pub fn held_out_residual_covariance(
    data: &Dataset,
    spec: &ModelSpec,
    copies: SymmetryCopies,
    validation_runs: Option<usize>,
) -> Result<(ResidualStatistics, String), ExperimentsError> {
    let setting = "held-out runs of the residual covariance (--validation-runs)";
    let runs = HeldOutSplit::new(data, copies, validation_runs, setting)?;
    let partial = KoopmanModel::fit(&runs.training, spec)?;
    let statistics = partial.one_step_residual_statistics(&runs.validation)?;
    let covariance = &statistics.covariance;
    let trace: f64 = (0..covariance.nrows()).map(|i| covariance[(i, i)]).sum();
    let mut line = format!(
        "residual covariance (process noise of the kf-* filters): {} pairs of {}, predicted by a fit to {}; trace {trace:.3e}",
        statistics.samples, runs.held_out_words, runs.fitted_words
    );
    let dimension = covariance.nrows();
    if statistics.samples < dimension {
        // A covariance of fewer samples than coordinates is singular, and the filters would
        // trust the model fully along the directions its few pairs missed.
        line.push_str(&format!(
            "\nwarning: {} held-out pairs for a {dimension}-dimensional lift: too few for its \
             covariance (rank at most {}); give more or longer runs",
            statistics.samples, statistics.samples
        ));
    }
    Ok((statistics, line))
}

/// Writes `path` (binary) and `path` with extension `json`; returns the JSON path.
///
/// # Errors
/// When a file exists and `force` is not set, or cannot be written.
pub fn save_model(
    model: &KoopmanModel,
    path: &Path,
    force: bool,
) -> Result<PathBuf, ExperimentsError> {
    let json_path = check_model_outputs(path, force)?;
    let residual = model
        .residual_covariance()
        .map(|covariance| covariance.as_ref());
    // Both forms are encoded before either is written, so that a model the encoder refuses
    // leaves no file.
    let binary = model.to_bytes_with_residual_covariance(residual)?;
    let json = model.to_json()?;
    write_atomically(&json_path, json.as_bytes(), true)?;
    if let Err(error) = write_atomically(path, &binary, true) {
        // Not one form without the other (the JSON may have replaced an older one under
        // --force; the binary it belonged to is then gone as well).
        let _ = std::fs::remove_file(&json_path);
        return Err(error.into());
    }
    Ok(json_path)
}

/// Checks the outputs of [`save_model`] before any work: `path` is the binary form (not
/// `.json`, which is the name of its JSON form beside it), neither output is a folder or
/// exists without `force`, and the folder they go into exists. Returns the JSON form's path.
///
/// # Errors
/// [`ExperimentsError::Parse`] for a `.json` path or a missing folder,
/// [`tracking::TrackingError::OutputExists`] for an existing output without `force`.
pub fn check_model_outputs(path: &Path, force: bool) -> Result<PathBuf, ExperimentsError> {
    let refuse = |reason: &str| ExperimentsError::Parse {
        what: "model output",
        text: path.display().to_string(),
        reason: reason.to_owned(),
    };
    if path
        .extension()
        .is_some_and(|extension| extension == "json")
    {
        return Err(refuse(
            "name the binary file (.bin); its JSON form is written beside it",
        ));
    }
    let json_path = path.with_extension("json");
    for p in [path, json_path.as_path()] {
        if p.is_dir() {
            return Err(refuse(&format!("{} is a folder", p.display())));
        }
        if p.exists() && !force {
            return Err(tracking::TrackingError::OutputExists { path: p.to_owned() }.into());
        }
    }
    if let Some(folder) = path
        .parent()
        .filter(|folder| !folder.as_os_str().is_empty())
        && !folder.is_dir()
    {
        return Err(refuse(&format!(
            "the folder {} does not exist",
            folder.display()
        )));
    }
    Ok(json_path)
}

/// Reads a binary (`.bin`) or JSON (`.json`) model file, through the facade's
/// [`tracking::live::read_model`] (one place decides the format by the extension).
///
/// # Errors
/// When the file cannot be read or decoded (the error names the file).
pub fn load_model(path: &Path) -> Result<KoopmanModel, ExperimentsError> {
    Ok(tracking::live::read_model(path)?)
}

/// Candidate rate limits of one command component, written `INPUT:RATE,RATE,...` (e.g.
/// `1:0.2,0.4` for the steering, rad/s).
#[derive(Debug, Clone, PartialEq)]
pub struct RateCandidates {
    /// The command component.
    pub input: usize,
    /// The rates to try.
    pub rates: Vec<f64>,
}

impl std::str::FromStr for RateCandidates {
    type Err = ExperimentsError;

    /// Parses `INPUT:RATE,RATE,...`, naming the part that is not an index or a number.
    fn from_str(text: &str) -> Result<Self, ExperimentsError> {
        let invalid = |reason: String| ExperimentsError::Parse {
            what: "rate candidates",
            text: text.to_owned(),
            reason,
        };
        let (input, rates) = text
            .split_once(':')
            .ok_or_else(|| invalid("expected INPUT:RATE,RATE,... (e.g. 1:0.2,0.4)".to_owned()))?;
        let input = input
            .trim()
            .parse::<usize>()
            .map_err(|_| invalid(format!("{input:?} is not a command index")))?;
        let rates = rates
            .split(',')
            .map(|rate| {
                rate.trim()
                    .parse::<f64>()
                    .map_err(|_| invalid(format!("{rate:?} is not a rate")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self { input, rates })
    }
}

/// The number of model steps (at least one) in the 2 s over which the rate and stability
/// choices score predictions: the data's sample time times the spec's stride.
fn two_second_horizon(data: &Dataset, spec: &ModelSpec) -> usize {
    let dt = data.runs.first().map_or(1.0, |run| run.dt) * spec.stride as f64;
    ((2.0 / dt).round() as usize).max(1)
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
) -> Result<(ModelSpec, String), ExperimentsError> {
    // A lone run is held out by its last part, as for the other held-out choices.
    let data = &*parted_lone_run(data);
    let selection = RateSelection {
        input,
        candidates,
        validation_runs: validation_runs.unwrap_or_else(|| (data.runs.len() / 4).max(1)),
        horizon: two_second_horizon(data, spec),
    };
    let choice = select_rate_limit(data, spec, &selection)
        .step(|| "rate limit selection failed".to_owned())?;
    let chosen = choice
        .spec
        .input_rate_limits
        .iter()
        .find(|limit| limit.input == input)
        .map(|limit| limit.rate);
    let report = rate_report(&choice.scores, &selection, chosen);
    Ok((choice.spec, report))
}

/// Chooses the stability option among `candidates` by the skill of 2 s predictions of the
/// last `validation_runs` runs (default a quarter of them) by fits to the other runs with
/// their symmetry `copies` (the held-out runs get none, so no mirror image of a training run
/// is scored), returning the spec with the chosen option and a report of every score.
///
/// # Errors
/// A split that leaves no run on either side, and the selection's error.
pub fn choose_stability(
    data: &Dataset,
    spec: &ModelSpec,
    candidates: &[Stability],
    copies: SymmetryCopies,
    validation_runs: Option<usize>,
) -> Result<(ModelSpec, String), ExperimentsError> {
    let setting = "validation runs of the stability choice";
    let runs = HeldOutSplit::new(data, copies, validation_runs, setting)?;
    let horizon = two_second_horizon(data, spec);
    let choice = select_stability(&runs.training, &runs.validation, spec, candidates, horizon)
        .step(|| "stability selection failed".to_owned())?;
    let mut report = format!(
        "stability option chosen on {} (mean skill at {horizon} steps):\n",
        runs.held_out_words
    );
    for score in &choice.scores {
        let mark = if score.stability == choice.spec.stability {
            "  <- chosen"
        } else {
            ""
        };
        report.push_str(&format!(
            "  {:<38} skill {:7.3} %, one-step residual {:.4e}, rho(A) {:.7}{mark}\n",
            stability_name(score.stability),
            score.skill,
            score.residual,
            score.spectral_radius
        ));
    }
    Ok((choice.spec, report))
}

/// The name [`parse_stability`] reads for an option.
pub fn stability_name(stability: Stability) -> &'static str {
    match stability {
        Stability::Unconstrained => "unconstrained",
        Stability::Constrained => "constrained",
        Stability::ConstrainedLeastSquares => "constrained_least_squares",
        Stability::ConstrainedLeastSquaresKeepInputs => "constrained_least_squares_keep_inputs",
        Stability::ConstrainedLeastSquaresOptimum => "constrained_least_squares_optimum",
        Stability::ConstrainedLeastSquaresOptimumKeepInputs => {
            "constrained_least_squares_optimum_keep_inputs"
        }
        Stability::ConstrainedLeastSquaresOptimumClusters => {
            "constrained_least_squares_optimum_clusters"
        }
    }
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

/// Largest difference between the A, B and C matrices of two models, relative to the largest
/// entry of each of the first model's matrices; `None` when the shapes differ.
pub fn largest_relative_difference(a: &KoopmanModel, b: &KoopmanModel) -> Option<f64> {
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

/// Whether two model files (format with the optional residual covariance) hold the same
/// model to the relative `tolerance`: the matrices by [`largest_relative_difference`], the
/// covariance relative to its largest diagonal entry, the training commands' ranges to it
/// relative to each bound (at least 1). A file that does not decode agrees
/// with nothing.
pub fn model_files_agree(a: &[u8], b: &[u8], tolerance: f64) -> bool {
    let decoded = KoopmanModel::from_bytes_with_residual_covariance(a)
        .ok()
        .zip(KoopmanModel::from_bytes_with_residual_covariance(b).ok());
    let Some(((old, old_covariance), (new, new_covariance))) = decoded else {
        return false;
    };
    let covariances_agree = match (old_covariance, new_covariance) {
        (None, None) => true,
        (Some(old), Some(new)) if old.shape() == new.shape() => {
            let scale = (0..new.nrows())
                .map(|i| new[(i, i)].abs())
                .fold(f64::MIN_POSITIVE, f64::max);
            (0..new.nrows()).all(|i| {
                (0..new.ncols()).all(|j| (old[(i, j)] - new[(i, j)]).abs() <= tolerance * scale)
            })
        }
        _ => false,
    };
    // The training commands' ranges too: a file without them (written before they were
    // recorded) is not a fresh copy of one with them.
    let (old_ranges, new_ranges) = (
        &old.training().command_ranges,
        &new.training().command_ranges,
    );
    let ranges_agree = old_ranges.len() == new_ranges.len()
        && old_ranges.iter().zip(new_ranges).all(|(a, b)| {
            a.iter()
                .zip(b)
                .all(|(x, y)| (x - y).abs() <= tolerance * x.abs().max(y.abs()).max(1.0))
        });
    covariances_agree
        && ranges_agree
        && largest_relative_difference(&old, &new).is_some_and(|difference| difference <= tolerance)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use tracking::koopman_edmd::{Observable, Scaling};
    use tracking::tracking_core::Run;

    /// Runs of `x+ = 0.9 x + 0.5 u + w` in each of three channels, `w` uniform in `+-h`.
    fn scalar_runs(runs: usize, steps: usize, h: f64, seed: u64) -> Dataset {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let runs = (0..runs)
            .map(|_| {
                let mut x: Vec<f64> = (0..3).map(|_| rng.random_range(-1.0..1.0)).collect();
                let mut outputs = vec![x.clone()];
                let mut inputs = Vec::new();
                for _ in 0..steps {
                    let u: Vec<f64> = (0..2).map(|_| rng.random_range(-1.0..1.0)).collect();
                    x = (0..3)
                        .map(|i| 0.9 * x[i] + 0.5 * u[i % 2] + h * rng.random_range(-1.0..1.0))
                        .collect();
                    outputs.push(x.clone());
                    inputs.push(u);
                }
                Run {
                    dt: 0.1,
                    outputs,
                    inputs,
                }
            })
            .collect();
        Dataset { runs }
    }

    #[test]
    fn held_out_residual_covariance_is_the_process_noise_of_a_known_linear_system() {
        // Uniform noise in +-h has variance h^2 / 3, independent across channels.
        let h = 0.03;
        let data = scalar_runs(12, 400, h, 7);
        let spec = ModelSpec {
            scaling: Scaling::None,
            ..ModelSpec::with_observables(vec![Observable::Output])
        };
        let (statistics, line) =
            held_out_residual_covariance(&data, &spec, SymmetryCopies::default(), None)
                .expect("fits");
        assert_eq!(statistics.samples, 3 * 400, "the last quarter of 12 runs");
        let variance = h * h / 3.0;
        let q = &statistics.covariance;
        for i in 0..3 {
            // 1,200 samples: the sample variance is within about 10 % (4 standard errors).
            assert!(
                (q[(i, i)] / variance - 1.0).abs() < 0.12,
                "{i}: {}",
                q[(i, i)]
            );
            for j in 0..i {
                assert!(q[(i, j)].abs() < 0.15 * variance, "{i},{j}: {}", q[(i, j)]);
            }
        }
        assert!(line.contains("last 3 runs"), "{line}");
        for bad in [Some(0), Some(12)] {
            assert!(matches!(
                held_out_residual_covariance(&data, &spec, SymmetryCopies::default(), bad),
                Err(ExperimentsError::InvalidParameter { .. })
            ));
        }
    }

    #[test]
    fn a_lone_run_is_held_out_by_its_last_quarter() {
        // One continuous recording of the same system: its last quarter is held out.
        let h = 0.03;
        let data = scalar_runs(1, 4800, h, 9);
        let spec = ModelSpec {
            scaling: Scaling::None,
            ..ModelSpec::with_observables(vec![Observable::Output])
        };
        let (statistics, line) =
            held_out_residual_covariance(&data, &spec, SymmetryCopies::default(), None)
                .expect("fits on the first three quarters");
        assert_eq!(statistics.samples, 1200, "{line}");
        for i in 0..3 {
            let ratio = statistics.covariance[(i, i)] / (h * h / 3.0);
            assert!((ratio - 1.0).abs() < 0.12, "{i}: {ratio}");
        }
        assert!(
            line.contains("the last 1 of 4 equal parts of the one run"),
            "{line}"
        );
        // The parts share their boundary samples and lose no transition.
        let parts = cut_run(&data.runs[0], 4);
        assert_eq!(parts.iter().map(|p| p.inputs.len()).sum::<usize>(), 4800);
        assert_eq!(parts[1].outputs[0], parts[0].outputs[1200]);
        assert_eq!(parts[3].outputs[1200], data.runs[0].outputs[4800]);
        assert!(!line.contains("warning"), "{line}");
        // Parts of 2 transitions leave 2 held-out pairs for the 3 coordinates: said.
        let (few, line) = held_out_residual_covariance(
            &scalar_runs(1, 8, h, 9),
            &spec,
            SymmetryCopies::default(),
            None,
        )
        .expect("fits");
        assert_eq!(few.samples, 2, "{line}");
        assert!(
            line.contains("warning: 2 held-out pairs for a 3-dimensional lift"),
            "{line}"
        );
        // A run too short to part is refused naming its length.
        let error = held_out_residual_covariance(
            &scalar_runs(1, 3, h, 9),
            &spec,
            SymmetryCopies::default(),
            None,
        )
        .expect_err("3 steps");
        assert!(error.to_string().contains("1 run of 3 steps"), "{error}");
    }

    #[test]
    fn a_control_model_keeps_its_residual_covariance_through_its_file() {
        let data = scalar_runs(8, 200, 0.03, 8);
        let spec = ModelSpec {
            scaling: Scaling::None,
            ..ModelSpec::with_observables(vec![Observable::Output])
        };
        let (model, report) = train_by_recipe(
            data,
            spec,
            &TrainRecipe {
                for_control: true,
                ..TrainRecipe::default()
            },
        )
        .expect("trains");
        assert!(report.contains("residual covariance"), "{report}");
        let stored = model
            .residual_covariance()
            .expect("the recipe stores Q")
            .clone();
        let dir = std::env::temp_dir().join(format!("experiments-q-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("model.bin");
        save_model(&model, &path, true).expect("saved");
        let read = load_model(&path).expect("read back");
        let _ = std::fs::remove_dir_all(&dir);
        let noise = LiftedModel::process_noise(&read).expect("the file carries Q");
        assert_eq!(noise.nrows(), stored.nrows());
        for i in 0..stored.nrows() {
            for j in 0..stored.ncols() {
                assert_eq!(noise[(i, j)], stored[(i, j)]);
            }
        }
    }

    #[test]
    fn every_stability_name_parses_back_to_its_option() {
        for stability in [
            Stability::Unconstrained,
            Stability::Constrained,
            Stability::ConstrainedLeastSquares,
            Stability::ConstrainedLeastSquaresKeepInputs,
            Stability::ConstrainedLeastSquaresOptimum,
            Stability::ConstrainedLeastSquaresOptimumKeepInputs,
            Stability::ConstrainedLeastSquaresOptimumClusters,
        ] {
            let name = stability_name(stability);
            assert_eq!(parse_stability(name).expect(name), stability);
            // The spec's serde name is the same word.
            assert_eq!(
                serde_json::to_string(&stability).expect("json"),
                format!("{name:?}")
            );
        }
        assert!(matches!(
            parse_stability("stable"),
            Err(ExperimentsError::UnknownOption { .. })
        ));
    }

    #[test]
    fn rate_candidates_parse_or_name_the_bad_part() {
        let candidates: RateCandidates = "1:0.2, 0.4,0.5".parse().expect("valid");
        assert_eq!(
            candidates,
            RateCandidates {
                input: 1,
                rates: vec![0.2, 0.4, 0.5]
            }
        );
        for (text, named) in [
            ("0.2,0.4", "expected INPUT:RATE"),
            ("x:0.2", "\"x\" is not a command index"),
            ("1:0.2,fast", "\"fast\" is not a rate"),
        ] {
            let error = text.parse::<RateCandidates>().expect_err(text).to_string();
            assert!(error.contains(named), "{text}: {error}");
        }
    }

    #[test]
    fn a_spec_that_is_not_toml_is_a_typed_error_naming_the_problem() {
        let error = parse_spec_toml("frame = ").expect_err("not TOML");
        assert!(
            matches!(error, ExperimentsError::ModelSpec { .. }),
            "{error}"
        );
        let error = parse_spec_toml("no_such_key = 1").expect_err("unknown key");
        assert!(error.to_string().contains("no_such_key"), "{error}");
    }

    #[test]
    fn two_model_files_agree_only_when_their_matrices_do() {
        use tracking::vehicle_sim::{DataConfig, generate};
        let data = generate(&DataConfig {
            runs: 8,
            duration: 5.0,
            ..DataConfig::default()
        })
        .expect("data");
        let spec = ModelSpec::car_default();
        let model = KoopmanModel::fit(&data, &spec).expect("fit");
        let bytes = model.to_bytes().expect("encodes");
        assert!(model_files_agree(&bytes, &bytes, 0.0));
        // A ridge a million times larger moves the matrices well beyond 1e-9.
        let stiffer = ModelSpec {
            ridge: spec.ridge.max(1e-9) * 1e6,
            ..spec.clone()
        };
        let other = KoopmanModel::fit(&data, &stiffer).expect("fit");
        let other_bytes = other.to_bytes().expect("encodes");
        let difference = largest_relative_difference(&model, &other).expect("same shapes");
        assert!(difference > 1e-9, "{difference}");
        assert!(!model_files_agree(&bytes, &other_bytes, 1e-9));
        assert!(model_files_agree(&bytes, &other_bytes, difference));
        assert!(!model_files_agree(&bytes, b"not a model", 1.0));
        assert_eq!(
            parse_stability("constrained").ok(),
            Some(Stability::Constrained)
        );
        let error = parse_stability("stable").expect_err("unknown");
        assert_eq!(
            error.to_string(),
            "unknown stability option \"stable\" (constrained, constrained_least_squares, constrained_least_squares_keep_inputs, constrained_least_squares_optimum, constrained_least_squares_optimum_keep_inputs, constrained_least_squares_optimum_clusters or unconstrained)"
        );
    }
}
