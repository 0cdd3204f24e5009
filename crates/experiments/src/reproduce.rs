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
use crate::summary::{RunSummary, Summary, Table1Summary};
use crate::{ExperimentsError, StepContext};
use std::sync::Arc;
use std::time::Instant;
use tracking::koopman_edmd::{KoopmanModel, ModelSpec};
use tracking::rbf_observer::Compensation;
use tracking::runner::RunLog;
use tracking::scenario::ControllerConfig;
use tracking::tracking_core::{Dataset, LiftedModel};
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
    pub fn for_seed(seed: u64) -> Self {
        let wide = |runs, seed| DataConfig {
            preset: Preset::Car,
            runs,
            duration: 10.0,
            dt: 0.02,
            seed,
            profile: Profile::Wide,
            ..DataConfig::default()
        };
        Self {
            train: wide(40, seed),
            test: wide(10, seed + 1),
            control: control_data_config(seed + 2),
            control_symmetry: CONTROL_SYMMETRY,
            control_test: DataConfig {
                runs: 10,
                ..control_data_config(seed + 3)
            },
        }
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
}

/// The stages [`run_reporting`] announces, in order.
pub const STAGES: [&str; 4] = ["data", "Table 1 model", "control model", "closed loops"];

/// Runs every experiment (no files written).
///
/// # Errors
/// When data generation, a fit, an evaluation or a scenario fails.
pub fn run(config: &ReproduceConfig) -> Result<Reproduction, ExperimentsError> {
    run_reporting(config, &mut |_| {})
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
    let mut stage_seconds = Vec::new();
    let mut stage = |name: &str, since: &mut Instant| {
        stage_seconds.push((name.to_owned(), since.elapsed().as_secs_f64()));
        *since = Instant::now();
    };
    let mut since = Instant::now();

    on_stage(STAGES[0]);
    let data_sets = DataSets::for_seed(config.seed);
    let train = generate(&data_sets.train).step(|| "generating the training data".to_owned())?;
    let test = generate(&data_sets.test).step(|| "generating the test data".to_owned())?;
    let control_test =
        generate(&data_sets.control_test).step(|| "generating the control test data".to_owned())?;
    stage("data generation", &mut since);

    on_stage(STAGES[1]);
    // The steering-rate limit is chosen from the training data, not taken from the spec.
    let (table1_spec, selection_notes) = choose_rate_limit(
        &train,
        &config.table1_lifting,
        1,
        config.table1_rate_candidates.clone(),
        None,
    )?;
    let (table1_model, fit_notes) = train_model(&train, &table1_spec)?;
    let (paper_model, paper_notes) = train_model(&train, &config.paper_lifting)?;
    let table1_notes = format!(
        "{selection_notes}{fit_notes}\nthe paper's model class (fixtures/liftings/paper.toml):\n{paper_notes}"
    );
    // The test runs start from rest: every start index is scored, the window padded with the
    // rest state.
    let table1 = evaluate_models(
        &table1_model,
        Some(&paper_model),
        &test,
        &ComparisonConfig {
            horizons: vec![2, 5, 10, 100],
            starts: StartIndices::EveryFromRest,
            ..ComparisonConfig::default()
        },
    )?;
    stage("Table 1 fit and evaluation", &mut since);

    on_stage(STAGES[2]);
    // The held-out residual covariance rides with the model: the kf-* controllers' Q.
    let (control_model, control_residuals) =
        fit_control_model_with_residuals(data_sets.control.seed, &config.control_lifting)
            .step(|| "fitting the control model".to_owned())?;
    let control_model = control_model
        .with_residual_covariance(control_residuals.covariance)
        .step(|| "the control model's residual covariance".to_owned())?;
    let control_notes = fit_diagnostics(&control_model);
    let cb_singular_values = cb_singular_values(&control_model);
    let control = evaluate_models(
        &control_model,
        None,
        &control_test,
        &ComparisonConfig {
            horizons: vec![1, 5, 10, 20],
            ..ComparisonConfig::default()
        },
    )?;
    stage("control model fit and evaluation", &mut since);

    on_stage(STAGES[3]);
    let model: Arc<dyn LiftedModel> = Arc::new(control_model);
    let mut runs = Vec::new();
    for scenario in &config.scenarios {
        let disturbed = !scenario.plant.disturbance.is_empty();
        let literal = scenario.controller.paper_literal();
        let mut plan: Vec<(ControllerKind, &ControllerConfig, &str)> = ControllerKind::all()
            .map(|kind| (kind, &scenario.controller, "default"))
            .collect();
        plan.extend(
            ControllerKind::all()
                .filter(|kind| kind.entry().paper_literal_run)
                .map(|kind| (kind, &literal, "paper_literal")),
        );
        // The paper's RBF-APET-MPC: the estimate subtracted from the input through (C B)^+
        // (eq. 41), whatever it gives.
        let mut input_side = scenario.controller.clone();
        input_side.compensation.mode = Compensation::InputSide;
        plan.extend(
            ControllerKind::all()
                .filter(|kind| kind.name() == "rbf-apet-mpc")
                .map(|kind| (kind, &input_side, "paper_eq41")),
        );
        // The floor alone lowered to the paper's 5, to measure what the floor does.
        let mut floor_5 = scenario.controller.clone();
        floor_5.trigger.floor = 5;
        plan.extend(
            ControllerKind::all()
                .filter(|kind| kind.name() == "apet-mpc")
                .map(|kind| (kind, &floor_5, "floor_5")),
        );
        for (kind, spec, settings) in plan {
            let log = tracking::run_scenario(scenario, kind, spec, Arc::clone(&model))
                .step(|| format!("{} on {}", kind.name(), scenario.name))?;
            runs.push((
                RunSummary::of_run(scenario, disturbed, settings, spec.trigger.floor, &log),
                log,
            ));
        }
    }
    stage("closed-loop runs", &mut since);

    let robustness = if config.robustness_cases.is_empty() {
        None
    } else {
        let report =
            crate::robustness::small_run(&config.robustness_cases, &[], ROBUSTNESS_SEEDS, &model)
                .step(|| "the small robustness run".to_owned())?;
        stage("robustness suite (small run)", &mut since);
        Some(report)
    };

    Ok(Reproduction {
        data_sets,
        table1_model,
        test,
        table1,
        control,
        fit_notes: vec![table1_notes, control_notes],
        runs,
        cb_singular_values,
        figures: Vec::new(),
        seconds: start.elapsed().as_secs_f64(),
        stage_seconds,
        cores: std::thread::available_parallelism().map_or(1, usize::from),
        robustness,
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
