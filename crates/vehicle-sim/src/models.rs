//! Vehicle models: the paper's kinematic bicycle, and the CommonRoad kinematic single-track
//! (KS) and single-track (ST) models.

use crate::dynamics::{MAX_INTERNAL_STEP, PlantModel, VehicleModel, advance, undisturbed};
use crate::error::{VehicleError, positive};
use crate::parameters::VehicleParameters;
use tracking_core::{Command, Pose};

/// Gravitational acceleration used by CommonRoad, m/s^2.
pub const GRAVITY: f64 = 9.81;

/// Below this speed (m/s) the ST model switches to its kinematic branch, as CommonRoad does;
/// in reverse it stays there (the tyre model's slip angles assume forward driving: at -5 m/s
/// the dynamic branch grew the yaw to 1e40 within a second).
pub const ST_KINEMATIC_SPEED: f64 = 0.1;

/// The ST model's fast eigenvalues are about `-216 / v` 1/s (bmw_320i), so below 2 m/s the
/// internal step is cut to `STIFF_STEP_PER_SPEED * v` (`h |lambda|` about 1.1, well inside
/// RK4's stability interval of 2.78), and never below [`MIN_INTERNAL_STEP`].
pub const STIFF_STEP_PER_SPEED: f64 = 0.005;

/// Shortest internal step, s (reached at and below 0.1 m/s).
pub const MIN_INTERNAL_STEP: f64 = 5e-4;

/// The ST model's largest stable RK4 step at speed `v` (m/s): [`STIFF_STEP_PER_SPEED`] `|v|`
/// within [[`MIN_INTERNAL_STEP`], [`MAX_INTERNAL_STEP`]].
pub fn single_track_max_step(v: f64) -> f64 {
    (STIFF_STEP_PER_SPEED * v.abs()).clamp(MIN_INTERNAL_STEP, MAX_INTERNAL_STEP)
}

/// The paper's plant: a kinematic bicycle with the reference point on the rear axle,
/// state `(x, y, yaw)`, input `(v, delta)`, wheelbase `L`:
/// `x' = v cos(yaw)`, `y' = v sin(yaw)`, `yaw' = v tan(delta) / L`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KinematicBicycle {
    wheelbase: f64,
}

impl KinematicBicycle {
    /// A bicycle of wheelbase `wheelbase` (m).
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) unless the wheelbase is positive and finite.
    pub fn new(wheelbase: f64) -> Result<Self, VehicleError> {
        Ok(Self {
            wheelbase: positive("wheelbase", wheelbase)?,
        })
    }

    /// Wheelbase `L`, m.
    pub fn wheelbase(&self) -> f64 {
        self.wheelbase
    }

    /// `f(x, u) = (v cos yaw, v sin yaw, v tan(delta) / L)`.
    pub fn derivative(&self, pose: Pose, command: Command) -> [f64; 3] {
        let (sin, cos) = pose.yaw.sin_cos();
        [
            command.v * cos,
            command.v * sin,
            command.v * command.delta.tan() / self.wheelbase,
        ]
    }

    /// Jacobians `(A_c, B_c) = (df/dx, df/du)` at `(pose, command)`, row-major:
    /// `A_c` is 3 x 3 (only the yaw column is non-zero), `B_c` is 3 x 2.
    pub fn jacobians(&self, pose: Pose, command: Command) -> ([[f64; 3]; 3], [[f64; 2]; 3]) {
        let (sin, cos) = pose.yaw.sin_cos();
        let cos_delta = command.delta.cos();
        let a = [
            [0.0, 0.0, -command.v * sin],
            [0.0, 0.0, command.v * cos],
            [0.0, 0.0, 0.0],
        ];
        let b = [
            [cos, 0.0],
            [sin, 0.0],
            [
                command.delta.tan() / self.wheelbase,
                command.v / (self.wheelbase * cos_delta * cos_delta),
            ],
        ];
        (a, b)
    }

    /// Holds `command` for `duration` seconds from `pose`, integrating with `substeps` equal
    /// RK4 steps (at least one).
    pub fn step(&self, pose: Pose, command: Command, duration: f64, substeps: usize) -> Pose {
        let mut state = pose.to_array();
        let input = [command.v, command.delta];
        // The lengths are the model's own, so the only possible errors are divergence, which
        // leaves the non-finite pose for the caller to see, and a duration that is not
        // positive and finite, which leaves the pose as it was.
        let _ = advance(
            self,
            &input,
            &undisturbed,
            0.0,
            &mut state,
            duration,
            Some(substeps.max(1)),
        );
        Pose::new(state[0], state[1], state[2])
    }
}

impl VehicleModel for KinematicBicycle {
    fn state_names(&self) -> &'static [&'static str] {
        &["x", "y", "yaw"]
    }
    fn input_names(&self) -> &'static [&'static str] {
        &["v", "delta"]
    }
    fn derivative(&self, state: &[f64], input: &[f64], _forces: BodyForces, rate: &mut [f64]) {
        let f = KinematicBicycle::derivative(
            self,
            Pose::new(state[0], state[1], state[2]),
            Command::new(input[0], input[1]),
        );
        rate.copy_from_slice(&f);
    }
    fn pose_indices(&self) -> [usize; 3] {
        [0, 1, 2]
    }
    fn initial_state(&self, pose: Pose, _speed: f64, state: &mut [f64]) {
        state.copy_from_slice(&pose.to_array());
    }
}

impl PlantModel for KinematicBicycle {
    /// The command is the bicycle's input.
    fn command_input(&self, command: Command, input: &mut [f64]) {
        input.copy_from_slice(&[command.v, command.delta]);
    }
}

/// Writes `pose` and `speed` into a CommonRoad single-track state, KS or ST, both of which
/// begin `(x, y, delta, v, yaw)`; the steering (and ST's yaw rate and slip angle) stay as
/// they arrive, zero.
fn single_track_initial_state(pose: Pose, speed: f64, state: &mut [f64]) {
    state[0] = pose.x;
    state[1] = pose.y;
    state[3] = speed;
    state[4] = pose.yaw;
}

/// The CommonRoad kinematic single-track model "KS" (reference point on the rear axle):
/// state `(x, y, delta, v, yaw)`, input `(steering rate, acceleration)`, both passed through
/// CommonRoad's steering and acceleration constraints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KinematicSingleTrack {
    /// Vehicle parameters.
    pub parameters: VehicleParameters,
}

impl KinematicSingleTrack {
    /// `f(x, u)` of the KS model.
    pub fn derivative(&self, x: &[f64; 5], u: [f64; 2]) -> [f64; 5] {
        let p = &self.parameters;
        let steering_rate = p.constrain_steering_rate(x[2], u[0]);
        let acceleration = p.constrain_acceleration(x[3], u[1]);
        [
            x[3] * x[4].cos(),
            x[3] * x[4].sin(),
            steering_rate,
            acceleration,
            x[3] / p.wheelbase() * x[2].tan(),
        ]
    }
}

impl VehicleModel for KinematicSingleTrack {
    fn state_names(&self) -> &'static [&'static str] {
        &["x", "y", "delta", "v", "yaw"]
    }
    fn input_names(&self) -> &'static [&'static str] {
        &["steering_rate", "acceleration"]
    }
    fn derivative(&self, state: &[f64], input: &[f64], _forces: BodyForces, rate: &mut [f64]) {
        let mut x = [0.0; 5];
        x.copy_from_slice(state);
        rate.copy_from_slice(&KinematicSingleTrack::derivative(
            self,
            &x,
            [input[0], input[1]],
        ));
    }
    fn pose_indices(&self) -> [usize; 3] {
        [0, 1, 4]
    }
    fn initial_state(&self, pose: Pose, speed: f64, state: &mut [f64]) {
        single_track_initial_state(pose, speed, state);
    }
}

/// Extra forces on the single-track model, body frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BodyForces {
    /// Lateral force at the centre of gravity, N (positive to the left).
    pub lateral_force: f64,
    /// Yaw moment, N m (counter-clockwise positive).
    pub yaw_moment: f64,
}

/// The CommonRoad single-track model "ST" (reference point at the centre of gravity): state
/// `(x, y, delta, v, yaw, yaw_rate, slip_angle)`, input `(steering rate, acceleration)`; linear
/// tyres with load transfer; below [`ST_KINEMATIC_SPEED`], and in reverse, the document's
/// kinematic branch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SingleTrack {
    /// Vehicle parameters.
    pub parameters: VehicleParameters,
}

impl SingleTrack {
    /// `f(x, u)` of the ST model.
    pub fn derivative(&self, x: &[f64; 7], u: [f64; 2]) -> [f64; 7] {
        self.derivative_with_forces(x, u, BodyForces::default())
    }

    /// `f(x, u)` of the ST model with extra body forces: a lateral force `F` adds `F / (m v)`
    /// to the slip-angle rate and a yaw moment `M` adds `M / I_z` to the yaw acceleration. In
    /// the kinematic branch (no tyre forces) both are ignored.
    pub fn derivative_with_forces(
        &self,
        x: &[f64; 7],
        u: [f64; 2],
        forces: BodyForces,
    ) -> [f64; 7] {
        let p = &self.parameters;
        let steering_rate = p.constrain_steering_rate(x[2], u[0]);
        let acceleration = p.constrain_acceleration(x[3], u[1]);
        let (lf, lr) = (p.lf, p.lr);
        let lwb = lf + lr;
        let (delta, v, yaw, yaw_rate, beta) = (x[2], x[3], x[4], x[5], x[6]);
        if v < ST_KINEMATIC_SPEED {
            // Kinematic single-track model with the reference point at the centre of gravity,
            // slip-angle and yaw-rate derivatives as in the 2020a document (the 3.0.2 package
            // squares tan(delta) inside the bracket, a typo).
            let slip = (delta.tan() * lr / lwb).atan();
            let cos_delta = delta.cos();
            let d_beta = lr * steering_rate
                / (lwb * cos_delta * cos_delta * (1.0 + (delta.tan() * lr / lwb).powi(2)));
            let dd_psi = 1.0 / lwb
                * (acceleration * beta.cos() * delta.tan() - v * beta.sin() * d_beta * delta.tan()
                    + v * beta.cos() * steering_rate / (cos_delta * cos_delta));
            return [
                v * (slip + yaw).cos(),
                v * (slip + yaw).sin(),
                steering_rate,
                acceleration,
                v * slip.cos() * delta.tan() / lwb,
                dd_psi,
                d_beta,
            ];
        }
        let mu = p.friction;
        let m = p.mass;
        let inertia = p.inertia_z;
        let h = p.cog_height;
        let (c_sf, c_sr) = (p.cornering_stiffness_front, p.cornering_stiffness_rear);
        let g = GRAVITY;
        let front_load = g * lr - acceleration * h;
        let rear_load = g * lf + acceleration * h;
        let yaw_acceleration = -mu * m / (v * inertia * lwb)
            * (lf * lf * c_sf * front_load + lr * lr * c_sr * rear_load)
            * yaw_rate
            + mu * m / (inertia * lwb) * (lr * c_sr * rear_load - lf * c_sf * front_load) * beta
            + mu * m / (inertia * lwb) * lf * c_sf * front_load * delta
            + forces.yaw_moment / inertia;
        let slip_rate = (mu / (v * v * lwb) * (c_sr * rear_load * lr - c_sf * front_load * lf)
            - 1.0)
            * yaw_rate
            - mu / (v * lwb) * (c_sr * rear_load + c_sf * front_load) * beta
            + mu / (v * lwb) * c_sf * front_load * delta
            + forces.lateral_force / (m * v);
        [
            v * (beta + yaw).cos(),
            v * (beta + yaw).sin(),
            steering_rate,
            acceleration,
            yaw_rate,
            yaw_acceleration,
            slip_rate,
        ]
    }
}

impl VehicleModel for SingleTrack {
    fn state_names(&self) -> &'static [&'static str] {
        &["x", "y", "delta", "v", "yaw", "yaw_rate", "slip_angle"]
    }
    fn input_names(&self) -> &'static [&'static str] {
        &["steering_rate", "acceleration"]
    }
    fn derivative(&self, state: &[f64], input: &[f64], forces: BodyForces, rate: &mut [f64]) {
        let mut x = [0.0; 7];
        x.copy_from_slice(state);
        rate.copy_from_slice(&self.derivative_with_forces(&x, [input[0], input[1]], forces));
    }
    fn max_step(&self, state: &[f64]) -> f64 {
        single_track_max_step(state[3])
    }
    fn pose_indices(&self) -> [usize; 3] {
        [0, 1, 4]
    }
    /// Speed `speed`, steering, yaw rate and slip angle 0.
    fn initial_state(&self, pose: Pose, speed: f64, state: &mut [f64]) {
        single_track_initial_state(pose, speed, state);
    }
    fn takes_body_forces(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_single_track_model_reverses_on_its_kinematic_branch() {
        // At -5 m/s with the wheels turned by 0.05 rad: the kinematic single-track rates (the
        // centre of gravity's velocity at the slip angle, yaw rate v cos(beta) tan(delta) / l),
        // not the tyre model's, which assumes forward driving.
        let model = SingleTrack {
            parameters: VehicleParameters::bmw_320i(),
        };
        let p = model.parameters;
        let (delta, v, yaw): (f64, f64, f64) = (0.05, -5.0, 0.3);
        let lwb = p.lf + p.lr;
        let beta = (delta.tan() * p.lr / lwb).atan();
        let rate = model.derivative(&[0.0, 0.0, delta, v, yaw, 0.0, beta], [0.0, 0.0]);
        assert!((rate[0] - v * (yaw + beta).cos()).abs() < 1e-12);
        assert!((rate[1] - v * (yaw + beta).sin()).abs() < 1e-12);
        assert!((rate[4] - v * beta.cos() * delta.tan() / lwb).abs() < 1e-12);
        // Forward at 5 m/s the tyre model runs: the slip angle is then a state of its own.
        let forward = model.derivative(&[0.0, 0.0, delta, 5.0, yaw, 0.0, 0.0], [0.0, 0.0]);
        assert!(forward[6].abs() > 1e-3);
    }

    #[test]
    fn bicycle_jacobian_matches_finite_differences() {
        let bicycle = KinematicBicycle::new(2.6).unwrap();
        let pose = Pose::new(1.0, -2.0, 0.7);
        let command = Command::new(4.0, 0.2);
        let (a, b) = bicycle.jacobians(pose, command);
        let eps = 1e-6;
        let f0 = bicycle.derivative(pose, command);
        let fy = bicycle.derivative(Pose::new(pose.x, pose.y, pose.yaw + eps), command);
        let fv = bicycle.derivative(pose, Command::new(command.v + eps, command.delta));
        let fd = bicycle.derivative(pose, Command::new(command.v, command.delta + eps));
        for i in 0..3 {
            assert!(((fy[i] - f0[i]) / eps - a[i][2]).abs() < 1e-5);
            assert!(((fv[i] - f0[i]) / eps - b[i][0]).abs() < 1e-5);
            assert!(((fd[i] - f0[i]) / eps - b[i][1]).abs() < 1e-5);
        }
    }

    #[test]
    fn bad_wheelbase_is_an_error() {
        assert!(matches!(
            KinematicBicycle::new(-1.0),
            Err(VehicleError::Core(
                tracking_core::CoreError::InvalidParameter {
                    name: "wheelbase",
                    ..
                }
            ))
        ));
    }
}
