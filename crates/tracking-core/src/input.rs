//! Physical commands (v, delta), their bounds, and the input transforms a model may use.

use crate::error::CoreError;
use serde::{Deserialize, Serialize};

/// A physical command: speed `v` in m/s and front steering angle `delta` in rad.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Command {
    /// Commanded speed, m/s.
    pub v: f64,
    /// Commanded front steering angle, rad.
    pub delta: f64,
}

impl Command {
    /// A command from speed and steering angle.
    pub const fn new(v: f64, delta: f64) -> Self {
        Self { v, delta }
    }

    /// The command as the input vector `[v, delta]`.
    pub fn to_vec(self) -> Vec<f64> {
        vec![self.v, self.delta]
    }

    /// A command from the first two entries of an input vector; `None` if it is shorter.
    pub fn from_slice(values: &[f64]) -> Option<Self> {
        match values {
            [v, delta, ..] => Some(Self::new(*v, *delta)),
            _ => None,
        }
    }
}

/// Bounds on the physical command, and on its change between two control steps.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InputBounds {
    /// Lowest speed command, m/s (non-negative for the product transform).
    pub v_min: f64,
    /// Highest speed command, m/s.
    pub v_max: f64,
    /// Largest steering magnitude, rad (symmetric bound).
    pub delta_max: f64,
    /// Largest speed change between consecutive control steps, m/s; `None` for no bound.
    pub dv_max: Option<f64>,
    /// Largest steering change between consecutive control steps, rad; `None` for no bound.
    pub ddelta_max: Option<f64>,
}

impl Default for InputBounds {
    /// Car-scale bounds: 0 to 10 m/s, 0.5 rad of steering, no rate bounds.
    fn default() -> Self {
        Self {
            v_min: 0.0,
            v_max: 10.0,
            delta_max: 0.5,
            dv_max: None,
            ddelta_max: None,
        }
    }
}

impl InputBounds {
    /// Checks that the bounds describe a non-empty set.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`] naming the first inconsistent bound.
    pub fn validate(&self) -> Result<(), CoreError> {
        let finite = |name, value: f64| {
            if value.is_finite() {
                Ok(())
            } else {
                Err(CoreError::InvalidParameter {
                    name,
                    value,
                    reason: "must be finite",
                })
            }
        };
        finite("v_min", self.v_min)?;
        finite("v_max", self.v_max)?;
        finite("delta_max", self.delta_max)?;
        if self.v_max < self.v_min {
            return Err(CoreError::InvalidParameter {
                name: "v_max",
                value: self.v_max,
                reason: "must not be below v_min",
            });
        }
        if !(self.delta_max > 0.0 && self.delta_max < std::f64::consts::FRAC_PI_2) {
            return Err(CoreError::InvalidParameter {
                name: "delta_max",
                value: self.delta_max,
                reason: "must lie in (0, pi/2)",
            });
        }
        for (name, rate) in [("dv_max", self.dv_max), ("ddelta_max", self.ddelta_max)] {
            if let Some(rate) = rate {
                if !(rate.is_finite() && rate > 0.0) {
                    return Err(CoreError::InvalidParameter {
                        name,
                        value: rate,
                        reason: "must be positive and finite",
                    });
                }
            }
        }
        Ok(())
    }

    /// The command clamped into the magnitude bounds (rate bounds need the previous command:
    /// see [`InputBounds::clamp_with_rate`]).
    pub fn clamp(&self, command: Command) -> Command {
        let v = if command.v.is_finite() {
            command.v
        } else {
            self.v_min.max(0.0)
        };
        let delta = if command.delta.is_finite() {
            command.delta
        } else {
            0.0
        };
        Command::new(
            v.clamp(self.v_min, self.v_max),
            delta.clamp(-self.delta_max, self.delta_max),
        )
    }

    /// The command clamped into the magnitude bounds and, relative to `previous`, into the
    /// rate bounds.
    pub fn clamp_with_rate(&self, command: Command, previous: Command) -> Command {
        let mut clamped = self.clamp(command);
        if let Some(dv) = self.dv_max {
            clamped.v = clamped.v.clamp(previous.v - dv, previous.v + dv);
        }
        if let Some(dd) = self.ddelta_max {
            clamped.delta = clamped
                .delta
                .clamp(previous.delta - dd, previous.delta + dd);
        }
        self.clamp(clamped)
    }

    /// True when the command lies inside the magnitude bounds up to `tolerance`.
    pub fn contains(&self, command: Command, tolerance: f64) -> bool {
        command.v >= self.v_min - tolerance
            && command.v <= self.v_max + tolerance
            && command.delta.abs() <= self.delta_max + tolerance
    }
}

/// One linear inequality `coefficients . u' <= upper` on the model input `u'`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinearInputConstraint {
    /// Row of the inequality, one entry per model input.
    pub coefficients: Vec<f64>,
    /// Right-hand side.
    pub upper: f64,
}

/// How the physical command `u = (v, delta)` maps to the model input `u'` that enters the
/// lifted model `z+ = A z + B u'`.
///
/// The yaw rate of a car-like robot is `v tan(delta) / L`, a product of the two inputs, which a
/// model linear in `(v, delta)` cannot represent. The product transform makes it linear:
/// `u' = (v, v tan(delta))`, inverted by `delta = atan(u'_2 / u'_1)`, and the steering bound
/// `|delta| <= delta_max` becomes the pair of linear constraints
/// `+-u'_2 - tan(delta_max) u'_1 <= 0` (valid for `v >= 0`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InputTransform {
    /// `u' = u = (v, delta)`.
    #[default]
    Identity,
    /// `u' = (v, v tan(delta))`.
    SpeedTimesTanSteer,
}

impl InputTransform {
    /// Physical command to model input.
    pub fn forward(self, command: Command) -> [f64; 2] {
        match self {
            Self::Identity => [command.v, command.delta],
            Self::SpeedTimesTanSteer => [command.v, command.v * command.delta.tan()],
        }
    }

    /// Model input to physical command. For the product transform at (near) zero speed the
    /// steering is not observable in `u'` and is returned as 0.
    pub fn inverse(self, model_input: &[f64]) -> Command {
        let v = model_input.first().copied().unwrap_or(0.0);
        let second = model_input.get(1).copied().unwrap_or(0.0);
        match self {
            Self::Identity => Command::new(v, second),
            Self::SpeedTimesTanSteer => {
                if v.abs() < 1e-9 {
                    Command::new(v, 0.0)
                } else {
                    Command::new(v, (second / v).atan())
                }
            }
        }
    }

    /// The magnitude bounds of `bounds` as linear constraints on the model input.
    pub fn magnitude_constraints(self, bounds: &InputBounds) -> Vec<LinearInputConstraint> {
        let row = |a: f64, b: f64, upper: f64| LinearInputConstraint {
            coefficients: vec![a, b],
            upper,
        };
        match self {
            Self::Identity => vec![
                row(1.0, 0.0, bounds.v_max),
                row(-1.0, 0.0, -bounds.v_min),
                row(0.0, 1.0, bounds.delta_max),
                row(0.0, -1.0, bounds.delta_max),
            ],
            Self::SpeedTimesTanSteer => {
                let tan_max = bounds.delta_max.tan();
                vec![
                    row(1.0, 0.0, bounds.v_max),
                    row(-1.0, 0.0, -bounds.v_min.max(0.0)),
                    row(-tan_max, 1.0, 0.0),
                    row(-tan_max, -1.0, 0.0),
                ]
            }
        }
    }

    /// Bounds on the change of each model input between control steps, derived from the rate
    /// bounds of `bounds`. For the product transform the steering-rate bound is mapped at the
    /// nominal speed `nominal_speed` (`d(v tan delta) ~ v d delta` near straight driving), which
    /// is exact for constant speed and small steering. `None` entries mean no bound.
    pub fn rate_bounds(self, bounds: &InputBounds, nominal_speed: f64) -> [Option<f64>; 2] {
        match self {
            Self::Identity => [bounds.dv_max, bounds.ddelta_max],
            Self::SpeedTimesTanSteer => [
                bounds.dv_max,
                bounds
                    .ddelta_max
                    .map(|dd| dd * nominal_speed.abs().max(1e-6)),
            ],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    #[test]
    fn product_transform_round_trips() {
        let command = Command::new(5.0, -0.2);
        let model_input = InputTransform::SpeedTimesTanSteer.forward(command);
        assert_abs_diff_eq!(model_input[1], 5.0 * (-0.2f64).tan(), epsilon = 1e-15);
        let back = InputTransform::SpeedTimesTanSteer.inverse(&model_input);
        assert_abs_diff_eq!(back.delta, -0.2, epsilon = 1e-12);
        assert_abs_diff_eq!(back.v, 5.0, epsilon = 1e-15);
    }

    #[test]
    fn product_constraints_match_steering_limit() {
        let bounds = InputBounds::default();
        let rows = InputTransform::SpeedTimesTanSteer.magnitude_constraints(&bounds);
        let satisfied = |command: Command| {
            let u = InputTransform::SpeedTimesTanSteer.forward(command);
            rows.iter()
                .all(|r| r.coefficients[0] * u[0] + r.coefficients[1] * u[1] <= r.upper + 1e-12)
        };
        assert!(satisfied(Command::new(5.0, 0.49)));
        assert!(satisfied(Command::new(5.0, -0.5)));
        assert!(!satisfied(Command::new(5.0, 0.51)));
        assert!(!satisfied(Command::new(10.5, 0.0)));
    }

    #[test]
    fn clamp_respects_rate_bounds() {
        let bounds = InputBounds {
            ddelta_max: Some(0.03),
            ..InputBounds::default()
        };
        let clamped = bounds.clamp_with_rate(Command::new(5.0, 0.4), Command::new(5.0, 0.1));
        assert_abs_diff_eq!(clamped.delta, 0.13, epsilon = 1e-12);
        let nan = bounds.clamp(Command::new(f64::NAN, f64::INFINITY));
        assert!(nan.v.is_finite() && nan.delta.is_finite());
    }

    #[test]
    fn validate_rejects_inverted_bounds() {
        let bounds = InputBounds {
            v_min: 3.0,
            v_max: 1.0,
            ..InputBounds::default()
        };
        assert!(matches!(
            bounds.validate(),
            Err(CoreError::InvalidParameter { name: "v_max", .. })
        ));
    }
}
