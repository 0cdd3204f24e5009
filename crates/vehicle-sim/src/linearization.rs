//! The local-linearization baseline of Table 1: the kinematic bicycle expanded to first order
//! at one point and discretised by forward Euler,
//! `x+ = x + dt (f(x0, u0) + A_c (x - x0) + B_c (u - u0))`.

use crate::error::{VehicleError, positive};
use crate::models::KinematicBicycle;
use faer::{Mat, MatRef};
use tracking_core::CoreError;
use tracking_core::{
    Command, DynError, InputTransform, LiftedModel, LiftedState, Model, Pose, Window,
};

fn boxed(error: VehicleError) -> DynError {
    Box::new(error)
}

fn check_inputs(future_inputs: &[Vec<f64>]) -> Result<(), VehicleError> {
    for input in future_inputs {
        if input.len() != 2 {
            return Err(VehicleError::Core(CoreError::Dimension {
                what: "future input (v, delta)",
                expected: 2,
                got: input.len(),
            }));
        }
        for value in input {
            crate::error::finite("future input", *value)?;
        }
    }
    Ok(())
}

fn current_pose(window: &Window<'_>) -> Result<Pose, VehicleError> {
    let current = window
        .current()
        .ok_or(VehicleError::Core(CoreError::Dimension {
            what: "window outputs",
            expected: 1,
            got: 0,
        }))?;
    let pose = Pose::from_slice(current).ok_or(VehicleError::Core(CoreError::Dimension {
        what: "window output (x, y, yaw)",
        expected: 3,
        got: current.len(),
    }))?;
    for value in pose.to_array() {
        crate::error::finite("window output", value)?;
    }
    Ok(pose)
}

/// The affine one-step map of the linearization at `(pose0, command0)`:
/// `x+ = x + dt (f0 + A_c (x - x0) + B_c (u - u0))`.
fn euler_step(
    bicycle: &KinematicBicycle,
    dt: f64,
    pose0: Pose,
    command0: Command,
    x: [f64; 3],
    u: [f64; 2],
) -> [f64; 3] {
    let f0 = bicycle.derivative(pose0, command0);
    let (a, b) = bicycle.jacobians(pose0, command0);
    let dx = [x[0] - pose0.x, x[1] - pose0.y, x[2] - pose0.yaw];
    let du = [u[0] - command0.v, u[1] - command0.delta];
    let mut next = x;
    for i in 0..3 {
        let mut rate = f0[i];
        for j in 0..3 {
            rate += a[i][j] * dx[j];
        }
        for j in 0..2 {
            rate += b[i][j] * du[j];
        }
        next[i] += dt * rate;
    }
    next
}

/// Table 1's baseline as a [`Model`]: at the start of every `predict` call it linearises the
/// bicycle at the current pose `x0` and the first future input `u0`, then rolls the
/// Euler-discretised linear model forward over all future inputs (history 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalLinearization {
    bicycle: KinematicBicycle,
    dt: f64,
}

impl LocalLinearization {
    /// The baseline for a bicycle of wheelbase `wheelbase` (m) at sample time `dt` (s).
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) unless both are positive and finite.
    pub fn new(wheelbase: f64, dt: f64) -> Result<Self, VehicleError> {
        Ok(Self {
            bicycle: KinematicBicycle::new(wheelbase)?,
            dt: positive("dt", dt)?,
        })
    }
}

impl Model for LocalLinearization {
    fn sample_time(&self) -> f64 {
        self.dt
    }
    fn output_dim(&self) -> usize {
        3
    }
    fn input_dim(&self) -> usize {
        2
    }
    fn history(&self) -> usize {
        0
    }
    fn predict(
        &self,
        window: Window<'_>,
        future_inputs: &[Vec<f64>],
    ) -> Result<Vec<Vec<f64>>, DynError> {
        let pose0 = current_pose(&window).map_err(boxed)?;
        check_inputs(future_inputs).map_err(boxed)?;
        let Some(first) = future_inputs.first() else {
            return Ok(Vec::new());
        };
        let command0 = Command::new(first[0], first[1]);
        let mut x = pose0.to_array();
        Ok(future_inputs
            .iter()
            .map(|u| {
                x = euler_step(&self.bicycle, self.dt, pose0, command0, x, [u[0], u[1]]);
                x.to_vec()
            })
            .collect())
    }
}

/// The linearization at a fixed point `(pose0, command0)` as a [`LiftedModel`] for an MPC:
/// lifted state `z = [x, y, yaw, 1]` (the constant carries the affine term),
/// `z+ = A z + B u`, `y = C z` with
/// `A = [[I + dt A_c, dt (f0 - A_c x0 - B_c u0)], [0, 1]]` (4 x 4), `B = [[dt B_c], [0]]`
/// (4 x 2), `C = [I_3, 0]` (3 x 4); world frame, identity input transform.
#[derive(Debug, Clone)]
pub struct FixedPointLinearization {
    dt: f64,
    a: Mat<f64>,
    b: Mat<f64>,
    c: Mat<f64>,
}

impl FixedPointLinearization {
    /// Linearises a bicycle of wheelbase `wheelbase` (m) at `(pose0, command0)` with sample
    /// time `dt` (s).
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) for a bad wheelbase or `dt`,
    /// [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for a non-finite point.
    pub fn new(
        wheelbase: f64,
        pose0: Pose,
        command0: Command,
        dt: f64,
    ) -> Result<Self, VehicleError> {
        let bicycle = KinematicBicycle::new(wheelbase)?;
        let dt = positive("dt", dt)?;
        for value in pose0.to_array() {
            crate::error::finite("linearization pose", value)?;
        }
        crate::error::finite("linearization speed", command0.v)?;
        crate::error::finite("linearization steering", command0.delta)?;
        let f0 = bicycle.derivative(pose0, command0);
        let (ac, bc) = bicycle.jacobians(pose0, command0);
        let x0 = pose0.to_array();
        let u0 = [command0.v, command0.delta];
        let mut a = Mat::<f64>::zeros(4, 4);
        let mut b = Mat::<f64>::zeros(4, 2);
        let mut c = Mat::<f64>::zeros(3, 4);
        for i in 0..3 {
            let mut offset = f0[i];
            for j in 0..3 {
                a[(i, j)] = f64::from(u8::from(i == j)) + dt * ac[i][j];
                offset -= ac[i][j] * x0[j];
            }
            for j in 0..2 {
                b[(i, j)] = dt * bc[i][j];
                offset -= bc[i][j] * u0[j];
            }
            a[(i, 3)] = dt * offset;
            c[(i, i)] = 1.0;
        }
        a[(3, 3)] = 1.0;
        Ok(Self { dt, a, b, c })
    }
}

impl Model for FixedPointLinearization {
    fn sample_time(&self) -> f64 {
        self.dt
    }
    fn output_dim(&self) -> usize {
        3
    }
    fn input_dim(&self) -> usize {
        2
    }
    fn history(&self) -> usize {
        0
    }
    fn predict(
        &self,
        window: Window<'_>,
        future_inputs: &[Vec<f64>],
    ) -> Result<Vec<Vec<f64>>, DynError> {
        check_inputs(future_inputs).map_err(boxed)?;
        self.predict_by_rollout(window, future_inputs)
    }
}

impl LiftedModel for FixedPointLinearization {
    fn a(&self) -> MatRef<'_, f64> {
        self.a.as_ref()
    }
    fn b(&self) -> MatRef<'_, f64> {
        self.b.as_ref()
    }
    fn c(&self) -> MatRef<'_, f64> {
        self.c.as_ref()
    }
    fn input_transform(&self) -> InputTransform {
        InputTransform::Identity
    }
    fn lift(&self, window: Window<'_>) -> Result<LiftedState, DynError> {
        let pose = current_pose(&window).map_err(boxed)?;
        Ok(LiftedState {
            z: vec![pose.x, pose.y, pose.yaw, 1.0],
            frame: None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_point_model_equals_local_model_at_its_point() {
        // Both implement the same affine map when linearised at the same point.
        let pose = Pose::new(1.0, 5.0, 0.1);
        let command = Command::new(5.0, 0.05);
        let fixed = FixedPointLinearization::new(2.6, pose, command, 0.1).unwrap();
        let local = LocalLinearization::new(2.6, 0.1).unwrap();
        let outputs = vec![pose.to_vec()];
        let window = Window {
            outputs: &outputs,
            inputs: &[],
        };
        let inputs = vec![vec![5.0, 0.05], vec![5.5, 0.0], vec![4.0, -0.1]];
        let a = fixed.predict(window, &inputs).unwrap();
        let b = local.predict(window, &inputs).unwrap();
        for (p, q) in a.iter().zip(&b) {
            for (x, y) in p.iter().zip(q) {
                assert!((x - y).abs() < 1e-12);
            }
        }
        // The first step from the linearization point is the Euler step of the true model.
        let f = KinematicBicycle::new(2.6)
            .unwrap()
            .derivative(pose, command);
        for i in 0..3 {
            assert!((a[0][i] - (pose.to_array()[i] + 0.1 * f[i])).abs() < 1e-12);
        }
    }
}
