//! Lifted models with known matrices for the tests and benches of `mpc-qp`.

#![allow(dead_code)]

use faer::Mat;
use mpc_qp::Prediction;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use tracking_core::{Command, DynError, InputBounds, LiftedState, Pose, ReferenceSample, Window};

/// How a [`MatrixModel`] lifts a window.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lifting {
    /// `z = [x, y, yaw, 1]` in the world frame.
    WorldPose,
    /// `z = [0, 0, 0, 1]` in the frame of the current pose.
    LocalPose,
    /// `z = [x, y, yaw, sin yaw, cos yaw, 1]` in the world frame.
    PoseAndTrig,
}

pub mod captured;

/// A random symmetric positive definite `n x n` matrix, `G G' + floor I` with `G` uniform in
/// `[-1, 1]`.
pub fn random_spd(rng: &mut ChaCha8Rng, n: usize, floor: f64) -> Mat<f64> {
    let g = Mat::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0));
    let mut spd = &g * g.transpose();
    for i in 0..n {
        spd[(i, i)] += floor;
    }
    spd
}

/// Bounds that no test using them reaches: the unconstrained problem.
pub fn loose_bounds() -> InputBounds {
    InputBounds {
        v_min: -1e3,
        v_max: 1e3,
        delta_max: 1.5,
        dv_max: None,
        ddelta_max: None,
    }
}

pub use tracking_core::MatrixModel;

/// The prediction of the linear model `z+ = A z + B u`, `y = C z` over `horizon`: without
/// bilinear terms the nominal input (zero) does not enter.
pub fn linear_prediction(a: &Mat<f64>, b: &Mat<f64>, c: &Mat<f64>, horizon: usize) -> Prediction {
    Prediction::new(
        a.as_ref(),
        b.as_ref(),
        c.as_ref(),
        &[],
        &vec![0.0; b.ncols()],
        horizon,
    )
    .expect("valid model")
}

impl Lifting {
    /// The lift of a window's current pose.
    pub fn lift(self, window: Window<'_>) -> Result<LiftedState, DynError> {
        let current = window.current().ok_or("empty window")?;
        let pose = Pose::from_slice(current).ok_or("short output")?;
        Ok(match self {
            Lifting::WorldPose => LiftedState {
                z: vec![pose.x, pose.y, pose.yaw, 1.0],
                frame: None,
            },
            Lifting::LocalPose => LiftedState {
                z: vec![0.0, 0.0, 0.0, 1.0],
                frame: Some(pose),
            },
            Lifting::PoseAndTrig => LiftedState {
                z: vec![
                    pose.x,
                    pose.y,
                    pose.yaw,
                    pose.yaw.sin(),
                    pose.yaw.cos(),
                    1.0,
                ],
                frame: None,
            },
        })
    }
}

/// The exact discretisation (dt) of the kinematic bicycle (wheelbase `l`) linearised at yaw 0
/// and `(v, delta) = (v0, 0)`: `x+ = x + dt v`, `y+ = y + v0 dt yaw + v0^2 dt^2 / (2 l)
/// delta`, `yaw+ = yaw + v0 dt / l delta`, on `z = [x, y, yaw, 1]`, lifted as `lifting` says.
pub fn kinematic_linearisation(v0: f64, l: f64, dt: f64, lifting: Lifting) -> MatrixModel {
    let mut a = Mat::<f64>::identity(4, 4);
    a[(1, 2)] = v0 * dt;
    let mut b = Mat::<f64>::zeros(4, 2);
    b[(0, 0)] = dt;
    b[(1, 1)] = v0 * v0 * dt * dt / (2.0 * l);
    b[(2, 1)] = v0 * dt / l;
    let mut c = Mat::<f64>::zeros(3, 4);
    for i in 0..3 {
        c[(i, i)] = 1.0;
    }
    MatrixModel::linear(a, b, c, dt, move |window: Window<'_>| lifting.lift(window))
}

/// Simulates `z+ = A z + B u' + sum_i u'_i N_i z`, `y = C z` of `model` from `z0` with model
/// inputs `inputs` (one per step), entry by entry; returns `y(1..=len)`.
pub fn simulate(model: &MatrixModel, z0: &[f64], inputs: &[[f64; 2]]) -> Vec<[f64; 3]> {
    let n = z0.len();
    let mut z = z0.to_vec();
    let mut outputs = Vec::new();
    for u in inputs {
        let mut next = vec![0.0; n];
        for i in 0..n {
            for j in 0..n {
                next[i] += model.a[(i, j)] * z[j];
                for (k, term) in model.bilinear.iter().enumerate() {
                    next[i] += u[k] * term[(i, j)] * z[j];
                }
            }
            for k in 0..2 {
                next[i] += model.b[(i, k)] * u[k];
            }
        }
        z = next;
        let mut y = [0.0; 3];
        for r in 0..3 {
            for j in 0..n {
                y[r] += model.c[(r, j)] * z[j];
            }
        }
        outputs.push(y);
    }
    outputs
}

/// The next lifted state `[x, y, yaw, 1]` of a [`Lifting::WorldPose`] model from `z` under the
/// model input `command`: the simulated pose with the constant.
pub fn next_world_pose_lift(model: &MatrixModel, z: &[f64], command: [f64; 2]) -> Vec<f64> {
    simulate(model, z, &[command])[0]
        .iter()
        .copied()
        .chain([1.0])
        .collect()
}

/// The paper's line case: `y = 5` heading `+x` at `speed`, sampled every `dt` from `t0`.
pub fn line_reference(t0: f64, samples: usize, speed: f64, dt: f64) -> Vec<ReferenceSample> {
    (0..samples)
        .map(|i| {
            let t = t0 + i as f64 * dt;
            ReferenceSample {
                t,
                pose: Pose::new(speed * t, 5.0, 0.0),
                command: Command::new(speed, 0.0),
                curvature: 0.0,
            }
        })
        .collect()
}
