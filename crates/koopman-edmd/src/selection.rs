//! Choosing fit options from the data: an actuator rate limit, or the stability option, by
//! fitting one model per candidate on part of the runs and keeping the candidate whose
//! multi-step predictions of the held-out runs are best.
//!
//! The one-step residual cannot make these choices: a wrong rate changes each step's input by
//! little, and the residual hardly moves, while the error of a 2 s rollout, which integrates
//! the wrong ramps, changes by a factor of several (docs/notes/koopman-edmd-lifting-study.md,
//! "The steering-rate limit of `default.toml`", has a sweep).

use crate::error::{KoopmanError, invalid};
use crate::evaluation::{EvaluationConfig, h_step_scores};
use crate::model::KoopmanModel;
use crate::rate_limit::InputRateLimit;
use crate::spec::{ModelSpec, Stability};
use serde::{Deserialize, Serialize};
use tracking_core::{Dataset, Model};

/// What [`select_rate_limit`] tries and how it scores.
#[derive(Debug, Clone, PartialEq)]
pub struct RateSelection {
    /// The command component whose rate limit is chosen.
    pub input: usize,
    /// Candidate rates, command units per second; each positive and finite. "No limit" is
    /// always tried as well.
    pub candidates: Vec<f64>,
    /// The last `validation_runs` runs of the data are held out for scoring.
    pub validation_runs: usize,
    /// Horizon of the score, model steps (e.g. 100 for 2 s at 0.02 s).
    pub horizon: usize,
}

/// The score of one candidate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RateScore {
    /// The rate, or `None` for no limit on the component.
    pub rate: Option<f64>,
    /// Mean over the output components of the skill score at the horizon on the held-out
    /// runs, % (RMSE over the RMS of the true change).
    pub skill: f64,
    /// Relative one-step residual of the fit on the other runs.
    pub residual: f64,
}

/// The outcome of [`select_rate_limit`].
#[derive(Debug, Clone, PartialEq)]
pub struct RateChoice {
    /// `spec` with the chosen limit on the component (or none), to be fitted on all the data.
    pub spec: ModelSpec,
    /// Every candidate's score, in the order tried (no limit first).
    pub scores: Vec<RateScore>,
}

/// Fits `spec` with each candidate rate limit on `selection.input` (replacing any limit the
/// spec has on that component) to all but the last `validation_runs` runs, scores the fits on
/// those runs from the same start indices (the largest history of the fits, so every candidate
/// is judged on the same windows), and returns the spec with the best rate.
///
/// # Errors
/// [`KoopmanError::InvalidSetting`] for no candidate, a candidate that is not positive and
/// finite, a zero horizon, or a split that leaves no run on either side; any error of the fits
/// and the scoring.
pub fn select_rate_limit(
    data: &Dataset,
    spec: &ModelSpec,
    selection: &RateSelection,
) -> Result<RateChoice, KoopmanError> {
    if selection.candidates.is_empty() {
        return Err(invalid("candidates", "no candidate rate"));
    }
    if let Some(rate) = selection
        .candidates
        .iter()
        .find(|rate| !(rate.is_finite() && **rate > 0.0))
    {
        return Err(invalid(
            "candidates",
            format!("{rate} must be positive and finite"),
        ));
    }
    if selection.horizon == 0 {
        return Err(invalid("horizon", "0 must be at least 1"));
    }
    let (training, validation) = split_runs(data, selection.validation_runs)?;
    let with_rate = |rate: Option<f64>| {
        let mut candidate = spec.clone();
        candidate
            .input_rate_limits
            .retain(|limit| limit.input != selection.input);
        if let Some(rate) = rate {
            candidate.input_rate_limits.push(InputRateLimit {
                input: selection.input,
                rate,
            });
        }
        candidate
    };
    let rates: Vec<Option<f64>> = std::iter::once(None)
        .chain(selection.candidates.iter().copied().map(Some))
        .collect();
    let mut fits = Vec::with_capacity(rates.len());
    for &rate in &rates {
        let candidate = with_rate(rate);
        let model = KoopmanModel::fit(&training, &candidate)?;
        fits.push((rate, candidate, model));
    }
    let models: Vec<&KoopmanModel> = fits.iter().map(|(_, _, model)| model).collect();
    let skills = held_out_skills(&models, &validation, selection.horizon)?;
    let mut scores = Vec::with_capacity(fits.len());
    let mut best: Option<(f64, ModelSpec)> = None;
    for ((rate, candidate, model), skill) in fits.into_iter().zip(skills) {
        scores.push(RateScore {
            rate,
            skill,
            residual: model.training().residual,
        });
        if skill.is_finite() && best.as_ref().is_none_or(|(score, _)| skill < *score) {
            best = Some((skill, candidate));
        }
    }
    let spec = best
        .map(|(_, spec)| spec)
        .ok_or_else(|| invalid("candidates", "no candidate gave a finite score"))?;
    Ok(RateChoice { spec, scores })
}

/// The data split into all but the last `validation_runs` runs and those runs.
fn split_runs(data: &Dataset, validation_runs: usize) -> Result<(Dataset, Dataset), KoopmanError> {
    let runs = data.runs.len();
    if validation_runs == 0 || validation_runs >= runs {
        return Err(invalid(
            "validation_runs",
            format!("{validation_runs} must leave at least one of the {runs} runs on each side"),
        ));
    }
    let split = runs - validation_runs;
    Ok((
        Dataset {
            runs: data.runs[..split].to_vec(),
        },
        Dataset {
            runs: data.runs[split..].to_vec(),
        },
    ))
}

/// Each model's mean over the output components of the skill score at `horizon` on
/// `validation`, %, all scored from the same start indices (the largest history of the
/// models, so every candidate is judged on the same windows).
fn held_out_skills(
    models: &[&KoopmanModel],
    validation: &Dataset,
    horizon: usize,
) -> Result<Vec<f64>, KoopmanError> {
    let first_start = models
        .iter()
        .map(|model| Model::history(*model))
        .max()
        .unwrap_or(0);
    let config = EvaluationConfig {
        horizons: vec![horizon],
        first_start,
    };
    // Data finer than the models (a stride in the spec) are scored at the models' rate, as
    // they were fitted.
    let stride = match (models.first(), validation.runs.first()) {
        (Some(model), Some(run)) if run.dt > 0.0 => {
            ((Model::sample_time(*model) / run.dt).round() as usize).max(1)
        }
        _ => 1,
    };
    let resampled;
    let validation = if stride > 1 {
        resampled = crate::data::resample_dataset(validation, stride)?;
        &resampled
    } else {
        validation
    };
    models
        .iter()
        .map(|model| {
            let evaluated = h_step_scores(*model, validation, &config)?;
            let per_output: Vec<f64> = evaluated
                .scores
                .iter()
                .map(|component| component[0].nrmse_skill)
                .collect();
            Ok(per_output.iter().sum::<f64>() / per_output.len().max(1) as f64)
        })
        .collect()
}

/// The score of one stability option in [`select_stability`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StabilityScore {
    /// The option.
    pub stability: Stability,
    /// Mean over the output components of the skill score at the horizon on the held-out
    /// runs, % (RMSE over the RMS of the true change).
    pub skill: f64,
    /// Relative one-step residual of the fit on the other runs.
    pub residual: f64,
    /// Spectral radius of that fit's `A`.
    pub spectral_radius: f64,
}

/// The outcome of [`select_stability`].
#[derive(Debug, Clone, PartialEq)]
pub struct StabilityChoice {
    /// `spec` with the chosen stability option, to be fitted on all the data.
    pub spec: ModelSpec,
    /// Every candidate's score, in the order given.
    pub scores: Vec<StabilityScore>,
}

/// Fits `spec` with each stability option of `candidates` to `training`, scores the fits by
/// their `horizon`-step predictions of the runs of `validation` (as [`select_rate_limit`]
/// does), and returns the spec with the best option whose fit has `rho(A) <= 1` (an
/// unconstrained candidate competes only if its fit is stable). The caller splits the runs,
/// so that augmented copies of the training runs (mirror images) stay out of `validation`.
///
/// Why multi-step: the stable options differ in the one-step residual by a few per cent and
/// in a controller's horizon by more, in either direction; the horizon a controller predicts
/// over is the criterion that matters to it.
///
/// # Errors
/// [`KoopmanError::InvalidSetting`] for no candidate, a zero horizon, no validation run, or no
/// candidate with a stable fit and a finite score; any error of the fits and the scoring.
pub fn select_stability(
    training: &Dataset,
    validation: &Dataset,
    spec: &ModelSpec,
    candidates: &[Stability],
    horizon: usize,
) -> Result<StabilityChoice, KoopmanError> {
    if candidates.is_empty() {
        return Err(invalid("candidates", "no candidate stability option"));
    }
    if horizon == 0 {
        return Err(invalid("horizon", "0 must be at least 1"));
    }
    if validation.runs.is_empty() {
        return Err(invalid("validation", "no validation run"));
    }
    let mut fits = Vec::with_capacity(candidates.len());
    for &stability in candidates {
        let candidate = ModelSpec {
            stability,
            ..spec.clone()
        };
        fits.push((stability, KoopmanModel::fit(training, &candidate)?));
    }
    let models: Vec<&KoopmanModel> = fits.iter().map(|(_, model)| model).collect();
    let skills = held_out_skills(&models, validation, horizon)?;
    let mut scores = Vec::with_capacity(fits.len());
    let mut best: Option<(f64, Stability)> = None;
    for ((stability, model), skill) in fits.into_iter().zip(skills) {
        let spectral_radius = model.training().spectral_radius;
        scores.push(StabilityScore {
            stability,
            skill,
            residual: model.training().residual,
            spectral_radius,
        });
        let eligible = skill.is_finite() && spectral_radius <= 1.0;
        if eligible && best.is_none_or(|(score, _)| skill < score) {
            best = Some((skill, stability));
        }
    }
    let (_, stability) = best.ok_or_else(|| {
        invalid(
            "candidates",
            "no candidate gave a stable fit with a finite score",
        )
    })?;
    Ok(StabilityChoice {
        spec: ModelSpec {
            stability,
            ..spec.clone()
        },
        scores,
    })
}
