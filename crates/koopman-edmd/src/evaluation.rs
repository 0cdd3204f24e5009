//! Evaluation of any [`Model`]: h-step-ahead prediction from every start index of held-out
//! runs, scored by the paper's range-normalised RMSE (eq. 51) and by a skill score, and the
//! error of the predicted response to an input step.

use crate::error::{KoopmanError, check_len, invalid};
use serde::{Deserialize, Serialize};
use tracking_core::CoreError;
use tracking_core::{Dataset, Model, Run};

/// What to evaluate.
#[derive(Debug, Clone, PartialEq)]
pub struct EvaluationConfig {
    /// Horizons in model steps, each >= 1.
    pub horizons: Vec<usize>,
    /// First start index considered in every run (at least the model's history is always
    /// skipped); give the largest history of the models compared so all see the same starts.
    pub first_start: usize,
}

impl Default for EvaluationConfig {
    /// The paper's horizons 2, 5, 10, starting where the model's history allows.
    fn default() -> Self {
        Self {
            horizons: vec![2, 5, 10],
            first_start: 0,
        }
    }
}

impl EvaluationConfig {
    /// Checks the horizons.
    ///
    /// # Errors
    /// [`KoopmanError::InvalidSetting`] for no horizon or a zero horizon.
    pub fn validate(&self) -> Result<(), KoopmanError> {
        if self.horizons.is_empty() || self.horizons.contains(&0) {
            return Err(invalid(
                "horizons",
                format!("{:?} must be non-empty and >= 1", self.horizons),
            ));
        }
        Ok(())
    }
}

/// Scores of one output component at one horizon.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ComponentScore {
    /// Root mean square h-step error (eq. 51a), output units.
    pub rmse: f64,
    /// RMSE / (max - min of the true component over the test set) x 100 % (eq. 51b).
    pub nrmse_range: f64,
    /// RMSE / RMS of the true h-step change `y(k+h) - y(k)` x 100 %: 100 % is no better than
    /// predicting no change.
    pub nrmse_skill: f64,
    /// Number of (start, horizon) pairs scored.
    pub pairs: usize,
}

/// Scores per component and horizon.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HorizonScores {
    /// Horizons, model steps.
    pub horizons: Vec<usize>,
    /// `scores[component][horizon index]`.
    pub scores: Vec<Vec<ComponentScore>>,
}

/// H-step-ahead predictions of `model` over one run from every start index
/// `k >= max(first_start, history)` with `k + horizon <= T`: `(k, y_hat(k + horizon))`.
///
/// # Errors
/// [`KoopmanError::Prediction`] when the model fails.
pub fn h_step_predictions(
    model: &dyn Model,
    run: &Run,
    horizon: usize,
    first_start: usize,
) -> Result<Vec<(usize, Vec<f64>)>, KoopmanError> {
    let history = model.history();
    let mut predictions = Vec::new();
    for k in first_start.max(history)..run.transitions() {
        if k + horizon > run.transitions() {
            break;
        }
        let window = run.window(k, history).ok_or(KoopmanError::WindowTooShort {
            needed: history,
            got: k,
        })?;
        let predicted = model
            .predict(window, &run.inputs[k..k + horizon])
            .map_err(|error| KoopmanError::Prediction {
                run: 0,
                start: k,
                reason: error.to_string(),
            })?;
        if let Some(last) = predicted.last() {
            predictions.push((k, last.clone()));
        }
    }
    Ok(predictions)
}

/// Scores h-step-ahead predictions of `model` on `test` at every horizon of `config`, from
/// every start index (one rollout of the longest horizon per start). Yaw and other angles are
/// compared as given (continuous in the data).
///
/// # Errors
/// [`KoopmanError::Core`] for an invalid data set, [`KoopmanError::InvalidSetting`] for a
/// sample time that differs from the model's or invalid horizons,
/// [`KoopmanError::Prediction`] when the model fails, [`KoopmanError::InvalidSetting`]
/// naming the run length needed when no run is long enough for a horizon,
/// [`CoreError::InvalidData`] for test data in which no output varies.
pub fn h_step_scores(
    model: &dyn Model,
    test: &Dataset,
    config: &EvaluationConfig,
) -> Result<HorizonScores, KoopmanError> {
    h_step_scores_per_run(&vec![model; test.runs.len()], test, config)
}

/// [`h_step_scores`] with one model per run (`models[i]` predicts `test.runs[i]`), for a model
/// built from its run, such as a linearization at the run's initial state. The models must
/// share the sample time, dimensions and history of the first.
///
/// # Errors
/// As [`h_step_scores`], and [`CoreError::Dimension`] when there is not one model per run or
/// the models differ in history.
pub fn h_step_scores_per_run(
    models: &[&dyn Model],
    test: &Dataset,
    config: &EvaluationConfig,
) -> Result<HorizonScores, KoopmanError> {
    config.validate()?;
    test.validate()?;
    check_len("models (one per test run)", test.runs.len(), models.len())?;
    let model = models[0];
    if let Some(other) = models.iter().find(|m| m.history() != model.history()) {
        return Err(KoopmanError::Core(CoreError::Dimension {
            what: "model history (every run's model)",
            expected: model.history(),
            got: other.history(),
        }));
    }
    let first = &test.runs[0];
    if (first.dt - model.sample_time()).abs() > 1e-9 {
        return Err(invalid(
            "test data dt",
            format!(
                "{} differs from the model's sample time {}: resample the data",
                first.dt,
                model.sample_time()
            ),
        ));
    }
    let n_out = first.output_dim();
    if n_out != model.output_dim() || first.input_dim() != model.input_dim() {
        return Err(KoopmanError::Core(CoreError::Dimension {
            what: "test data (outputs)",
            expected: model.output_dim(),
            got: n_out,
        }));
    }
    let max_h = *config.horizons.iter().max().unwrap_or(&1);
    let history = model.history();
    let mut lo = vec![f64::INFINITY; n_out];
    let mut hi = vec![f64::NEG_INFINITY; n_out];
    for run in &test.runs {
        for y in &run.outputs {
            for c in 0..n_out {
                lo[c] = lo[c].min(y[c]);
                hi[c] = hi[c].max(y[c]);
            }
        }
    }
    // Data that never move leave every score undefined (a range and a change of 0): not test
    // data to score a model on. One constant output (the yaw on a straight line) is fine, its
    // scores are NaN.
    if (0..n_out).all(|c| hi[c] - lo[c] == 0.0) {
        return Err(KoopmanError::Core(CoreError::InvalidData {
            what: "test data",
            reason: "no output varies over the runs (every output's range is 0): a robot at \
                     rest gives nothing to score predictions on"
                .to_owned(),
        }));
    }
    let n_h = config.horizons.len();
    let mut error2 = vec![vec![0.0; n_h]; n_out];
    let mut change2 = vec![vec![0.0; n_h]; n_out];
    let mut pairs = vec![0usize; n_h];
    for (run_index, run) in test.runs.iter().enumerate() {
        let transitions = run.transitions();
        for k in config.first_start.max(history)..transitions {
            let steps = max_h.min(transitions - k);
            let window = run.window(k, history).ok_or(KoopmanError::WindowTooShort {
                needed: history,
                got: k,
            })?;
            let predicted = models[run_index]
                .predict(window, &run.inputs[k..k + steps])
                .map_err(|error| KoopmanError::Prediction {
                    run: run_index,
                    start: k,
                    reason: error.to_string(),
                })?;
            for (hi_index, &h) in config.horizons.iter().enumerate() {
                if h > steps {
                    continue;
                }
                let truth = &run.outputs[k + h];
                let now = &run.outputs[k];
                for c in 0..n_out {
                    let e = predicted[h - 1][c] - truth[c];
                    let d = truth[c] - now[c];
                    error2[c][hi_index] += e * e;
                    change2[c][hi_index] += d * d;
                }
                pairs[hi_index] += 1;
            }
        }
    }
    if let Some(h_index) = pairs.iter().position(|&count| count == 0) {
        // Not a fit's "too few samples": the runs are too short for this horizon after the
        // model's history (or the first start), and how long they must be is what to say.
        let h = config.horizons[h_index];
        let first_start = config.first_start.max(history);
        let longest = test.runs.iter().map(|run| run.outputs.len()).max();
        return Err(invalid(
            "horizons",
            format!(
                "no run is long enough to score h = {h} steps: a run needs at least {} samples \
                 ({first_start} steps before the first start, for the model's history, then \
                 {h}), but the longest has {}: use longer runs or shorter horizons",
                first_start + h + 1,
                longest.unwrap_or(0)
            ),
        ));
    }
    let scores = (0..n_out)
        .map(|c| {
            (0..n_h)
                .map(|hi_index| {
                    let count = pairs[hi_index] as f64;
                    let rmse = (error2[c][hi_index] / count).sqrt();
                    let change = (change2[c][hi_index] / count).sqrt();
                    let range = hi[c] - lo[c];
                    ComponentScore {
                        rmse,
                        nrmse_range: percent(rmse, range),
                        nrmse_skill: percent(rmse, change),
                        pairs: pairs[hi_index],
                    }
                })
                .collect()
        })
        .collect();
    Ok(HorizonScores {
        horizons: config.horizons.clone(),
        scores,
    })
}

fn percent(value: f64, scale: f64) -> f64 {
    if scale > 0.0 {
        100.0 * value / scale
    } else {
        f64::NAN
    }
}

/// One input-response experiment: from the same history, two input sequences (a base and a
/// perturbed one, e.g. differing by a steering step) and the true outputs after each input.
#[derive(Debug, Clone, PartialEq)]
pub struct ResponseCase {
    /// History outputs, oldest first (at least the model's history).
    pub outputs: Vec<Vec<f64>>,
    /// History inputs (one fewer than outputs).
    pub inputs: Vec<Vec<f64>>,
    /// Base future inputs.
    pub base_inputs: Vec<Vec<f64>>,
    /// Perturbed future inputs (same length).
    pub perturbed_inputs: Vec<Vec<f64>>,
    /// True outputs after each base input.
    pub true_base: Vec<Vec<f64>>,
    /// True outputs after each perturbed input.
    pub true_perturbed: Vec<Vec<f64>>,
}

/// Input-response error `||d_pred - d_true|| / ||d_true|| x 100 %` where `d` is the
/// difference of the responses to the perturbed and the base inputs, stacked over every step,
/// output component and case (positions in m dominate yaw in rad for a car).
///
/// # Errors
/// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) for cases of inconsistent lengths,
/// [`KoopmanError::Prediction`] when the model fails, [`KoopmanError::InvalidSetting`]
/// when the true difference is zero.
pub fn input_response_error(
    model: &dyn Model,
    cases: &[ResponseCase],
) -> Result<f64, KoopmanError> {
    input_response_error_per_case(&vec![model; cases.len()], cases)
}

/// [`input_response_error`] with one model per case (`models[i]` predicts `cases[i]`).
///
/// # Errors
/// As [`input_response_error`], and [`CoreError::Dimension`] when there is not one model per
/// case.
pub fn input_response_error_per_case(
    models: &[&dyn Model],
    cases: &[ResponseCase],
) -> Result<f64, KoopmanError> {
    check_len("models (one per response case)", cases.len(), models.len())?;
    let (mut error2, mut truth2) = (0.0, 0.0);
    for (index, case) in cases.iter().enumerate() {
        let steps = case.base_inputs.len();
        for (what, len) in [
            ("perturbed inputs", case.perturbed_inputs.len()),
            ("true base response", case.true_base.len()),
            ("true perturbed response", case.true_perturbed.len()),
        ] {
            check_len(what, steps, len)?;
        }
        let window = tracking_core::Window {
            outputs: &case.outputs,
            inputs: &case.inputs,
        };
        let model = models[index];
        let predict = |inputs: &[Vec<f64>]| {
            model
                .predict(window, inputs)
                .map_err(|error| KoopmanError::Prediction {
                    run: index,
                    start: 0,
                    reason: error.to_string(),
                })
        };
        let base = predict(&case.base_inputs)?;
        let perturbed = predict(&case.perturbed_inputs)?;
        for step in 0..steps {
            for c in 0..base[step].len() {
                let d_pred = perturbed[step][c] - base[step][c];
                let d_true = case.true_perturbed[step][c] - case.true_base[step][c];
                error2 += (d_pred - d_true) * (d_pred - d_true);
                truth2 += d_true * d_true;
            }
        }
    }
    if truth2.is_nan() || truth2 <= 0.0 {
        return Err(invalid(
            "input response",
            "the true responses do not differ",
        ));
    }
    Ok(100.0 * (error2 / truth2).sqrt())
}
