//! The robustness suite: every controller of the registry on cases of pose noise, disturbances
//! through the dynamics, plant variations, speeds and paths, over Monte Carlo seeds, on all
//! cores. Per case and controller it reports the IAE ratio to periodic MPC paired by seed, the
//! solve-count and solve-time ratios, the share of trigger intervals at the minimum gap, the
//! disturbance estimate's accuracy and every failure (panics caught, errors, non-finite values,
//! failed solves with their fallbacks). Cases are marked as tuning cases in their files; the
//! report keeps them apart from the held-out cases and checks the targets on the
//! held-out ones.
//!
//! A case file is TOML with a `[case]` table (`class`, `tuning`, `slow_disturbance`) and a
//! `[scenario]` table holding an ordinary scenario. Nothing here reads files: the caller passes
//! the texts in.

use crate::sweep::{
    Shard, ShardSetup, check_iae, check_shard_seeds, check_shards, nan_from_null, seeded,
};
use crate::{ExperimentsError, StepContext};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;
use tracking::metrics::{RunMetrics, quantile};
use tracking::plot::{Figure, Panel, Series};
use tracking::runner::RunLog;
use tracking::tracking_core::LiftedModel;
use tracking::{ControllerKind, Scenario};

/// The controller every ratio is taken against.
pub const BASELINE: &str = "mpc";

/// The label of the baseline's runs on a case's undisturbed twin ([`undisturbed`]): periodic
/// MPC with the case's disturbance and plant variation removed, its noise, path and seeds kept.
/// Its IAE ratio to the baseline on the case itself is what a compensator that removed the
/// disturbance's whole effect would be near, so it says how much there is to compensate.
pub const UNDISTURBED: &str = "mpc-undisturbed";

/// `scenario` without its disturbance and plant variation (noise, path, run and controller
/// kept), or `None` when it has neither.
pub fn undisturbed(scenario: &Scenario) -> Option<Scenario> {
    let plant = &scenario.plant;
    if plant.disturbance.terms.is_empty() && plant.variation.is_none() {
        return None;
    }
    let mut twin = scenario.clone();
    twin.plant.disturbance = Default::default();
    twin.plant.variation = Default::default();
    Some(twin)
}

/// What a case tests, which decides the targets that apply to it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CaseClass {
    /// The model's own plant, no noise, no disturbance (other paths and speeds included).
    Nominal,
    /// Pose noise only.
    Noise,
    /// An external disturbance (forces, moments), with or without noise.
    Disturbed,
    /// The plant departs from the one the model was fitted on (friction, mass).
    Varied,
}

impl CaseClass {
    /// The snake-case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Nominal => "nominal",
            Self::Noise => "noise",
            Self::Disturbed => "disturbed",
            Self::Varied => "varied",
        }
    }
}

/// The `[case]` table of a case file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaseSpec {
    /// What the case tests.
    pub class: CaseClass,
    /// Whether settings may be chosen on this case (the report shows it apart).
    #[serde(default)]
    pub tuning: bool,
    /// Whether its disturbance varies more slowly than 0.2 Hz (biases, steps, slow
    /// sinusoids), where the accuracy target applies.
    #[serde(default)]
    pub slow_disturbance: bool,
}

/// One case: its spec and its scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobustnessCase {
    /// What the case tests.
    pub case: CaseSpec,
    /// The closed-loop scenario.
    pub scenario: Scenario,
}

impl RobustnessCase {
    /// The case's name (its scenario's).
    pub fn name(&self) -> &str {
        &self.scenario.name
    }

    /// The pose-noise standard deviation of `x`, m (0 without noise).
    pub fn position_noise(&self) -> f64 {
        self.scenario.plant.noise.std_dev[0]
    }
}

/// Reads a case file's text; `origin` names it in errors.
///
/// # Errors
/// [`ExperimentsError::Parse`] for TOML that is not a case (unknown keys included);
/// the scenario's own error when it does not validate.
pub fn parse_case(origin: &str, text: &str) -> Result<RobustnessCase, ExperimentsError> {
    let case: RobustnessCase = toml::from_str(text).map_err(|error| ExperimentsError::Parse {
        what: "robustness case",
        text: origin.to_owned(),
        reason: error.message().to_owned(),
    })?;
    if case.scenario.reference_file.is_some() {
        return Err(ExperimentsError::Parse {
            what: "robustness case",
            text: origin.to_owned(),
            reason: "a case holds its path points inline (no reference_file)".to_owned(),
        });
    }
    case.scenario
        .validate()
        .map_err(|error| ExperimentsError::Parse {
            what: "robustness case",
            text: origin.to_owned(),
            reason: error.to_string(),
        })?;
    Ok(case)
}

/// Reads every `*.toml` case file of `folder`, in file-name order.
///
/// # Errors
/// [`ExperimentsError::Io`] when the folder or a file cannot be read,
/// [`ExperimentsError::Parse`] when it holds no case file, and [`parse_case`]'s errors.
pub fn read_case_folder(folder: &Path) -> Result<Vec<RobustnessCase>, ExperimentsError> {
    let io_error = |path: &Path| {
        let path = path.to_owned();
        move |source| ExperimentsError::Io { path, source }
    };
    let mut paths = Vec::new();
    for entry in std::fs::read_dir(folder).map_err(io_error(folder))? {
        let path = entry.map_err(io_error(folder))?.path();
        if path
            .extension()
            .is_some_and(|extension| extension == "toml")
        {
            paths.push(path);
        }
    }
    paths.sort();
    if paths.is_empty() {
        return Err(ExperimentsError::Parse {
            what: "robustness case folder",
            text: folder.display().to_string(),
            reason: "it holds no .toml case file".to_owned(),
        });
    }
    paths
        .iter()
        .map(|path| {
            let text = std::fs::read_to_string(path).map_err(io_error(path))?;
            parse_case(&path.display().to_string(), &text)
        })
        .collect()
}

/// Settings of a suite run.
#[derive(Debug, Clone, PartialEq)]
pub struct SuiteConfig {
    /// The Monte Carlo seeds (each reseeds the noise and the random disturbances).
    pub seeds: Vec<u64>,
    /// The controllers; every controller of the registry by default.
    pub controllers: Vec<ControllerKind>,
    /// The run's seeds over all shards (`0..total_seeds`) and this shard, for the file.
    pub total_seeds: u64,
    /// This shard.
    pub shard: Shard,
    /// [`crate::sweep::model_fingerprint`] of the model, when known: recorded in the runs'
    /// file, so that a merge refuses shards of other models.
    pub model_fingerprint: Option<String>,
}

impl SuiteConfig {
    /// Only the controllers `names` (all of them when empty).
    ///
    /// # Errors
    /// An unknown controller name.
    pub fn with_controllers(mut self, names: &[String]) -> Result<Self, ExperimentsError> {
        if !names.is_empty() {
            self.controllers = names
                .iter()
                .map(|name| ControllerKind::by_name(name))
                .collect::<Result<_, _>>()?;
        }
        for (index, kind) in self.controllers.iter().enumerate() {
            if self.controllers[..index].contains(kind) {
                return Err(ExperimentsError::Parse {
                    what: "--controller",
                    text: kind.name().to_owned(),
                    reason: "is named twice".to_owned(),
                });
            }
        }
        Ok(self)
    }

    /// What a run of `cases` cases is, for the console: cases x controllers x seeds on the
    /// machine's threads.
    pub fn describe(&self, cases: usize) -> String {
        format!(
            "{cases} cases x {} controllers x {} seeds on {} threads",
            self.controllers.len(),
            self.seeds.len(),
            std::thread::available_parallelism().map_or(1, usize::from)
        )
    }

    /// Every controller on the seeds of `shard` among `0..seeds`.
    ///
    /// # Errors
    /// More than [`crate::sweep::MAX_SEEDS`] seeds.
    pub fn new(seeds: u64, shard: Shard) -> Result<Self, ExperimentsError> {
        Ok(Self {
            seeds: shard.seeds(seeds)?,
            controllers: ControllerKind::all().collect(),
            total_seeds: seeds,
            shard,
            model_fingerprint: None,
        })
    }

    /// Checks that the suite can run `cases` on `model`, before any run: at least one case,
    /// seed (in this shard) and controller, no two cases of one name, and a model that fits
    /// every case's loop (its sample time is the case's `run.control_dt`, the check every
    /// closed-loop run makes: a model that fits no case would give a table of errors).
    ///
    /// # Errors
    /// [`ExperimentsError::Parse`] for no cases, seeds or controllers or two cases of the
    /// same name; [`tracking::TrackingError::ModelMismatch`] after the first case the model
    /// does not fit.
    pub fn check(
        &self,
        cases: &[RobustnessCase],
        model: &dyn LiftedModel,
    ) -> Result<(), ExperimentsError> {
        let invalid = |text: String, reason: &str| ExperimentsError::Parse {
            what: "robustness suite",
            text,
            reason: reason.to_owned(),
        };
        if cases.is_empty() || self.seeds.is_empty() || self.controllers.is_empty() {
            return Err(invalid(
                format!(
                    "{} cases, {} seeds, {} controllers",
                    cases.len(),
                    self.seeds.len(),
                    self.controllers.len()
                ),
                "needs at least one case, seed and controller",
            ));
        }
        for (index, case) in cases.iter().enumerate() {
            if cases[..index].iter().any(|c| c.name() == case.name()) {
                return Err(invalid(case.name().to_owned(), "two cases of this name"));
            }
            tracking::compose::check_model_fits(&case.scenario, model)
                .step(|| format!("case {}", case.name()))?;
        }
        Ok(())
    }

    /// The same, recording `fingerprint` as the model's.
    pub fn with_model_fingerprint(mut self, fingerprint: String) -> Self {
        self.model_fingerprint = Some(fingerprint);
        self
    }
}

/// What one run measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    /// IAE of the lateral error, m s (NaN, written `null`, for a non-finite run).
    #[serde(deserialize_with = "nan_from_null")]
    pub iae: f64,
    /// Solves.
    pub solves: usize,
    /// Control steps.
    pub steps: usize,
    /// Total solve wall time, us.
    #[serde(deserialize_with = "nan_from_null")]
    pub solve_us_total: f64,
    /// Disturbance estimate accuracy, when an observer ran against a disturbance.
    pub observer_accuracy: Option<f64>,
    /// The same against the disturbance's output-equivalent effect
    /// (`tracking::metrics::RunMetrics::observer_accuracy_equivalent`).
    #[serde(default)]
    pub observer_accuracy_equivalent: Option<f64>,
    /// Share of the intervals between consecutive solves that equal the minimum gap sigma
    /// (event-triggered controllers only).
    pub min_gap_share: Option<f64>,
    /// Steps whose solve failed.
    pub failed_solves: usize,
    /// Fallbacks taken, by kind (`stored plan`, `local law`, `held command`,
    /// `compensation skipped`).
    pub fallbacks: BTreeMap<String, usize>,
    /// Steps with a non-finite pose, command, error, cost or estimate.
    pub non_finite_steps: usize,
    /// Problems the runner recorded (plant or observer errors).
    pub events: Vec<String>,
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum RunOutcome {
    /// The run completed (it may still hold failed solves or non-finite values).
    Completed(RunResult),
    /// The run could not be set up or the controller could not be built.
    Error {
        /// The error.
        message: String,
    },
    /// The run panicked (caught).
    Panicked {
        /// The panic's message.
        message: String,
    },
}

/// One run of the suite.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    /// Case name.
    pub case: String,
    /// Controller name.
    pub controller: String,
    /// Monte Carlo seed.
    pub seed: u64,
    /// What happened.
    pub outcome: RunOutcome,
}

fn fallback_kind(note: &str) -> &'static str {
    if note.contains("stored plan") {
        "stored plan"
    } else if note.contains("local law") {
        "local law"
    } else if note.contains("holding the previous command") {
        "held command"
    } else if note.contains("compensation skipped") {
        "compensation skipped"
    } else {
        "other"
    }
}

/// The measurements of one run log; `min_gap` is sigma for an event-triggered controller.
pub fn run_result(log: &RunLog, min_gap: Option<usize>) -> RunResult {
    let metrics = RunMetrics::from_log(log);
    let solved: Vec<usize> = log
        .records
        .iter()
        .filter(|r| r.solved)
        .map(|r| r.step)
        .collect();
    let min_gap_share = min_gap.and_then(|sigma| {
        let gaps: Vec<usize> = solved.windows(2).map(|w| w[1] - w[0]).collect();
        (!gaps.is_empty())
            .then(|| gaps.iter().filter(|&&g| g <= sigma).count() as f64 / gaps.len() as f64)
    });
    let mut fallbacks = BTreeMap::new();
    for note in log.records.iter().filter_map(|r| r.fallback.as_deref()) {
        for part in note.split("; input-side") {
            *fallbacks.entry(fallback_kind(part).to_owned()).or_insert(0) += 1;
        }
    }
    let non_finite_steps = log
        .records
        .iter()
        .filter(|r| {
            let values = [
                r.pose.x,
                r.pose.y,
                r.pose.yaw,
                r.measured.x,
                r.measured.y,
                r.measured.yaw,
                r.command.v,
                r.command.delta,
                r.lateral_error,
                r.heading_error,
                r.cost.unwrap_or(0.0),
            ];
            values.iter().any(|v| !v.is_finite())
                || r.d_hat.is_some_and(|d| d.iter().any(|v| !v.is_finite()))
        })
        .count();
    RunResult {
        iae: metrics.iae,
        solves: metrics.solves,
        steps: metrics.steps,
        solve_us_total: log
            .records
            .iter()
            .filter(|r| r.solved)
            .map(|r| r.solve_us)
            .sum(),
        observer_accuracy: metrics.observer_accuracy,
        observer_accuracy_equivalent: metrics.observer_accuracy_equivalent,
        min_gap_share,
        failed_solves: metrics.failed_solves,
        fallbacks,
        non_finite_steps,
        events: log.events.clone(),
    }
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "panic without a message".to_owned())
}

/// What one job of a suite runs: a controller on the case, or the baseline on the case's
/// undisturbed twin.
#[derive(Debug, Clone, Copy)]
enum Job {
    Case(ControllerKind),
    Undisturbed(ControllerKind),
}

impl Job {
    /// The controller name its runs are recorded under.
    fn label(self) -> &'static str {
        match self {
            Self::Case(kind) => kind.name(),
            Self::Undisturbed(_) => UNDISTURBED,
        }
    }
}

/// What a suite of `controllers` runs on `cases`, each on every seed: every controller on
/// every case, and the baseline on the undisturbed twin of each case that has one, where the
/// baseline runs.
fn jobs_of(cases: &[RobustnessCase], controllers: &[ControllerKind]) -> Vec<(usize, Job)> {
    let baseline = controllers.iter().find(|k| k.name() == BASELINE);
    (0..cases.len())
        .flat_map(|c| {
            let twin = baseline
                .filter(|_| undisturbed(&cases[c].scenario).is_some())
                .map(|&k| Job::Undisturbed(k));
            controllers
                .iter()
                .map(|&k| Job::Case(k))
                .chain(twin)
                .map(move |job| (c, job))
        })
        .collect()
}

/// The settings a shard's file records of its controllers ([`ShardSetup::settings`]).
fn settings_of(controllers: &[ControllerKind]) -> String {
    let names: Vec<&str> = controllers.iter().map(|k| k.name()).collect();
    format!("controllers {}", names.join(", "))
}

/// The controllers of [`settings_of`]'s text, `None` when it names none.
fn controllers_of(settings: &str) -> Option<Vec<ControllerKind>> {
    settings
        .strip_prefix("controllers ")?
        .split(", ")
        .map(|name| ControllerKind::by_name(name).ok())
        .collect()
}

/// One run, panics caught.
fn run_one(case: &RobustnessCase, job: Job, seed: u64, model: &Arc<dyn LiftedModel>) -> RunRecord {
    let (kind, base) = match job {
        Job::Case(kind) => (kind, Some(case.scenario.clone())),
        Job::Undisturbed(kind) => (kind, undisturbed(&case.scenario)),
    };
    let outcome = catch_unwind(AssertUnwindSafe(|| {
        let Some(base) = base else {
            return RunOutcome::Error {
                message: "the case has no disturbance or plant variation to remove".to_owned(),
            };
        };
        let scenario = seeded(&base, seed, 0.0, 0.0);
        let min_gap = kind
            .is_event_triggered()
            .then_some(scenario.controller.trigger.min_gap);
        match tracking::run_scenario(&scenario, kind, &scenario.controller, Arc::clone(model)) {
            Ok(log) => RunOutcome::Completed(run_result(&log, min_gap)),
            Err(error) => RunOutcome::Error {
                message: error.to_string(),
            },
        }
    }))
    .unwrap_or_else(|payload| RunOutcome::Panicked {
        message: panic_message(&*payload),
    });
    RunRecord {
        case: case.name().to_owned(),
        controller: job.label().to_owned(),
        seed,
        outcome,
    }
}

/// The raw runs of a suite (or of one shard), with the cases they ran.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SuiteRuns {
    /// The cases, in file order.
    pub cases: Vec<RobustnessCase>,
    /// Every run, sorted by case, controller and seed.
    pub runs: Vec<RunRecord>,
    /// Wall time of the run, s (summed over merged shards).
    #[serde(deserialize_with = "nan_from_null")]
    pub wall_seconds: f64,
    /// Threads rayon ran on.
    pub threads: usize,
    /// What the shard ran, when its model was known (merged runs keep the first shard's).
    #[serde(default)]
    pub setup: Option<ShardSetup>,
}

/// Runs every controller of `config` on every case for every seed, in parallel over all
/// (case, controller, seed) triples.
///
/// # Errors
/// [`SuiteConfig::check`]'s, before any run.
pub fn run_suite(
    cases: &[RobustnessCase],
    model: &Arc<dyn LiftedModel>,
    config: &SuiteConfig,
) -> Result<SuiteRuns, ExperimentsError> {
    config.check(cases, model.as_ref())?;
    let start = Instant::now();
    let jobs: Vec<(usize, Job, u64)> = jobs_of(cases, &config.controllers)
        .into_iter()
        .flat_map(|(c, job)| config.seeds.iter().map(move |&s| (c, job, s)))
        .collect();
    let runs: Vec<RunRecord> = jobs
        .par_iter()
        .map(|&(c, job, seed)| run_one(&cases[c], job, seed, model))
        .collect();
    let setup = config.model_fingerprint.as_ref().map(|model| ShardSetup {
        model: model.clone(),
        seeds: config.total_seeds,
        shard: config.shard,
        settings: settings_of(&config.controllers),
    });
    Ok(SuiteRuns {
        cases: cases.to_vec(),
        runs,
        wall_seconds: start.elapsed().as_secs_f64(),
        threads: rayon::current_num_threads(),
        setup,
    })
}

/// Merges shards of one suite (each with the file it came from): the runs of every shard,
/// each (case, controller, seed) once.
///
/// # Errors
/// [`ExperimentsError::NothingToMerge`] without shards; [`ExperimentsError::ShardMismatch`]
/// when the shards ran another model, seeds or controllers, one is given twice or missing,
/// a file does not hold exactly one run of each case and controller for each of its shard's
/// seeds, or holds a negative IAE; [`ExperimentsError::Parse`] when the shards ran different
/// cases.
pub fn merge_runs(parts: Vec<(PathBuf, SuiteRuns)>) -> Result<SuiteRuns, ExperimentsError> {
    check_shards(
        parts
            .iter()
            .map(|(path, part)| (path.as_path(), part.setup.as_ref())),
    )?;
    for (path, part) in &parts {
        // `check_shards` has refused a file without a setup.
        if let Some(setup) = &part.setup {
            check_shard_runs(path, setup, part)?;
        }
    }
    let mut parts = parts.into_iter().map(|(_, part)| part);
    let mut merged = parts.next().ok_or(ExperimentsError::NothingToMerge)?;
    // The merge is the whole run.
    if let Some(setup) = &mut merged.setup {
        setup.shard = Shard::ALL;
    }
    for part in parts {
        if part.cases != merged.cases {
            return Err(ExperimentsError::Parse {
                what: "robustness shard",
                text: format!("{} cases", part.cases.len()),
                reason: "ran other cases than the first shard".to_owned(),
            });
        }
        merged.runs.extend(part.runs);
        merged.wall_seconds += part.wall_seconds;
    }
    merged.runs.sort_by(|a, b| {
        (a.case.as_str(), a.controller.as_str(), a.seed).cmp(&(
            b.case.as_str(),
            b.controller.as_str(),
            b.seed,
        ))
    });
    // Each (case, controller, seed) is in one file once (checked above).
    Ok(merged)
}

/// Checks that a shard's file holds what its setup ran: for every case and controller (and
/// the undisturbed twins) one run for each of the shard's seeds, no other run, and no
/// negative IAE, as [`crate::sweep::merge`] checks a sweep's shards.
fn check_shard_runs(
    path: &Path,
    setup: &ShardSetup,
    part: &SuiteRuns,
) -> Result<(), ExperimentsError> {
    let mismatch = |reason: String| ExperimentsError::ShardMismatch {
        path: path.to_owned(),
        reason,
    };
    let controllers = controllers_of(&setup.settings).ok_or_else(|| {
        mismatch(format!(
            "its settings {:?} name no controllers of the registry",
            setup.settings
        ))
    })?;
    let mut series: BTreeMap<(&str, &str), Vec<u64>> = BTreeMap::new();
    for run in &part.runs {
        series
            .entry((run.case.as_str(), run.controller.as_str()))
            .or_default()
            .push(run.seed);
        if let RunOutcome::Completed(result) = &run.outcome {
            let what = format!("run of {} on {}", run.controller, run.case);
            check_iae(path, run.seed, &what, result.iae)?;
        }
    }
    for (c, job) in jobs_of(&part.cases, &controllers) {
        let (case, label) = (part.cases[c].name(), job.label());
        let seeds = series.remove(&(case, label)).unwrap_or_default();
        check_shard_seeds(path, setup, &format!("run of {label} on {case}"), seeds)?;
    }
    match series.into_iter().next() {
        Some(((case, controller), seeds)) => Err(mismatch(format!(
            "holds a run of {controller} on {case} (seed {}), which its setup does not run",
            seeds[0]
        ))),
        None => Ok(()),
    }
}

/// Failures of one case and controller over its seeds.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Failures {
    /// Runs that panicked.
    pub panics: usize,
    /// Runs that could not be set up.
    pub errors: usize,
    /// Runs with at least one non-finite value.
    pub non_finite_runs: usize,
    /// Runs the runner stopped early or recorded an event in.
    pub runs_with_events: usize,
    /// Failed solves over all seeds.
    pub failed_solves: usize,
    /// Fallbacks over all seeds, by kind.
    pub fallbacks: BTreeMap<String, usize>,
    /// The first message of each kind, for the reader.
    pub messages: Vec<String>,
}

impl Failures {
    /// True when no run failed and no value was non-finite (fallbacks alone are not failures;
    /// a failed solve is).
    pub fn none(&self) -> bool {
        self.panics == 0
            && self.errors == 0
            && self.non_finite_runs == 0
            && self.runs_with_events == 0
            && self.failed_solves == 0
    }
}

/// The summary of one case and controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaseSummary {
    /// Case name.
    pub case: String,
    /// Controller name.
    pub controller: String,
    /// The case's class.
    pub class: CaseClass,
    /// Whether it is a tuning case.
    pub tuning: bool,
    /// Seeds that completed (paired with a completed baseline run for the ratios).
    pub seeds: usize,
    /// Median IAE, m s (NaN, written `null`, when no seed completed).
    #[serde(deserialize_with = "nan_from_null")]
    pub iae_median: f64,
    /// Worst (largest) IAE, m s (NaN, written `null`, when no seed completed).
    #[serde(deserialize_with = "nan_from_null")]
    pub iae_worst: f64,
    /// Median over seeds of IAE / IAE of periodic MPC on the same seed.
    pub iae_ratio_median: Option<f64>,
    /// Largest per-seed IAE ratio.
    pub iae_ratio_worst: Option<f64>,
    /// Worst IAE over the seeds / periodic MPC's worst IAE over the seeds.
    pub worst_seed_ratio: Option<f64>,
    /// For a compensated controller, the median over seeds of its IAE / the IAE of the same
    /// controller without its compensation on the same seed ([`uncompensated_twin`]:
    /// `rbf-mpc` and `kf-mpc` against `mpc`, `rbf-apet-mpc` and `kf-apet-mpc` against
    /// `apet-mpc`): the harm or gain of the observer or estimator alone.
    #[serde(default)]
    pub twin_iae_ratio_median: Option<f64>,
    /// Median per-seed ratio of solves to periodic MPC's.
    pub solve_ratio_median: Option<f64>,
    /// Median per-seed ratio of total solve time to periodic MPC's.
    pub solve_time_ratio_median: Option<f64>,
    /// Median share of trigger intervals at the minimum gap (event-triggered controllers).
    pub min_gap_share_median: Option<f64>,
    /// Median disturbance-estimate accuracy (controllers with an observer, disturbed cases).
    pub accuracy_median: Option<f64>,
    /// Worst (smallest) accuracy.
    pub accuracy_worst: Option<f64>,
    /// Median accuracy against the output-equivalent effect of the disturbance.
    #[serde(default)]
    pub equivalent_accuracy_median: Option<f64>,
    /// Worst (smallest) of those.
    #[serde(default)]
    pub equivalent_accuracy_worst: Option<f64>,
    /// Failures.
    pub failures: Failures,
}

/// The controller that `name` is without its compensation: the uncompensated controller with
/// the same schedule (periodic or event-triggered); `None` for an uncompensated one.
pub fn uncompensated_twin(name: &str) -> Option<&'static str> {
    let kind = ControllerKind::by_name(name).ok()?;
    if !kind.compensates() {
        return None;
    }
    ControllerKind::all()
        .find(|k| !k.compensates() && k.is_event_triggered() == kind.is_event_triggered())
        .map(ControllerKind::name)
}

fn ratio(a: f64, b: f64) -> Option<f64> {
    (b > 0.0 && a.is_finite() && b.is_finite()).then(|| a / b)
}

fn median(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| quantile(values, 0.5))
}

fn largest(values: &[f64]) -> Option<f64> {
    values.iter().copied().reduce(f64::max)
}

/// The summaries of every case and controller of `runs`, in case order, controllers in
/// registry order.
pub fn summarize(runs: &SuiteRuns) -> Vec<CaseSummary> {
    let mut grouped: BTreeMap<(&str, &str), BTreeMap<u64, &RunOutcome>> = BTreeMap::new();
    for run in &runs.runs {
        grouped
            .entry((run.case.as_str(), run.controller.as_str()))
            .or_default()
            .insert(run.seed, &run.outcome);
    }
    let controllers: Vec<&str> = {
        let mut names: Vec<&str> = ControllerKind::all().map(ControllerKind::name).collect();
        for run in &runs.runs {
            if !names.contains(&run.controller.as_str()) {
                names.push(run.controller.as_str());
            }
        }
        names
    };
    let empty = BTreeMap::new();
    let mut out = Vec::new();
    for case in &runs.cases {
        let baseline = grouped.get(&(case.name(), BASELINE)).unwrap_or(&empty);
        for &controller in &controllers {
            let Some(seeds) = grouped.get(&(case.name(), controller)) else {
                continue;
            };
            let twin = uncompensated_twin(controller)
                .and_then(|twin| grouped.get(&(case.name(), twin)))
                .unwrap_or(&empty);
            let mut twin_ratios = Vec::new();
            let mut failures = Failures::default();
            let mut iae = Vec::new();
            let mut baseline_iae = Vec::new();
            let (mut iae_ratios, mut solve_ratios, mut time_ratios) =
                (Vec::new(), Vec::new(), Vec::new());
            let (mut gap_shares, mut accuracies) = (Vec::new(), Vec::new());
            let mut equivalent_accuracies = Vec::new();
            for (seed, outcome) in seeds {
                let result = match outcome {
                    RunOutcome::Completed(result) => result,
                    RunOutcome::Error { message } => {
                        failures.errors += 1;
                        failures.messages.push(format!("seed {seed}: {message}"));
                        continue;
                    }
                    RunOutcome::Panicked { message } => {
                        failures.panics += 1;
                        failures
                            .messages
                            .push(format!("seed {seed}: panic: {message}"));
                        continue;
                    }
                };
                failures.failed_solves += result.failed_solves;
                failures.non_finite_runs += usize::from(result.non_finite_steps > 0);
                if !result.events.is_empty() {
                    failures.runs_with_events += 1;
                    failures
                        .messages
                        .push(format!("seed {seed}: {}", result.events[0]));
                }
                for (kind, count) in &result.fallbacks {
                    *failures.fallbacks.entry(kind.clone()).or_insert(0) += count;
                }
                iae.push(result.iae);
                gap_shares.extend(result.min_gap_share);
                accuracies.extend(result.observer_accuracy);
                equivalent_accuracies.extend(result.observer_accuracy_equivalent);
                if let Some(RunOutcome::Completed(twin)) = twin.get(seed) {
                    twin_ratios.extend(ratio(result.iae, twin.iae));
                }
                if let Some(RunOutcome::Completed(base)) = baseline.get(seed) {
                    baseline_iae.push(base.iae);
                    iae_ratios.extend(ratio(result.iae, base.iae));
                    solve_ratios.extend(ratio(result.solves as f64, base.solves as f64));
                    time_ratios.extend(ratio(result.solve_us_total, base.solve_us_total));
                }
            }
            failures.messages.truncate(5);
            out.push(CaseSummary {
                case: case.name().to_owned(),
                controller: controller.to_owned(),
                class: case.case.class,
                tuning: case.case.tuning,
                seeds: iae.len(),
                iae_median: median(&iae).unwrap_or(f64::NAN),
                iae_worst: largest(&iae).unwrap_or(f64::NAN),
                iae_ratio_median: median(&iae_ratios),
                iae_ratio_worst: largest(&iae_ratios),
                worst_seed_ratio: largest(&iae)
                    .zip(largest(&baseline_iae))
                    .and_then(|(a, b)| ratio(a, b)),
                twin_iae_ratio_median: median(&twin_ratios),
                solve_ratio_median: median(&solve_ratios),
                solve_time_ratio_median: median(&time_ratios),
                min_gap_share_median: median(&gap_shares),
                accuracy_median: median(&accuracies),
                accuracy_worst: accuracies.iter().copied().reduce(f64::min),
                equivalent_accuracy_median: median(&equivalent_accuracies),
                equivalent_accuracy_worst: equivalent_accuracies.iter().copied().reduce(f64::min),
                failures,
            });
        }
    }
    out
}

/// One of the targets, checked on the held-out cases.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetCheck {
    /// The target, in words.
    pub target: String,
    /// (case, controller) pairs it applies to.
    pub applies: usize,
    /// Pairs where it holds.
    pub holds: usize,
    /// The pairs where it does not, with the value.
    pub misses: Vec<String>,
}

fn check(
    target: &str,
    summaries: &[&CaseSummary],
    applies: impl Fn(&CaseSummary) -> bool,
    value: impl Fn(&CaseSummary) -> Option<f64>,
    holds: impl Fn(f64) -> bool,
) -> TargetCheck {
    check_with_context(target, summaries, applies, value, holds, |_| String::new())
}

/// [`check`], each miss followed by `context` of its summary.
fn check_with_context(
    target: &str,
    summaries: &[&CaseSummary],
    applies: impl Fn(&CaseSummary) -> bool,
    value: impl Fn(&CaseSummary) -> Option<f64>,
    holds: impl Fn(f64) -> bool,
    context: impl Fn(&CaseSummary) -> String,
) -> TargetCheck {
    let mut result = TargetCheck {
        target: target.to_owned(),
        applies: 0,
        holds: 0,
        misses: Vec::new(),
    };
    for summary in summaries.iter().filter(|s| applies(s)) {
        result.applies += 1;
        match value(summary) {
            Some(v) if holds(v) => result.holds += 1,
            Some(v) => result.misses.push(format!(
                "{} {} {v:.3}{}",
                summary.controller,
                summary.case,
                context(summary)
            )),
            None => result.misses.push(format!(
                "{} {} n/a{}",
                summary.controller,
                summary.case,
                context(summary)
            )),
        }
    }
    result
}

fn is_apet(name: &str) -> bool {
    ControllerKind::by_name(name).is_ok_and(|kind| kind.is_event_triggered() && !kind.compensates())
}

fn is_compensated(name: &str) -> bool {
    ControllerKind::by_name(name).is_ok_and(ControllerKind::compensates)
}

/// The targets on the held-out cases of `summaries` (`cases` gives the noise level
/// and which disturbances are slow).
pub fn check_targets(cases: &[RobustnessCase], summaries: &[CaseSummary]) -> Vec<TargetCheck> {
    let held_out: Vec<&CaseSummary> = summaries.iter().filter(|s| !s.tuning).collect();
    let case_of = |name: &str| cases.iter().find(|c| c.name() == name);
    let noisy = |s: &CaseSummary| case_of(&s.case).is_some_and(|c| c.position_noise() > 0.0);
    let unperturbed = |s: &CaseSummary| matches!(s.class, CaseClass::Nominal | CaseClass::Noise);
    let mut checks = vec![
        check(
            "APET-MPC: at most 0.5 x periodic MPC's solves (median)",
            &held_out,
            |s| is_apet(&s.controller),
            |s| s.solve_ratio_median,
            |v| v <= 0.5,
        ),
        check(
            "APET-MPC: IAE at most 1.10 x periodic MPC's (median ratio)",
            &held_out,
            |s| is_apet(&s.controller),
            |s| s.iae_ratio_median,
            |v| v <= 1.10,
        ),
        check(
            "event-triggered, noisy cases: under half the intervals at the minimum gap",
            &held_out,
            |s| {
                ControllerKind::by_name(&s.controller).is_ok_and(ControllerKind::is_event_triggered)
                    && noisy(s)
            },
            |s| s.min_gap_share_median,
            |v| v < 0.5,
        ),
        check(
            "compensated, nominal and noise-only: IAE at most 1.05 x (median ratio)",
            &held_out,
            |s| is_compensated(&s.controller) && unperturbed(s),
            |s| s.iae_ratio_median,
            |v| v <= 1.05,
        ),
        check(
            "compensated, nominal and noise-only: IAE at most 1.05 x the same controller \
             without its compensation (median ratio; the observer or estimator does no harm)",
            &held_out,
            |s| is_compensated(&s.controller) && unperturbed(s),
            |s| s.twin_iae_ratio_median,
            |v| v <= 1.05,
        ),
        check_with_context(
            "compensated, disturbed and varied: IAE at most 0.8 x (median ratio; in brackets \
             periodic MPC's on the undisturbed twin, where it ran)",
            &held_out,
            |s| is_compensated(&s.controller) && !unperturbed(s),
            |s| s.iae_ratio_median,
            |v| v <= 0.8,
            |s| {
                summaries
                    .iter()
                    .find(|u| u.case == s.case && u.controller == UNDISTURBED)
                    .and_then(|u| u.iae_ratio_median)
                    .map_or_else(String::new, |r| format!(" ({r:.3})"))
            },
        ),
        check(
            "compensated: worst seed at most 1.1 x periodic MPC's worst seed",
            &held_out,
            |s| is_compensated(&s.controller),
            |s| s.worst_seed_ratio,
            |v| v <= 1.1,
        ),
    ];
    // Accuracy: the better estimator per slow disturbed case, against either truth.
    type Accuracy = fn(&CaseSummary) -> Option<f64>;
    let truths: [(&str, Accuracy); 2] = [
        ("one-step effect", |s| s.accuracy_median),
        ("output-equivalent effect", |s| s.equivalent_accuracy_median),
    ];
    for ((label, noise_ok, bound), (truth, accuracy_of)) in [
        (
            "noise-free",
            &(|n: f64| n == 0.0) as &dyn Fn(f64) -> bool,
            0.85,
        ),
        ("noise up to 2 cm", &(|n: f64| n > 0.0 && n <= 0.02), 0.60),
    ]
    .into_iter()
    .flat_map(|bound| truths.map(|truth| (bound, truth)))
    {
        let mut result = TargetCheck {
            target: format!(
                "better estimator's accuracy at least {:.0} % on slow disturbances, {label} \
                 (truth: the {truth})",
                bound * 100.0
            ),
            applies: 0,
            holds: 0,
            misses: Vec::new(),
        };
        for case in cases
            .iter()
            .filter(|c| !c.case.tuning && c.case.slow_disturbance && noise_ok(c.position_noise()))
        {
            result.applies += 1;
            let best = held_out
                .iter()
                .filter(|s| s.case == case.name())
                .filter_map(|s| accuracy_of(s))
                .reduce(f64::max);
            match best {
                Some(v) if v >= bound => result.holds += 1,
                Some(v) => result
                    .misses
                    .push(format!("{} {:.1} %", case.name(), v * 100.0)),
                None => result.misses.push(format!("{} n/a", case.name())),
            }
        }
        checks.push(result);
    }
    let all: Vec<&CaseSummary> = summaries.iter().collect();
    checks.push(check(
        "zero panics, errors, non-finite values, early stops and failed solves (all cases)",
        &all,
        |_| true,
        |s| Some(if s.failures.none() { 0.0 } else { 1.0 }),
        |v| v == 0.0,
    ));
    checks
}

/// A suite's results: the summaries, the target checks and how long it took.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobustnessReport {
    /// Seeds per case and controller.
    pub seeds: usize,
    /// Wall time of the runs, s.
    #[serde(deserialize_with = "nan_from_null")]
    pub wall_seconds: f64,
    /// Threads.
    pub threads: usize,
    /// Per case and controller.
    pub summaries: Vec<CaseSummary>,
    /// The targets on the held-out cases.
    pub targets: Vec<TargetCheck>,
    /// The cases that do not start on the path at the reference speed, in file order
    /// (`None` in a file written before they were recorded).
    #[serde(default)]
    pub off_path_starts: Option<Vec<OffPathStart>>,
}

/// A case whose run starts away from its reference: where, and how fast.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OffPathStart {
    /// The case.
    pub case: String,
    /// Distance from the initial pose to the reference's first point, m.
    pub offset: f64,
    /// Initial speed minus the reference speed, m/s.
    pub speed_difference: f64,
}

/// How far each case starts from its path and its speed, for the cases that do not start on
/// it (more than 1 cm, a sensor's noise, or 1 cm/s off: the double shift's reference begins 2 mm
/// from its straight's start).
fn off_path_starts(cases: &[RobustnessCase]) -> Vec<OffPathStart> {
    cases
        .iter()
        .filter_map(|case| {
            let scenario = &case.scenario;
            let reference = scenario
                .reference
                .build(scenario.plant.preset.wheelbase())
                .ok()?;
            let first = reference.sample(0.0).pose;
            let start = scenario.initial_pose();
            let offset = (start.x - first.x).hypot(start.y - first.y);
            let speed_difference =
                scenario.initial_speed() - tracking::scenario::reference_speed(&scenario.reference);
            (offset > 1e-2 || speed_difference.abs() > 1e-2).then(|| OffPathStart {
                case: case.name().to_owned(),
                offset,
                speed_difference,
            })
        })
        .collect()
}

/// Summarises `runs` and checks the targets.
pub fn report(runs: &SuiteRuns) -> RobustnessReport {
    let summaries = summarize(runs);
    let mut seeds: Vec<u64> = runs.runs.iter().map(|r| r.seed).collect();
    seeds.sort_unstable();
    seeds.dedup();
    RobustnessReport {
        seeds: seeds.len(),
        wall_seconds: runs.wall_seconds,
        threads: runs.threads,
        targets: check_targets(&runs.cases, &summaries),
        summaries,
        off_path_starts: Some(off_path_starts(&runs.cases)),
    }
}

fn cell(value: Option<f64>, digits: usize) -> String {
    value.map_or_else(|| "n/a".to_owned(), |v| format!("{v:.digits$}"))
}

fn percent(value: Option<f64>) -> String {
    value.map_or_else(|| "n/a".to_owned(), |v| format!("{:.1} %", v * 100.0))
}

fn failures_cell(failures: &Failures) -> String {
    let mut parts = Vec::new();
    for (name, count) in [
        ("panics", failures.panics),
        ("errors", failures.errors),
        ("non-finite runs", failures.non_finite_runs),
        ("runs with events", failures.runs_with_events),
        ("failed solves", failures.failed_solves),
    ] {
        if count > 0 {
            parts.push(format!("{count} {name}"));
        }
    }
    if !failures.fallbacks.is_empty() {
        let fallbacks: Vec<String> = failures
            .fallbacks
            .iter()
            .map(|(kind, count)| format!("{count} {kind}"))
            .collect();
        parts.push(format!("fallbacks: {}", fallbacks.join(", ")));
    }
    if parts.is_empty() {
        "none".to_owned()
    } else {
        parts.join("; ")
    }
}

fn table(out: &mut String, summaries: &[&CaseSummary]) {
    out.push_str(
        "| case | class | controller | IAE median | IAE ratio median | IAE ratio worst | worst-seed ratio | IAE ratio to uncompensated | solves ratio | solve-time ratio | at min gap | accuracy median (worst) | equivalent accuracy median (worst) | failures |\n\
         |---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|\n",
    );
    for s in summaries {
        let accuracy = |median: Option<f64>, worst: Option<f64>| match (median, worst) {
            (Some(m), Some(w)) => format!("{:.1} % ({:.1} %)", m * 100.0, w * 100.0),
            _ => "n/a".to_owned(),
        };
        let _ = writeln!(
            out,
            "| {} | {} | {} | {:.3} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            s.case,
            s.class.name(),
            s.controller,
            s.iae_median,
            cell(s.iae_ratio_median, 3),
            cell(s.iae_ratio_worst, 3),
            cell(s.worst_seed_ratio, 3),
            cell(s.twin_iae_ratio_median, 3),
            cell(s.solve_ratio_median, 3),
            cell(s.solve_time_ratio_median, 3),
            percent(s.min_gap_share_median),
            accuracy(s.accuracy_median, s.accuracy_worst),
            accuracy(s.equivalent_accuracy_median, s.equivalent_accuracy_worst),
            failures_cell(&s.failures),
        );
    }
}

/// The full report as Markdown: the held-out table, the tuning table, the targets.
pub fn markdown(report: &RobustnessReport) -> String {
    let mut out = format!(
        "Robustness suite: {} seeds per case and controller, ratios to periodic MPC paired by \
         seed; {:.1} s of wall time on {} threads. A seed reseeds the pose noise and the \
         band-limited disturbances: a case with neither is deterministic, so its median and \
         worst agree. IAE in m s; \"at min gap\" is the median share of trigger intervals \
         equal to sigma. `{UNDISTURBED}` is periodic MPC on the case with its disturbance and \
         plant variation removed (noise and seeds kept): its IAE ratio is about what removing \
         the disturbance's whole effect would reach. {}\n\n",
        report.seeds,
        report.wall_seconds,
        report.threads,
        starts_sentence(report.off_path_starts.as_deref())
    );
    let held_out: Vec<&CaseSummary> = report.summaries.iter().filter(|s| !s.tuning).collect();
    let tuning: Vec<&CaseSummary> = report.summaries.iter().filter(|s| s.tuning).collect();
    out.push_str("### Held-out cases (the targets are checked here)\n\n");
    table(&mut out, &held_out);
    out.push_str("\n### Tuning cases (settings may be chosen on these)\n\n");
    table(&mut out, &tuning);
    out.push_str(
        "\n### Targets on the held-out cases\n\n| target | holds | misses |\n|---|---:|---|\n",
    );
    for target in &report.targets {
        let _ = writeln!(
            out,
            "| {} | {} of {} | {} |",
            target.target,
            target.holds,
            target.applies,
            if target.misses.is_empty() {
                "none".to_owned()
            } else {
                target.misses.join(", ")
            }
        );
    }
    out
}

/// The figure: the median IAE ratio to periodic MPC per case (markers), one series per
/// controller, with the worst seed's ratio dashed, and the line 1.
pub fn figure(report: &RobustnessReport) -> Figure {
    let mut cases: Vec<&str> = Vec::new();
    for s in &report.summaries {
        if !cases.contains(&s.case.as_str()) {
            cases.push(&s.case);
        }
    }
    let index = |name: &str| cases.iter().position(|c| *c == name).unwrap_or(0) as f64;
    let mut median_panel = Panel::new(
        "median IAE ratio to periodic MPC (paired by seed)",
        "case (numbered as in the table)",
        "IAE / IAE of mpc",
    );
    let mut worst_panel = Panel::new(
        "worst seed: largest IAE / mpc's largest IAE",
        "case (numbered as in the table)",
        "ratio",
    );
    let mut controllers: Vec<&str> = Vec::new();
    for s in &report.summaries {
        if s.controller != BASELINE && !controllers.contains(&s.controller.as_str()) {
            controllers.push(&s.controller);
        }
    }
    for controller in &controllers {
        let of = |f: &dyn Fn(&CaseSummary) -> Option<f64>| -> Vec<(f64, f64)> {
            report
                .summaries
                .iter()
                .filter(|s| s.controller == *controller)
                .filter_map(|s| f(s).map(|v| (index(&s.case), v)))
                .collect()
        };
        median_panel =
            median_panel.with_series(Series::markers(*controller, of(&|s| s.iae_ratio_median)));
        worst_panel =
            worst_panel.with_series(Series::markers(*controller, of(&|s| s.worst_seed_ratio)));
    }
    let one = vec![(0.0, 1.0), ((cases.len().max(1) - 1) as f64, 1.0)];
    median_panel = median_panel.with_series(Series::dashed("periodic MPC", one.clone()));
    worst_panel = worst_panel.with_series(Series::dashed("periodic MPC", one));
    let title = format!(
        "Robustness suite, {} seeds; cases: {}",
        report.seeds,
        cases
            .iter()
            .enumerate()
            .map(|(i, c)| format!("{i} {c}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    Figure::grid(title, 1, vec![median_panel, worst_panel])
}

/// Where the cases start: on the path at the reference speed, but for the ones named; nothing
/// when the report does not know (a file written before the starts were recorded).
pub fn starts_sentence(off_path: Option<&[OffPathStart]>) -> String {
    let Some(off_path) = off_path else {
        return String::new();
    };
    if off_path.is_empty() {
        return "Every case starts on its path at the reference speed.".to_owned();
    }
    let named: Vec<String> = off_path
        .iter()
        .map(|s| {
            let speed = if s.speed_difference.abs() > 1e-2 {
                format!(", {:+.2} m/s from the reference speed", s.speed_difference)
            } else {
                String::new()
            };
            format!("{} {:.2} m from its path{speed}", s.case, s.offset)
        })
        .collect();
    format!(
        "Cases start on the path at the reference speed, except {}.",
        named.join(", ")
    )
}

/// The section of `REPORT.md`: a small run's held-out table and targets, with its size.
pub fn report_section(report: &RobustnessReport) -> String {
    let mut out = String::from("## Robustness\n\n");
    let _ = writeln!(
        out,
        "A small run of the robustness suite (`cargo xtask robustness` runs it in full): {} \
         seeds per case and controller, {:.1} s on {} threads. Ratios are to periodic MPC on \
         the same seed; `{UNDISTURBED}` is periodic MPC with the case's disturbance and plant \
         variation removed. {}\n",
        report.seeds,
        report.wall_seconds,
        report.threads,
        starts_sentence(report.off_path_starts.as_deref())
    );
    let held_out: Vec<&CaseSummary> = report.summaries.iter().filter(|s| !s.tuning).collect();
    table(&mut out, &held_out);
    out.push_str("\n| target | holds |\n|---|---:|\n");
    for target in &report.targets {
        let _ = writeln!(
            out,
            "| {} | {} of {} |",
            target.target, target.holds, target.applies
        );
    }
    out
}

/// The small run the reproduction includes: the held-out cases named in `names` (all
/// held-out cases when empty), `seeds` seeds, every controller.
///
/// # Errors
/// As [`run_suite`].
pub fn small_run(
    cases: &[RobustnessCase],
    names: &[&str],
    seeds: u64,
    model: &Arc<dyn LiftedModel>,
) -> Result<RobustnessReport, ExperimentsError> {
    let chosen: Vec<RobustnessCase> = cases
        .iter()
        .filter(|c| !c.case.tuning && (names.is_empty() || names.contains(&c.name())))
        .cloned()
        .collect();
    let runs = run_suite(&chosen, model, &SuiteConfig::new(seeds, Shard::ALL)?)?;
    Ok(report(&runs))
}

#[cfg(test)]
mod tests {

    #[test]
    fn the_suite_runs_the_controllers_named() {
        let all = SuiteConfig::new(4, Shard::ALL).expect("4 seeds");
        assert_eq!(all.controllers.len(), ControllerKind::all().count());
        let same = all.clone().with_controllers(&[]).expect("no names: all");
        assert_eq!(same.controllers.len(), all.controllers.len());
        let one = all
            .clone()
            .with_controllers(&["apet-mpc".to_owned()])
            .expect("a known name");
        assert_eq!(one.controllers.len(), 1);
        assert_eq!(one.controllers[0].name(), "apet-mpc");
        assert!(
            one.describe(3)
                .starts_with("3 cases x 1 controllers x 4 seeds on ")
        );
        assert!(
            all.clone()
                .with_controllers(&["mpc".to_owned(), "mpc".to_owned()])
                .is_err_and(|error| error.to_string().contains("twice"))
        );
        assert!(all.with_controllers(&["pid".to_owned()]).is_err());
    }

    use super::*;

    fn completed(iae: f64, solves: usize, accuracy: Option<f64>) -> RunOutcome {
        RunOutcome::Completed(RunResult {
            iae,
            solves,
            steps: 301,
            solve_us_total: solves as f64 * 100.0,
            observer_accuracy: accuracy,
            // A second truth scored apart from the first: half of it here.
            observer_accuracy_equivalent: accuracy.map(|a| a / 2.0),
            min_gap_share: None,
            failed_solves: 0,
            fallbacks: BTreeMap::new(),
            non_finite_steps: 0,
            events: Vec::new(),
        })
    }

    #[test]
    fn the_suite_names_the_cases_that_start_off_their_path() {
        let folder =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/scenarios/robustness");
        let cases = read_case_folder(&folder).expect("the shipped suite");
        let off = off_path_starts(&cases);
        // The paper's line y = 5 is started at the origin (5 m off); every other case on its
        // path at its speed (the double shift starts on its first straight, y = 0).
        assert_eq!(off.len(), 1, "{off:?}");
        assert_eq!(off[0].case, "paper_line");
        assert!((off[0].offset - 5.0).abs() < 1e-9, "{off:?}");
        assert!(off[0].speed_difference.abs() < 1e-9, "{off:?}");
        let sentence = starts_sentence(Some(&off));
        assert!(
            sentence.contains("except paper_line 5.00 m from its path"),
            "{sentence}"
        );
        assert_eq!(
            starts_sentence(Some(&[])),
            "Every case starts on its path at the reference speed."
        );
    }

    fn case(name: &str, class: CaseClass, tuning: bool) -> RobustnessCase {
        let text = format!(
            "[case]\nclass = \"{}\"\ntuning = {tuning}\n[scenario]\nname = \"{name}\"\n",
            class.name()
        );
        parse_case(name, &text).unwrap()
    }

    #[test]
    fn ratios_are_paired_by_seed() {
        let cases = vec![case("a", CaseClass::Disturbed, false)];
        let record = |controller: &str, seed, outcome| RunRecord {
            case: "a".to_owned(),
            controller: controller.to_owned(),
            seed,
            outcome,
        };
        // Seed 0: mpc 2, rbf-mpc 1 (ratio 0.5); seed 1: mpc 4, rbf-mpc 3 (0.75);
        // seed 2: mpc 1, rbf-mpc 1.2 (1.2). Unpaired, the mean ratio would be 5.2 / 7.
        let runs = SuiteRuns {
            cases: cases.clone(),
            runs: vec![
                record("mpc", 0, completed(2.0, 301, None)),
                record("mpc", 1, completed(4.0, 301, None)),
                record("mpc", 2, completed(1.0, 301, None)),
                record("rbf-mpc", 0, completed(1.0, 301, Some(0.9))),
                record("rbf-mpc", 1, completed(3.0, 301, Some(0.7))),
                record("rbf-mpc", 2, completed(1.2, 301, Some(0.8))),
                record(
                    "rbf-mpc",
                    3,
                    RunOutcome::Panicked {
                        message: "boom".to_owned(),
                    },
                ),
            ],
            wall_seconds: 1.0,
            threads: 1,
            setup: None,
        };
        let summaries = summarize(&runs);
        let rbf = summaries
            .iter()
            .find(|s| s.controller == "rbf-mpc")
            .unwrap();
        assert_eq!(rbf.iae_ratio_median, Some(0.75));
        assert_eq!(rbf.iae_ratio_worst, Some(1.2));
        assert_eq!(rbf.worst_seed_ratio, Some(0.75));
        assert_eq!(rbf.accuracy_median, Some(0.8));
        assert_eq!(rbf.accuracy_worst, Some(0.7));
        assert_eq!(rbf.equivalent_accuracy_median, Some(0.4));
        assert_eq!(rbf.equivalent_accuracy_worst, Some(0.35));
        assert_eq!(rbf.failures.panics, 1);
        assert_eq!(rbf.seeds, 3);
        let targets = check_targets(&cases, &summaries);
        let disturbed = targets
            .iter()
            .find(|t| t.target.contains("at most 0.8 x"))
            .unwrap();
        // 0.75 <= 0.8 holds.
        assert_eq!((disturbed.applies, disturbed.holds), (1, 1));
        let failures = targets.last().unwrap();
        assert_eq!(failures.applies, 2);
        assert_eq!(failures.holds, 1);
    }

    #[test]
    fn compensated_controllers_are_paired_with_their_uncompensated_twin() {
        assert_eq!(uncompensated_twin("rbf-mpc"), Some("mpc"));
        assert_eq!(uncompensated_twin("kf-mpc"), Some("mpc"));
        assert_eq!(uncompensated_twin("rbf-apet-mpc"), Some("apet-mpc"));
        assert_eq!(uncompensated_twin("kf-apet-mpc"), Some("apet-mpc"));
        assert_eq!(uncompensated_twin("apet-mpc"), None);
        assert_eq!(uncompensated_twin("pid"), None);
        let cases = vec![case("n", CaseClass::Nominal, false)];
        let record = |controller: &str, seed, iae| RunRecord {
            case: "n".to_owned(),
            controller: controller.to_owned(),
            seed,
            outcome: completed(iae, 100, None),
        };
        // apet-mpc is 1.1 x mpc on both seeds; rbf-apet-mpc 1.12 x and 1.155 x mpc, so
        // 1.12 / 1.1 and 1.155 / 1.1 = 1.018 and 1.05 x its twin apet-mpc (median 1.034).
        let runs = SuiteRuns {
            cases: cases.clone(),
            runs: vec![
                record("mpc", 0, 1.0),
                record("mpc", 1, 2.0),
                record("apet-mpc", 0, 1.1),
                record("apet-mpc", 1, 2.2),
                record("rbf-apet-mpc", 0, 1.12),
                record("rbf-apet-mpc", 1, 2.31),
            ],
            wall_seconds: 1.0,
            threads: 1,
            setup: None,
        };
        let summaries = summarize(&runs);
        let of = |name: &str| summaries.iter().find(|s| s.controller == name).unwrap();
        let rbf = of("rbf-apet-mpc");
        let expected = 0.5 * (1.12 / 1.1 + 2.31 / 2.2);
        assert!((rbf.twin_iae_ratio_median.unwrap() - expected).abs() < 1e-12);
        assert!((rbf.iae_ratio_median.unwrap() - 0.5 * (1.12 + 1.155)).abs() < 1e-12);
        assert_eq!(of("apet-mpc").twin_iae_ratio_median, None);
        let targets = check_targets(&cases, &summaries);
        let against_mpc = targets
            .iter()
            .find(|t| {
                t.target
                    .starts_with("compensated, nominal and noise-only: IAE at most 1.05 x (median")
            })
            .unwrap();
        let against_twin = targets
            .iter()
            .find(|t| t.target.contains("without its compensation"))
            .unwrap();
        // 1.1375 x periodic MPC misses; 1.034 x its twin holds.
        assert_eq!((against_mpc.applies, against_mpc.holds), (1, 0));
        assert_eq!((against_twin.applies, against_twin.holds), (1, 1));
    }

    /// A case on the line with 2 cm of noise, and with an 800 N side-wind step at 1 s when
    /// `wind`.
    fn line_case(name: &str, wind: bool) -> RobustnessCase {
        let wind = if wind {
            "[[scenario.plant.disturbance.terms]]\nchannel = \"lateral_force\"\nkind = \"step\"\n\
             t0 = 1.0\nvalue = 800.0\n"
        } else {
            ""
        };
        let text = format!(
            "[case]\nclass = \"disturbed\"\n[scenario]\nname = \"{name}\"\n\
             [scenario.plant]\npreset = \"car\"\n{wind}\
             [scenario.plant.noise]\nstd_dev = [0.02, 0.02, 0.003]\nseed = 7\n\
             [scenario.reference]\nkind = \"line\"\nstart = [0.0, 0.0]\nheading = 0.0\n\
             speed = 5.0\n[scenario.run]\nduration = 4.0\ncontrol_dt = 0.1\n\
             initial_pose = [0.0, 0.0, 0.0]\n"
        );
        parse_case(name, &text).unwrap()
    }

    #[test]
    fn the_undisturbed_twin_drops_the_disturbance_and_keeps_the_noise() {
        let windy = line_case("windy", true);
        let calm = line_case("calm", false);
        assert!(undisturbed(&calm.scenario).is_none());
        let twin = undisturbed(&windy.scenario).unwrap();
        assert!(twin.plant.disturbance.terms.is_empty());
        assert_eq!(twin.plant.noise, windy.scenario.plant.noise);
        let mut varied = calm.scenario.clone();
        varied.plant.variation.mass_factor = 1.25;
        let twin = undisturbed(&varied).unwrap();
        assert!(twin.plant.variation.is_none());
    }

    #[test]
    fn the_baseline_on_the_undisturbed_twin_runs_as_the_case_without_its_disturbance() {
        let model: Arc<dyn LiftedModel> = Arc::new(
            crate::models::load_model(
                &Path::new(env!("CARGO_MANIFEST_DIR"))
                    .join("../..")
                    .join(crate::fixtures::CONTROL_MODEL_PATH),
            )
            .unwrap(),
        );
        let cases = vec![line_case("windy", true), line_case("calm", false)];
        let config = SuiteConfig::new(2, Shard::ALL)
            .unwrap()
            .with_controllers(&[BASELINE.to_owned()])
            .unwrap();
        let runs = run_suite(&cases, &model, &config).unwrap();
        let iae = |case: &str, controller: &str, seed: u64| {
            let run = runs
                .runs
                .iter()
                .find(|r| r.case == case && r.controller == controller && r.seed == seed)
                .unwrap_or_else(|| panic!("{controller} on {case}, seed {seed}"));
            match &run.outcome {
                RunOutcome::Completed(result) => result.iae,
                other => panic!("{other:?}"),
            }
        };
        // Only the case with a disturbance has a twin: 2 x 2 baseline runs and 2 twin runs.
        assert_eq!(runs.runs.len(), 6);
        assert!(
            runs.runs
                .iter()
                .all(|r| r.case == "windy" || r.controller == BASELINE)
        );
        for seed in 0..2 {
            // The same noise, path and controller without the wind: the same run to the bit.
            assert_eq!(iae("windy", UNDISTURBED, seed), iae("calm", BASELINE, seed));
            assert!(iae("windy", BASELINE, seed) > 1.5 * iae("calm", BASELINE, seed));
        }
        let summaries = summarize(&runs);
        let twin = summaries
            .iter()
            .find(|s| s.case == "windy" && s.controller == UNDISTURBED)
            .unwrap();
        assert!(twin.iae_ratio_median.unwrap() < 1.0 / 1.5);
    }

    fn control_model() -> Arc<dyn LiftedModel> {
        Arc::new(
            crate::models::load_model(
                &Path::new(env!("CARGO_MANIFEST_DIR"))
                    .join("../..")
                    .join(crate::fixtures::CONTROL_MODEL_PATH),
            )
            .unwrap(),
        )
    }

    #[test]
    fn a_model_that_cannot_run_a_case_is_refused_before_any_run() {
        let model = control_model();
        let mut slow = line_case("slow", false);
        slow.scenario.run.control_dt = 0.2;
        let cases = vec![line_case("calm", false), slow];
        let config = SuiteConfig::new(1, Shard::ALL)
            .unwrap()
            .with_controllers(&[BASELINE.to_owned()])
            .unwrap();
        let expected = "case slow: the model does not fit the loop: model sample time 0.1 s \
                        differs from the scenario's run.control_dt 0.2 s";
        let error = config.check(&cases, model.as_ref()).unwrap_err();
        assert_eq!(error.to_string(), expected);
        // The suite refuses it too, with no runs: not a table of errors.
        let error = run_suite(&cases, &model, &config).unwrap_err();
        assert_eq!(error.to_string(), expected);
        assert!(config.check(&cases[..1], model.as_ref()).is_ok());
        // Too many seeds are refused before a seed is listed.
        let error = SuiteConfig::new(u64::MAX, Shard::ALL).unwrap_err();
        assert!(
            error
                .to_string()
                .starts_with("--seeds must be at most 1000000"),
            "{error}"
        );
    }

    fn shard_runs(cases: &[RobustnessCase], index: u64, runs: Vec<RunRecord>) -> SuiteRuns {
        SuiteRuns {
            cases: cases.to_vec(),
            runs,
            wall_seconds: 1.0,
            threads: 1,
            setup: Some(ShardSetup {
                model: "m".to_owned(),
                seeds: 4,
                shard: Shard { index, count: 2 },
                settings: settings_of(&[ControllerKind::by_name("mpc").unwrap()]),
            }),
        }
    }

    fn run_of(case: &str, controller: &str, seed: u64, iae: f64) -> RunRecord {
        RunRecord {
            case: case.to_owned(),
            controller: controller.to_owned(),
            seed,
            outcome: completed(iae, 301, None),
        }
    }

    #[test]
    fn a_merge_refuses_a_shard_without_exactly_its_runs_or_with_a_negative_iae() {
        // A case with a disturbance: periodic MPC runs on it and on its undisturbed twin.
        let cases = vec![line_case("windy", true)];
        let full = |index: u64| -> Vec<RunRecord> {
            [index, index + 2]
                .into_iter()
                .flat_map(|seed| {
                    [
                        run_of("windy", BASELINE, seed, 2.0),
                        run_of("windy", UNDISTURBED, seed, 1.0),
                    ]
                })
                .collect()
        };
        let merge_of = |second: Vec<RunRecord>| {
            merge_runs(vec![
                (PathBuf::from("r0.json"), shard_runs(&cases, 0, full(0))),
                (PathBuf::from("r1.json"), shard_runs(&cases, 1, second)),
            ])
            .map_err(|error| error.to_string())
        };
        let merged = merge_of(full(1)).unwrap();
        assert_eq!(merged.runs.len(), 8);
        let without = |seed: u64, controller: &str| -> Vec<RunRecord> {
            full(1)
                .into_iter()
                .filter(|r| !(r.seed == seed && r.controller == controller))
                .collect()
        };
        let with = |extra: RunRecord| -> Vec<RunRecord> {
            let mut runs = full(1);
            runs.push(extra);
            runs
        };
        for (second, reason) in [
            (
                without(3, UNDISTURBED),
                "cannot merge: r1.json: holds no run of mpc-undisturbed on windy for seed 3 of \
                 shard 1/2",
            ),
            (
                with(run_of("windy", BASELINE, 2, 2.0)),
                "cannot merge: r1.json: holds a run of mpc on windy for seed 2, which is not of \
                 shard 1/2 (its seeds are s < 4 with s % 2 == 1)",
            ),
            (
                with(run_of("windy", BASELINE, 1, 2.0)),
                "cannot merge: r1.json: holds a run of mpc on windy for seed 1 twice",
            ),
            (
                with(run_of("windy", "apet-mpc", 1, 2.0)),
                "cannot merge: r1.json: holds a run of apet-mpc on windy (seed 1), which its \
                 setup does not run",
            ),
            (
                without(1, BASELINE)
                    .into_iter()
                    .chain([run_of("windy", BASELINE, 1, -0.5)])
                    .collect(),
                "cannot merge: r1.json: the run of mpc on windy for seed 1 has IAE -0.5, and \
                 an IAE cannot be negative",
            ),
        ] {
            assert_eq!(merge_of(second).unwrap_err(), reason);
        }
    }

    #[test]
    fn a_summary_holding_a_nan_reads_back_as_written() {
        let cases = vec![case("a", CaseClass::Nominal, false)];
        // Every apet-mpc run failed: its median and worst IAE are NaN, written `null`.
        let runs = SuiteRuns {
            cases,
            runs: vec![
                run_of("a", BASELINE, 0, 1.0),
                RunRecord {
                    case: "a".to_owned(),
                    controller: "apet-mpc".to_owned(),
                    seed: 0,
                    outcome: RunOutcome::Error {
                        message: "no".to_owned(),
                    },
                },
            ],
            wall_seconds: 1.0,
            threads: 1,
            setup: None,
        };
        let summary = report(&runs);
        let text = serde_json::to_string(&summary).unwrap();
        assert!(text.contains("\"iae_median\":null"), "{text}");
        let read: RobustnessReport = serde_json::from_str(&text).expect("reads what it wrote");
        let apet = &read.summaries[1];
        assert_eq!(apet.controller, "apet-mpc");
        assert!(apet.iae_median.is_nan() && apet.iae_worst.is_nan());
        assert_eq!(read.summaries[0], summary.summaries[0]);
        // A run's non-finite IAE reads back too.
        let mut runs = runs;
        runs.runs[0] = run_of("a", BASELINE, 0, f64::NAN);
        let text = serde_json::to_string(&runs).unwrap();
        let read: SuiteRuns = serde_json::from_str(&text).expect("reads what it wrote");
        assert!(
            matches!(&read.runs[0].outcome, RunOutcome::Completed(result) if result.iae.is_nan())
        );
    }

    #[test]
    fn case_files_refuse_unknown_keys_and_bad_scenarios() {
        let unknown = "[case]\nclass = \"noise\"\ntunning = true\n[scenario]\nname = \"x\"\n";
        let error = parse_case("x.toml", unknown).unwrap_err().to_string();
        assert!(
            error.contains("x.toml") && error.contains("tunning"),
            "{error}"
        );
        let bad_variation = "[case]\nclass = \"varied\"\n[scenario]\nname = \"x\"\n\
                             [scenario.plant]\npreset = \"car\"\n\
                             [scenario.plant.variation]\nfriction_factor = -1.0\n";
        let error = parse_case("y.toml", bad_variation).unwrap_err().to_string();
        assert!(
            error.contains("y.toml") && error.contains("friction_factor"),
            "{error}"
        );
    }

    #[test]
    fn the_shipped_case_folders_read_and_the_cases_beyond_the_suite_tune_nothing() {
        let scenarios = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/scenarios");
        let suite = read_case_folder(&scenarios.join("robustness")).unwrap();
        let beyond = read_case_folder(&scenarios.join("beyond_suite")).unwrap();
        assert!(suite.iter().any(|case| case.case.tuning));
        assert!(beyond.iter().all(|case| !case.case.tuning));
        // No case beyond the suite repeats one of the suite's names.
        for case in &beyond {
            assert!(
                suite.iter().all(|s| s.name() != case.name()),
                "{}",
                case.name()
            );
        }
    }
    #[test]
    fn min_gap_share_counts_intervals_at_sigma() {
        use tracking::runner::StepRecord;
        use tracking::tracking_core::{Command, Pose};
        let record = |step: usize, solved: bool| StepRecord {
            step,
            t: step as f64 * 0.1,
            pose: Pose::default(),
            measured: Pose::default(),
            reference: Pose::default(),
            reference_command: Command::new(5.0, 0.0),
            lateral_error: 0.0,
            heading_error: 0.0,
            position_error: 0.0,
            command: Command::new(5.0, 0.0),
            solved,
            reason: None,
            solve_failed: false,
            method: None,
            horizon: 20,
            solve_us: if solved { 10.0 } else { 0.0 },
            step_us: if solved { 12.0 } else { 1.0 },
            cost: None,
            fallback: None,
            d_hat: None,
            d_true: [0.0; 3],
            d_equivalent: [0.0; 3],
        };
        // Solves at 0, 4, 8, 20: gaps 4, 4, 12; two of three at sigma = 4.
        let solved = [0, 4, 8, 20];
        let log = RunLog {
            controller: "apet-mpc".to_owned(),
            control_dt: 0.1,
            records: (0..30).map(|k| record(k, solved.contains(&k))).collect(),
            events: Vec::new(),
        };
        let result = run_result(&log, Some(4));
        assert!((result.min_gap_share.unwrap() - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(result.solves, 4);
        assert!((result.solve_us_total - 40.0).abs() < 1e-12);
    }
}
