//! The network input `xi` of eq. (26): what the RBF observer sees at a control step.

use crate::error::ObserverError;
use serde::{Deserialize, Serialize};
use tracking_core::CoreError;
use tracking_core::{Command, Pose, ReferenceSample};

/// Every feature is clipped into `[-FEATURE_CLIP, FEATURE_CLIP]`, the compact set `M_x` of
/// Assumption 2 on which the network approximates the disturbance.
pub const FEATURE_CLIP: f64 = 1.0;

/// How the network input `xi` is computed from what the closed-loop runner has at step `k`:
/// the measured pose, the reference sample at `k`, and the command (the one applied over the
/// step whose residual is learnt, or the previous command when estimating before a new
/// command is chosen). The paper does not say what the network sees; every map here is scaled
/// so that typical values fall inside the paper's centres `[-0.5, 0.5]`, and clipped to
/// [`FEATURE_CLIP`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum FeatureMap {
    /// `xi = (e_lat / lateral_scale, e_yaw / heading_scale)`, the lateral (m, left positive)
    /// and heading (rad, wrapped) errors of the measured pose against the reference pose.
    TrackingErrors {
        /// Lateral error that maps to 1, m.
        lateral_scale: f64,
        /// Heading error that maps to 1, rad.
        heading_scale: f64,
    },
    /// `xi = ((v - speed_offset) / speed_scale, delta / steering_scale)`.
    Command {
        /// Speed that maps to 0, m/s.
        speed_offset: f64,
        /// Speed deviation that maps to 1, m/s.
        speed_scale: f64,
        /// Steering angle that maps to 1, rad.
        steering_scale: f64,
    },
    /// `xi = radius (cos yaw, sin yaw)`: lets the network represent a body-frame
    /// disturbance, whose world-frame effect rotates with the heading.
    Heading {
        /// Radius of the circle the input lies on (0.5 puts it through four of the paper's
        /// grid centres).
        radius: f64,
    },
    /// The concatenation of several maps, in order.
    Stacked(Vec<FeatureMap>),
}

impl Default for FeatureMap {
    /// Tracking errors scaled by 1 m and 0.5 rad.
    fn default() -> Self {
        Self::TrackingErrors {
            lateral_scale: 1.0,
            heading_scale: 0.5,
        }
    }
}

impl FeatureMap {
    /// Dimension of `xi`.
    pub fn dim(&self) -> usize {
        match self {
            Self::TrackingErrors { .. } | Self::Command { .. } | Self::Heading { .. } => 2,
            Self::Stacked(maps) => maps.iter().map(Self::dim).sum(),
        }
    }

    /// Checks scales and radius (positive, finite) and that a stack is not empty.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) naming the first bad value.
    pub fn validate(&self) -> Result<(), ObserverError> {
        let positive = |name: &'static str, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(ObserverError::Core(CoreError::InvalidParameter {
                    name,
                    value,
                    reason: "must be positive and finite",
                }))
            }
        };
        match self {
            Self::TrackingErrors {
                lateral_scale,
                heading_scale,
            } => {
                positive("lateral_scale", *lateral_scale)?;
                positive("heading_scale", *heading_scale)
            }
            Self::Command {
                speed_offset,
                speed_scale,
                steering_scale,
            } => {
                if !speed_offset.is_finite() {
                    return Err(ObserverError::Core(CoreError::InvalidParameter {
                        name: "speed_offset",
                        value: *speed_offset,
                        reason: "must be finite",
                    }));
                }
                positive("speed_scale", *speed_scale)?;
                positive("steering_scale", *steering_scale)
            }
            Self::Heading { radius } => positive("radius", *radius),
            Self::Stacked(maps) => {
                if maps.is_empty() {
                    return Err(ObserverError::Core(CoreError::InvalidParameter {
                        name: "stacked feature maps",
                        value: 0.0,
                        reason: "needs at least one map",
                    }));
                }
                maps.iter().try_for_each(Self::validate)
            }
        }
    }

    /// The network input `xi`, length [`FeatureMap::dim`], each entry clipped to
    /// [`FEATURE_CLIP`]. Non-finite inputs give non-finite features, which the observer
    /// rejects with a typed error.
    pub fn features(&self, pose: Pose, reference: &ReferenceSample, command: Command) -> Vec<f64> {
        let mut xi = Vec::with_capacity(self.dim());
        self.features_into(pose, reference, command, &mut xi);
        xi
    }

    /// [`FeatureMap::features`] into `xi`, reusing its vector (no allocation once it holds
    /// [`FeatureMap::dim`] entries of capacity).
    pub fn features_into(
        &self,
        pose: Pose,
        reference: &ReferenceSample,
        command: Command,
        xi: &mut Vec<f64>,
    ) {
        xi.clear();
        self.push_features(pose, reference, command, xi);
    }

    fn push_features(
        &self,
        pose: Pose,
        reference: &ReferenceSample,
        command: Command,
        xi: &mut Vec<f64>,
    ) {
        let clip = |value: f64| {
            if value.is_nan() {
                value
            } else {
                value.clamp(-FEATURE_CLIP, FEATURE_CLIP)
            }
        };
        match self {
            Self::TrackingErrors {
                lateral_scale,
                heading_scale,
            } => {
                let (lateral, heading) = pose.tracking_errors(reference.pose);
                xi.push(clip(lateral / lateral_scale));
                xi.push(clip(heading / heading_scale));
            }
            Self::Command {
                speed_offset,
                speed_scale,
                steering_scale,
            } => {
                xi.push(clip((command.v - speed_offset) / speed_scale));
                xi.push(clip(command.delta / steering_scale));
            }
            Self::Heading { radius } => {
                let (sin, cos) = pose.yaw.sin_cos();
                xi.push(clip(radius * cos));
                xi.push(clip(radius * sin));
            }
            Self::Stacked(maps) => {
                for map in maps {
                    map.push_features(pose, reference, command, xi);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    fn reference() -> ReferenceSample {
        ReferenceSample {
            t: 0.0,
            pose: Pose::new(0.0, 5.0, 0.0),
            command: Command::new(5.0, 0.0),
            curvature: 0.0,
        }
    }

    #[test]
    fn tracking_errors_are_scaled_and_clipped() {
        let map = FeatureMap::default();
        // 0.3 m to the right of the line, heading 0.1 rad to the left.
        let xi = map.features(Pose::new(2.0, 4.7, 0.1), &reference(), Command::default());
        assert_abs_diff_eq!(xi[0], -0.3, epsilon = 1e-12);
        assert_abs_diff_eq!(xi[1], 0.2, epsilon = 1e-12);
        let far = map.features(Pose::new(0.0, 0.0, 0.0), &reference(), Command::default());
        assert_abs_diff_eq!(far[0], -FEATURE_CLIP, epsilon = 0.0);
    }

    #[test]
    fn stacked_map_concatenates() {
        let map = FeatureMap::Stacked(vec![
            FeatureMap::Command {
                speed_offset: 5.0,
                speed_scale: 2.0,
                steering_scale: 0.5,
            },
            FeatureMap::Heading { radius: 0.5 },
        ]);
        assert_eq!(map.dim(), 4);
        let xi = map.features(
            Pose::new(0.0, 0.0, std::f64::consts::FRAC_PI_2),
            &reference(),
            Command::new(6.0, -0.1),
        );
        assert_abs_diff_eq!(xi[0], 0.5, epsilon = 1e-12);
        assert_abs_diff_eq!(xi[1], -0.2, epsilon = 1e-12);
        assert_abs_diff_eq!(xi[2], 0.0, epsilon = 1e-12);
        assert_abs_diff_eq!(xi[3], 0.5, epsilon = 1e-12);
    }

    #[test]
    fn validate_rejects_bad_scales() {
        let map = FeatureMap::TrackingErrors {
            lateral_scale: 0.0,
            heading_scale: 1.0,
        };
        assert!(matches!(
            map.validate(),
            Err(ObserverError::Core(CoreError::InvalidParameter {
                name: "lateral_scale",
                ..
            }))
        ));
        assert!(matches!(
            FeatureMap::Stacked(vec![]).validate(),
            Err(ObserverError::Core(CoreError::InvalidParameter { .. }))
        ));
    }
}
