//! Presets (`car`, `hunter`, `kinematic`), the actuator layers that turn commands `(v, delta)`
//! into model inputs ([`LaggedBicycle`], [`ActuatedSingleTrack`]), and [`Vehicle`]: a
//! [`PlantModel`] plus its state, integrated with RK4.

use crate::disturbance::{Disturbance, DisturbanceValue};
use crate::dynamics::{MAX_INPUT_DIM, PlantModel, VehicleModel, advance};
use crate::error::VehicleError;
use crate::integrate::State;
use crate::models::{BodyForces, KinematicBicycle, SingleTrack, single_track_max_step};
use crate::parameters::VehicleParameters;
use serde::{Deserialize, Serialize};
use std::str::FromStr;
use std::sync::Arc;
use tracking_core::{Command, CoreError, InputBounds, Pose};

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

impl ActuatorLags {
    /// The `hunter` preset's lags: `tau_v` = 0.3 s, `tau_delta` = 0.15 s, steering saturation
    /// 0.461 rad.
    pub fn hunter() -> Self {
        Self {
            speed_time_constant: 0.3,
            steering_time_constant: 0.15,
            steering_max: 0.461,
        }
    }
}

/// The kinematic bicycle behind first-order lags ([`ActuatorLags`]): state
/// `x, y, yaw, v, delta` (rear axle, actual speed and steering), input the command
/// `v, delta` (the steering command saturated inside the model).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaggedBicycle {
    /// The bicycle.
    pub bicycle: KinematicBicycle,
    /// The lags.
    pub lags: ActuatorLags,
}

impl VehicleModel for LaggedBicycle {
    fn state_names(&self) -> &'static [&'static str] {
        &["x", "y", "yaw", "v", "delta"]
    }
    fn input_names(&self) -> &'static [&'static str] {
        &["v", "delta"]
    }
    fn derivative(&self, state: &[f64], input: &[f64], _forces: BodyForces, rate: &mut [f64]) {
        let lags = &self.lags;
        let target = input[1].clamp(-lags.steering_max, lags.steering_max);
        let actual = Command::new(state[3], state[4]);
        let f = self
            .bicycle
            .derivative(Pose::new(state[0], state[1], state[2]), actual);
        rate[..3].copy_from_slice(&f);
        rate[3] = (input[0] - state[3]) / lags.speed_time_constant;
        rate[4] = (target - state[4]) / lags.steering_time_constant;
    }
    fn pose_indices(&self) -> [usize; 3] {
        [0, 1, 2]
    }
    /// Actual speed `speed`, steering 0.
    fn initial_state(&self, pose: Pose, speed: f64, state: &mut [f64]) {
        state[..3].copy_from_slice(&pose.to_array());
        state[3] = speed;
    }
}

impl PlantModel for LaggedBicycle {
    /// The command is the lags' target.
    fn command_input(&self, command: Command, input: &mut [f64]) {
        input.copy_from_slice(&[command.v, command.delta]);
    }
}

/// The CommonRoad ST model behind [`ActuatorLayer`]: state
/// `x, y, delta, v, yaw, yaw_rate, slip_angle` (centre of gravity), input the command
/// `v, delta`, turned into steering rate and acceleration from the state at every evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActuatedSingleTrack {
    /// The model.
    pub model: SingleTrack,
    /// The actuators.
    pub actuator: ActuatorLayer,
}

impl VehicleModel for ActuatedSingleTrack {
    fn state_names(&self) -> &'static [&'static str] {
        VehicleModel::state_names(&self.model)
    }
    fn input_names(&self) -> &'static [&'static str] {
        &["v", "delta"]
    }
    fn derivative(&self, state: &[f64], input: &[f64], forces: BodyForces, rate: &mut [f64]) {
        let command = Command::new(input[0], input[1]);
        let u = self
            .actuator
            .inputs(&self.model.parameters, command, state[2], state[3]);
        VehicleModel::derivative(&self.model, state, &u, forces, rate);
    }
    fn max_step(&self, state: &[f64]) -> f64 {
        single_track_max_step(state[3])
    }
    fn pose_indices(&self) -> [usize; 3] {
        self.model.pose_indices()
    }
    fn initial_state(&self, pose: Pose, speed: f64, state: &mut [f64]) {
        self.model.initial_state(pose, speed, state);
    }
    fn takes_body_forces(&self) -> bool {
        true
    }
}

impl PlantModel for ActuatedSingleTrack {
    /// The command goes to the actuator layer.
    fn command_input(&self, command: Command, input: &mut [f64]) {
        input.copy_from_slice(&[command.v, command.delta]);
    }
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
    pub fn model(self) -> Arc<dyn PlantModel> {
        match self {
            Self::Car => Arc::new(ActuatedSingleTrack {
                model: SingleTrack {
                    parameters: VehicleParameters::bmw_320i(),
                },
                actuator: ActuatorLayer::default(),
            }),
            Self::Hunter => Arc::new(LaggedBicycle {
                bicycle: KinematicBicycle::new(0.65).expect("positive literal wheelbase"),
                lags: ActuatorLags::hunter(),
            }),
            Self::Kinematic => {
                Arc::new(KinematicBicycle::new(2.6).expect("positive literal wheelbase"))
            }
        }
    }

    /// A vehicle of this preset at rest at the origin.
    pub fn vehicle(self) -> Vehicle {
        Vehicle::new(self.model()).expect("preset states fit MAX_STATE_DIM")
    }
}

impl FromStr for Preset {
    type Err = VehicleError;
    fn from_str(name: &str) -> Result<Self, Self::Err> {
        Self::by_name(name)
    }
}

/// A vehicle: a [`PlantModel`] and its state.
#[derive(Debug, Clone)]
pub struct Vehicle {
    model: Arc<dyn PlantModel>,
    state: State,
}

impl Vehicle {
    /// A vehicle of `model` at rest at the origin.
    ///
    /// # Errors
    /// [`VehicleError::StateTooLong`] or [`CoreError::Dimension`](tracking_core::CoreError::Dimension) when the model's state or
    /// input is longer than the integrator's capacity.
    pub fn new(model: Arc<dyn PlantModel>) -> Result<Self, VehicleError> {
        let state = State::zeros(model.state_names().len())?;
        let inputs = model.input_names().len();
        if inputs > MAX_INPUT_DIM {
            return Err(VehicleError::Core(CoreError::Dimension {
                what: "model input",
                expected: MAX_INPUT_DIM,
                got: inputs,
            }));
        }
        let mut vehicle = Self { model, state };
        vehicle.reset(Pose::default(), 0.0);
        Ok(vehicle)
    }

    /// The model and actuators.
    pub fn model(&self) -> &dyn PlantModel {
        &*self.model
    }

    /// The model's state, in the order of its `state_names`.
    pub fn state(&self) -> &State {
        &self.state
    }

    /// The pose held in the current state.
    pub fn pose(&self) -> Pose {
        self.model.pose(&self.state)
    }

    /// The pose held in `state`, a state of this vehicle's model.
    pub fn pose_of(&self, state: &State) -> Pose {
        self.model.pose(state)
    }

    /// Puts the vehicle at `pose` moving straight at `speed` (the model's
    /// `initial_state`).
    pub fn reset(&mut self, pose: Pose, speed: f64) {
        self.state.fill(0.0);
        self.model.initial_state(pose, speed, &mut self.state);
    }

    /// Sets the state.
    ///
    /// # Errors
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) when `state` is not of the model's length.
    pub fn set_state(&mut self, state: State) -> Result<(), VehicleError> {
        if state.len() != self.state.len() {
            return Err(VehicleError::Core(CoreError::Dimension {
                what: "vehicle state",
                expected: self.state.len(),
                got: state.len(),
            }));
        }
        self.state = state;
        Ok(())
    }

    /// The state reached from `state` at time `t0` by holding `command` for `duration`,
    /// with the disturbance (if any) evaluated along the way; the vehicle itself is unchanged.
    /// Integration: RK4 ([`advance`]), sub-steps of at most the model's `max_step`.
    ///
    /// # Errors
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) for a state of another length, [`VehicleError::Diverged`]
    /// when the state becomes non-finite.
    pub fn simulate(
        &self,
        state: &State,
        command: Command,
        t0: f64,
        duration: f64,
        disturbance: Option<&Disturbance>,
    ) -> Result<State, VehicleError> {
        let mut input = [0.0; MAX_INPUT_DIM];
        let input = &mut input[..self.model.input_names().len()];
        self.model.command_input(command, input);
        let value_at = |t: f64| {
            let d = disturbance.map_or(DisturbanceValue::default(), |d| d.value(t));
            (
                [d.velocity_x, d.velocity_y, d.yaw_rate],
                BodyForces {
                    lateral_force: d.lateral_force,
                    yaw_moment: d.yaw_moment,
                },
            )
        };
        let mut end = *state;
        advance(&*self.model, input, &value_at, t0, &mut end, duration, None)?;
        Ok(end)
    }

    /// A copy of the state.
    pub fn full_state(&self) -> State {
        self.state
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
        // ST order: x, y, delta, v, yaw, yaw_rate, slip_angle.
        assert_eq!(&vehicle.state()[..], &[1.0, 2.0, 0.0, 5.0, 0.3, 0.0, 0.0]);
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
        let pose = vehicle.pose_of(&end);
        assert!((pose.x - (1.0 + 5.0 * 0.3f64.cos())).abs() < 1e-9);
        assert!((pose.y - (2.0 + 5.0 * 0.3f64.sin())).abs() < 1e-9);
    }

    #[test]
    fn a_state_of_another_length_is_rejected() {
        let mut vehicle = Preset::Hunter.vehicle();
        let wrong = State::zeros(7).unwrap();
        assert!(matches!(
            vehicle.set_state(wrong),
            Err(VehicleError::Core(CoreError::Dimension {
                expected: 5,
                got: 7,
                ..
            }))
        ));
        assert!(matches!(
            vehicle.simulate(&wrong, Command::new(1.0, 0.0), 0.0, 0.1, None),
            Err(VehicleError::Core(CoreError::Dimension {
                expected: 5,
                got: 7,
                ..
            }))
        ));
    }
}
