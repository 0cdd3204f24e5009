//! The triggering threshold of eq. (37), `(L_f^T - 1) / (L_f - 1) epsilon_bar`, and its
//! estimate from data: the growth of a model's prediction errors with the horizon.

use crate::deviation::DeviationMeasure;
use crate::error::{TriggerError, positive_finite};
use serde::{Deserialize, Serialize};
use tracking_core::CoreError;
use tracking_core::{Model, Pose, Run};

/// Parameters of the threshold of eq. (37) (Lemma 1): a one-step error bound `epsilon_bar`
/// that propagates through a one-step map with Lipschitz constant `L_f`, so that after `T`
/// steps the deviation from the stored prediction is at most
/// `sum_{i < T} L_f^i epsilon_bar = (L_f^T - 1) / (L_f - 1) epsilon_bar`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TriggerThreshold {
    /// `L_f > 0` (`L_f` in a scenario file). Default: 1.0 (errors add up without growing, the
    /// Lemma-1 bound of a non-expansive one-step map; the threshold is then `T epsilon_bar`).
    #[serde(rename = "L_f")]
    pub lipschitz: f64,
    /// `epsilon_bar > 0`, in the units of the deviation measure. Default: 2e-5 (a 0.04 mm
    /// per-step bound at `L_f = 1`, 0.08 mm at the paper's minimum gap of 4 steps), the
    /// paper-form rule's default, chosen by the sweep in docs/notes/event-trigger-tuning.md
    /// ("The paper-form threshold's sweep").
    pub epsilon_bar: f64,
}

impl Default for TriggerThreshold {
    fn default() -> Self {
        Self {
            lipschitz: 1.0,
            epsilon_bar: 2e-5,
        }
    }
}

impl TriggerThreshold {
    /// Checks that both parameters are positive and finite.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) naming the bad value.
    pub fn validate(&self) -> Result<(), TriggerError> {
        positive_finite("lipschitz", self.lipschitz)?;
        positive_finite("epsilon_bar", self.epsilon_bar)
    }

    /// The threshold after `interval` steps since the last solve: `(L^T - 1) / (L - 1) eps`,
    /// `T eps` for `L = 1`, summed as `eps sum_{i < T} L^i` so that it is exact near `L = 1`.
    /// Zero for `T = 0`.
    pub fn at(&self, interval: usize) -> f64 {
        let mut sum = 0.0;
        let mut power = 1.0;
        for _ in 0..interval {
            sum += power;
            power *= self.lipschitz;
        }
        self.epsilon_bar * sum
    }
}

/// Default false-alarm probability of [`ThresholdRule::ChiSquare`] per check: 0.2, chosen on
/// the robustness suite's tuning cases among 0.01, 0.05 and 0.2 (the largest re-solves most
/// often on noise and tracked best there, with about a third of the intervals at the minimum
/// gap; see docs/notes/event-trigger-tuning.md, "The false-alarm probability `alpha`").
pub const DEFAULT_FALSE_ALARM: f64 = 0.2;

/// What the deviation is compared with (`[controller.trigger.threshold]`, `kind = ...`;
/// unknown kinds and keys are refused).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ThresholdRule {
    /// `kind = "chi_square"` (default): the normalised deviation `d' S_j^-1 d` (two degrees
    /// of freedom: lateral and heading) against the `1 - false_alarm` quantile of the
    /// chi-square distribution, `-2 ln(false_alarm)`. Noise alone fires a check with
    /// probability `false_alarm`, whatever the noise level.
    ChiSquare {
        /// Probability that noise alone fires one check, in `(0, 1)`. Default:
        /// [`DEFAULT_FALSE_ALARM`].
        false_alarm: f64,
    },
    /// `kind = "lipschitz"`: the paper's eq. (37), `(L_f^T - 1) / (L_f - 1) epsilon_bar`,
    /// with a metric deviation (Euclidean, weighted or path frame).
    Lipschitz(TriggerThreshold),
}

impl Default for ThresholdRule {
    fn default() -> Self {
        Self::ChiSquare {
            false_alarm: DEFAULT_FALSE_ALARM,
        }
    }
}

impl ThresholdRule {
    /// Checks the parameters.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) naming the
    /// bad value.
    pub fn validate(&self) -> Result<(), TriggerError> {
        match self {
            Self::ChiSquare { false_alarm } => {
                crate::noise::chi_square_quantile(2, *false_alarm).map(|_| ())
            }
            Self::Lipschitz(threshold) => threshold.validate(),
        }
    }
}

/// `L_f` and `epsilon_bar` fitted to an error curve by [`fit_error_growth`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ErrorGrowth {
    /// The fitted threshold parameters.
    pub threshold: TriggerThreshold,
    /// The error statistic per horizon `h = 1..H` that was fitted, length `H`.
    pub horizons: usize,
    /// RMS over horizons of the relative misfit `(e_h - fit_h) / e_h`.
    pub relative_rms_misfit: f64,
    /// True when `L_f` ended on an end of the search interval `[0.5, 2]`.
    pub at_search_bound: bool,
}

/// Lower and upper end of the `L_f` search, and the grid step.
const LIPSCHITZ_SEARCH: (f64, f64, f64) = (0.5, 2.0, 1e-4);

/// Fits the Lemma-1 curve `e_h = epsilon_bar (L_f^h - 1) / (L_f - 1)` to a model's prediction
/// errors: `error_curves[s][h - 1]` is the deviation of sequence `s` after `h` predicted
/// steps (for instance from [`prediction_error_curves`]). At each horizon the
/// `quantile`-quantile over the sequences is taken (0.5: median; 0.95: an envelope, closer
/// to the bound Lemma 1 speaks of); then `L_f` is searched on a grid of step 1e-4 over
/// `[0.5, 2]`, with the best `epsilon_bar` for each `L_f` in closed form, minimising the
/// relative squared misfit `sum_h ((e_h - fit_h) / e_h)^2` so that short and long horizons
/// weigh alike. Horizons with a zero statistic are left out of the misfit.
///
/// # Errors
/// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) for a quantile outside `[0, 1]`;
/// [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for a non-finite or negative error;
/// [`CoreError::InvalidData`](tracking_core::CoreError::InvalidData) for fewer than two horizons with a positive statistic.
pub fn fit_error_growth(
    error_curves: &[Vec<f64>],
    quantile: f64,
) -> Result<ErrorGrowth, TriggerError> {
    if !(0.0..=1.0).contains(&quantile) {
        return Err(TriggerError::Core(CoreError::InvalidParameter {
            name: "quantile",
            value: quantile,
            reason: "must lie in [0, 1]",
        }));
    }
    for curve in error_curves {
        if let Some(index) = curve.iter().position(|e| !(e.is_finite() && *e >= 0.0)) {
            return Err(TriggerError::Core(CoreError::NonFinite {
                what: "prediction error (must be finite and non-negative)",
                index,
                value: curve[index],
            }));
        }
    }
    let longest = error_curves.iter().map(Vec::len).max().unwrap_or(0);
    let mut statistic = Vec::with_capacity(longest);
    for h in 0..longest {
        let mut values: Vec<f64> = error_curves
            .iter()
            .filter_map(|c| c.get(h).copied())
            .collect();
        values.sort_by(f64::total_cmp);
        let position = quantile * (values.len() - 1) as f64;
        let (low, high) = (position.floor() as usize, position.ceil() as usize);
        let fraction = position - low as f64;
        statistic.push(values[low] + fraction * (values[high] - values[low]));
    }
    let used: Vec<(usize, f64)> = statistic
        .iter()
        .enumerate()
        .filter(|(_, e)| **e > 0.0)
        .map(|(h, e)| (h + 1, *e))
        .collect();
    if used.len() < 2 {
        return Err(TriggerError::Core(CoreError::InvalidData {
            what: "error growth fit",
            reason: format!(
                "needs at least two horizons with a positive error, got {}",
                used.len()
            ),
        }));
    }
    let (low, high, step) = LIPSCHITZ_SEARCH;
    let points = ((high - low) / step).round() as usize;
    let mut best = (f64::INFINITY, low, 0.0);
    for index in 0..=points {
        let lipschitz = low + index as f64 * step;
        let candidate = TriggerThreshold {
            lipschitz,
            epsilon_bar: 1.0,
        };
        // Minimise sum_h (1 - eps S_h / e_h)^2 over eps: eps = sum(r_h) / sum(r_h^2),
        // r_h = S_h / e_h.
        let ratios: Vec<f64> = used.iter().map(|(h, e)| candidate.at(*h) / e).collect();
        let epsilon_bar = ratios.iter().sum::<f64>() / ratios.iter().map(|r| r * r).sum::<f64>();
        let misfit: f64 = ratios.iter().map(|r| (1.0 - epsilon_bar * r).powi(2)).sum();
        if misfit < best.0 {
            best = (misfit, lipschitz, epsilon_bar);
        }
    }
    let (misfit, lipschitz, epsilon_bar) = best;
    Ok(ErrorGrowth {
        threshold: TriggerThreshold {
            lipschitz,
            epsilon_bar,
        },
        horizons: longest,
        relative_rms_misfit: (misfit / used.len() as f64).sqrt(),
        at_search_bound: lipschitz <= low + step / 2.0 || lipschitz >= high - step / 2.0,
    })
}

/// Open-loop prediction errors of `model` over recorded runs: for every start `k` (from the
/// model's history on, every `stride` samples, while `horizon` inputs remain), the model
/// predicts `horizon` steps from the measured window with the recorded inputs, and entry
/// `h - 1` of the curve is `measure.distance(y(k + h), y_hat(k + h | k), y(k + h))` (the true
/// pose serves as the path frame). The result feeds [`fit_error_growth`].
///
/// # Errors
/// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) for a zero horizon or stride;
/// [`TriggerError::Core`] for an invalid run; [`CoreError::Dimension`](tracking_core::CoreError::Dimension) for outputs that
/// are not poses or predictions of the wrong length; [`TriggerError::Model`] when the model
/// fails.
pub fn prediction_error_curves(
    model: &dyn Model,
    runs: &[Run],
    horizon: usize,
    stride: usize,
    measure: &DeviationMeasure,
) -> Result<Vec<Vec<f64>>, TriggerError> {
    if horizon == 0 || stride == 0 {
        return Err(TriggerError::Core(CoreError::InvalidParameter {
            name: if horizon == 0 { "horizon" } else { "stride" },
            value: 0.0,
            reason: "must be at least 1",
        }));
    }
    measure.validate()?;
    let history = model.history();
    let pose_of = |values: &[f64]| {
        Pose::from_slice(values).ok_or(TriggerError::Core(CoreError::Dimension {
            what: "pose",
            expected: 3,
            got: values.len(),
        }))
    };
    let mut curves = Vec::new();
    for run in runs {
        run.validate()?;
        let mut start = history;
        while start + horizon <= run.transitions() {
            let window =
                run.window(start, history)
                    .ok_or(TriggerError::Core(CoreError::InvalidData {
                        what: "prediction error curves",
                        reason: format!("run too short for a window at sample {start}"),
                    }))?;
            let inputs = &run.inputs[start..start + horizon];
            let predicted = model.predict(window, inputs).map_err(TriggerError::Model)?;
            if predicted.len() != horizon {
                return Err(TriggerError::Core(CoreError::Dimension {
                    what: "model prediction",
                    expected: horizon,
                    got: predicted.len(),
                }));
            }
            let mut curve = Vec::with_capacity(horizon);
            for (h, prediction) in predicted.iter().enumerate() {
                let truth = pose_of(&run.outputs[start + h + 1])?;
                curve.push(measure.distance(truth, pose_of(prediction)?, truth));
            }
            curves.push(curve);
            start += stride;
        }
    }
    Ok(curves)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    #[test]
    fn threshold_matches_the_closed_form() {
        let unit = TriggerThreshold {
            lipschitz: 1.0,
            epsilon_bar: 0.002,
        };
        for interval in [0, 1, 4, 20] {
            assert_abs_diff_eq!(unit.at(interval), interval as f64 * 0.002, epsilon = 1e-15);
        }
        let growing = TriggerThreshold {
            lipschitz: 1.3,
            epsilon_bar: 0.002,
        };
        for interval in [1usize, 4, 20] {
            let closed = (1.3f64.powi(interval as i32) - 1.0) / 0.3 * 0.002;
            assert_abs_diff_eq!(growing.at(interval), closed, epsilon = 1e-12 * closed);
        }
        let contracting = TriggerThreshold {
            lipschitz: 0.8,
            epsilon_bar: 0.01,
        };
        let closed = (0.8f64.powi(5) - 1.0) / (0.8 - 1.0) * 0.01;
        assert_abs_diff_eq!(contracting.at(5), closed, epsilon = 1e-15);
    }

    #[test]
    fn fit_recovers_the_generating_parameters() {
        let truth = TriggerThreshold {
            lipschitz: 1.12,
            epsilon_bar: 0.003,
        };
        // Three sequences scaled 0.5, 1, 1.5: the median is the generating curve.
        let curves: Vec<Vec<f64>> = [0.5, 1.0, 1.5]
            .iter()
            .map(|scale| (1..=20).map(|h| scale * truth.at(h)).collect())
            .collect();
        let fit = fit_error_growth(&curves, 0.5).unwrap();
        assert_abs_diff_eq!(fit.threshold.lipschitz, 1.12, epsilon = 1e-4);
        assert_abs_diff_eq!(fit.threshold.epsilon_bar, 0.003, epsilon = 1e-5);
        assert!(fit.relative_rms_misfit < 1e-3);
        assert!(!fit.at_search_bound);
        let envelope = fit_error_growth(&curves, 1.0).unwrap();
        assert_abs_diff_eq!(envelope.threshold.epsilon_bar, 0.0045, epsilon = 1e-5);
    }

    #[test]
    fn fit_rejects_bad_data() {
        assert!(matches!(
            fit_error_growth(&[vec![0.1]], 0.5),
            Err(TriggerError::Core(CoreError::InvalidData { .. }))
        ));
        assert!(matches!(
            fit_error_growth(&[vec![0.1, f64::NAN]], 0.5),
            Err(TriggerError::Core(CoreError::NonFinite { index: 1, .. }))
        ));
        assert!(matches!(
            fit_error_growth(&[vec![0.1, 0.2]], 1.5),
            Err(TriggerError::Core(CoreError::InvalidParameter {
                name: "quantile",
                ..
            }))
        ));
    }
}
