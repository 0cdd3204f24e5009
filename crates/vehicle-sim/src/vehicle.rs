//! Presets (`car`, `hunter`, `kinematic`), the actuator layers that turn commands `(v, delta)`
//! into model inputs, and [`Vehicle`]: a model plus its state, integrated with RK4.

use crate::disturbance::{Disturbance, DisturbanceValue};
use crate::error::VehicleError;
use crate::integrate::integrate;
use crate::models::{BodyForces, KinematicBicycle, SingleTrack};
use crate::parameters::VehicleParameters;
use serde::{Deserialize, Serialize};
use std::str::FromStr;
use tracking_core::{Command, InputBounds, Pose};

/// Longest internal integration step, s, whatever the sample time.
pub const MAX_INTERNAL_STEP: f64 = 0.01;

/// The ST model's fast eigenvalues are about `-216 / v` 1/s (bmw_320i), so below 2 m/s the
/// internal step is cut to `STIFF_STEP_PER_SPEED * v` (`h |lambda|` about 1.1, well inside
/// RK4's stability interval of 2.78), and never below [`MIN_INTERNAL_STEP`].
pub const STIFF_STEP_PER_SPEED: f64 = 0.005;

/// Shortest internal step, s (reached at and below 0.1 m/s).
pub const MIN_INTERNAL_STEP: f64 = 5e-4;

/// The actuator layer in front of the CommonRoad ST model: a steering servo (proportional on
/// the steering error, then CommonRoad's steering-rate limit), steering saturation, and a speed
/// loop (proportional on the speed error, then CommonRoad's acceleration limits).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ActuatorLayer {
    /// Steering servo gain, 1/s: commanded steering rate = gain x steering error.
    pub steering_gain: f64,
    /// Speed loop gain, 1/s: commanded acceleration = gain x speed error.
    pub speed_gain: f64,
    /// Saturation of the commanded steering angle, rad.
    pub steering_max: f64,
}

impl Default for ActuatorLayer {
    /// Steering gain 10 1/s, speed gain 3 1/s, steering saturation 0.5 rad.
    fn default() -> Self {
        Self {
            steering_gain: 10.0,
            speed_gain: 3.0,
            steering_max: 0.5,
        }
    }
}

impl ActuatorLayer {
    /// The ST inputs `(steering rate, acceleration)` for `command` at steering angle `delta`
    /// and speed `v`, after the vehicle's rate and acceleration limits.
    pub fn inputs(
        &self,
        parameters: &VehicleParameters,
        command: Command,
        delta: f64,
        v: f64,
    ) -> [f64; 2] {
        let target = command.delta.clamp(-self.steering_max, self.steering_max);
        let rate = parameters.constrain_steering_rate(delta, self.steering_gain * (target - delta));
        let acceleration = parameters.constrain_acceleration(v, self.speed_gain * (command.v - v));
        [rate, acceleration]
    }
}

/// First-order actuator lags of a small robot: `v' = (v_cmd - v) / tau_v`,
/// `delta' = (sat(delta_cmd) - delta) / tau_delta`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ActuatorLags {
    /// Speed time constant `tau_v`, s.
    pub speed_time_constant: f64,
    /// Steering time constant `tau_delta`, s.
    pub steering_time_constant: f64,
    /// Steering saturation, rad.
    pub steering_max: f64,
}

/// The model behind a preset, with its actuators.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VehicleDynamics {
    /// The kinematic bicycle driven directly by the command (state `x, y, yaw`).
    Kinematic(KinematicBicycle),
    /// The kinematic bicycle behind first-order lags (state `x, y, yaw, v, delta`).
    LaggedKinematic {
        /// The bicycle.
        bicycle: KinematicBicycle,
        /// The lags.
        lags: ActuatorLags,
    },
    /// The CommonRoad ST model behind [`ActuatorLayer`] (state
    /// `x, y, delta, v, yaw, yaw_rate, slip_angle`).
    SingleTrack {
        /// The model.
        model: SingleTrack,
        /// The actuators.
        actuator: ActuatorLayer,
    },
}

/// Which profile of training data to generate (see `DataConfig`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Profile {
    /// The paper's protocol (section 5.1): runs from rest at the origin, random
    /// piecewise-constant commands over the whole command range.
    #[default]
    Wide,
    /// Near the operating point: runs start at the reference speed with a random heading;
    /// commands stay near the reference and change at a controller's rates.
    Operation,
}

impl Profile {
    /// The profile by name (`wide`, `operation`).
    ///
    /// # Errors
    /// [`VehicleError::UnknownProfile`] for any other name.
    pub fn by_name(name: &str) -> Result<Self, VehicleError> {
        match name {
            "wide" => Ok(Self::Wide),
            "operation" => Ok(Self::Operation),
            _ => Err(VehicleError::UnknownProfile {
                name: name.to_owned(),
            }),
        }
    }

    /// The profile's name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Wide => "wide",
            Self::Operation => "operation",
        }
    }
}

impl FromStr for Profile {
    type Err = VehicleError;
    fn from_str(name: &str) -> Result<Self, Self::Err> {
        Self::by_name(name)
    }
}

/// Command ranges for data generation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DataRanges {
    /// Wide profile: speeds are drawn from `[0, wide_speed_max]`, m/s.
    pub wide_speed_max: f64,
    /// Wide profile: steering is drawn from `[-wide_steering_max, wide_steering_max]`, rad.
    pub wide_steering_max: f64,
    /// Shortest hold time of a command, s.
    pub hold_min: f64,
    /// Longest hold time of a command, s.
    pub hold_max: f64,
    /// Operation profile: speeds within `reference_speed x (1 +- operation_speed_fraction)`.
    pub operation_speed_fraction: f64,
    /// Operation profile: steering within `+-operation_steering_max`, rad.
    pub operation_steering_max: f64,
    /// Operation profile: largest speed change per 0.1 s, m/s.
    pub operation_speed_rate: f64,
    /// Operation profile: largest steering change per 0.1 s, rad.
    pub operation_steering_rate: f64,
}

/// A named plant configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    /// The paper's reproduction plant: CommonRoad ST with the BMW 320i behind the actuator
    /// layer, reference speed 5 m/s, commands `v` in `[0, 10]`, `|delta| <= 0.5`.
    Car,
    /// Robot scale (AgileX Hunter 2.0 geometry): kinematic bicycle with wheelbase 0.65 m,
    /// steering limit 0.461 rad and first-order actuator lags, reference speed 1.5 m/s.
    Hunter,
    /// The paper's model as the plant: kinematic bicycle, L = 2.6 m, 5 m/s, no lags.
    Kinematic,
}

impl Preset {
    /// Every preset.
    pub const ALL: [Preset; 3] = [Preset::Car, Preset::Hunter, Preset::Kinematic];

    /// The preset by name (`car`, `hunter`, `kinematic`).
    ///
    /// # Errors
    /// [`VehicleError::UnknownPreset`] for any other name.
    pub fn by_name(name: &str) -> Result<Self, VehicleError> {
        match name {
            "car" => Ok(Self::Car),
            "hunter" => Ok(Self::Hunter),
            "kinematic" => Ok(Self::Kinematic),
            _ => Err(VehicleError::UnknownPreset {
                name: name.to_owned(),
            }),
        }
    }

    /// The preset's name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Car => "car",
            Self::Hunter => "hunter",
            Self::Kinematic => "kinematic",
        }
    }

    /// Wheelbase, m (the BMW 320i's `l_f + l_r` for `car`).
    pub fn wheelbase(self) -> f64 {
        match self {
            Self::Car => VehicleParameters::bmw_320i().wheelbase(),
            Self::Hunter => 0.65,
            Self::Kinematic => 2.6,
        }
    }

    /// Reference speed, m/s.
    pub fn reference_speed(self) -> f64 {
        match self {
            Self::Car | Self::Kinematic => 5.0,
            Self::Hunter => 1.5,
        }
    }

    /// Command bounds (magnitude only; no rate bounds): `car` and `kinematic` `v` in
    /// `[0, 10]`, `|delta| <= 0.5`; `hunter` `v` in `[0, 3]`, `|delta| <= 0.461`.
    pub fn input_bounds(self) -> InputBounds {
        let (v_max, delta_max) = match self {
            Self::Car | Self::Kinematic => (10.0, 0.5),
            Self::Hunter => (3.0, 0.461),
        };
        InputBounds {
            v_min: 0.0,
            v_max,
            delta_max,
            dv_max: None,
            ddelta_max: None,
        }
    }

    /// Command ranges for data generation: the wide profile spans the command bounds (speeds
    /// up to twice the reference), holds last 0.2 to 2 s; the operation profile stays within
    /// +-20 % of the reference speed and +-0.15 rad, changing by at most 10 % of the reference
    /// speed and 0.03 rad per 0.1 s.
    pub fn data_ranges(self) -> DataRanges {
        let bounds = self.input_bounds();
        DataRanges {
            wide_speed_max: bounds.v_max,
            wide_steering_max: bounds.delta_max,
            hold_min: 0.2,
            hold_max: 2.0,
            operation_speed_fraction: 0.2,
            operation_steering_max: 0.15,
            operation_speed_rate: 0.1 * self.reference_speed(),
            operation_steering_rate: 0.03,
        }
    }

    /// The preset's model and actuators.
    pub fn dynamics(self) -> VehicleDynamics {
        match self {
            Self::Car => VehicleDynamics::SingleTrack {
                model: SingleTrack {
                    parameters: VehicleParameters::bmw_320i(),
                },
                actuator: ActuatorLayer::default(),
            },
            Self::Hunter => VehicleDynamics::LaggedKinematic {
                bicycle: KinematicBicycle::new(0.65).expect("positive literal wheelbase"),
                lags: ActuatorLags {
                    speed_time_constant: 0.3,
                    steering_time_constant: 0.15,
                    steering_max: 0.461,
                },
            },
            Self::Kinematic => VehicleDynamics::Kinematic(
                KinematicBicycle::new(2.6).expect("positive literal wheelbase"),
            ),
        }
    }

    /// A vehicle of this preset at rest at the origin.
    pub fn vehicle(self) -> Vehicle {
        Vehicle::new(self.dynamics())
    }
}

impl FromStr for Preset {
    type Err = VehicleError;
    fn from_str(name: &str) -> Result<Self, Self::Err> {
        Self::by_name(name)
    }
}

/// Full state vector, padded to the largest model (7 entries); unused entries stay 0.
pub type State = [f64; 7];

/// A vehicle: a model with its actuators, and its state.
#[derive(Debug, Clone, PartialEq)]
pub struct Vehicle {
    dynamics: VehicleDynamics,
    state: State,
}

impl Vehicle {
    /// A vehicle at rest at the origin.
    pub fn new(dynamics: VehicleDynamics) -> Self {
        let mut vehicle = Self {
            dynamics,
            state: [0.0; 7],
        };
        vehicle.reset(Pose::default(), 0.0);
        vehicle
    }

    /// The model and actuators.
    pub fn dynamics(&self) -> &VehicleDynamics {
        &self.dynamics
    }

    /// The model's state: `(x, y, yaw)` (kinematic), `(x, y, yaw, v, delta)` (lagged), or
    /// CommonRoad's ST order `(x, y, delta, v, yaw, yaw_rate, slip_angle)`.
    pub fn state(&self) -> &[f64] {
        &self.state[..self.state_dim()]
    }

    /// Length of [`Vehicle::state`].
    pub fn state_dim(&self) -> usize {
        match self.dynamics {
            VehicleDynamics::Kinematic(_) => 3,
            VehicleDynamics::LaggedKinematic { .. } => 5,
            VehicleDynamics::SingleTrack { .. } => 7,
        }
    }

    /// The pose: rear axle for the bicycles, centre of gravity for the ST model.
    pub fn pose(&self) -> Pose {
        pose_of(&self.dynamics, &self.state)
    }

    /// The speed, m/s (the last commanded speed for the lag-free bicycle, which keeps it in an
    /// otherwise unused state entry).
    pub fn speed(&self) -> f64 {
        self.state[3]
    }

    /// The actual steering angle, rad (the last command for the lag-free bicycle).
    pub fn steering(&self) -> f64 {
        match self.dynamics {
            VehicleDynamics::Kinematic(_) | VehicleDynamics::LaggedKinematic { .. } => {
                self.state[4]
            }
            VehicleDynamics::SingleTrack { .. } => self.state[2],
        }
    }

    /// Puts the vehicle at `pose` moving straight at `speed`: actual speed = `speed`, steering,
    /// yaw rate and slip angle 0.
    pub fn reset(&mut self, pose: Pose, speed: f64) {
        self.state = [0.0; 7];
        match self.dynamics {
            VehicleDynamics::Kinematic(_) | VehicleDynamics::LaggedKinematic { .. } => {
                self.state[..3].copy_from_slice(&pose.to_array());
                self.state[3] = speed;
            }
            VehicleDynamics::SingleTrack { .. } => {
                self.state[0] = pose.x;
                self.state[1] = pose.y;
                self.state[3] = speed;
                self.state[4] = pose.yaw;
            }
        }
    }

    /// Sets the full state (padded to 7 entries as [`Vehicle::state`] describes).
    pub fn set_state(&mut self, state: State) {
        self.state = state;
    }

    /// The state reached from `state` at time `t0` by holding `command` for `duration`,
    /// with the disturbance (if any) evaluated along the way; the vehicle itself is unchanged.
    /// Integration: RK4, sub-steps of at most [`MAX_INTERNAL_STEP`], shortened at low speed for
    /// the ST model (see [`STIFF_STEP_PER_SPEED`]).
    ///
    /// # Errors
    /// [`VehicleError::Diverged`] when the state becomes non-finite.
    pub fn simulate(
        &self,
        state: &State,
        command: Command,
        t0: f64,
        duration: f64,
        disturbance: Option<&Disturbance>,
    ) -> Result<State, VehicleError> {
        let value_at = |t: f64| disturbance.map_or(DisturbanceValue::default(), |d| d.value(t));
        let end = match self.dynamics {
            VehicleDynamics::Kinematic(bicycle) => {
                let f = |t: f64, x: &State| {
                    let d = value_at(t);
                    let f = bicycle.derivative(Pose::new(x[0], x[1], x[2]), command);
                    [
                        f[0] + d.velocity_x,
                        f[1] + d.velocity_y,
                        f[2] + d.yaw_rate,
                        0.0,
                        0.0,
                        0.0,
                        0.0,
                    ]
                };
                let mut end = integrate(&f, &|_| MAX_INTERNAL_STEP, t0, state, duration);
                end[3] = command.v;
                end[4] = command.delta;
                end
            }
            VehicleDynamics::LaggedKinematic { bicycle, lags } => {
                let target = command.delta.clamp(-lags.steering_max, lags.steering_max);
                let f = |t: f64, x: &State| {
                    let d = value_at(t);
                    let actual = Command::new(x[3], x[4]);
                    let f = bicycle.derivative(Pose::new(x[0], x[1], x[2]), actual);
                    [
                        f[0] + d.velocity_x,
                        f[1] + d.velocity_y,
                        f[2] + d.yaw_rate,
                        (command.v - x[3]) / lags.speed_time_constant,
                        (target - x[4]) / lags.steering_time_constant,
                        0.0,
                        0.0,
                    ]
                };
                integrate(&f, &|_| MAX_INTERNAL_STEP, t0, state, duration)
            }
            VehicleDynamics::SingleTrack { model, actuator } => {
                let f = |t: f64, x: &State| {
                    let d = value_at(t);
                    let u = actuator.inputs(&model.parameters, command, x[2], x[3]);
                    let st = [x[0], x[1], x[2], x[3], x[4], x[5], x[6]];
                    let forces = BodyForces {
                        lateral_force: d.lateral_force,
                        yaw_moment: d.yaw_moment,
                    };
                    let mut f = model.derivative_with_forces(&st, u, forces);
                    f[0] += d.velocity_x;
                    f[1] += d.velocity_y;
                    f[4] += d.yaw_rate;
                    f
                };
                let max_step = |x: &State| {
                    (STIFF_STEP_PER_SPEED * x[3].abs()).clamp(MIN_INTERNAL_STEP, MAX_INTERNAL_STEP)
                };
                integrate(&f, &max_step, t0, state, duration)
            }
        };
        if end.iter().all(|v| v.is_finite()) {
            Ok(end)
        } else {
            Err(VehicleError::Diverged { t: t0 + duration })
        }
    }

    /// The full state (padded to 7 entries).
    pub fn full_state(&self) -> State {
        self.state
    }
}

/// The pose held in a padded state of the given dynamics.
pub fn pose_of(dynamics: &VehicleDynamics, state: &State) -> Pose {
    match dynamics {
        VehicleDynamics::SingleTrack { .. } => Pose::new(state[0], state[1], state[4]),
        _ => Pose::new(state[0], state[1], state[2]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_preset_is_typed() {
        assert!(matches!(
            Preset::by_name("truck"),
            Err(VehicleError::UnknownPreset { name }) if name == "truck"
        ));
        for preset in Preset::ALL {
            assert_eq!(Preset::by_name(preset.name()).unwrap(), preset);
        }
    }

    #[test]
    fn reset_sets_speed_and_straight_steering() {
        let mut vehicle = Preset::Car.vehicle();
        vehicle.reset(Pose::new(1.0, 2.0, 0.3), 5.0);
        assert_eq!(vehicle.pose(), Pose::new(1.0, 2.0, 0.3));
        assert_eq!(vehicle.speed(), 5.0);
        assert_eq!(vehicle.steering(), 0.0);
        // Holding the same speed straight ahead keeps the car on its line at 5 m/s.
        let end = vehicle
            .simulate(
                &vehicle.full_state(),
                Command::new(5.0, 0.0),
                0.0,
                1.0,
                None,
            )
            .unwrap();
        let pose = pose_of(vehicle.dynamics(), &end);
        assert!((pose.x - (1.0 + 5.0 * 0.3f64.cos())).abs() < 1e-9);
        assert!((pose.y - (2.0 + 5.0 * 0.3f64.sin())).abs() < 1e-9);
    }
}
