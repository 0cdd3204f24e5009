//! The vehicle-model seam: [`VehicleModel`] (state, inputs, derivative, largest stable step,
//! pose, initial state), [`PlantModel`] (how a command `(v, delta)` becomes the model's input),
//! the RK4 step of a model ([`advance`]), and [`ModelRegistry`], the models by name.

use crate::error::{VehicleError, positive};
use crate::integrate::{MAX_STATE_DIM, integrate};
use crate::models::{BodyForces, KinematicBicycle, KinematicSingleTrack, SingleTrack};
use crate::parameters::VehicleParameters;
use std::fmt::Debug;
use tracking_core::{Command, CoreError, Pose};

/// Longest internal integration step, s, whatever the sample time.
pub const MAX_INTERNAL_STEP: f64 = 0.01;

/// Largest input length of any vehicle model (the plant's input buffer has this capacity).
pub const MAX_INPUT_DIM: usize = 4;

/// Continuous-time vehicle dynamics `x' = f(x, u)` with the input `u` held over a step.
///
/// Every slice a method receives or fills has the model's own length: states
/// `state_names().len()` (at most [`MAX_STATE_DIM`]), inputs `input_names().len()` (at most
/// [`MAX_INPUT_DIM`]).
pub trait VehicleModel: Debug + Send + Sync {
    /// Names of the state entries, in order (the state's length is this list's length).
    fn state_names(&self) -> &'static [&'static str];

    /// Names of the inputs, in order.
    fn input_names(&self) -> &'static [&'static str];

    /// Writes `f(state, input)` into `rate`, with the extra body forces `forces` where the
    /// model has tyres (see [`VehicleModel::takes_body_forces`]); others ignore them.
    fn derivative(&self, state: &[f64], input: &[f64], forces: BodyForces, rate: &mut [f64]);

    /// The longest RK4 sub-step, s, that is stable and accurate at `state`
    /// (default [`MAX_INTERNAL_STEP`]).
    fn max_step(&self, _state: &[f64]) -> f64 {
        MAX_INTERNAL_STEP
    }

    /// Indices of `x`, `y` and `yaw` in the state: world-frame disturbance rates are added to
    /// their derivatives, and [`VehicleModel::pose`] reads them.
    fn pose_indices(&self) -> [usize; 3];

    /// The pose held in `state`.
    fn pose(&self, state: &[f64]) -> Pose {
        let [x, y, yaw] = self.pose_indices();
        Pose::new(state[x], state[y], state[yaw])
    }

    /// Writes the state at `pose` moving straight ahead at `speed` (m/s) into `state`, which
    /// arrives zeroed; entries a model does not hold (the speed of a lag-free bicycle) are
    /// dropped.
    fn initial_state(&self, pose: Pose, speed: f64, state: &mut [f64]);

    /// Whether the model reacts to body forces (lateral force, yaw moment).
    fn takes_body_forces(&self) -> bool {
        false
    }
}

/// A [`VehicleModel`] a plant can drive with the paper's commands `(v, delta)`: the actuator
/// layer's entry point.
pub trait PlantModel: VehicleModel {
    /// Writes the input held over a step for `command` into `input`.
    fn command_input(&self, command: Command, input: &mut [f64]);
}

/// Holds `input` over `duration` from `state` at time `t0`, in place: RK4 with sub-steps of at
/// most `model.max_step` (or `duration / substeps` when `substeps` is given), world-frame pose
/// rates `pose_rates(t)` added to the derivatives of `x`, `y`, `yaw` and body forces
/// `forces(t)` passed to the model. Returns the number of sub-steps.
///
/// # Errors
/// [`VehicleError::StateTooLong`] or [`CoreError::Dimension`](tracking_core::CoreError::Dimension) when `state` or `input` do not
/// fit the model; [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter)
/// for a duration that is not positive and finite (as [`crate::VehiclePlant::advance`]),
/// `state` left as it was; [`VehicleError::Diverged`] when the state becomes non-finite.
pub fn advance<M: VehicleModel + ?Sized>(
    model: &M,
    input: &[f64],
    disturbance: &impl Fn(f64) -> ([f64; 3], BodyForces),
    t0: f64,
    state: &mut [f64],
    duration: f64,
    substeps: Option<usize>,
) -> Result<usize, VehicleError> {
    check_lengths(model, state.len(), input.len())?;
    // As the plant does: a negative duration would otherwise integrate nothing and say Ok,
    // and a NaN one be blamed on the sub-step limit.
    positive("duration", duration)?;
    let [ix, iy, iyaw] = model.pose_indices();
    let derivative = |t: f64, x: &[f64], rate: &mut [f64]| {
        let (pose_rates, forces) = disturbance(t);
        model.derivative(x, input, forces, rate);
        rate[ix] += pose_rates[0];
        rate[iy] += pose_rates[1];
        rate[iyaw] += pose_rates[2];
    };
    let substeps = match substeps {
        Some(count) => {
            let h = duration / count.max(1) as f64;
            integrate(&derivative, &|_| h, t0, state, duration)?
        }
        None => integrate(&derivative, &|x| model.max_step(x), t0, state, duration)?,
    };
    if state.iter().all(|v| v.is_finite()) {
        Ok(substeps)
    } else {
        Err(VehicleError::Diverged { t: t0 + duration })
    }
}

/// No disturbance: zero pose rates and no body forces, for [`advance`].
pub fn undisturbed(_t: f64) -> ([f64; 3], BodyForces) {
    ([0.0; 3], BodyForces::default())
}

fn check_lengths<M: VehicleModel + ?Sized>(
    model: &M,
    state_len: usize,
    input_len: usize,
) -> Result<(), VehicleError> {
    let expected_state = model.state_names().len();
    if expected_state > MAX_STATE_DIM {
        return Err(VehicleError::StateTooLong {
            len: expected_state,
            max: MAX_STATE_DIM,
        });
    }
    if state_len != expected_state {
        return Err(VehicleError::Core(CoreError::Dimension {
            what: "model state",
            expected: expected_state,
            got: state_len,
        }));
    }
    let expected_input = model.input_names().len();
    if input_len != expected_input || input_len > MAX_INPUT_DIM {
        return Err(VehicleError::Core(CoreError::Dimension {
            what: "model input",
            expected: expected_input.min(MAX_INPUT_DIM),
            got: input_len,
        }));
    }
    Ok(())
}

/// What a registered model may be built with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelOptions {
    /// CommonRoad parameter set (models built on CommonRoad parameters).
    pub parameters: VehicleParameters,
    /// Wheelbase, m, of a model that takes one directly (the kinematic bicycle, default 2.6).
    pub wheelbase: Option<f64>,
}

impl Default for ModelOptions {
    /// The BMW 320i, no wheelbase.
    fn default() -> Self {
        Self {
            parameters: VehicleParameters::bmw_320i(),
            wheelbase: None,
        }
    }
}

/// Builds a model from options.
pub type ModelConstructor = fn(&ModelOptions) -> Result<Box<dyn VehicleModel>, VehicleError>;

/// Vehicle models by name: `cargo xtask simulate --model NAME` looks its model up here.
/// Adding a model is one [`VehicleModel`] impl and one [`ModelRegistry::register`] line.
#[derive(Debug, Clone)]
pub struct ModelRegistry {
    entries: Vec<(&'static str, ModelConstructor)>,
}

impl ModelRegistry {
    /// The crate's models: `kinematic` ([`KinematicBicycle`], wheelbase option), `ks`
    /// ([`KinematicSingleTrack`]) and `st` ([`SingleTrack`]), both on the parameter set.
    pub fn builtin() -> Self {
        let mut registry = Self {
            entries: Vec::new(),
        };
        registry.register("kinematic", |options| {
            Ok(Box::new(KinematicBicycle::new(
                options.wheelbase.unwrap_or(2.6),
            )?))
        });
        registry.register("ks", |options| {
            no_wheelbase("ks", options)?;
            Ok(Box::new(KinematicSingleTrack {
                parameters: options.parameters,
            }))
        });
        registry.register("st", |options| {
            no_wheelbase("st", options)?;
            Ok(Box::new(SingleTrack {
                parameters: options.parameters,
            }))
        });
        registry
    }

    /// Adds (or replaces) the model called `name`.
    pub fn register(&mut self, name: &'static str, constructor: ModelConstructor) {
        match self.entries.iter_mut().find(|(known, _)| *known == name) {
            Some(entry) => entry.1 = constructor,
            None => self.entries.push((name, constructor)),
        }
    }

    /// The registered names, in registration order.
    pub fn names(&self) -> Vec<&'static str> {
        self.entries.iter().map(|(name, _)| *name).collect()
    }

    /// The model called `name`, built with `options`.
    ///
    /// # Errors
    /// [`VehicleError::UnknownModel`] for a name not registered; the constructor's errors
    /// (a bad wheelbase, [`VehicleError::UnusedOption`]).
    pub fn build(
        &self,
        name: &str,
        options: &ModelOptions,
    ) -> Result<Box<dyn VehicleModel>, VehicleError> {
        let (_, constructor) = self
            .entries
            .iter()
            .find(|(known, _)| *known == name)
            .ok_or_else(|| VehicleError::UnknownModel {
                name: name.to_owned(),
                known: self.names().join(", "),
            })?;
        let model = constructor(options)?;
        let len = model.state_names().len();
        if len > MAX_STATE_DIM {
            return Err(VehicleError::StateTooLong {
                len,
                max: MAX_STATE_DIM,
            });
        }
        Ok(model)
    }
}

fn no_wheelbase(model: &'static str, options: &ModelOptions) -> Result<(), VehicleError> {
    match options.wheelbase {
        Some(_) => Err(VehicleError::UnusedOption {
            model,
            option: "wheelbase",
        }),
        None => Ok(()),
    }
}
