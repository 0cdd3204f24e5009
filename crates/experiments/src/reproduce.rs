//! The paper's experiments end to end: data, the Koopman models, Table 1, every controller on
//! every scenario, and the results the report, the figures and `summary.json` are made from.
//! Nothing is written here; [`crate::outputs`] writes the files.

use crate::control_model::{
    CONTROL_SYMMETRY, control_data_config, fit_control_model_with_residuals,
};
use crate::evaluation::{
    ComparisonConfig, ModelComparison, ModelScores, StartIndices, evaluate_models,
};
use crate::models::{SymmetryCopies, choose_rate_limit, fit_diagnostics, train_model};
use crate::open_loop::{EndError, OpenLoop};
use crate::summary::{
    MonteCarloSummary, NominalResidual, OpenLoopSummary, RunSummary, Spread, Summary, Table1Summary,
};
use crate::{ExperimentsError, StepContext};
use rayon::prelude::*;
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Instant;
use tracking::koopman_edmd::{KoopmanModel, ModelSpec};
use tracking::mpc_qp::BetweenSolvesMode;
use tracking::rbf_observer::{Compensation, UpdateLaw};
use tracking::runner::RunLog;
use tracking::scenario::{ControllerConfig, ResidualSource};
use tracking::tracking_core::{Dataset, LiftedModel, Pose, Window};
use tracking::vehicle_sim::{DataConfig, Preset, Profile, generate};
use tracking::{ControllerKind, Scenario};

/// Steering-rate limits (rad/s) among which the Table 1 fit chooses on held-out training runs
/// (no limit is tried too).
pub const TABLE1_RATE_CANDIDATES: [f64; 7] = [0.2, 0.3, 0.35, 0.4, 0.45, 0.5, 0.8];

/// What the reproduction runs.
#[derive(Debug, Clone)]
pub struct ReproduceConfig {
    /// Seed of the training data (test data use seed + 1, control data seed + 2, control
    /// test data seed + 3).
    pub seed: u64,
    /// The lifting of the model scored in Table 1 (its rate limit is chosen from the data).
    pub table1_lifting: ModelSpec,
    /// Steering-rate limits the Table 1 fit chooses among.
    pub table1_rate_candidates: Vec<f64>,
    /// The paper's model class, fitted on the same data and scored beside ours.
    pub paper_lifting: ModelSpec,
    /// The lifting of the controllers' model.
    pub control_lifting: ModelSpec,
    /// The closed-loop scenarios; a scenario with a disturbance is a disturbed run.
    pub scenarios: Vec<Scenario>,
    /// The robustness suite's cases; when not empty, a small run of the held-out ones
    /// ([`ROBUSTNESS_SEEDS`] seeds, every controller) gives the report's robustness section.
    pub robustness_cases: Vec<crate::robustness::RobustnessCase>,
}

/// Seeds of the reproduction's small robustness run.
pub const ROBUSTNESS_SEEDS: u64 = 2;

/// Disturbance seeds of the Monte Carlo column of Tables 2 and 3 ([`crate::sweep::seeded`]
/// with no initial offset: only the disturbance's random parts and the noise are reseeded).
pub const MONTE_CARLO_SEEDS: u64 = 20;

/// The controllers of Tables 2 and 3, `(controller, settings)`, each run on every Monte Carlo
/// seed.
pub const TABLE_ROWS: [(&str, &str); 4] = [
    ("mpc", "default"),
    ("apet-mpc", "default"),
    ("rbf-apet-mpc", "default"),
    ("rbf-apet-mpc", PAPER_EQ41),
];

/// The observer's variants run nominal and disturbed to see whether any absorbs the model's
/// error without harm under the disturbance, `(settings label, what it changes)`.
pub const OBSERVER_VARIANTS: [(&str, &str); 3] = [
    (
        "observer_no_bias",
        "no bias neuron (a constant residual is not carried)",
    ),
    (
        "observer_slow",
        "the adaptation step a fifth of the scenario's (an estimate averaged over five times as \
         many steps)",
    ),
    (
        "observer_both",
        "the estimate both in the prediction and through (C B)^+ on the input",
    ),
];

/// The paper's literal settings, as far as this plant allows: its trigger (sigma = 4, floor 5,
/// the Euclidean deviation), no horizon regrowth (eq. 39: `N_(j+1) <= N_j`), the terminal
/// set of eq. (36) as a hard constraint and the stored plan applied open loop between solves
/// (the paper has no feedback there); everything else as `base`.
pub fn paper_literal_config(base: &ControllerConfig) -> ControllerConfig {
    let mut literal = base.paper_literal();
    literal.trigger.regrowth = false;
    literal.mpc.terminal_hard = true;
    literal.mpc.between_solves = BetweenSolvesMode::OpenLoop;
    literal
}

/// The paper's trigger alone ([`ApetConfig::with_paper_trigger`]: sigma = 4, floor 5, the
/// Euclidean deviation, eq. (37)'s threshold), with this project's regrowth, soft terminal set
/// and feedback between solves: [`paper_literal_config`] without its other three settings.
///
/// [`ApetConfig::with_paper_trigger`]: tracking::event_trigger::ApetConfig::with_paper_trigger
pub fn paper_trigger_config(base: &ControllerConfig) -> ControllerConfig {
    base.paper_literal()
}

/// The observer variant `label` of [`OBSERVER_VARIANTS`] of `scenario`, `None` for another
/// label.
pub fn observer_variant(scenario: &Scenario, label: &str) -> Option<Scenario> {
    let mut variant = scenario.clone();
    match label {
        "observer_no_bias" => variant.observer.bias = false,
        "observer_slow" => {
            variant.observer.update = Some(match variant.observer.update_law() {
                UpdateLaw::Nlms {
                    step,
                    regularisation,
                    leakage,
                } => UpdateLaw::Nlms {
                    step: step / 5.0,
                    regularisation,
                    leakage,
                },
                UpdateLaw::Gradient { rate, leakage } => UpdateLaw::Gradient {
                    rate: rate / 5.0,
                    leakage,
                },
            })
        }
        "observer_both" => variant.controller.compensation.mode = Compensation::Both,
        _ => return None,
    }
    Some(variant)
}

/// The largest seed of a reproduction: the test, control and control test data use the seed
/// plus 1, 2 and 3, which must not overflow.
pub const MAX_SEED: u64 = u64::MAX - 3;

/// Checks a reproduction's seed against [`MAX_SEED`].
///
/// # Errors
/// [`ExperimentsError::OutOfRange`] for a larger seed.
pub fn check_seed(seed: u64) -> Result<(), ExperimentsError> {
    if seed > MAX_SEED {
        return Err(ExperimentsError::OutOfRange {
            name: "--seed",
            expected: format!(
                "in 0..={MAX_SEED} (the test, control and control test data use seed + 1, + 2 \
                 and + 3)"
            ),
            value: seed,
        });
    }
    Ok(())
}

/// The data sets of a reproduction, as configured.
#[derive(Debug, Clone, PartialEq)]
pub struct DataSets {
    /// Table 1's training data: the paper's protocol (from rest, random commands).
    pub train: DataConfig,
    /// Table 1's held-out test data.
    pub test: DataConfig,
    /// The controllers' model's training data (near operation, at the control rate).
    pub control: DataConfig,
    /// The symmetry copies added to the control data.
    pub control_symmetry: SymmetryCopies,
    /// The controllers' model's held-out test data.
    pub control_test: DataConfig,
}

impl DataSets {
    /// The paper's protocol (40 x 10 s at 0.02 s from rest, random commands), 10 fresh test
    /// runs, and the control data with 10 fresh near-operation test runs at 0.1 s.
    ///
    /// # Errors
    /// [`check_seed`]'s.
    pub fn for_seed(seed: u64) -> Result<Self, ExperimentsError> {
        check_seed(seed)?;
        let wide = |runs, seed| DataConfig {
            preset: Preset::Car,
            runs,
            duration: 10.0,
            dt: 0.02,
            seed,
            profile: Profile::Wide,
            ..DataConfig::default()
        };
        Ok(Self {
            train: wide(40, seed),
            test: wide(10, seed + 1),
            control: control_data_config(seed + 2),
            control_symmetry: CONTROL_SYMMETRY,
            control_test: DataConfig {
                runs: 10,
                ..control_data_config(seed + 3)
            },
        })
    }
}

/// Everything the report is written from.
pub struct Reproduction {
    /// The data sets' configurations.
    pub data_sets: DataSets,
    /// The model scored in Table 1.
    pub table1_model: KoopmanModel,
    /// The held-out test data of Table 1.
    pub test: Dataset,
    /// Table 1 metrics (wide data, 0.02 s).
    pub table1: ModelComparison,
    /// Metrics of the control model (operation data, 0.1 s).
    pub control: ModelComparison,
    /// Diagnostics printed by the fits.
    pub fit_notes: Vec<String>,
    /// The runs with their logs.
    pub runs: Vec<(RunSummary, RunLog)>,
    /// Singular values of the control model's C B (largest first), which eq. (41) inverts.
    pub cb_singular_values: Vec<f64>,
    /// The figures written, `(file name, caption)`.
    pub figures: Vec<(String, String)>,
    /// Wall time of the whole reproduction, s.
    pub seconds: f64,
    /// Per stage wall times, s.
    pub stage_seconds: Vec<(String, f64)>,
    /// Processor cores the machine offered the run.
    pub cores: usize,
    /// The small robustness run, when cases were given.
    pub robustness: Option<crate::robustness::RobustnessReport>,
    /// The open-loop simulation of the first test run (Figures 4 and 5 as the paper's).
    pub open_loop: OpenLoop,
    /// Each model's end-of-run open-loop error on every test run, by model name.
    pub open_loop_all: BTreeMap<String, Vec<EndError>>,
    /// The Monte Carlo column of Tables 2 and 3.
    pub monte_carlo: Vec<MonteCarloSummary>,
    /// The model's own one-step error in the nominal RBF-APET-MPC runs and how well the
    /// observer's estimate predicted it.
    pub nominal_residuals: Vec<NominalResidual>,
    /// The controller settings the `paper_literal` runs used (of the first scenario).
    pub literal_settings: Option<ControllerConfig>,
}

/// The stages [`run_reporting`] announces, in order.
pub const STAGES: [&str; 5] = [
    "data",
    "Table 1 model",
    "control model",
    "closed loops",
    "Monte Carlo",
];

/// Runs every experiment (no files written).
///
/// # Errors
/// A seed above [`MAX_SEED`] (before any work), or when data generation, a fit, an
/// evaluation or a scenario fails.
pub fn run(config: &ReproduceConfig) -> Result<Reproduction, ExperimentsError> {
    run_reporting(config, &mut |_| {})
}

/// Wall times of the stages, each measured from the end of the one before.
struct StageClock {
    since: Instant,
    seconds: Vec<(String, f64)>,
}

impl StageClock {
    fn new() -> Self {
        Self {
            since: Instant::now(),
            seconds: Vec::new(),
        }
    }

    /// Records the stage `name` as ending now.
    fn lap(&mut self, name: &str) {
        self.seconds
            .push((name.to_owned(), self.since.elapsed().as_secs_f64()));
        self.since = Instant::now();
    }
}

/// [`run`], calling `on_stage` with each stage's name of [`STAGES`] as it starts.
///
/// # Errors
/// As [`run`].
pub fn run_reporting(
    config: &ReproduceConfig,
    on_stage: &mut dyn FnMut(&str),
) -> Result<Reproduction, ExperimentsError> {
    let start = Instant::now();
    let mut clock = StageClock::new();
    let data_sets = DataSets::for_seed(config.seed)?;

    on_stage(STAGES[0]);
    let train = generate(&data_sets.train).step(|| "generating the training data".to_owned())?;
    let test = generate(&data_sets.test).step(|| "generating the test data".to_owned())?;
    let control_test =
        generate(&data_sets.control_test).step(|| "generating the control test data".to_owned())?;
    clock.lap("data generation");

    on_stage(STAGES[1]);
    let table1 = table1_stage(config, &data_sets, &train, &test)?;
    clock.lap("Table 1 fit and evaluation");

    on_stage(STAGES[2]);
    let control = control_stage(config, &data_sets, &control_test)?;
    clock.lap("control model fit and evaluation");

    on_stage(STAGES[3]);
    let model: Arc<dyn LiftedModel> = Arc::new(control.model);
    let runs = closed_loop_runs(&config.scenarios, &model)?;
    let nominal_residuals = nominal_residuals(&config.scenarios, &runs, model.as_ref())?;
    clock.lap("closed-loop runs");

    on_stage(STAGES[4]);
    let monte_carlo = monte_carlo(&config.scenarios, &model)?;
    clock.lap("Monte Carlo (Tables 2-3)");

    let robustness = if config.robustness_cases.is_empty() {
        None
    } else {
        let report =
            crate::robustness::small_run(&config.robustness_cases, &[], ROBUSTNESS_SEEDS, &model)
                .step(|| "the small robustness run".to_owned())?;
        clock.lap("robustness suite (small run)");
        Some(report)
    };

    Ok(Reproduction {
        data_sets,
        table1_model: table1.model,
        test,
        table1: table1.metrics,
        control: control.metrics,
        fit_notes: vec![table1.notes, control.notes],
        runs,
        cb_singular_values: control.cb_singular_values,
        figures: Vec::new(),
        seconds: start.elapsed().as_secs_f64(),
        stage_seconds: clock.seconds,
        cores: std::thread::available_parallelism().map_or(1, usize::from),
        robustness,
        open_loop: table1.open_loop,
        open_loop_all: table1.open_loop_all,
        monte_carlo,
        nominal_residuals,
        // The settings the `paper_literal` runs used, of the first scenario.
        literal_settings: config
            .scenarios
            .first()
            .map(|scenario| paper_literal_config(&scenario.controller)),
    })
}

/// What the Table 1 stage gives: the model scored, its metrics beside the baselines and the
/// paper's class, the fits' notes and the open-loop simulations of the test runs.
struct Table1Stage {
    model: KoopmanModel,
    metrics: ModelComparison,
    notes: String,
    open_loop: OpenLoop,
    open_loop_all: BTreeMap<String, Vec<EndError>>,
}

/// Table 1: our lifting with its steering-rate limit chosen from the training data, and the
/// paper's class, fitted on `train`, scored and simulated open loop on `test`.
fn table1_stage(
    config: &ReproduceConfig,
    data_sets: &DataSets,
    train: &Dataset,
    test: &Dataset,
) -> Result<Table1Stage, ExperimentsError> {
    // The steering-rate limit is chosen from the training data, not taken from the spec.
    let (table1_spec, selection_notes) = choose_rate_limit(
        train,
        &config.table1_lifting,
        1,
        config.table1_rate_candidates.clone(),
        None,
    )?;
    let (model, fit_notes) = train_model(train, &table1_spec)?;
    let (paper_model, paper_notes) = train_model(train, &config.paper_lifting)?;
    let notes = format!(
        "{selection_notes}{fit_notes}\nthe paper's model class (fixtures/liftings/paper.toml):\n{paper_notes}"
    );
    // The test runs start from rest: every start index is scored, the window padded with the
    // rest state.
    let metrics = evaluate_models(
        &model,
        Some(&paper_model),
        test,
        &ComparisonConfig {
            horizons: vec![2, 5, 10, 100],
            starts: StartIndices::EveryFromRest,
            ..ComparisonConfig::default()
        },
    )?;
    let koopman_models = [
        ("Koopman (ours)", &model),
        ("Koopman (paper class)", &paper_model),
    ];
    let open_loops = test
        .runs
        .iter()
        .map(|run| crate::open_loop::simulate(run, &koopman_models, data_sets.test.preset))
        .collect::<Result<Vec<_>, _>>()
        .step(|| "the open-loop simulations of the test runs".to_owned())?;
    let mut open_loop_all: BTreeMap<String, Vec<EndError>> = BTreeMap::new();
    for simulation in &open_loops {
        for (model, error) in simulation.end_errors() {
            open_loop_all.entry(model).or_default().push(error);
        }
    }
    let open_loop = open_loops.into_iter().next().ok_or_else(|| {
        ExperimentsError::from(tracking::tracking_core::CoreError::InvalidData {
            what: "test data",
            reason: "no test run".to_owned(),
        })
    })?;
    Ok(Table1Stage {
        model,
        metrics,
        notes,
        open_loop,
        open_loop_all,
    })
}

/// What the control-model stage gives: the controllers' model (with its held-out residual
/// covariance), its metrics, its fit's notes and the singular values of its C B.
struct ControlStage {
    model: KoopmanModel,
    metrics: ModelComparison,
    notes: String,
    cb_singular_values: Vec<f64>,
}

/// The controllers' model fitted by the control recipe and scored on `control_test`.
fn control_stage(
    config: &ReproduceConfig,
    data_sets: &DataSets,
    control_test: &Dataset,
) -> Result<ControlStage, ExperimentsError> {
    // The held-out residual covariance rides with the model: the kf-* controllers' Q.
    let (model, residuals) =
        fit_control_model_with_residuals(data_sets.control.seed, &config.control_lifting)
            .step(|| "fitting the control model".to_owned())?;
    let model = model
        .with_residual_covariance(residuals.covariance)
        .step(|| "the control model's residual covariance".to_owned())?;
    let notes = fit_diagnostics(&model);
    let cb_singular_values = cb_singular_values(&model);
    let metrics = evaluate_models(
        &model,
        None,
        control_test,
        &ComparisonConfig {
            horizons: vec![1, 5, 10, 20],
            ..ComparisonConfig::default()
        },
    )?;
    Ok(ControlStage {
        model,
        metrics,
        notes,
        cb_singular_values,
    })
}

/// The runs of one scenario, `(controller, settings, label)`: every controller with the
/// scenario's settings, then APET-MPC with the paper's trigger, the paper-literal runs,
/// RBF-APET-MPC compensating through (C B)^+ (eq. 41) and APET-MPC with the floor at 5.
fn scenario_plan(scenario: &Scenario) -> Vec<(ControllerKind, ControllerConfig, &'static str)> {
    let named = |name: &'static str, config: ControllerConfig, label: &'static str| {
        ControllerKind::all()
            .filter(move |kind| kind.name() == name)
            .map(move |kind| (kind, config.clone(), label))
    };
    let base = &scenario.controller;
    let mut plan: Vec<(ControllerKind, ControllerConfig, &str)> = ControllerKind::all()
        .map(|kind| (kind, base.clone(), "default"))
        .collect();
    plan.extend(named(
        "apet-mpc",
        paper_trigger_config(base),
        "paper_trigger",
    ));
    let literal = paper_literal_config(base);
    plan.extend(
        ControllerKind::all()
            .filter(|kind| kind.entry().paper_literal_run)
            .map(|kind| (kind, literal.clone(), "paper_literal")),
    );
    // The paper's RBF-APET-MPC: the estimate subtracted from the input through (C B)^+
    // (eq. 41), whatever it gives (its observer and its configuration: `row_scenario`).
    plan.extend(named(
        "rbf-apet-mpc",
        row_scenario(scenario, PAPER_EQ41).controller.clone(),
        PAPER_EQ41,
    ));
    // The floor alone lowered to the paper's 5, to measure what the floor does.
    let mut floor_5 = base.clone();
    floor_5.trigger.floor = 5;
    plan.extend(named("apet-mpc", floor_5, "floor_5"));
    plan
}

/// Every scenario's [`scenario_plan`] and the observer's variants in closed loop.
///
/// # Errors
/// The first run's failure, naming the controller and the scenario.
fn closed_loop_runs(
    scenarios: &[Scenario],
    model: &Arc<dyn LiftedModel>,
) -> Result<Vec<(RunSummary, RunLog)>, ExperimentsError> {
    let mut runs = Vec::new();
    for scenario in scenarios {
        let disturbed = !scenario.plant.disturbance.is_empty();
        for (kind, spec, settings) in scenario_plan(scenario) {
            let scenario = &row_scenario(scenario, settings);
            let log = tracking::run_scenario(scenario, kind, &spec, Arc::clone(model))
                .step(|| format!("{} on {}", kind.name(), scenario.name))?;
            runs.push((
                RunSummary::of_run(scenario, disturbed, settings, spec.trigger.floor, &log),
                log,
            ));
        }
        // The observer's variants (their own scenario: the observer is configured there).
        for (label, _) in OBSERVER_VARIANTS {
            let Some(variant) = observer_variant(scenario, label) else {
                continue;
            };
            for kind in ControllerKind::all().filter(|kind| kind.name() == "rbf-apet-mpc") {
                let log =
                    tracking::run_scenario(&variant, kind, &variant.controller, Arc::clone(model))
                        .step(|| format!("{} ({label}) on {}", kind.name(), scenario.name))?;
                let floor = variant.controller.trigger.floor;
                runs.push((
                    RunSummary::of_run(&variant, disturbed, label, floor, &log),
                    log,
                ));
            }
        }
    }
    Ok(runs)
}

/// [`nominal_residual`] of every nominal scenario whose default MPC, APET-MPC and
/// RBF-APET-MPC runs are among `runs`.
///
/// # Errors
/// As [`nominal_residual`].
fn nominal_residuals(
    scenarios: &[Scenario],
    runs: &[(RunSummary, RunLog)],
    model: &dyn LiftedModel,
) -> Result<Vec<NominalResidual>, ExperimentsError> {
    let mut residuals = Vec::new();
    for scenario in scenarios.iter().filter(|s| s.plant.disturbance.is_empty()) {
        let base = scenario.name.trim_end_matches("_disturbed");
        let find = |controller: &str| {
            runs.iter()
                .find(|(s, _)| s.is(base, false, controller, "default"))
                .map(|(_, log)| log)
        };
        if let (Some(mpc), Some(apet), Some(rbf)) =
            (find("mpc"), find("apet-mpc"), find("rbf-apet-mpc"))
        {
            residuals.push(nominal_residual(
                base,
                [("mpc", mpc), ("apet-mpc", apet), ("rbf-apet-mpc", rbf)],
                model,
                scenario.controller.mpc.terminal_radius.unwrap_or(0.05),
            )?);
        }
    }
    Ok(residuals)
}

/// The settings label of the paper's RBF-APET-MPC row of Tables 2-3: the estimate subtracted
/// from the input through `(C B)^+` (eq. 41).
pub const PAPER_EQ41: &str = "paper_eq41";

/// The scenario of the Tables 2-3 row `settings` of `scenario`. For the paper's eq. (41) row
/// ([`PAPER_EQ41`]) a copy whose controller compensates on the input side and whose observer
/// learns from the lift's residual (eq. 23) and applies every estimate the noise band lets
/// through, as the paper's does (`residual = "lift"`, no model-error threshold:
/// `NoiseBand::model_error = 0`); every other row runs the scenario as it is, borrowed.
pub(crate) fn row_scenario<'a>(scenario: &'a Scenario, settings: &str) -> Cow<'a, Scenario> {
    if settings != PAPER_EQ41 {
        return Cow::Borrowed(scenario);
    }
    let mut row = scenario.clone();
    row.controller.compensation.mode = Compensation::InputSide;
    row.observer.residual = ResidualSource::Lift;
    row.observer.noise_band.model_error = Some(0.0);
    Cow::Owned(row)
}

/// The Monte Carlo column of Tables 2 and 3: every row of [`TABLE_ROWS`] on every disturbed
/// scenario of `scenarios` over [`MONTE_CARLO_SEEDS`] disturbance seeds, in parallel. The
/// results are collected in seed order before they are summed, so the numbers do not depend
/// on the threads' order.
///
/// # Errors
/// The first run's failure.
pub fn monte_carlo(
    scenarios: &[Scenario],
    model: &Arc<dyn LiftedModel>,
) -> Result<Vec<MonteCarloSummary>, ExperimentsError> {
    let mut jobs = Vec::new();
    for scenario in scenarios.iter().filter(|s| !s.plant.disturbance.is_empty()) {
        for (controller, settings) in TABLE_ROWS {
            if let Some(kind) = ControllerKind::all().find(|k| k.name() == controller) {
                jobs.push((scenario, kind, settings));
            }
        }
    }
    jobs.into_iter()
        .map(|(scenario, kind, settings)| {
            let row = row_scenario(scenario, settings);
            let config = &row.controller;
            let results = (0..MONTE_CARLO_SEEDS)
                .into_par_iter()
                .map(|seed| {
                    let seeded = crate::sweep::seeded(&row, seed, 0.0, 0.0);
                    let log = tracking::run_scenario(&seeded, kind, config, Arc::clone(model))
                        .step(|| format!("{} on {} (seed {seed})", kind.name(), scenario.name))?;
                    let metrics = tracking::metrics::RunMetrics::from_log(&log);
                    Ok((metrics.iae, metrics.itae))
                })
                .collect::<Result<Vec<(f64, f64)>, ExperimentsError>>()?;
            let iae: Vec<f64> = results.iter().map(|r| r.0).collect();
            let itae: Vec<f64> = results.iter().map(|r| r.1).collect();
            Ok(MonteCarloSummary {
                scenario: scenario.name.trim_end_matches("_disturbed").to_owned(),
                controller: kind.name().to_owned(),
                settings: settings.to_owned(),
                seeds: MONTE_CARLO_SEEDS as usize,
                iae: Spread::of(&iae),
                itae: Spread::of(&itae),
            })
        })
        .collect()
}

/// Lags (control steps) at which [`nominal_residual`] scores the estimate as a predictor of
/// the model's later one-step error: the prediction-side compensation carries one estimate
/// over the whole horizon (`y(k + i) += i d_hat`), up to the 20 steps of `N_0`.
pub const ESTIMATE_LAGS: [usize; 5] = [1, 2, 5, 10, 20];

/// Trapezoid integral of `|lateral error|` of `log` from record `from` on.
fn iae_from(log: &RunLog, from: usize) -> f64 {
    let dt = log.control_dt;
    log.records
        .get(from..)
        .unwrap_or_default()
        .windows(2)
        .map(|w| 0.5 * (w[0].lateral_error.abs() + w[1].lateral_error.abs()) * dt)
        .sum()
}

/// The control model's own one-step error along the nominal RBF-APET-MPC run `rbf` (no
/// disturbance: the residual the observer learns from is model error alone), from its
/// measured poses and applied commands after the first model history, and how well the
/// estimate handed to the controller at step `k` predicted the error over `k + lag - 1 ->
/// k + lag` for each of [`ESTIMATE_LAGS`]: `1 - ||d - d_hat|| / ||d||` over the stacked
/// sequence, as the observer accuracy. With the nominal periodic MPC and APET-MPC runs, the
/// IAE each accrues after periodic MPC's lateral error first enters `|e| <= radius` (the
/// initial approach excluded).
///
/// # Errors
/// When the model cannot predict a step.
pub fn nominal_residual(
    scenario: &str,
    logs: [(&str, &RunLog); 3],
    model: &dyn LiftedModel,
    radius: f64,
) -> Result<NominalResidual, ExperimentsError> {
    let [(_, mpc), _, (_, rbf)] = logs;
    let history = model.history();
    let outputs: Vec<Vec<f64>> = rbf
        .records
        .iter()
        .map(|r| r.measured.to_array().to_vec())
        .collect();
    let inputs: Vec<Vec<f64>> = rbf
        .records
        .iter()
        .map(|r| vec![r.command.v, r.command.delta])
        .collect();
    let mut residuals = Vec::new();
    for k in history..rbf.records.len().saturating_sub(1) {
        let window = Window {
            outputs: &outputs[k - history..=k],
            inputs: &inputs[k - history..k],
        };
        let next: Pose = rbf.records[k + 1].measured;
        let residual =
            tracking::rbf_observer::one_step_residual(model, window, rbf.records[k].command, next)
                .map_err(|error| ExperimentsError::Prediction(Box::new(error)))?;
        residuals.push((k, residual));
    }
    let estimate_at = |k: usize| rbf.records[k].d_hat.unwrap_or([0.0; 3]);
    let accuracy = |lag: usize| {
        let (mut residual_sq, mut miss_sq) = (0.0, 0.0);
        for (k, residual) in &residuals {
            let Some(start) = (k + 1).checked_sub(lag) else {
                continue;
            };
            if start < history {
                continue;
            }
            let estimate = estimate_at(start);
            for c in 0..3 {
                residual_sq += residual[c] * residual[c];
                miss_sq += (residual[c] - estimate[c]).powi(2);
            }
        }
        if residual_sq > 0.0 {
            1.0 - (miss_sq / residual_sq).sqrt()
        } else {
            0.0
        }
    };
    let n = residuals.len().max(1) as f64;
    let rms = |pick: &dyn Fn(usize, &[f64; 3]) -> [f64; 3]| {
        (residuals
            .iter()
            .map(|(k, r)| pick(*k, r).iter().map(|v| v * v).sum::<f64>())
            .sum::<f64>()
            / n)
            .sqrt()
    };
    let settle = mpc
        .records
        .iter()
        .position(|r| r.lateral_error.abs() <= radius);
    let (settle_t, before_share, after) = match settle {
        Some(index) => {
            let total = iae_from(mpc, 0);
            let after: BTreeMap<String, f64> = logs
                .iter()
                .map(|(name, log)| ((*name).to_owned(), iae_from(log, index)))
                .collect();
            let share = if total > 0.0 {
                1.0 - iae_from(mpc, index) / total
            } else {
                0.0
            };
            (Some(mpc.records[index].t), share, after)
        }
        None => (None, 1.0, BTreeMap::new()),
    };
    Ok(NominalResidual {
        scenario: scenario.to_owned(),
        steps: residuals.len(),
        rms_residual: rms(&|_, r| *r),
        rms_estimate: rms(&|k, _| estimate_at(k)),
        estimate_accuracy: accuracy(1),
        accuracy_by_lag: ESTIMATE_LAGS
            .iter()
            .map(|lag| (lag.to_string(), accuracy(*lag)))
            .collect(),
        settle_radius: radius,
        settle_t,
        iae_share_before_settle: before_share,
        iae_after_settle: after,
    })
}

/// Singular values of `C B` (outputs x inputs) of `model`, largest first, from the
/// eigenvalues of the 2 x 2 Gram matrix `(C B)' (C B)` in closed form (one value per input).
pub fn cb_singular_values(model: &dyn LiftedModel) -> Vec<f64> {
    let (b, c) = (model.b(), model.c());
    let (n_out, n_in, n_lift) = (c.nrows(), b.ncols(), b.nrows());
    let cb: Vec<Vec<f64>> = (0..n_out)
        .map(|i| {
            (0..n_in)
                .map(|j| (0..n_lift).map(|k| c[(i, k)] * b[(k, j)]).sum())
                .collect()
        })
        .collect();
    let gram = |p: usize, q: usize| (0..n_out).map(|i| cb[i][p] * cb[i][q]).sum::<f64>();
    match n_in {
        1 => vec![gram(0, 0).sqrt()],
        2 => {
            let (g00, g01, g11) = (gram(0, 0), gram(0, 1), gram(1, 1));
            let mean = 0.5 * (g00 + g11);
            let spread = (0.25 * (g00 - g11).powi(2) + g01 * g01).sqrt();
            vec![(mean + spread).sqrt(), (mean - spread).max(0.0).sqrt()]
        }
        _ => Vec::new(),
    }
}

impl Reproduction {
    /// The numbers of `summary.json`: Table 1's yaw errors at 2, 5 and 10 steps and every run.
    pub fn summary(&self) -> Summary {
        let yaw = |scores: &ModelScores| {
            scores
                .nrmse_range
                .get("yaw")
                .map(|by_h| {
                    by_h.iter()
                        .filter(|(h, _)| ["2", "5", "10"].contains(&h.as_str()))
                        .map(|(h, v)| (h.clone(), *v))
                        .collect()
                })
                .unwrap_or_default()
        };
        Summary {
            table1: Table1Summary {
                koopman: yaw(&self.table1.koopman),
                paper_koopman: self
                    .table1
                    .paper_koopman
                    .as_ref()
                    .map(yaw)
                    .unwrap_or_default(),
                local_linearization: yaw(&self.table1.local_linearization),
                local_linearization_at_x0: yaw(&self.table1.local_linearization_at_x0),
                from_rest: self.table1.starts == StartIndices::EveryFromRest,
            },
            runs: self.runs.iter().map(|(s, _)| s.clone()).collect(),
            monte_carlo: self.monte_carlo.clone(),
            open_loop: self
                .open_loop_all
                .iter()
                .map(|(model, errors)| (model.clone(), OpenLoopSummary::of(errors)))
                .collect(),
            nominal_residuals: self.nominal_residuals.clone(),
        }
    }

    /// The log of `controller` with `settings` on `scenario`, disturbed or not.
    pub fn log(
        &self,
        scenario: &str,
        disturbed: bool,
        controller: &str,
        settings: &str,
    ) -> Option<&RunLog> {
        self.runs
            .iter()
            .find(|(s, _)| s.is(scenario, disturbed, controller, settings))
            .map(|(_, log)| log)
    }
}
