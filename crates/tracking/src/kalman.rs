//! The offset-free Kalman filter of the `kf-*` controllers as a
//! [`tracking_core::StateEstimator`]: [`KalmanEstimator`] runs a
//! [`lifted_estimator::LiftedKalmanFilter`] with the output-drift disturbance on the
//! controller's lifted model, carries its estimate from the frame of one step's pose to the
//! next ([`tracking_core::FrameMap`]), and hands the planner the estimated lifted state and the
//! predicted response of the estimated disturbance. [`EstimatorConfig`] is the scenario's
//! `[controller.estimator]` table.

use crate::error::TrackingError;
use faer::Mat;
use lifted_estimator::{
    DisturbanceModel, EstimatorError, FilterSettings, LiftedKalmanFilter, LiftedSystem,
    MeasurementNoise,
};
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use tracking_core::{
    ControlContext, DynError, FrameMap, InputTransform, LiftedModel, LiftedState, Pose,
    StateEstimate, StateEstimator,
};

/// Output dimension of the pose `(x, y, yaw)`.
const POSE_DIM: usize = 3;

/// The estimator's settings, `[controller.estimator]` in a scenario file (unknown keys are
/// refused). The defaults are the ones every scenario runs with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    /// Standard deviations of the pose measurement `[sx, sy, syaw]` (m, m, rad), when known:
    /// `R = diag(s^2)`. `None` (the default): `R` is estimated from the residuals, starting at
    /// `initial_measurement_noise`.
    pub measurement_noise: Option<[f64; 3]>,
    /// Starting standard deviations of the estimated `R`: 3 cm and 0.5 degrees, the upper
    /// end of RTK-GNSS and lidar localisation, so that the filter starts cautious and the
    /// estimate shrinks towards the actual noise (about 10 s of memory, see `forgetting`).
    pub initial_measurement_noise: [f64; 3],
    /// Forgetting factor of the estimated `R`, in `(0, 1)`: 0.99 remembers about 100 steps.
    pub forgetting: f64,
    /// `Q_d = disturbance_noise_ratio * diag(C Q C')`: the per-step random walk of the
    /// disturbance, as a fraction of the model's one-step output residual variance. The
    /// default 0.003 was chosen on the robustness suite's tuning cases (circle,
    /// s_curve_noise_1cm, line_side_wind_step; 20 seeds) among 0.001 to 100: larger values
    /// follow a disturbance faster but pass the pose noise into the plan.
    pub disturbance_noise_ratio: f64,
    /// The disturbance model: `output_drift` (a per-step drift of the pose, `C B_d = I`) or
    /// `none` (a plain Kalman filter).
    pub disturbance: DisturbanceKind,
}

/// The disturbance model of the `kf-*` estimator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DisturbanceKind {
    /// `B_d = C' (C C')^-1`, `C_d = 0`: a drift of the pose per step, the state form of the
    /// paper's `d_hat`.
    #[default]
    OutputDrift,
    /// No disturbance state.
    None,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            measurement_noise: None,
            initial_measurement_noise: [0.03, 0.03, 0.5_f64.to_radians()],
            forgetting: 0.99,
            disturbance_noise_ratio: 0.003,
            disturbance: DisturbanceKind::OutputDrift,
        }
    }
}

/// Process noise used when the model carries no residual covariance: `1e-6` on the
/// diagonal of the scaled lifted coordinates (1 mm of one-step error for a unit-scaled
/// position). Stated, not measured: a model file from `cargo xtask train` carries the
/// measured one.
pub const DEFAULT_PROCESS_NOISE: f64 = 1e-6;

impl EstimatorConfig {
    /// Checks the values.
    ///
    /// # Errors
    /// [`TrackingError::Scenario`] naming the offending key.
    pub fn validate(&self) -> Result<(), TrackingError> {
        let positive = |values: &[f64]| values.iter().all(|v| v.is_finite() && *v > 0.0);
        if let Some(noise) = self.measurement_noise
            && !positive(&noise)
        {
            return Err(scenario(format!(
                "controller.estimator.measurement_noise must be finite and positive, got {noise:?}"
            )));
        }
        if !positive(&self.initial_measurement_noise) {
            return Err(scenario(format!(
                "controller.estimator.initial_measurement_noise must be finite and positive, got {:?}",
                self.initial_measurement_noise
            )));
        }
        if !(self.forgetting > 0.0 && self.forgetting < 1.0) {
            return Err(scenario(format!(
                "controller.estimator.forgetting must lie in (0, 1), got {}",
                self.forgetting
            )));
        }
        if !(self.disturbance_noise_ratio.is_finite() && self.disturbance_noise_ratio >= 0.0) {
            return Err(scenario(format!(
                "controller.estimator.disturbance_noise_ratio must be finite and non-negative, got {}",
                self.disturbance_noise_ratio
            )));
        }
        Ok(())
    }
}

fn scenario(reason: String) -> TrackingError {
    TrackingError::Scenario { reason }
}

fn diagonal(values: &[f64]) -> Mat<f64> {
    Mat::from_fn(values.len(), values.len(), |i, j| {
        if i == j { values[i] } else { 0.0 }
    })
}

/// The offset-free Kalman filter of the `kf-*` controllers on a lifted model.
///
/// At each control step `k`: predict with the model input applied over `k - 1 -> k` in the
/// frame the estimate is in (the estimated pose at `k - 1`), update with the measured pose
/// at `k` expressed in that frame, then move the posterior (state, disturbance and
/// covariance, through the [`FrameMap`] and its Jacobian) into the frame of the estimated pose
/// at `k`: the frame a lift of the window at `k` would have. The lift of the first window of
/// a run initialises it. The estimate then replaces the lift for the planner, and the
/// disturbance enters the prediction through `B_d`: the planner adds
/// `C sum_{j < i} A^j B_d d` to the prediction of `y(k + i)`.
///
/// Nothing is allocated after construction except the first step's lift.
pub struct KalmanEstimator {
    model: Arc<dyn LiftedModel>,
    transform: InputTransform,
    frame_map: Option<FrameMap>,
    filter: LiftedKalmanFilter,
    a: Mat<f64>,
    c: Mat<f64>,
    b_d: Mat<f64>,
    n: usize,
    n_d: usize,
    /// Whether the filter runs from a lift of this run.
    started: bool,
    /// The estimate handed out: its `frame` is the frame of the filter's state.
    lifted: LiftedState,
    pose: Pose,
    disturbance_world: Option<[f64; 3]>,
    /// `C sum_{j < i} A^j B_d d`, `i = 1..=max_horizon`, flat.
    offsets: Vec<f64>,
    response: Vec<f64>,
    response_next: Vec<f64>,
    drift: Vec<f64>,
    /// The augmented frame map `blockdiag(J, rotation of d)` and its offset.
    map: Mat<f64>,
    map_offset: Vec<f64>,
    moved: Vec<f64>,
}

impl std::fmt::Debug for KalmanEstimator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KalmanEstimator")
            .field("n", &self.n)
            .field("n_d", &self.n_d)
            .field("started", &self.started)
            .finish_non_exhaustive()
    }
}

impl KalmanEstimator {
    /// The estimator on `model` for horizons up to `max_horizon`.
    ///
    /// `Q` is the model's [`LiftedModel::process_noise`] (else [`DEFAULT_PROCESS_NOISE`]
    /// times the identity); `Q_d = ratio diag(C Q C')`; `R` as `config` says; the starting
    /// covariances are `P_0 = Q + G R_0 G'`, `G = C' (C C')^-1`, so that `C P_0 C' = C Q C' + R_0`
    /// (the lift of the first window is one noisy measurement) and `P_d0 = 1e-3 diag(R_0)`.
    ///
    /// # Errors
    /// [`TrackingError::Scenario`] for a bad `config`, a model whose output is not the pose,
    /// or a model that lifts in a pose frame without a [`FrameMap`];
    /// [`TrackingError::Koopman`] when its lifting has an observable that cannot be moved to
    /// another frame; [`TrackingError::Estimator`] when the filter refuses the matrices
    /// (shapes, finiteness, detectability).
    pub fn new(
        model: Arc<dyn LiftedModel>,
        config: &EstimatorConfig,
        max_horizon: usize,
    ) -> Result<Self, TrackingError> {
        config.validate()?;
        let system = LiftedSystem::from_model(&*model);
        let (n, p) = (system.state_dim(), system.output_dim());
        if p != POSE_DIM {
            return Err(scenario(format!(
                "the kf estimator needs a model whose output is the pose (3 components), got {p}"
            )));
        }
        let frame_map = match model.frame_map() {
            Ok(map) => map,
            Err(error) => {
                return Err(match error.downcast::<koopman_edmd::KoopmanError>() {
                    Ok(error) => TrackingError::Koopman(*error),
                    Err(error) => scenario(format!("the model has no frame map: {error}")),
                });
            }
        };
        let disturbance = match config.disturbance {
            DisturbanceKind::OutputDrift => DisturbanceModel::output_drift(&system.c)?,
            DisturbanceKind::None => DisturbanceModel::none(n, p),
        };
        let n_d = disturbance.b_d.ncols();
        let q = match model.process_noise() {
            Some(q) if q.nrows() == n && q.ncols() == n => q.to_owned(),
            Some(q) => {
                return Err(scenario(format!(
                    "the model's process noise is {} x {}, expected {n} x {n}",
                    q.nrows(),
                    q.ncols()
                )));
            }
            None => Mat::<f64>::identity(n, n) * DEFAULT_PROCESS_NOISE,
        };
        // diag(C Q C'): the one-step output residual variance of the model.
        let c = system.c.clone();
        let output_variance: Vec<f64> = (0..p)
            .map(|i| {
                let mut sum = 0.0;
                for j in 0..n {
                    for l in 0..n {
                        sum += c[(i, j)] * q[(j, l)] * c[(i, l)];
                    }
                }
                sum.max(f64::MIN_POSITIVE)
            })
            .collect();
        let q_d = diagonal(
            &output_variance[..n_d]
                .iter()
                .map(|v| config.disturbance_noise_ratio * v)
                .collect::<Vec<_>>(),
        );
        let r0: Vec<f64> = config
            .measurement_noise
            .unwrap_or(config.initial_measurement_noise)
            .iter()
            .map(|s| s * s)
            .collect();
        let measurement_noise = match config.measurement_noise {
            Some(_) => MeasurementNoise::Fixed(diagonal(&r0)),
            None => MeasurementNoise::Estimated {
                initial: diagonal(&r0),
                forgetting: config.forgetting,
            },
        };
        // P_0 = Q + G R_0 G', G = C' (C C')^-1: C P_0 C' = C Q C' + R_0, the first lift being
        // one noisy measurement of the pose.
        let mut p0 = q.clone();
        let right_inverse = DisturbanceModel::output_drift(&system.c)?.b_d;
        for j in 0..n {
            for l in 0..n {
                let mut sum = 0.0;
                for (i, r) in r0.iter().enumerate() {
                    sum += right_inverse[(j, i)] * r * right_inverse[(l, i)];
                }
                p0[(j, l)] += sum;
            }
        }
        // Coordinates the inputs alone determine are known from the commands sent: no
        // process noise and no starting uncertainty, so that the filter never moves them to
        // explain a pose innovation (they would otherwise drift with the disturbance, the
        // two being only weakly distinguishable).
        let mut q = q;
        if let Some(map) = &frame_map {
            for &i in map.input_only() {
                for j in 0..n {
                    q[(i, j)] = 0.0;
                    q[(j, i)] = 0.0;
                    p0[(i, j)] = 0.0;
                    p0[(j, i)] = 0.0;
                }
            }
        }
        let settings = FilterSettings {
            process_noise: q,
            disturbance_noise: q_d.clone(),
            measurement_noise,
            initial_state_covariance: p0,
            // A bias present from the start must be learnt faster than `Q_d` alone lets it:
            // `P_d0 = 1e-3 diag(R_0)`, a drift per step of 3 % of the measurement noise's
            // standard deviation. Chosen on the tuning cases among 1e-3 to 1 times `R_0`:
            // larger values learn a bias faster but lock in the first steps' noise.
            initial_disturbance_covariance: diagonal(&r0[..n_d]) * 1e-3,
            wrapped_outputs: vec![2],
        };
        let a = system.a.clone();
        let b_d = disturbance.b_d.clone();
        let filter = LiftedKalmanFilter::new(system, disturbance, settings, &vec![0.0; n])?;
        let nx = n + n_d;
        Ok(Self {
            transform: model.input_transform(),
            model,
            frame_map,
            filter,
            a,
            c,
            b_d,
            n,
            n_d,
            started: false,
            lifted: LiftedState {
                z: vec![0.0; n],
                frame: None,
            },
            pose: Pose::default(),
            disturbance_world: None,
            offsets: vec![0.0; POSE_DIM * max_horizon],
            response: vec![0.0; n],
            response_next: vec![0.0; n],
            drift: vec![0.0; n],
            map: Mat::zeros(nx, nx),
            map_offset: vec![0.0; nx],
            moved: vec![0.0; n],
        })
    }

    /// The underlying filter (covariances, NIS, estimated `R`).
    pub fn filter(&self) -> &LiftedKalmanFilter {
        &self.filter
    }

    /// Starts from the lift of the window.
    fn start(&mut self, context: &ControlContext<'_>) -> Result<(), DynError> {
        let lifted = self.model.lift(context.window)?;
        if lifted.frame.is_some() && self.frame_map.is_none() {
            return Err(Box::new(EstimatorError::Core(
                tracking_core::CoreError::InvalidData {
                    what: "kf estimator",
                    reason: "the model lifts in a pose frame but gives no frame map".to_owned(),
                },
            )));
        }
        self.filter.reset(&lifted.z)?;
        self.lifted.frame = lifted.frame;
        self.started = true;
        Ok(())
    }

    /// Predicts over the last step and updates with the measured pose, in the current frame.
    fn filter_step(
        &mut self,
        context: &ControlContext<'_>,
        measured: Pose,
    ) -> Result<(), DynError> {
        let input = self.transform.forward(context.previous_command);
        self.filter.predict(&input)?;
        let y = match self.lifted.frame {
            Some(origin) => measured.to_frame(origin),
            None => measured,
        };
        self.filter.update(&y.to_array())?;
        Ok(())
    }

    /// Moves the posterior into the frame of the estimated pose.
    fn reframe(&mut self) -> Result<(), DynError> {
        let (Some(origin), Some(frame_map)) = (self.lifted.frame, self.frame_map.as_ref()) else {
            return Ok(());
        };
        let mut y = [0.0; POSE_DIM];
        self.filter.output_estimate(&mut y)?;
        let motion = Pose::new(y[0], y[1], y[2]);
        let (n, n_d) = (self.n, self.n_d);
        frame_map.jacobian_into(motion, self.map.as_mut().submatrix_mut(0, 0, n, n))?;
        // The affine part: F(z) - J z.
        self.moved.copy_from_slice(self.filter.state());
        frame_map.apply(motion, &mut self.moved)?;
        let z = self.filter.state();
        // The drift of (x, y) is a vector in the frame: rotated; the yaw drift is not.
        let (sin, cos) = motion.yaw.sin_cos();
        for i in 0..n_d {
            for j in 0..n_d {
                self.map[(n + i, n + j)] = if i == j { 1.0 } else { 0.0 };
            }
            self.map_offset[n + i] = 0.0;
        }
        if n_d >= 2 {
            self.map[(n, n)] = cos;
            self.map[(n, n + 1)] = sin;
            self.map[(n + 1, n)] = -sin;
            self.map[(n + 1, n + 1)] = cos;
        }
        // The heading (cos, sin) back to unit length: the filter updates the two as
        // independent coordinates, and a heading vector longer or shorter than 1 changes the
        // predicted advance, which the drift estimate would then cancel (the two are only
        // weakly distinguishable).
        frame_map.normalise_headings(&mut self.moved)?;
        for i in 0..n {
            let mut linear = 0.0;
            for j in 0..n {
                linear += self.map[(i, j)] * z[j];
            }
            self.map_offset[i] = self.moved[i] - linear;
        }
        self.filter.transform(&self.map, &self.map_offset)?;
        self.lifted.frame = Some(motion.from_frame(origin));
        Ok(())
    }

    /// Writes the estimate handed to the planner: the state, the pose, the world-frame
    /// disturbance and its predicted response.
    fn publish(&mut self) -> Result<(), DynError> {
        self.lifted.z.copy_from_slice(self.filter.state());
        let mut y = [0.0; POSE_DIM];
        self.filter.output_estimate(&mut y)?;
        let local = Pose::new(y[0], y[1], y[2]);
        self.pose = match self.lifted.frame {
            Some(origin) => local.from_frame(origin),
            None => local,
        };
        let d = self.filter.disturbance();
        self.disturbance_world = (self.n_d == POSE_DIM).then(|| {
            let (dx, dy) = match self.lifted.frame {
                Some(origin) => origin.rotate_out_of(d[0], d[1]),
                None => (d[0], d[1]),
            };
            [dx, dy, d[2]]
        });
        // w_i = A w_{i-1} + B_d d, w_0 = 0; offset_i = C w_i.
        for i in 0..self.n {
            let mut value = 0.0;
            for (j, dj) in d.iter().enumerate() {
                value += self.b_d[(i, j)] * dj;
            }
            self.drift[i] = value;
        }
        self.response.iter_mut().for_each(|v| *v = 0.0);
        for step in 0..self.offsets.len() / POSE_DIM {
            for i in 0..self.n {
                let mut value = self.drift[i];
                for j in 0..self.n {
                    value += self.a[(i, j)] * self.response[j];
                }
                self.response_next[i] = value;
            }
            std::mem::swap(&mut self.response, &mut self.response_next);
            for r in 0..POSE_DIM {
                let mut value = 0.0;
                for j in 0..self.n {
                    value += self.c[(r, j)] * self.response[j];
                }
                self.offsets[step * POSE_DIM + r] = value;
            }
        }
        Ok(())
    }
}

impl StateEstimator for KalmanEstimator {
    fn update(&mut self, context: &ControlContext<'_>) -> Result<(), DynError> {
        let measured = context
            .window
            .current()
            .and_then(Pose::from_slice)
            .filter(|p| p.x.is_finite() && p.y.is_finite() && p.yaw.is_finite())
            .ok_or_else(|| {
                Box::new(EstimatorError::Core(
                    tracking_core::CoreError::InvalidData {
                        what: "kf estimator measurement",
                        reason: "no finite measured pose in the window".to_owned(),
                    },
                )) as DynError
            })?;
        let stepped = if self.started {
            self.filter_step(context, measured)
                .and_then(|()| self.reframe())
        } else {
            self.start(context)
        };
        // A failed step restarts the filter from the next lift rather than carrying on from
        // a state that may be half updated.
        if let Err(error) = stepped.and_then(|()| self.publish()) {
            self.started = false;
            return Err(error);
        }
        Ok(())
    }

    fn estimate(&self) -> Option<StateEstimate<'_>> {
        self.started.then_some(StateEstimate {
            lifted: &self.lifted,
            pose: self.pose,
            output_offsets: &self.offsets,
            disturbance: self.disturbance_world,
        })
    }

    fn reset(&mut self) {
        self.started = false;
        self.disturbance_world = None;
    }
}
