//! The noise-aware trigger's statistics: a deviation normalised by its noise-only covariance
//! (`d' S^-1 d`), chi-square tail probabilities and quantiles, the covariance of a stored
//! prediction's error `j` steps after the solve ([`PredictionNoise`]); the robust running
//! estimate of the pose measurement noise it reads is [`tracking_core::PoseNoiseSpread`].
//!
//! These are plain functions and types so that any estimator can use them: a Kalman filter
//! tests its innovation `nu` against `chi_square_quantile(3, alpha)` with
//! `normalised_deviation(nu, S)`.

use crate::error::TriggerError;
use serde::{Deserialize, Serialize};
use tracking_core::{Command, CoreError, LiftedModel, Window, erfc};

/// Largest vector [`normalised_deviation`] takes (stack buffers, no allocation).
pub const MAX_NORMALISED_DIM: usize = 6;

/// `d' S^-1 d` for a deviation `d` (length `k`, `1 <= k <= 6`) and its covariance `S`
/// (`k x k`, row-major), by a Cholesky factorisation. Under the hypothesis that `d` is
/// Gaussian with covariance `S`, the result is chi-square with `k` degrees of freedom
/// ([`chi_square_quantile`]). Allocation-free.
///
/// # Errors
/// [`CoreError::Dimension`] for `k` outside `1..=6` or `S` not `k x k`;
/// [`CoreError::NonFinite`] for a non-finite entry; [`CoreError::InvalidData`] when `S` is
/// not positive definite.
pub fn normalised_deviation(deviation: &[f64], covariance: &[f64]) -> Result<f64, TriggerError> {
    let k = deviation.len();
    if k == 0 || k > MAX_NORMALISED_DIM {
        // The nearest allowed length, so that an empty deviation is not told to have 6.
        return Err(CoreError::Dimension {
            what: "normalised deviation (its length must lie in 1..=MAX_NORMALISED_DIM = 6)",
            expected: k.clamp(1, MAX_NORMALISED_DIM),
            got: k,
        }
        .into());
    }
    if covariance.len() != k * k {
        return Err(CoreError::Dimension {
            what: "deviation covariance entries (k x k)",
            expected: k * k,
            got: covariance.len(),
        }
        .into());
    }
    for (index, value) in deviation.iter().chain(covariance).enumerate() {
        if !value.is_finite() {
            return Err(CoreError::NonFinite {
                what: "normalised deviation input",
                index,
                value: *value,
            }
            .into());
        }
    }
    // Cholesky S = L L', then ||L^-1 d||^2.
    let mut lower = [0.0; MAX_NORMALISED_DIM * MAX_NORMALISED_DIM];
    for i in 0..k {
        for j in 0..=i {
            let mut sum = 0.5 * (covariance[i * k + j] + covariance[j * k + i]);
            for p in 0..j {
                sum -= lower[i * k + p] * lower[j * k + p];
            }
            if i == j {
                if sum <= 0.0 || !sum.is_finite() {
                    return Err(CoreError::InvalidData {
                        what: "deviation covariance",
                        reason: format!("not positive definite (pivot {i} is {sum:e})"),
                    }
                    .into());
                }
                lower[i * k + i] = sum.sqrt();
            } else {
                lower[i * k + j] = sum / lower[j * k + j];
            }
        }
    }
    let mut solved = [0.0; MAX_NORMALISED_DIM];
    let mut statistic = 0.0;
    for i in 0..k {
        let mut sum = deviation[i];
        for p in 0..i {
            sum -= lower[i * k + p] * solved[p];
        }
        solved[i] = sum / lower[i * k + i];
        statistic += solved[i] * solved[i];
    }
    Ok(statistic)
}

/// Largest number of degrees of freedom [`chi_square_survival`] takes.
pub const MAX_CHI_SQUARE_DOF: usize = 12;

/// `P(X > x)` for `X` chi-square with `dof` degrees of freedom (`1..=12`), in closed form:
/// `erfc(sqrt(x/2))` for one, `e^(-x/2)` for two, and the recurrence
/// `Q(k + 2, x) = Q(k, x) + (x/2)^(k/2) e^(-x/2) / Gamma(k/2 + 1)`. One for `x <= 0`
/// (minus infinity included), zero for `x = +inf`.
///
/// # Errors
/// [`CoreError::InvalidParameter`] for `dof` outside `1..=12` or a NaN `x`.
pub fn chi_square_survival(dof: usize, x: f64) -> Result<f64, TriggerError> {
    if dof == 0 || dof > MAX_CHI_SQUARE_DOF {
        return Err(CoreError::InvalidParameter {
            name: "chi-square degrees of freedom",
            value: dof as f64,
            reason: "must lie in [1, 12]",
        }
        .into());
    }
    if x.is_nan() {
        return Err(CoreError::InvalidParameter {
            name: "chi-square argument",
            value: x,
            reason: "must not be NaN",
        }
        .into());
    }
    if x <= 0.0 {
        return Ok(1.0);
    }
    if x == f64::INFINITY {
        // The series would multiply (x/2)^(k/2) = inf by e^(-x/2) = 0: NaN.
        return Ok(0.0);
    }
    let half = 0.5 * x;
    let decay = (-half).exp();
    // Start at k = 1 or 2 and step by two.
    let (mut survival, mut term, mut k) = if dof % 2 == 1 {
        // (x/2)^(1/2) e^(-x/2) / Gamma(3/2), Gamma(3/2) = sqrt(pi) / 2.
        (
            erfc(half.sqrt()),
            half.sqrt() * decay * 2.0 / std::f64::consts::PI.sqrt(),
            1,
        )
    } else {
        (decay, half * decay, 2)
    };
    while k < dof {
        survival += term;
        k += 2;
        term *= half / (0.5 * k as f64);
    }
    Ok(survival.clamp(0.0, 1.0))
}

/// The `1 - alpha` quantile of the chi-square distribution with `dof` degrees of freedom:
/// the threshold a statistic exceeds with probability `alpha` under the noise-only
/// hypothesis. `-2 ln(alpha)` in closed form for two degrees of freedom, bisection on
/// [`chi_square_survival`] otherwise.
///
/// The bisection stops at 1e-12 relative, but on the survival function as computed: for odd
/// `dof` that carries the error of [`erfc`] (fractional error below 1.2e-7), so the quantile
/// is accurate to about 2e-7 relative for `alpha <= 0.5` (about 4e-8 at one degree of
/// freedom and `alpha = 0.05`), and less as `alpha` nears 1 (about 5e-5 at `alpha = 0.999`).
/// For even `dof`, without `erfc`, it is accurate to about 1e-12 relative.
///
/// # Errors
/// [`CoreError::InvalidParameter`] for `alpha` outside `(0, 1)` or `dof` outside `1..=12`.
pub fn chi_square_quantile(dof: usize, alpha: f64) -> Result<f64, TriggerError> {
    if !(alpha > 0.0 && alpha < 1.0) {
        return Err(CoreError::InvalidParameter {
            name: "false_alarm",
            value: alpha,
            reason: "must lie in (0, 1)",
        }
        .into());
    }
    chi_square_survival(dof, 1.0)?;
    if dof == 2 {
        return Ok(-2.0 * alpha.ln());
    }
    let (mut low, mut high) = (0.0, 1.0);
    while chi_square_survival(dof, high)? > alpha {
        low = high;
        high *= 2.0;
    }
    for _ in 0..200 {
        let middle = 0.5 * (low + high);
        if chi_square_survival(dof, middle)? > alpha {
            low = middle;
        } else {
            high = middle;
        }
        if high - low <= 1e-12 * high {
            break;
        }
    }
    Ok(0.5 * (low + high))
}

/// Where the trigger's measurement noise `R` comes from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum MeasurementNoise {
    /// Estimated online from the measured poses by [`tracking_core::PoseNoiseSpread`] (the
    /// median over both position axes; default: the
    /// same setting then serves a noiseless simulation and a 5 cm sensor, and a sensor whose
    /// noise changes).
    #[default]
    Estimated,
    /// Fixed standard deviations.
    Fixed {
        /// Position noise per axis, m.
        position: f64,
        /// Heading noise, rad.
        heading: f64,
    },
}

impl MeasurementNoise {
    /// Checks the fixed standard deviations (finite, non-negative).
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`] naming the bad value.
    pub fn validate(&self) -> Result<(), TriggerError> {
        if let Self::Fixed { position, heading } = self {
            crate::error::non_negative_finite("measurement_noise position", *position)?;
            crate::error::non_negative_finite("measurement_noise heading", *heading)?;
        }
        Ok(())
    }
}

/// Number of third differences the trigger's [`tracking_core::PoseNoiseSpread`] keeps by
/// default (5 s at 0.1 s).
pub const DEFAULT_SPREAD_WINDOW: usize = 50;

/// A 3 x 3 matrix, row-major, over `(x, y, yaw)`.
pub type Covariance3 = [f64; 9];

/// The noise-only covariance of a stored prediction's error `j` steps after the solve,
/// `j = 1..=horizon`, in the frame of the pose the plan was solved from, as
///
/// `S_j = Sigma_j + r_p P_j + r_h H_j`,
///
/// with `r_p`, `r_h` the position (per axis) and heading noise variances:
/// - `Sigma_j = C (sum_{i<j} A^i Q A^i') C'`, the model's own one-step error `Q` (the lifted
///   residual covariance on held-out runs, stored in the model file) propagated over `j`
///   steps; zero when no `Q` is given;
/// - `P_j`, `H_j`: how position and heading noise reach the deviation: the noise of the
///   measurement at `k_j + j` itself (identity on its block), plus that of every measured
///   pose in the window the plan was lifted from, through the prediction's sensitivity
///   `G_js = d y*(k_j + j) / d y(k_j - s)` (`P_j = I_xy + sum_s G_js,xy G_js,xy'`).
///
/// The sensitivities are central finite differences of the model's prediction from a
/// window of straight driving at the nominal command (the frame is the plan's, so straight
/// driving along `x` is the general case for a model that predicts in the pose's frame).
#[derive(Debug, Clone, PartialEq)]
pub struct PredictionNoise {
    model: Vec<Covariance3>,
    position: Vec<Covariance3>,
    heading: Vec<Covariance3>,
}

impl PredictionNoise {
    /// From its parts, one entry per interval `j = 1..=horizon`: `model[j - 1] = Sigma_j`,
    /// `position[j - 1] = P_j`, `heading[j - 1] = H_j` (each 3 x 3, row-major, symmetric
    /// positive semi-definite). An estimator that has its own covariances (a Kalman filter's
    /// predicted output covariance) passes them here.
    ///
    /// # Errors
    /// [`CoreError::Dimension`] for lists of different lengths or an empty one;
    /// [`CoreError::NonFinite`] for a non-finite entry; [`CoreError::InvalidData`] for a
    /// matrix that is not symmetric or has a negative diagonal.
    pub fn new(
        model: Vec<Covariance3>,
        position: Vec<Covariance3>,
        heading: Vec<Covariance3>,
    ) -> Result<Self, TriggerError> {
        for list in [&position, &heading] {
            if list.len() != model.len() {
                return Err(CoreError::Dimension {
                    what: "prediction noise intervals",
                    expected: model.len(),
                    got: list.len(),
                }
                .into());
            }
        }
        if model.is_empty() {
            return Err(CoreError::Dimension {
                what: "prediction noise intervals (at least one)",
                expected: 1,
                got: 0,
            }
            .into());
        }
        for matrix in model.iter().chain(&position).chain(&heading) {
            if let Some(index) = matrix.iter().position(|v| !v.is_finite()) {
                return Err(CoreError::NonFinite {
                    what: "prediction noise covariance",
                    index,
                    value: matrix[index],
                }
                .into());
            }
            let scale = matrix.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let symmetric = (0..3).all(|r| {
                (0..3).all(|c| (matrix[3 * r + c] - matrix[3 * c + r]).abs() <= 1e-9 * scale)
            });
            if !symmetric || (0..3).any(|i| matrix[4 * i] < 0.0) {
                return Err(CoreError::InvalidData {
                    what: "prediction noise covariance",
                    reason: "must be symmetric with a non-negative diagonal".to_owned(),
                }
                .into());
            }
        }
        Ok(Self {
            model,
            position,
            heading,
        })
    }

    /// Without a model: the measurement's own noise now and at the solve (the plan starts
    /// from a measured pose), `P_j = 2 I_xy`, `H_j = 2`, `Sigma_j = 0`.
    pub fn measurement_only(horizon: usize) -> Self {
        let position = [2.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0];
        let heading = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0];
        Self {
            model: vec![[0.0; 9]; horizon],
            position: vec![position; horizon],
            heading: vec![heading; horizon],
        }
    }

    /// From a lifted model (its prediction and, when given, its one-step lifted residual
    /// covariance `residual_covariance`, `n_lift x n_lift` in the model's lifted
    /// coordinates), for plans of up to `horizon` steps driven at `nominal`. A bilinear
    /// model's `N_i` are left out of the propagation of `Q`.
    ///
    /// # Errors
    /// [`TriggerError::Model`] when the model fails to predict; [`CoreError::Dimension`]
    /// for a covariance of the wrong shape or a model whose output is not a pose;
    /// [`CoreError::NonFinite`] for a non-finite sensitivity or covariance.
    pub fn from_model(
        model: &dyn LiftedModel,
        residual_covariance: Option<faer::MatRef<'_, f64>>,
        nominal: Command,
        horizon: usize,
    ) -> Result<Self, TriggerError> {
        if model.output_dim() != 3 {
            return Err(CoreError::Dimension {
                what: "model output (a pose)",
                expected: 3,
                got: model.output_dim(),
            }
            .into());
        }
        let history = model.history();
        let dt = model.sample_time();
        let outputs: Vec<Vec<f64>> = (0..=history)
            .map(|i| vec![nominal.v * dt * (i as f64 - history as f64), 0.0, 0.0])
            .collect();
        let inputs = vec![vec![nominal.v, nominal.delta]; history];
        let future = vec![vec![nominal.v, nominal.delta]; horizon];
        let identity = Self::measurement_only(horizon);
        let mut position: Vec<Covariance3> = identity
            .position
            .iter()
            .map(|_| measurement_block(0))
            .collect();
        let mut heading: Vec<Covariance3> = identity
            .heading
            .iter()
            .map(|_| measurement_block(2))
            .collect();
        let mut perturbed = outputs.clone();
        for sample in 0..=history {
            for component in 0..3 {
                let step = if component == 2 { 1e-5 } else { 1e-4 };
                let mut predict = |delta: f64| {
                    perturbed[sample][component] = outputs[sample][component] + delta;
                    let window = Window {
                        outputs: &perturbed,
                        inputs: &inputs,
                    };
                    let predicted = model.predict(window, &future).map_err(TriggerError::Model);
                    perturbed[sample][component] = outputs[sample][component];
                    predicted
                };
                let plus = predict(step)?;
                let minus = predict(-step)?;
                let target = if component == 2 {
                    &mut heading
                } else {
                    &mut position
                };
                for (j, covariance) in target.iter_mut().enumerate() {
                    let mut gradient = [0.0; 3];
                    for (i, g) in gradient.iter_mut().enumerate() {
                        *g = (plus[j][i] - minus[j][i]) / (2.0 * step);
                    }
                    if let Some(index) = gradient.iter().position(|g| !g.is_finite()) {
                        return Err(CoreError::NonFinite {
                            what: "prediction sensitivity to the measured pose",
                            index,
                            value: gradient[index],
                        }
                        .into());
                    }
                    for r in 0..3 {
                        for c in 0..3 {
                            covariance[3 * r + c] += gradient[r] * gradient[c];
                        }
                    }
                }
            }
        }
        let model_part = match residual_covariance {
            None => vec![[0.0; 9]; horizon],
            Some(q) => propagated_model_error(model, q, horizon)?,
        };
        Ok(Self {
            model: model_part,
            position,
            heading,
        })
    }

    /// The longest interval covered.
    pub fn horizon(&self) -> usize {
        self.model.len()
    }

    /// `S_j` for `steps = j` (clamped into `1..=horizon`) and the noise variances
    /// `position_variance` (per axis, m^2) and `heading_variance` (rad^2).
    pub fn covariance(
        &self,
        steps: usize,
        position_variance: f64,
        heading_variance: f64,
    ) -> Covariance3 {
        let Some(last) = self.model.len().checked_sub(1) else {
            return [0.0; 9];
        };
        let j = steps.clamp(1, last + 1) - 1;
        let mut covariance = self.model[j];
        for (i, value) in covariance.iter_mut().enumerate() {
            *value +=
                position_variance * self.position[j][i] + heading_variance * self.heading[j][i];
        }
        covariance
    }

    /// The model-error part `Sigma_j` alone.
    pub fn model_error(&self, steps: usize) -> Covariance3 {
        self.covariance(steps, 0.0, 0.0)
    }
}

/// The measured pose's own noise on component `component`'s block (`x, y` for 0, yaw for 2):
/// `I_xy` or the yaw unit, for [`PredictionNoise::new`].
pub fn measurement_block(component: usize) -> Covariance3 {
    let mut covariance = [0.0; 9];
    if component == 2 {
        covariance[8] = 1.0;
    } else {
        covariance[0] = 1.0;
        covariance[4] = 1.0;
    }
    covariance
}

/// `C (sum_{i<j} A^i Q A^i') C'`, `j = 1..=horizon`.
fn propagated_model_error(
    model: &dyn LiftedModel,
    q: faer::MatRef<'_, f64>,
    horizon: usize,
) -> Result<Vec<Covariance3>, TriggerError> {
    let (a, c) = (model.a(), model.c());
    let n = a.nrows();
    if q.nrows() != n || q.ncols() != n {
        return Err(CoreError::Dimension {
            what: "residual covariance (n_lift x n_lift)",
            expected: n,
            got: q.nrows().max(q.ncols()),
        }
        .into());
    }
    if c.nrows() != 3 || c.ncols() != n {
        return Err(CoreError::Dimension {
            what: "output matrix C (3 x n_lift)",
            expected: n,
            got: c.ncols(),
        }
        .into());
    }
    let mut sum = q.to_owned();
    let mut result = Vec::with_capacity(horizon);
    for _ in 0..horizon {
        let output = c * &sum * c.transpose();
        let mut covariance = [0.0; 9];
        for r in 0..3 {
            for col in 0..3 {
                covariance[3 * r + col] = 0.5 * (output[(r, col)] + output[(col, r)]);
            }
        }
        if let Some(index) = covariance.iter().position(|v| !v.is_finite()) {
            return Err(CoreError::NonFinite {
                what: "propagated model error covariance",
                index,
                value: covariance[index],
            }
            .into());
        }
        result.push(covariance);
        sum = a * &sum * a.transpose() + q;
    }
    Ok(result)
}

/// The path-frame part of a deviation and its covariance: `e = (lateral, heading)` of
/// `measured - predicted` across the reference heading `path_yaw`, and the 2 x 2 covariance
/// of `e` from `covariance` (3 x 3 over `(x, y, yaw)` in a frame of heading `frame_yaw`).
pub fn path_frame_deviation(
    deviation: [f64; 3],
    covariance: &Covariance3,
    path_yaw: f64,
    frame_yaw: f64,
) -> ([f64; 2], [f64; 4]) {
    let (sin, cos) = path_yaw.sin_cos();
    let lateral = -sin * deviation[0] + cos * deviation[1];
    // The lateral direction in the covariance's frame.
    let (sin_rel, cos_rel) = (path_yaw - frame_yaw).sin_cos();
    let n = [-sin_rel, cos_rel];
    let s = covariance;
    let lateral_variance = n[0] * n[0] * s[0] + n[0] * n[1] * (s[1] + s[3]) + n[1] * n[1] * s[4];
    let cross = 0.5 * (n[0] * (s[2] + s[6]) + n[1] * (s[5] + s[7]));
    (
        [lateral, deviation[2]],
        [lateral_variance, cross, cross, s[8]],
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    #[test]
    fn chi_square_matches_closed_forms_and_tables() {
        // Table values of the 0.95 and 0.99 quantiles.
        for (dof, alpha, table) in [
            (1, 0.05, 3.841_458_820_694_124),
            (1, 0.01, 6.634_896_601_021_213),
            (2, 0.05, 5.991_464_547_107_979),
            (3, 0.05, 7.814_727_903_251_178),
            (3, 0.01, 11.344_866_730_144_37),
            (4, 0.05, 9.487_729_036_781_154),
            (6, 0.01, 16.811_893_829_770_94),
        ] {
            let quantile = chi_square_quantile(dof, alpha).unwrap();
            assert_abs_diff_eq!(quantile, table, epsilon = 2e-5 * table);
        }
        assert_abs_diff_eq!(
            chi_square_survival(2, 3.0).unwrap(),
            (-1.5f64).exp(),
            epsilon = 1e-15
        );
        assert!(chi_square_quantile(2, 0.0).is_err());
        assert!(chi_square_quantile(13, 0.1).is_err());
    }

    #[test]
    fn chi_square_survival_is_zero_at_infinity_and_one_from_zero_down() {
        // Odd dof >= 3 and even dof >= 4 once gave NaN at infinity (inf * 0 in the series).
        for dof in 1..=MAX_CHI_SQUARE_DOF {
            assert_eq!(
                chi_square_survival(dof, f64::INFINITY).unwrap(),
                0.0,
                "{dof}"
            );
            for x in [0.0, -0.0, -1.0, f64::NEG_INFINITY] {
                assert_eq!(chi_square_survival(dof, x).unwrap(), 1.0, "{dof} {x}");
            }
            // The largest finite argument underflows to zero without NaN.
            assert_eq!(chi_square_survival(dof, f64::MAX).unwrap(), 0.0, "{dof}");
        }
        assert!(matches!(
            chi_square_survival(3, f64::NAN),
            Err(TriggerError::Core(CoreError::InvalidParameter {
                name: "chi-square argument",
                ..
            }))
        ));
    }

    #[test]
    fn normalised_deviation_is_the_mahalanobis_form() {
        // S = [[4, 1], [1, 2]], S^-1 = [[2, -1], [-1, 4]] / 7.
        let statistic = normalised_deviation(&[1.0, 2.0], &[4.0, 1.0, 1.0, 2.0]).unwrap();
        assert_abs_diff_eq!(statistic, (2.0 - 4.0 + 16.0) / 7.0, epsilon = 1e-12);
        assert!(matches!(
            normalised_deviation(&[1.0, 2.0], &[1.0, 2.0, 2.0, 1.0]),
            Err(TriggerError::Core(CoreError::InvalidData { .. }))
        ));
        assert!(matches!(
            normalised_deviation(&[1.0], &[1.0, 0.0]),
            Err(TriggerError::Core(CoreError::Dimension { .. }))
        ));
        assert!(matches!(
            normalised_deviation(&[f64::NAN], &[1.0]),
            Err(TriggerError::Core(CoreError::NonFinite { .. }))
        ));
    }

    #[test]
    fn a_deviation_of_a_length_outside_1_to_6_names_the_allowed_range() {
        // An empty one was once told "expected length 6, got 0".
        let message = normalised_deviation(&[], &[]).unwrap_err().to_string();
        assert!(
            message.contains("1..=MAX_NORMALISED_DIM = 6") && message.contains("length 1, got 0"),
            "{message}"
        );
        let message = normalised_deviation(&[0.0; 7], &[0.0; 49])
            .unwrap_err()
            .to_string();
        assert!(message.contains("length 6, got 7"), "{message}");
    }

    #[test]
    fn lateral_variance_follows_the_frame() {
        // Covariance with variance 4 along x and 1 along y of the plan's frame; the path runs
        // at 90 degrees to it, so its lateral direction is the frame's -x.
        let covariance = [4.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.5];
        let half_pi = std::f64::consts::FRAC_PI_2;
        let (e, s) = path_frame_deviation([0.3, 0.1, 0.2], &covariance, half_pi, 0.0);
        assert_abs_diff_eq!(e[0], -0.3, epsilon = 1e-12);
        assert_abs_diff_eq!(e[1], 0.2, epsilon = 1e-12);
        assert_abs_diff_eq!(s[0], 4.0, epsilon = 1e-12);
        assert_abs_diff_eq!(s[3], 0.5, epsilon = 1e-12);
        let (_, same) = path_frame_deviation([0.0; 3], &covariance, half_pi, half_pi);
        assert_abs_diff_eq!(same[0], 1.0, epsilon = 1e-12);
    }
}
