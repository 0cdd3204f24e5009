//! Table 1 of the paper and more: scores h-step-ahead predictions of a Koopman model, the
//! local linearization (with the preset's wheelbase) and persistence on held-out runs, in the
//! paper's range normalisation and as a skill score, plus the error of the predicted response
//! to steering and speed steps against the plant's true response.

use crate::{ExperimentsError, StepContext};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::collections::BTreeMap;
use tracking::koopman_edmd::{
    ComponentScore, EvaluationConfig, HorizonScores, KoopmanModel, Persistence, ResponseCase,
    h_step_scores, input_response_error, resample_dataset,
};
use tracking::tracking_core::{Command, Dataset, Model, Pose};
use tracking::vehicle_sim::{LocalLinearization, Preset};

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

/// The three models' scores (`metrics.json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelComparison {
    /// The Koopman model.
    pub koopman: ModelScores,
    /// The local linearization of the kinematic bicycle.
    pub local_linearization: ModelScores,
    /// Predicting no change.
    pub persistence: ModelScores,
    /// Horizons scored, model steps.
    #[serde(skip)]
    pub horizons: Vec<usize>,
    /// Model sample time, s.
    #[serde(skip)]
    pub dt: f64,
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

/// Evaluates the Koopman model, the local linearization and persistence on `test` (already
/// at the model's sample time).
///
/// # Errors
/// When a model fails to predict or the data do not fit the models.
pub fn evaluate_models(
    model: &KoopmanModel,
    test: &Dataset,
    config: &ComparisonConfig,
) -> Result<ModelComparison, ExperimentsError> {
    let dt = model.sample_time();
    let mut horizons = config.horizons.clone();
    let two_seconds = (config.response_duration / dt).round() as usize;
    if !horizons.contains(&two_seconds) {
        horizons.push(two_seconds);
    }
    let baseline = LocalLinearization::new(config.preset.wheelbase(), dt)?;
    let persistence = Persistence {
        dt,
        output_dim: 3,
        input_dim: 2,
    };
    let evaluation = EvaluationConfig {
        horizons: horizons.clone(),
        first_start: model.history(),
    };
    let score = |m: &dyn Model, name: &str| {
        h_step_scores(m, test, &evaluation).step(|| format!("evaluating {name}"))
    };
    let koopman_scores = score(model, "the Koopman model")?;
    let baseline_scores = score(&baseline, "the local linearization")?;
    let persistence_scores = score(&persistence, "persistence")?;
    // Every model is scored on the same cases: the history that makes them is the Koopman
    // model's (the baselines need none), so they are simulated once.
    let steering = response_cases(
        config.preset,
        dt,
        model.history(),
        config,
        Command::new(0.0, config.steering_step),
    )?;
    let speed = response_cases(
        config.preset,
        dt,
        model.history(),
        config,
        Command::new(config.speed_step, 0.0),
    )?;
    let response = |m: &dyn Model| -> Result<InputResponse, ExperimentsError> {
        Ok(InputResponse {
            steering: input_response_error(m, &steering)?,
            speed: input_response_error(m, &speed)?,
        })
    };
    Ok(ModelComparison {
        koopman: to_metrics(&koopman_scores, Some(response(model)?)),
        local_linearization: to_metrics(&baseline_scores, Some(response(&baseline)?)),
        persistence: to_metrics(&persistence_scores, None),
        horizons,
        dt,
    })
}
