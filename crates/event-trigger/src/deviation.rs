//! The distance between the measured output and the stored optimal prediction that the
//! trigger of eq. (37) compares with its threshold.

use crate::error::{TriggerError, non_negative_finite};
use serde::{Deserialize, Serialize};
use tracking_core::CoreError;
use tracking_core::{Pose, wrap_angle};

/// How `y_tilde(k_j + T | k_j)`, the distance between the measured pose `y(k_j + T)` and the
/// stored prediction `y*(k_j + T | k_j)`, is measured. Yaw differences are wrapped.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum DeviationMeasure {
    /// The paper's Euclidean norm of `(dx, dy, dyaw)`, metres and radians mixed.
    Euclidean,
    /// `sqrt(w_x dx^2 + w_y dy^2 + w_yaw dyaw^2)`.
    Weighted([f64; 3]),
    /// `sqrt(w_lat e_lat^2 + w_yaw dyaw^2)`, with `e_lat` the position difference across the
    /// heading of the reference at that step. Longitudinal drift (running slightly ahead of or
    /// behind the plan) is harmless for tracking and is ignored.
    PathFrame {
        /// Weight of the squared lateral difference, 1/m^2 relative to the threshold's units.
        lateral_weight: f64,
        /// Weight of the squared heading difference.
        heading_weight: f64,
    },
    /// `normalised` (default): the lateral and heading difference of the path-frame form,
    /// normalised by their noise-only covariance `S_j` (`e' S_j^-1 e`, see
    /// `PredictionNoise`), for the chi-square threshold. [`DeviationMeasure::distance`]
    /// gives its unweighted metric part.
    Normalised,
}

impl Default for DeviationMeasure {
    /// The normalised form, for the default chi-square threshold.
    fn default() -> Self {
        Self::Normalised
    }
}

impl DeviationMeasure {
    /// The path-frame form with unit weights (the metric deviation of the paper-form
    /// threshold in the shipped settings before the noise-aware trigger).
    pub fn path_frame() -> Self {
        Self::PathFrame {
            lateral_weight: 1.0,
            heading_weight: 1.0,
        }
    }
}

impl DeviationMeasure {
    /// Checks the weights: finite, non-negative, not all zero.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) naming the bad weight.
    pub fn validate(&self) -> Result<(), TriggerError> {
        let weights: Vec<f64> = match self {
            Self::Euclidean | Self::Normalised => return Ok(()),
            Self::Weighted(weights) => weights.to_vec(),
            Self::PathFrame {
                lateral_weight,
                heading_weight,
            } => vec![*lateral_weight, *heading_weight],
        };
        for weight in &weights {
            non_negative_finite("deviation weight", *weight)?;
        }
        if weights.iter().all(|w| *w == 0.0) {
            return Err(TriggerError::Core(CoreError::InvalidParameter {
                name: "deviation weight",
                value: 0.0,
                reason: "at least one weight must be positive",
            }));
        }
        Ok(())
    }

    /// The distance between `measured` and `predicted`; `path` is the reference pose at the
    /// same step, whose heading defines the lateral direction of the path-frame form. A
    /// non-finite pose gives `+inf`, so that it always fires the trigger.
    pub fn distance(&self, measured: Pose, predicted: Pose, path: Pose) -> f64 {
        let dx = measured.x - predicted.x;
        let dy = measured.y - predicted.y;
        let dyaw = wrap_angle(measured.yaw - predicted.yaw);
        let squared = match self {
            Self::Euclidean => dx * dx + dy * dy + dyaw * dyaw,
            Self::Weighted([wx, wy, wyaw]) => wx * dx * dx + wy * dy * dy + wyaw * dyaw * dyaw,
            Self::PathFrame {
                lateral_weight,
                heading_weight,
            } => {
                let (_, lateral) = path.rotate_into(dx, dy);
                lateral_weight * lateral * lateral + heading_weight * dyaw * dyaw
            }
            Self::Normalised => {
                let (_, lateral) = path.rotate_into(dx, dy);
                lateral * lateral + dyaw * dyaw
            }
        };
        let distance = squared.sqrt();
        if distance.is_finite() {
            distance
        } else {
            f64::INFINITY
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    #[test]
    fn path_frame_ignores_longitudinal_drift() {
        let path = Pose::new(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let predicted = Pose::new(1.0, 1.0, 0.0);
        // 0.5 m along the path (y) and 0.03 m across it (x).
        let measured = Pose::new(1.03, 1.5, 0.04);
        let path_frame = DeviationMeasure::path_frame().distance(measured, predicted, path);
        assert_abs_diff_eq!(
            path_frame,
            (0.03f64.powi(2) + 0.04f64.powi(2)).sqrt(),
            epsilon = 1e-12
        );
        let euclidean = DeviationMeasure::Euclidean.distance(measured, predicted, path);
        assert_abs_diff_eq!(
            euclidean,
            (0.03f64.powi(2) + 0.25 + 0.04f64.powi(2)).sqrt(),
            epsilon = 1e-12
        );
        let weighted =
            DeviationMeasure::Weighted([0.0, 4.0, 0.0]).distance(measured, predicted, path);
        assert_abs_diff_eq!(weighted, 1.0, epsilon = 1e-12);
    }

    #[test]
    fn yaw_difference_is_wrapped_and_nan_fires() {
        let measured = Pose::new(0.0, 0.0, -3.1);
        let predicted = Pose::new(0.0, 0.0, 3.1);
        let distance = DeviationMeasure::Euclidean.distance(measured, predicted, Pose::default());
        assert_abs_diff_eq!(distance, 2.0 * std::f64::consts::PI - 6.2, epsilon = 1e-12);
        let nan = Pose::new(f64::NAN, 0.0, 0.0);
        assert_eq!(
            DeviationMeasure::default().distance(nan, predicted, Pose::default()),
            f64::INFINITY
        );
        assert!(matches!(
            DeviationMeasure::Weighted([0.0; 3]).validate(),
            Err(TriggerError::Core(CoreError::InvalidParameter { .. }))
        ));
    }
}
