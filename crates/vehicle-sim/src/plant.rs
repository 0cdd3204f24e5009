//! [`VehiclePlant`]: a preset with its variation, disturbances and measurement noise (and
//! delay), implementing `tracking_core::Plant`.

use crate::disturbance::{Disturbance, DisturbanceConfig, MeasurementNoise, NoiseGenerator};
use crate::error::{VehicleError, finite};
use crate::integrate::State;
use crate::variation::PlantVariation;
use crate::vehicle::{Preset, Vehicle};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use tracking_core::CoreError;
use tracking_core::{Command, DynError, Plant, PlantStep, Pose};

/// What a [`VehiclePlant`] is built from. The default is the `car` preset without disturbance
/// or noise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantConfig {
    /// The vehicle.
    pub preset: Preset,
    /// Disturbances (none by default).
    #[serde(default)]
    pub disturbance: DisturbanceConfig,
    /// Measurement noise (none by default).
    #[serde(default)]
    pub noise: MeasurementNoise,
    /// Departures from the preset (none by default; `[plant.variation]` in a scenario).
    #[serde(default, skip_serializing_if = "PlantVariation::is_none")]
    pub variation: PlantVariation,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            preset: Preset::Car,
            disturbance: DisturbanceConfig::default(),
            noise: MeasurementNoise::default(),
            variation: PlantVariation::default(),
        }
    }
}

impl PlantConfig {
    /// Checks the disturbance, noise and variation, and that force disturbances only go to the
    /// ST model.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter),
    /// [`VehicleError::UnsupportedDisturbance`] or [`VehicleError::UnsupportedVariation`].
    pub fn validate(&self) -> Result<(), VehicleError> {
        self.disturbance.validate()?;
        self.noise.validate()?;
        self.variation.validate(self.preset)?;
        let takes_forces = self.preset.model().takes_body_forces();
        if let Some(term) = self
            .disturbance
            .terms
            .iter()
            .find(|term| term.channel.is_force() && !takes_forces)
        {
            return Err(VehicleError::UnsupportedDisturbance {
                channel: term.channel.name(),
                preset: self.preset.name(),
            });
        }
        Ok(())
    }
}

/// A simulated vehicle taking physical commands `(v, delta)`.
///
/// Commands are clamped into the preset's [`Preset::input_bounds`] before they reach the
/// actuators (the variation's steering bias is added after the clamp, as a misaligned linkage
/// would). With a measurement delay of `n` steps, each step reports the measurement taken `n`
/// steps earlier (the initial pose, exact, until the delay has passed). Each [`Plant::step`] integrates the step twice from the same state, with and
/// without the disturbance, and reports the difference of the two poses as the disturbance
/// effect.
#[derive(Debug, Clone)]
pub struct VehiclePlant {
    config: PlantConfig,
    vehicle: Vehicle,
    disturbance: Disturbance,
    noise: NoiseGenerator,
    /// Measurements taken but not yet reported (the delay line), oldest first.
    delayed: VecDeque<Pose>,
    /// The undisturbed twin's state ([`PlantStep::equivalent_disturbance_effect`]): started
    /// with the plant at each reset, stepped with the same commands, without the disturbance.
    twin: State,
    time: f64,
}

impl VehiclePlant {
    /// A plant at rest at the origin.
    ///
    /// # Errors
    /// As [`PlantConfig::validate`].
    pub fn new(config: PlantConfig) -> Result<Self, VehicleError> {
        config.validate()?;
        let vehicle = Vehicle::new(config.variation.model(config.preset)?)?;
        let mut plant = Self {
            twin: vehicle.full_state(),
            vehicle,
            disturbance: Disturbance::new(config.disturbance.clone())?,
            noise: NoiseGenerator::new(config.noise)?,
            delayed: VecDeque::new(),
            time: 0.0,
            config,
        };
        plant.fill_delay_line(Pose::default());
        Ok(plant)
    }

    /// Fills the delay line with `pose`, so that the first reports are the exact initial pose.
    fn fill_delay_line(&mut self, pose: Pose) {
        self.delayed.clear();
        self.delayed.extend(std::iter::repeat_n(
            pose,
            self.config.variation.measurement_delay,
        ));
    }

    /// The configuration.
    pub fn config(&self) -> &PlantConfig {
        &self.config
    }

    /// Simulation time since the last reset, s.
    pub fn time(&self) -> f64 {
        self.time
    }

    /// The vehicle (state, speed, steering).
    pub fn vehicle(&self) -> &Vehicle {
        &self.vehicle
    }

    /// One step, with a typed error.
    ///
    /// # Errors
    /// [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for a non-finite command, [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter)
    /// for a duration that is not positive and finite, [`VehicleError::Diverged`].
    pub fn advance(&mut self, command: Command, duration: f64) -> Result<PlantStep, VehicleError> {
        finite("command v", command.v)?;
        finite("command delta", command.delta)?;
        if !(duration.is_finite() && duration > 0.0) {
            return Err(VehicleError::Core(CoreError::InvalidParameter {
                name: "duration",
                value: duration,
                reason: "must be positive and finite",
            }));
        }
        let command = self.config.preset.input_bounds().clamp(command);
        // Added only when set: `-0.0 + 0.0` is `+0.0`, and the unvaried plant must see the
        // very command it was given.
        let bias = self.config.variation.steering_bias;
        let command = if bias == 0.0 {
            command
        } else {
            Command::new(command.v, command.delta + bias)
        };
        let start = self.vehicle.full_state();
        self.disturbance.prepare(self.time + duration);
        let disturbed = if self.config.disturbance.is_empty() {
            self.vehicle
                .simulate(&start, command, self.time, duration, None)?
        } else {
            self.vehicle.simulate(
                &start,
                command,
                self.time,
                duration,
                Some(&self.disturbance),
            )?
        };
        let true_pose = self.vehicle.pose_of(&disturbed);
        let (disturbance_effect, equivalent_disturbance_effect) =
            if self.config.disturbance.is_empty() {
                ([0.0; 3], [0.0; 3])
            } else {
                let nominal = self
                    .vehicle
                    .simulate(&start, command, self.time, duration, None)?;
                let nominal = self.vehicle.pose_of(&nominal);
                let twin_end = self
                    .vehicle
                    .simulate(&self.twin, command, self.time, duration, None)?;
                let equivalent = equivalent_effect(
                    [self.vehicle.pose_of(&start), true_pose],
                    [
                        self.vehicle.pose_of(&self.twin),
                        self.vehicle.pose_of(&twin_end),
                    ],
                );
                self.twin = twin_end;
                (
                    [
                        true_pose.x - nominal.x,
                        true_pose.y - nominal.y,
                        true_pose.yaw - nominal.yaw,
                    ],
                    equivalent,
                )
            };
        self.vehicle.set_state(disturbed)?;
        self.time += duration;
        self.delayed.push_back(self.noise.measure(true_pose));
        let measured = self.delayed.pop_front().unwrap_or(true_pose);
        Ok(PlantStep {
            measured,
            true_pose,
            disturbance_effect,
            equivalent_disturbance_effect,
        })
    }
}

/// [`PlantStep::equivalent_disturbance_effect`] from the plant's poses at the start and end of
/// a step and the twin's: the difference of the two displacements, each in its own vehicle's
/// frame at the start, turned into the world by the plant's heading; the difference of the yaw
/// changes (not wrapped: a step turns by far less than pi).
fn equivalent_effect(plant: [Pose; 2], twin: [Pose; 2]) -> [f64; 3] {
    let in_own_frame = |[start, end]: [Pose; 2]| {
        let (sin, cos) = start.yaw.sin_cos();
        let (dx, dy) = (end.x - start.x, end.y - start.y);
        [cos * dx + sin * dy, -sin * dx + cos * dy]
    };
    let plant_move = in_own_frame(plant);
    let twin_move = in_own_frame(twin);
    let (ex, ey) = (plant_move[0] - twin_move[0], plant_move[1] - twin_move[1]);
    let (sin, cos) = plant[0].yaw.sin_cos();
    [
        cos * ex - sin * ey,
        sin * ex + cos * ey,
        (plant[1].yaw - plant[0].yaw) - (twin[1].yaw - twin[0].yaw),
    ]
}

impl Plant for VehiclePlant {
    fn pose(&self) -> Pose {
        self.vehicle.pose()
    }

    fn reset(&mut self, pose: Pose, speed: f64) {
        self.vehicle.reset(pose, speed);
        self.twin = self.vehicle.full_state();
        self.disturbance.reset();
        self.noise.reset();
        self.fill_delay_line(pose);
        self.time = 0.0;
    }

    fn step(&mut self, command: Command, duration: f64) -> Result<PlantStep, DynError> {
        self.advance(command, duration)
            .map_err(|e| Box::new(e) as DynError)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::disturbance::{DisturbanceChannel, DisturbanceTerm, Signal};

    #[test]
    fn force_disturbance_needs_single_track() {
        let config = PlantConfig {
            preset: Preset::Kinematic,
            disturbance: DisturbanceConfig {
                terms: vec![DisturbanceTerm {
                    channel: DisturbanceChannel::YawMoment,
                    signal: Signal::Constant { value: 100.0 },
                }],
            },
            noise: MeasurementNoise::default(),
            variation: PlantVariation::default(),
        };
        assert!(matches!(
            VehiclePlant::new(config),
            Err(VehicleError::UnsupportedDisturbance {
                channel: "yaw_moment",
                preset: "kinematic"
            })
        ));
    }

    #[test]
    fn bad_step_inputs_are_typed() {
        let mut plant = VehiclePlant::new(PlantConfig::default()).unwrap();
        assert!(matches!(
            plant.advance(Command::new(f64::NAN, 0.0), 0.1),
            Err(VehicleError::Core(CoreError::NonFinite { .. }))
        ));
        assert!(matches!(
            plant.advance(Command::new(1.0, 0.0), 0.0),
            Err(VehicleError::Core(CoreError::InvalidParameter {
                name: "duration",
                ..
            }))
        ));
    }
}
