//! [`PlantVariation`]: departures of a plant from its preset (a scenario's `[plant.variation]`
//! table): mass and friction factors, actuator time constants, a steering-rate limit, a
//! steering-angle bias and a measurement delay, validated and applied to the preset's model.

use crate::dynamics::PlantModel;
use crate::error::VehicleError;
use crate::models::{KinematicBicycle, SingleTrack};
use crate::parameters::VehicleParameters;
use crate::vehicle::{ActuatedSingleTrack, ActuatorLags, ActuatorLayer, LaggedBicycle, Preset};
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use tracking_core::CoreError;

/// The longest measurement delay a variation accepts, control steps.
pub const MAX_MEASUREMENT_DELAY: usize = 10;

/// Departures of the plant from its preset. Every field defaults to "as the preset"; an
/// unknown key in a file is an error.
///
/// What each option changes, by preset (an option a preset has no such part for is refused
/// with [`VehicleError::UnsupportedVariation`]):
///
/// | option | `car` (CommonRoad ST behind [`ActuatorLayer`]) | `hunter` ([`LaggedBicycle`]) | `kinematic` |
/// |---|---|---|---|
/// | `mass_factor` | `m` scaled, `I_z` kept (a load at the centre of gravity) | refused | refused |
/// | `friction_factor` | `mu` scaled (the linear tyres' forces scale with it) | refused | refused |
/// | `steering_time_constant` | servo gain = 1 / tau | `tau_delta` | refused |
/// | `speed_time_constant` | speed-loop gain = 1 / tau | `tau_v` | refused |
/// | `steering_rate_limit` | CommonRoad's `v_delta` limits = +-limit | refused | refused |
/// | `steering_bias` | added to every steering command | same | same |
/// | `measurement_delay` | the pose measured `n` control steps ago is reported | same | same |
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantVariation {
    /// Factor on the vehicle's mass (1: as the preset).
    pub mass_factor: f64,
    /// Factor on the tyre-road friction coefficient `mu` (1: as the preset; 0.6 is a wet road).
    pub friction_factor: f64,
    /// Steering actuator time constant, s (`None`: as the preset).
    pub steering_time_constant: Option<f64>,
    /// Speed actuator time constant, s (`None`: as the preset).
    pub speed_time_constant: Option<f64>,
    /// Largest steering rate magnitude, rad/s (`None`: as the preset).
    pub steering_rate_limit: Option<f64>,
    /// Constant added to every steering command before the actuators, rad (a misaligned
    /// steering linkage).
    pub steering_bias: f64,
    /// Measurement delay, control steps: each step reports the pose measured this many steps
    /// earlier (0: none; at most [`MAX_MEASUREMENT_DELAY`]).
    pub measurement_delay: usize,
}

impl Default for PlantVariation {
    /// No variation.
    fn default() -> Self {
        Self {
            mass_factor: 1.0,
            friction_factor: 1.0,
            steering_time_constant: None,
            speed_time_constant: None,
            steering_rate_limit: None,
            steering_bias: 0.0,
            measurement_delay: 0,
        }
    }
}

fn invalid(name: &'static str, value: f64, reason: &'static str) -> VehicleError {
    VehicleError::Core(CoreError::InvalidParameter {
        name,
        value,
        reason,
    })
}

fn check_positive(name: &'static str, value: f64) -> Result<(), VehicleError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(invalid(name, value, "must be positive and finite"))
    }
}

impl PlantVariation {
    /// True when nothing departs from the preset.
    pub fn is_none(&self) -> bool {
        *self == Self::default()
    }

    /// Checks every value and that `preset` has what each given option changes.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) naming the
    /// option for a factor, time constant or rate limit that is not positive and finite, a
    /// bias that is not finite (or at least 0.5 rad in magnitude), a delay above
    /// [`MAX_MEASUREMENT_DELAY`]; [`VehicleError::UnsupportedVariation`] for an option the
    /// preset has no part for.
    pub fn validate(&self, preset: Preset) -> Result<(), VehicleError> {
        check_positive("variation.mass_factor", self.mass_factor)?;
        check_positive("variation.friction_factor", self.friction_factor)?;
        for (name, value) in [
            (
                "variation.steering_time_constant",
                self.steering_time_constant,
            ),
            ("variation.speed_time_constant", self.speed_time_constant),
            ("variation.steering_rate_limit", self.steering_rate_limit),
        ] {
            if let Some(value) = value {
                check_positive(name, value)?;
            }
        }
        if !(self.steering_bias.is_finite() && self.steering_bias.abs() < 0.5) {
            return Err(invalid(
                "variation.steering_bias",
                self.steering_bias,
                "must be finite and below 0.5 rad in magnitude",
            ));
        }
        if self.measurement_delay > MAX_MEASUREMENT_DELAY {
            return Err(invalid(
                "variation.measurement_delay",
                self.measurement_delay as f64,
                "must be at most 10 control steps",
            ));
        }
        let given = [
            ("mass_factor", self.mass_factor != 1.0),
            ("friction_factor", self.friction_factor != 1.0),
            (
                "steering_time_constant",
                self.steering_time_constant.is_some(),
            ),
            ("speed_time_constant", self.speed_time_constant.is_some()),
            ("steering_rate_limit", self.steering_rate_limit.is_some()),
        ];
        let supported: &[&str] = match preset {
            Preset::Car => &[
                "mass_factor",
                "friction_factor",
                "steering_time_constant",
                "speed_time_constant",
                "steering_rate_limit",
            ],
            Preset::Hunter => &["steering_time_constant", "speed_time_constant"],
            Preset::Kinematic => &[],
        };
        if let Some((option, _)) = given
            .iter()
            .find(|(option, present)| *present && !supported.contains(option))
        {
            return Err(VehicleError::UnsupportedVariation {
                option,
                preset: preset.name(),
            });
        }
        Ok(())
    }

    /// The preset's model with this variation applied (the steering bias and the measurement
    /// delay act in the plant, not in the model).
    ///
    /// # Errors
    /// As [`PlantVariation::validate`].
    pub fn model(&self, preset: Preset) -> Result<Arc<dyn PlantModel>, VehicleError> {
        self.validate(preset)?;
        if self.is_none() {
            return Ok(preset.model());
        }
        Ok(match preset {
            Preset::Car => {
                let mut parameters = VehicleParameters::bmw_320i();
                parameters.mass *= self.mass_factor;
                parameters.friction *= self.friction_factor;
                if let Some(limit) = self.steering_rate_limit {
                    parameters.steering.rate_min = -limit;
                    parameters.steering.rate_max = limit;
                }
                let mut actuator = ActuatorLayer::default();
                if let Some(tau) = self.steering_time_constant {
                    actuator.steering_gain = 1.0 / tau;
                }
                if let Some(tau) = self.speed_time_constant {
                    actuator.speed_gain = 1.0 / tau;
                }
                Arc::new(ActuatedSingleTrack {
                    model: SingleTrack { parameters },
                    actuator,
                })
            }
            Preset::Hunter => {
                let mut lags = ActuatorLags::hunter();
                if let Some(tau) = self.steering_time_constant {
                    lags.steering_time_constant = tau;
                }
                if let Some(tau) = self.speed_time_constant {
                    lags.speed_time_constant = tau;
                }
                Arc::new(LaggedBicycle {
                    bicycle: KinematicBicycle::new(Preset::Hunter.wheelbase())?,
                    lags,
                })
            }
            Preset::Kinematic => preset.model(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_variation_is_the_preset() {
        for preset in Preset::ALL {
            let varied = PlantVariation::default().model(preset).unwrap();
            assert_eq!(
                format!("{varied:?}"),
                format!("{:?}", preset.model()),
                "{}",
                preset.name()
            );
        }
    }

    #[test]
    fn bad_values_and_unsupported_options_are_named() {
        let cases = [
            (
                PlantVariation {
                    mass_factor: 0.0,
                    ..PlantVariation::default()
                },
                "variation.mass_factor",
            ),
            (
                PlantVariation {
                    friction_factor: f64::NAN,
                    ..PlantVariation::default()
                },
                "variation.friction_factor",
            ),
            (
                PlantVariation {
                    steering_rate_limit: Some(-0.1),
                    ..PlantVariation::default()
                },
                "variation.steering_rate_limit",
            ),
            (
                PlantVariation {
                    steering_bias: f64::INFINITY,
                    ..PlantVariation::default()
                },
                "variation.steering_bias",
            ),
            (
                PlantVariation {
                    measurement_delay: 11,
                    ..PlantVariation::default()
                },
                "variation.measurement_delay",
            ),
        ];
        for (variation, expected) in cases {
            match variation.validate(Preset::Car) {
                Err(VehicleError::Core(CoreError::InvalidParameter { name, .. })) => {
                    assert_eq!(name, expected);
                }
                other => panic!("{expected}: {other:?}"),
            }
        }
        let mass = PlantVariation {
            mass_factor: 1.25,
            ..PlantVariation::default()
        };
        assert!(matches!(
            mass.validate(Preset::Hunter),
            Err(VehicleError::UnsupportedVariation {
                option: "mass_factor",
                preset: "hunter"
            })
        ));
        let lag = PlantVariation {
            steering_time_constant: Some(0.2),
            ..PlantVariation::default()
        };
        assert!(lag.validate(Preset::Hunter).is_ok());
        assert!(matches!(
            lag.validate(Preset::Kinematic),
            Err(VehicleError::UnsupportedVariation {
                option: "steering_time_constant",
                ..
            })
        ));
    }

    #[test]
    fn unknown_keys_are_refused() {
        let error = toml::from_str::<PlantVariation>("mass_factr = 1.2")
            .unwrap_err()
            .to_string();
        assert!(error.contains("mass_factr"), "{error}");
        let parsed: PlantVariation =
            toml::from_str("friction_factor = 0.6\nmeasurement_delay = 1").unwrap();
        assert_eq!(parsed.friction_factor, 0.6);
        assert_eq!(parsed.measurement_delay, 1);
        assert_eq!(parsed.mass_factor, 1.0);
    }
}
