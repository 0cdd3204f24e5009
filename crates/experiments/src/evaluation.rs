//! Table 1 of the paper and more: scores h-step-ahead predictions of a Koopman model (and
//! optionally a second one, the paper's model class), the local linearization (with the
//! preset's wheelbase) both once at each run's initial state as the paper does and at every
//! prediction start, and persistence on held-out runs, in the paper's range normalisation and
//! as a skill score, plus the error of the predicted response to steering and speed steps
//! against the plant's true response.

use crate::{ExperimentsError, StepContext};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::collections::BTreeMap;
use tracking::koopman_edmd::{
    ComponentScore, EvaluationConfig, HorizonScores, KoopmanModel, Persistence, ResponseCase,
    h_step_scores, h_step_scores_per_run, input_response_error, input_response_error_per_case,
    resample_dataset,
};
use tracking::tracking_core::{Command, Dataset, Model, Pose, Run};
use tracking::vehicle_sim::{FixedPointLinearization, LocalLinearization, Preset};

/// Which start indices of a test run are scored, given that a model needs a history window.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StartIndices {
    /// Every start index from t = 0: the runs start from rest, so the history before t = 0 is
    /// the rest state (the first pose, zero commands), and the window is padded with it.
    EveryFromRest,
    /// Only the start indices with a full recorded history (runs that do not start at rest).
    AfterHistory,
}

/// The most input-response experiments ([`ComparisonConfig::response_cases`]): each
/// simulates the plant for a few seconds, a thousand take about a second, and the errors
/// settle long before ten thousand.
pub const MAX_RESPONSE_CASES: usize = 10_000;

/// The longest horizon scored, model steps ([`ComparisonConfig::horizons`]): 1000 s at 0.1 s.
/// Every start of every run predicts up to the longest horizon, so the work grows with it.
pub const MAX_HORIZON: usize = 10_000;

/// What [`evaluate_models`] compares: the horizons, the plant of the input-response truth and
/// its experiments.
#[derive(Debug, Clone, PartialEq)]
pub struct ComparisonConfig {
    /// Horizons, model steps.
    pub horizons: Vec<usize>,
    /// Plant of the input-response truth and wheelbase of the local linearization.
    pub preset: Preset,
    /// Number of input-response experiments.
    pub response_cases: usize,
    /// Their seed.
    pub seed: u64,
    /// Duration of the input response, s.
    pub response_duration: f64,
    /// Steering step, rad.
    pub steering_step: f64,
    /// Speed step, m/s.
    pub speed_step: f64,
    /// Which start indices are scored.
    pub starts: StartIndices,
}

impl ComparisonConfig {
    /// Checks the counts before any work: each horizon in `1..=MAX_HORIZON` and named once,
    /// `1..=MAX_RESPONSE_CASES` input-response experiments.
    ///
    /// # Errors
    /// [`ExperimentsError::InvalidParameter`] for a horizon of 0 or one named twice;
    /// [`ExperimentsError::OutOfRange`] for a count above its bound or no response experiment.
    pub fn validate(&self) -> Result<(), ExperimentsError> {
        for (index, &horizon) in self.horizons.iter().enumerate() {
            if horizon == 0 || self.horizons[..index].contains(&horizon) {
                return Err(ExperimentsError::InvalidParameter {
                    name: "horizons",
                    expected: "each at least 1 step and named once",
                    value: horizon as f64,
                });
            }
            if horizon > MAX_HORIZON {
                return Err(ExperimentsError::OutOfRange {
                    name: "--horizons",
                    expected: format!("at most {MAX_HORIZON} steps each"),
                    value: horizon as u64,
                });
            }
        }
        if !(1..=MAX_RESPONSE_CASES).contains(&self.response_cases) {
            return Err(ExperimentsError::OutOfRange {
                name: "--response-cases",
                expected: format!("in 1..={MAX_RESPONSE_CASES}"),
                value: self.response_cases as u64,
            });
        }
        Ok(())
    }
}

impl Default for ComparisonConfig {
    /// Horizons 2, 5, 10 (and 2 s), `car`, 20 cases, seed 7, 2 s, 0.05 rad, 1 m/s.
    fn default() -> Self {
        Self {
            horizons: vec![2, 5, 10],
            preset: Preset::Car,
            response_cases: 20,
            seed: 7,
            response_duration: 2.0,
            steering_step: 0.05,
            speed_step: 1.0,
            starts: StartIndices::AfterHistory,
        }
    }
}

/// Input-response errors, %.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct InputResponse {
    /// After a steering step.
    pub steering: f64,
    /// After a speed step.
    pub speed: f64,
}

/// Scores of one model: `[state][horizon] -> %`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelScores {
    /// RMSE / (max - min of the true signal) x 100 % (eq. 51).
    pub nrmse_range: BTreeMap<String, BTreeMap<String, f64>>,
    /// RMSE / RMS of the true h-step change x 100 %.
    pub nrmse_skill: BTreeMap<String, BTreeMap<String, f64>>,
    /// Input-response errors (not for persistence, which has no response).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub input_response: Option<InputResponse>,
}

/// The models' scores (`metrics.json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelComparison {
    /// The Koopman model.
    pub koopman: ModelScores,
    /// The second Koopman model (the paper's model class), when one was given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub paper_koopman: Option<ModelScores>,
    /// The local linearization of the kinematic bicycle, at every prediction start.
    pub local_linearization: ModelScores,
    /// The local linearization once at each run's initial state and first command (the
    /// paper's "it only linearizes at x0", section 5.1).
    pub local_linearization_at_x0: ModelScores,
    /// Predicting no change.
    pub persistence: ModelScores,
    /// Horizons scored, model steps.
    #[serde(skip)]
    pub horizons: Vec<usize>,
    /// Model sample time, s.
    #[serde(skip)]
    pub dt: f64,
    /// Which start indices were scored.
    #[serde(skip)]
    pub starts: StartIndices,
    /// The first scored start index of every run (0 when padded from rest).
    #[serde(skip)]
    pub first_start: usize,
    /// How long the input responses were scored over, s ([`ComparisonConfig::response_duration`]).
    #[serde(skip)]
    pub response_duration: f64,
}

/// `run` with `history` samples of the rest state before its first sample: the first pose
/// repeated, zero commands.
pub fn padded_with_rest(run: &Run, history: usize) -> Run {
    let first = run.outputs.first().cloned().unwrap_or_default();
    let input_dim = run.inputs.first().map_or(0, Vec::len);
    let mut outputs = vec![first; history];
    outputs.extend(run.outputs.iter().cloned());
    let mut inputs = vec![vec![0.0; input_dim]; history];
    inputs.extend(run.inputs.iter().cloned());
    Run {
        dt: run.dt,
        outputs,
        inputs,
    }
}

/// The scored outputs, in the order of the pose.
pub const STATES: [&str; 3] = ["x", "y", "yaw"];

fn to_metrics(scores: &HorizonScores, input_response: Option<InputResponse>) -> ModelScores {
    let table = |pick: fn(&ComponentScore) -> f64| {
        STATES
            .iter()
            .enumerate()
            .map(|(c, name)| {
                let per_h = scores
                    .horizons
                    .iter()
                    .zip(&scores.scores[c])
                    .map(|(h, s)| (h.to_string(), pick(s)))
                    .collect();
                ((*name).to_owned(), per_h)
            })
            .collect()
    };
    ModelScores {
        nrmse_range: table(|s| s.nrmse_range),
        nrmse_skill: table(|s| s.nrmse_skill),
        input_response,
    }
}

/// The test data at the model's sample time (resampled when the data are finer by an integer
/// factor).
///
/// # Errors
/// [`ExperimentsError::SampleTime`] when the sample times are not commensurate.
pub fn at_model_rate(test: Dataset, model_dt: f64) -> Result<Dataset, ExperimentsError> {
    let data_dt = test.runs.first().map_or(model_dt, |run| run.dt);
    let ratio = model_dt / data_dt;
    let stride = ratio.round() as usize;
    if stride == 0 || (ratio - stride as f64).abs() > 1e-6 {
        return Err(ExperimentsError::SampleTime { model_dt, data_dt });
    }
    if stride == 1 {
        return Ok(test);
    }
    Ok(resample_dataset(&test, stride)?)
}

/// Input-response experiments on the plant of `preset`: from a state reached by driving near
/// the operating point (random slowly varying commands around the reference speed, steering
/// within +-0.1 rad, recorded at `dt`), the last command is held for the response duration
/// (base) or stepped by `step` (perturbed); both are integrated from the same full state.
///
/// # Errors
/// When the plant diverges.
pub fn response_cases(
    preset: Preset,
    dt: f64,
    history: usize,
    config: &ComparisonConfig,
    step: Command,
) -> Result<Vec<ResponseCase>, ExperimentsError> {
    if config.response_cases == 0 {
        return Err(ExperimentsError::InvalidParameter {
            name: "response-cases",
            expected: "at least 1",
            value: 0.0,
        });
    }
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let v_ref = preset.reference_speed();
    let steps = (config.response_duration / dt).round() as usize;
    // Long enough for the history and for the actuators to settle.
    let warmup = history.max((3.0 / dt).ceil() as usize) + 1;
    let mut cases = Vec::with_capacity(config.response_cases);
    for _ in 0..config.response_cases {
        let mut vehicle = preset.vehicle();
        let yaw0 = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        vehicle.reset(Pose::new(0.0, 0.0, yaw0), v_ref);
        let mut state = vehicle.full_state();
        let mut outputs = vec![vehicle.pose_of(&state).to_vec()];
        let mut inputs = Vec::with_capacity(warmup);
        let mut command = Command::new(v_ref, 0.0);
        let mut t = 0.0;
        for k in 0..warmup {
            if k % ((1.0 / dt).round() as usize).max(1) == 0 {
                command = Command::new(
                    v_ref * rng.random_range(0.9..1.1),
                    rng.random_range(-0.1..0.1),
                );
            }
            state = vehicle.simulate(&state, command, t, dt, None)?;
            t += dt;
            outputs.push(vehicle.pose_of(&state).to_vec());
            inputs.push(vec![command.v, command.delta]);
        }
        let perturbed_command = Command::new(command.v + step.v, command.delta + step.delta);
        let respond = |held: Command| -> Result<Vec<Vec<f64>>, ExperimentsError> {
            let mut x = state;
            let mut time = t;
            let mut poses = Vec::with_capacity(steps);
            for _ in 0..steps {
                x = vehicle.simulate(&x, held, time, dt, None)?;
                time += dt;
                poses.push(vehicle.pose_of(&x).to_vec());
            }
            Ok(poses)
        };
        cases.push(ResponseCase {
            true_base: respond(command)?,
            true_perturbed: respond(perturbed_command)?,
            base_inputs: vec![vec![command.v, command.delta]; steps],
            perturbed_inputs: vec![vec![perturbed_command.v, perturbed_command.delta]; steps],
            outputs,
            inputs,
        });
    }
    Ok(cases)
}

/// Evaluates the Koopman model (and `paper_model`, when given), the local linearization at
/// every start and once at each run's start, and persistence on `test` (already at the
/// model's sample time), from the start indices `config.starts` says.
///
/// # Errors
/// [`ComparisonConfig::validate`]'s before any work; when a model fails to predict or the
/// data do not fit the models.
pub fn evaluate_models(
    model: &KoopmanModel,
    paper_model: Option<&KoopmanModel>,
    test: &Dataset,
    config: &ComparisonConfig,
) -> Result<ModelComparison, ExperimentsError> {
    config.validate()?;
    let dt = model.sample_time();
    let mut horizons = config.horizons.clone();
    let two_seconds = (config.response_duration / dt).round() as usize;
    if !horizons.contains(&two_seconds) {
        horizons.push(two_seconds);
    }
    let history = model.history().max(paper_model.map_or(0, |m| m.history()));
    let (test, first_start) = scored_test_data(test, config.starts, history);
    // Every run is scored from `first_start` on: one that ends before it has nothing to score
    // and no first pose to linearise at.
    if let Some((index, run)) = test
        .runs
        .iter()
        .enumerate()
        .find(|(_, run)| run.inputs.len() <= first_start)
    {
        return Err(ExperimentsError::from(
            tracking::tracking_core::CoreError::InvalidData {
                what: "test data",
                reason: format!(
                    "run {index} (in file order, from 0) has {} steps; the models' history of \
                     {history} steps needs at least {} to score one start",
                    run.inputs.len(),
                    first_start + 1
                ),
            },
        ));
    }
    let wheelbase = config.preset.wheelbase();
    let baseline = LocalLinearization::new(wheelbase, dt)?;
    // The linearization point of a run is its state at t = 0 (after any padding) and its
    // first command.
    let x0_models = test
        .runs
        .iter()
        .map(|run| {
            linearization_at_x0(
                wheelbase,
                dt,
                &run.outputs[first_start..],
                &run.inputs[first_start..],
            )
        })
        .collect::<Result<Vec<_>, _>>()?;
    let persistence = Persistence {
        dt,
        output_dim: 3,
        input_dim: 2,
    };
    let evaluation = EvaluationConfig {
        horizons: horizons.clone(),
        first_start,
    };
    let score = |m: &dyn Model, name: &str| {
        h_step_scores(m, &test, &evaluation).step(|| format!("evaluating {name}"))
    };
    let koopman_scores = score(model, "the Koopman model")?;
    let paper_scores = paper_model
        .map(|m| score(m, "the paper's Koopman model"))
        .transpose()?;
    let baseline_scores = score(&baseline, "the local linearization")?;
    let x0_refs: Vec<&dyn Model> = x0_models.iter().map(|m| m as &dyn Model).collect();
    let x0_scores = h_step_scores_per_run(&x0_refs, &test, &evaluation)
        .step(|| "evaluating the local linearization at x0".to_owned())?;
    let persistence_scores = score(&persistence, "persistence")?;
    let responses = ResponseExperiments::new(config, dt, history)?;
    Ok(ModelComparison {
        koopman: to_metrics(&koopman_scores, Some(responses.errors(model)?)),
        paper_koopman: match (paper_model, paper_scores) {
            (Some(m), Some(scores)) => Some(to_metrics(&scores, Some(responses.errors(m)?))),
            _ => None,
        },
        local_linearization: to_metrics(&baseline_scores, Some(responses.errors(&baseline)?)),
        local_linearization_at_x0: to_metrics(
            &x0_scores,
            Some(responses.errors_at_x0(wheelbase, dt)?),
        ),
        persistence: to_metrics(&persistence_scores, None),
        horizons,
        dt,
        response_duration: config.response_duration,
        starts: config.starts,
        first_start: match config.starts {
            StartIndices::EveryFromRest => 0,
            StartIndices::AfterHistory => history,
        },
    })
}

/// The test data as scored and the first start index: padded with `history` samples of the
/// rest state for [`StartIndices::EveryFromRest`] (so every model is scored from t = 0 on the
/// same starts), as given otherwise.
fn scored_test_data(test: &Dataset, starts: StartIndices, history: usize) -> (Dataset, usize) {
    match starts {
        StartIndices::EveryFromRest => (
            Dataset {
                runs: test
                    .runs
                    .iter()
                    .map(|run| padded_with_rest(run, history))
                    .collect(),
            },
            history,
        ),
        StartIndices::AfterHistory => (test.clone(), history),
    }
}

/// The kinematic bicycle linearised once at the first pose of `outputs` and the first
/// command of `inputs`.
fn linearization_at_x0(
    wheelbase: f64,
    dt: f64,
    outputs: &[Vec<f64>],
    inputs: &[Vec<f64>],
) -> Result<FixedPointLinearization, ExperimentsError> {
    let pose = outputs.first().and_then(|y| Pose::from_slice(y));
    let command = inputs.first().map(|u| Command::new(u[0], u[1]));
    match (pose, command) {
        (Some(pose), Some(command)) => {
            Ok(FixedPointLinearization::new(wheelbase, pose, command, dt)?)
        }
        _ => Err(ExperimentsError::from(
            tracking::tracking_core::CoreError::InvalidData {
                what: "linearization point",
                reason: "a run or case without a pose or a command".to_owned(),
            },
        )),
    }
}

/// The input-response experiments every model is scored on: a steering step and a speed
/// step. The history that makes them is the longest of the models' (the baselines need
/// none), so they are simulated once.
struct ResponseExperiments {
    steering: Vec<ResponseCase>,
    speed: Vec<ResponseCase>,
}

impl ResponseExperiments {
    fn new(config: &ComparisonConfig, dt: f64, history: usize) -> Result<Self, ExperimentsError> {
        let cases = |step| response_cases(config.preset, dt, history, config, step);
        Ok(Self {
            steering: cases(Command::new(0.0, config.steering_step))?,
            speed: cases(Command::new(config.speed_step, 0.0))?,
        })
    }

    /// The response errors of `model`.
    fn errors(&self, model: &dyn Model) -> Result<InputResponse, ExperimentsError> {
        Ok(InputResponse {
            steering: input_response_error(model, &self.steering)?,
            speed: input_response_error(model, &self.speed)?,
        })
    }

    /// The response errors of the linearization at x0: each case linearised at its first
    /// recorded state and command.
    fn errors_at_x0(&self, wheelbase: f64, dt: f64) -> Result<InputResponse, ExperimentsError> {
        let mut errors = [0.0; 2];
        for (slot, cases) in errors.iter_mut().zip([&self.steering, &self.speed]) {
            let models = cases
                .iter()
                .map(|case| linearization_at_x0(wheelbase, dt, &case.outputs, &case.inputs))
                .collect::<Result<Vec<_>, _>>()?;
            let refs: Vec<&dyn Model> = models.iter().map(|m| m as &dyn Model).collect();
            *slot = input_response_error_per_case(&refs, cases)?;
        }
        Ok(InputResponse {
            steering: errors[0],
            speed: errors[1],
        })
    }
}
