//! The offset-free Kalman filter of the `kf-*` controllers as a
//! [`tracking_core::StateEstimator`]: [`KalmanEstimator`] runs a
//! [`lifted_estimator::LiftedKalmanFilter`] with the output-drift disturbance on the
//! controller's lifted model, carries its estimate from the frame of one step's pose to the
//! next ([`tracking_core::FrameMap`]), and hands the planner the estimated lifted state and the
//! predicted response of the estimated disturbance. [`EstimatorConfig`] is the scenario's
//! `[controller.estimator]` table.

use crate::error::TrackingError;
use event_trigger::DEFAULT_SPREAD_WINDOW;
use faer::{Mat, MatMut, MatRef};
use lifted_estimator::{
    DeviationSource, DisturbanceAdaptation, DisturbanceModel, EstimatorError, FilterSettings,
    LiftedKalmanFilter, LiftedSystem, MeasurementNoise,
};
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use tracking_core::{
    ControlContext, DynError, FrameEntry, FrameMap, InputTransform, LiftedModel, LiftedState, Pose,
    PoseNoiseSpread, StateEstimate, StateEstimator,
};

/// Output dimension of the pose `(x, y, yaw)`.
const POSE_DIM: usize = 3;

/// The estimator's settings, `[controller.estimator]` in a scenario file (unknown keys are
/// refused). The defaults are the ones every scenario runs with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    /// Standard deviations of the pose measurement `[sx, sy, syaw]` (m, m, rad), when known:
    /// `R = diag(s^2)`. `None` (the default): `R` is estimated as
    /// `measurement_noise_estimate` says, starting at `initial_measurement_noise`.
    pub measurement_noise: Option<[f64; 3]>,
    /// How `R` is estimated when `measurement_noise` is unset. Default:
    /// [`MeasurementNoiseEstimate::PoseDifferences`].
    pub measurement_noise_estimate: MeasurementNoiseEstimate,
    /// Starting standard deviations of the estimated `R`: 3 cm and 0.5 degrees, the upper
    /// end of RTK-GNSS and lidar localisation, so that the filter starts cautious and the
    /// estimate shrinks towards the actual noise.
    pub initial_measurement_noise: [f64; 3],
    /// Forgetting factor of `R` estimated from the residuals
    /// ([`MeasurementNoiseEstimate::Residuals`]), in `(0, 1)`: 0.99 remembers about 100 steps.
    pub forgetting: f64,
    /// `Q_d = disturbance_noise_ratio * diag(C Q C')`: the per-step random walk of the
    /// disturbance, as a fraction of the model's one-step output residual variance; with
    /// `disturbance_forgetting` set, the floor and start of the adapted `Q_d`.
    pub disturbance_noise_ratio: f64,
    /// Forgetting factor of the covariance matching of `Q_d` on the innovations
    /// ([`lifted_estimator::DisturbanceAdaptation`]), in `(0, 1)`, or `0` to keep `Q_d`
    /// fixed.
    pub disturbance_forgetting: f64,
    /// False-alarm probability `alpha` of the significance test on the disturbance estimate
    /// before the planner extrapolates it: the prediction adds the response of `d` only when
    /// `d' P_d^-1 d` (`P_d` the filter's covariance of `d`) exceeds the chi-square quantile
    /// with `n_d` degrees of freedom at `1 - alpha`; else it plans as if `d = 0` (the
    /// filter keeps estimating it). In `[0, 1)`; `0` turns the test off. Default 0.2, the
    /// trigger's false-alarm probability too, chosen on the tuning cases
    /// (docs/notes/lifted-estimator-tuning.md, "How each setting was chosen").
    pub disturbance_significance: f64,
    /// False-alarm probability of the test that keeps an estimate in use once it has passed
    /// [`Self::disturbance_significance`]'s: while the planner extrapolates `d`, it goes on
    /// doing so as long as `d' P_d^-1 d` exceeds the chi-square quantile at `1 -
    /// disturbance_release`, a lower one, so that a disturbance near the test's edge is not
    /// switched on and off from step to step by the noise (hysteresis). In `[0, 1)`: `0`
    /// releases at the entry test's own quantile (no hysteresis); otherwise at least
    /// `disturbance_significance`. Default 0.99 (for the three pose channels a release at
    /// 0.115, against the entry's 4.64), chosen on the tuning cases among 0, 0.35, 0.5, 0.65,
    /// 0.8, 0.95 and 0.99 (docs/notes/lifted-estimator-tuning.md, "Hysteresis in the
    /// significance test"); the model-error threshold after it still removes an estimate
    /// that has decayed to the model's own error.
    pub disturbance_release: f64,
    /// With the output drift: its yaw channel also turns the heading coordinates `(cos, sin)`
    /// of the filter's state (`B_d`'s yaw column gets the sine's derivative at the frame's
    /// origin, `1 / sin_scale`), so that a yaw drift moves the filter's and the planner's
    /// predicted path sideways as a turned vehicle moves (a yaw moment, a steering bias).
    /// Default `false`: the settings rule's score picks `true` (the circle), but on the noise-only
    /// tuning case it raises kf-mpc's IAE over periodic MPC's from 1.059 to 1.104, harm where
    /// there is nothing to compensate (docs/notes/lifted-estimator-tuning.md, "A yaw drift
    /// that turns the heading").
    pub drift_turns_heading: bool,
    /// Model-error threshold of the output drift the planner extrapolates, in standard
    /// deviations of the model's own one-step error on each pose channel (`diag(C Q C')`, `Q`
    /// the held-out residual covariance of the model file): each component of `d` that
    /// passes the significance test is firm-thresholded at that floor
    /// ([`tracking_core::firm_threshold`]: 0 up to it, itself from twice it on), as the RBF
    /// observer's estimate is (`[observer.noise_band] model_error`). A drift the size of the
    /// model's ordinary error is not evidence of a disturbance. `0` turns it off, as do a
    /// model without the covariance and the input-offset disturbance model. Default 0.5,
    /// chosen on the tuning cases among 0, 0.5, 1 and 2 (docs/notes/lifted-estimator-tuning.md,
    /// "The model's own error").
    pub model_error: f64,
    /// Carry the lifting's input-only coordinates (constant, input delays, filtered inputs:
    /// `FrameMap::input_only`) outside the filter's covariance, their values taken from the
    /// lift of each window (the reduced filter,
    /// [`lifted_estimator::LiftedKalmanFilter::with_known_coordinates`]): 8 of 43 augmented
    /// coordinates estimated instead of 43. Default `true`, chosen on the tuning cases with the
    /// shipped model, whose rows for the constant and the input delays are exact
    /// (docs/notes/lifted-estimator-tuning.md, "The settings on the model with exact input
    /// rows"); with fitted rows the full filter (`false`) let them drift with the heading.
    pub known_input_coordinates: bool,
    /// The disturbance model: `output_drift` (a per-step drift of the pose, `C B_d = I`),
    /// `input_offset_and_lateral_drift` ([`DisturbanceKind::InputOffsetAndLateralDrift`]) or
    /// `none` (a plain Kalman filter).
    pub disturbance: DisturbanceKind,
    /// What `kf-apet-mpc`'s noise-aware trigger normalises the estimated pose's deviation from
    /// the plan by: `pose_spread` (as for every APET controller: the model's prediction noise
    /// and the spread of the poses the trigger is given, here the estimated ones), or the
    /// filter's own covariance of that deviation (`StateEstimate::deviation_covariance`) made
    /// of `measurement` noise alone or of the whole `innovation`. Default
    /// [`TriggerCovariance::PoseSpread`], chosen on the tuning cases
    /// (docs/notes/lifted-estimator-tuning.md, "The trigger on the filter's covariance").
    pub trigger_covariance: TriggerCovariance,
    /// The frame the position drift `(d_x, d_y)` is constant in: `world` (the default) or
    /// `body`, the frame of the estimated pose, so that the drift turns with the vehicle, in
    /// the filter from step to step and in the planner's prediction along the reference's
    /// heading. Default [`DisturbanceFrame::World`], chosen on the tuning cases
    /// (docs/notes/lifted-estimator-tuning.md, "The disturbance's frame").
    pub disturbance_frame: DisturbanceFrame,
    /// What the heading coordinates `(cos yaw, sin yaw)` of the filter's state are after each
    /// frame change: `filtered` (the default: rotated into the new frame and scaled back to
    /// unit length, their direction the filter's own) or `from_yaw` (set to the cosine and
    /// sine of the estimated yaw, the values a lift gives them, with their covariance that of
    /// the yaw). Default [`HeadingCoordinates::Filtered`], chosen on the tuning cases
    /// (docs/notes/lifted-estimator-tuning.md, "The heading coordinates from the yaw" and
    /// "The settings on the model with exact input rows").
    pub heading: HeadingCoordinates,
}

/// What the `kf-*` filter's heading coordinates are after a frame change
/// ([`EstimatorConfig::heading`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HeadingCoordinates {
    /// Estimated as coordinates of their own: rotated with the frame and scaled back to unit
    /// length, so that their direction may part from the estimated yaw's.
    #[default]
    Filtered,
    /// The cosine and sine of the estimated yaw in the new frame, the map's rows for them the
    /// derivatives `(-sin yaw, cos yaw)` with respect to the yaw: the direction can no longer
    /// part from the yaw and stand in for a drift along the heading. Needs a lifting with one
    /// angle and one heading (`state` and `sin_cos` of its yaw).
    FromYaw,
}

/// The frame the `kf-*` estimator's position drift is constant in
/// ([`EstimatorConfig::disturbance_frame`]). The yaw drift is frame-free either way, and so is
/// every channel of [`DisturbanceKind::InputOffsetAndLateralDrift`], which this setting leaves
/// alone.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DisturbanceFrame {
    /// Constant in the world: a frame change rotates `(d_x, d_y)` by the change of heading,
    /// and the planner adds `M_i d` with `d` fixed in the frame of the current pose.
    #[default]
    World,
    /// Constant in the vehicle's frame (a model error or a body force): a frame change leaves
    /// `(d_x, d_y)` as it is, and the planner adds `sum_{j < i} G_{i-1-j} R(psi_j) d`, with
    /// `G_m = C A^m B_d` and `psi_j` the reference's change of heading from now to step `j`.
    Body,
}

/// What `kf-apet-mpc`'s trigger normalises by ([`EstimatorConfig::trigger_covariance`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TriggerCovariance {
    /// No covariance from the filter: the trigger's own prediction noise and the spread of
    /// the estimated poses. The estimated poses are smoothed, so this under-states their
    /// deviation's covariance and the trigger fires more often than its false-alarm
    /// probability (`tracking/tests/integration/trigger_covariance.rs`); on the tuning cases that bought
    /// lower IAE than either calibrated form.
    #[default]
    PoseSpread,
    /// [`DeviationSource::Measurement`]: only the measurement noise (the true system follows
    /// the plan exactly), so that a deviation the model's residual causes fires the trigger,
    /// as it does for the controllers without a filter (whose prediction noise leaves `Q`
    /// out).
    Measurement,
    /// [`DeviationSource::Innovation`]: `K S K'`, the whole innovation, calibrated for an
    /// exact model with process noise `Q`.
    Innovation,
}

impl TriggerCovariance {
    /// The filter's deviation source, `None` for [`TriggerCovariance::PoseSpread`].
    fn source(self) -> Option<DeviationSource> {
        match self {
            Self::PoseSpread => None,
            Self::Measurement => Some(DeviationSource::Measurement),
            Self::Innovation => Some(DeviationSource::Innovation),
        }
    }
}

/// Where the `kf-*` estimator's measurement noise `R` comes from when it is not given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MeasurementNoiseEstimate {
    /// From the measured poses alone: the median absolute third difference of the last
    /// 50 poses (`tracking_core::PoseNoiseSpread`, as the trigger and the RBF observer
    /// measure the sensor). The third difference of a smooth path is its jerk times `dt^3`,
    /// so neither the model's error nor a disturbance widens it; the filter's own residuals
    /// cannot tell a disturbance from noise, and an `R` learnt from them grows with every
    /// unexplained drift until the filter stops trusting the measurement.
    #[default]
    PoseDifferences,
    /// From the filter's post-update residuals with forgetting (Akhlaghi, Zhou and Huang
    /// 2017, [`lifted_estimator::MeasurementNoise::Estimated`]): right when the model and
    /// `Q`, `Q_d` are, which a disturbance breaks.
    Residuals,
}

/// The disturbance model of the `kf-*` estimator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DisturbanceKind {
    /// `B_d = C' (C C')^-1`, `C_d = 0`: a drift of the pose per step, the state form of the
    /// paper's `d_hat`.
    #[default]
    OutputDrift,
    /// `B_d = [B, C' (C C')^-1 e_y]`, `C_d = 0`: a constant offset of each model input
    /// (speed and steering), acting through the model's own dynamics and so turning with the
    /// vehicle as its response does, plus a lateral drift per step held in the vehicle's
    /// frame (a side force); frame-free, `n_d = m + 1`. Its `Q_d` and `P_d0` are those of
    /// the pose drift per step each channel amounts to over the horizon
    /// (`horizon_equivalent_variances`). Not the default: on the tuning cases it loses on the
    /// circle and the noisy S-curve (docs/notes/lifted-estimator-tuning.md, "An input-offset
    /// disturbance model").
    InputOffsetAndLateralDrift,
    /// No disturbance state.
    None,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            measurement_noise: None,
            measurement_noise_estimate: MeasurementNoiseEstimate::PoseDifferences,
            initial_measurement_noise: [0.03, 0.03, 0.5_f64.to_radians()],
            forgetting: 0.99,
            disturbance_noise_ratio: 0.003,
            disturbance_forgetting: 0.95,
            disturbance_significance: 0.2,
            disturbance_release: 0.99,
            drift_turns_heading: false,
            model_error: 0.5,
            known_input_coordinates: true,
            disturbance: DisturbanceKind::OutputDrift,
            trigger_covariance: TriggerCovariance::PoseSpread,
            disturbance_frame: DisturbanceFrame::World,
            heading: HeadingCoordinates::Filtered,
        }
    }
}

/// Process noise used when the model carries no residual covariance: `1e-6` on the
/// diagonal of the scaled lifted coordinates (1 mm of one-step error for a unit-scaled
/// position). Stated, not measured: a model file from `cargo xtask train` carries the
/// measured one.
pub const DEFAULT_PROCESS_NOISE: f64 = 1e-6;

/// The floor of `R` measured from the poses, as a fraction of the model's one-step output
/// residual variance `diag(C Q C')`: a sensor that much more accurate than the model's
/// one-step prediction is followed either way (the gain on the pose is then close to 1),
/// and the floor keeps `S` well conditioned when the poses are exact.
pub const MEASUREMENT_NOISE_FLOOR: f64 = 1e-2;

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
        if !(self.disturbance_forgetting == 0.0
            || (self.disturbance_forgetting > 0.0 && self.disturbance_forgetting < 1.0))
        {
            return Err(scenario(format!(
                "controller.estimator.disturbance_forgetting must be 0 (off) or lie in (0, 1), got {}",
                self.disturbance_forgetting
            )));
        }
        if !(self.model_error.is_finite() && self.model_error >= 0.0) {
            return Err(scenario(format!(
                "controller.estimator.model_error must be finite and non-negative, got {}",
                self.model_error
            )));
        }
        if !(self.disturbance_significance >= 0.0 && self.disturbance_significance < 1.0) {
            return Err(scenario(format!(
                "controller.estimator.disturbance_significance must lie in [0, 1), got {}",
                self.disturbance_significance
            )));
        }
        if !(self.disturbance_release == 0.0
            || (self.disturbance_release >= self.disturbance_significance
                && self.disturbance_release < 1.0))
        {
            return Err(scenario(format!(
                "controller.estimator.disturbance_release must be 0 (no hysteresis) or lie in \
                 [disturbance_significance, 1) = [{}, 1), got {}",
                self.disturbance_significance, self.disturbance_release
            )));
        }
        Ok(())
    }
}

/// The coordinates of the yaw and of its headings `(cos, sin)` in a lifted state, with their
/// scales, for [`HeadingCoordinates::FromYaw`].
#[derive(Debug, Clone, PartialEq)]
struct HeadingOfYaw {
    yaw: (usize, f64),
    /// `((cos, cos_scale), (sin, sin_scale))` of each heading (`sin_cos` of the yaw).
    headings: Vec<((usize, f64), (usize, f64))>,
}

impl HeadingOfYaw {
    /// The headings of `frame_map` and the yaw they belong to: the angle the model's yaw
    /// output reads (row 2 of `c`, a single coordinate). `None` for a lifting without a
    /// heading (nothing to set).
    fn of(frame_map: Option<&FrameMap>, c: MatRef<'_, f64>) -> Result<Option<Self>, TrackingError> {
        let entries = frame_map.map_or(&[][..], FrameMap::entries);
        let headings: Vec<_> = entries
            .iter()
            .filter_map(|entry| match *entry {
                FrameEntry::Heading {
                    cos,
                    sin,
                    cos_scale,
                    sin_scale,
                } => Some(((cos, cos_scale), (sin, sin_scale))),
                _ => None,
            })
            .collect();
        if headings.is_empty() {
            return Ok(None);
        }
        let read: Vec<usize> = (0..c.ncols()).filter(|&j| c[(2, j)] != 0.0).collect();
        let yaw = match read.as_slice() {
            &[index] => entries.iter().find_map(|entry| match *entry {
                FrameEntry::Angle {
                    index: angle,
                    scale,
                } if angle == index => Some((index, scale)),
                _ => None,
            }),
            _ => None,
        };
        yaw.map(|yaw| Some(Self { yaw, headings })).ok_or_else(|| {
            scenario(
                "controller.estimator.heading = \"from_yaw\" needs a model whose yaw output is one angle coordinate of its lifting (the yaw of `state`)"
                    .to_owned(),
            )
        })
    }

    /// Sets each heading of `moved` (a state in its new frame) to the cosine and sine of its
    /// yaw, and the heading's rows of the frame map `jacobian` to their derivatives with
    /// respect to the old yaw coordinate (the new yaw is the old one shifted).
    fn assign(&self, moved: &mut [f64], mut jacobian: MatMut<'_, f64>) {
        let (yaw, yaw_scale) = self.yaw;
        let (sine, cosine) = (moved[yaw] * yaw_scale).sin_cos();
        for &((cos, cos_scale), (sin, sin_scale)) in &self.headings {
            moved[cos] = cosine / cos_scale;
            moved[sin] = sine / sin_scale;
            for j in 0..jacobian.ncols() {
                jacobian[(cos, j)] = 0.0;
                jacobian[(sin, j)] = 0.0;
            }
            jacobian[(cos, yaw)] = -sine * yaw_scale / cos_scale;
            jacobian[(sin, yaw)] = cosine * yaw_scale / sin_scale;
        }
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
/// When a plan is solved from the estimate ([`StateEstimator::plan_solved`]) the filter starts
/// the covariance of its estimate's deviation from that plan's open-loop prediction
/// ([`lifted_estimator::LiftedKalmanFilter::start_deviation`], of the source
/// [`EstimatorConfig::trigger_covariance`] says); the estimate carries its pose block, moved
/// into the world frame, as `StateEstimate::deviation_covariance`. It assumes the plan's
/// commands are applied: the feedback between solves (`Planner::between_solves`) makes the
/// real deviation contract faster, so the covariance is on the large side: on
/// s_curve_noise_1cm (20 seeds) the median share of intervals that end at the first check,
/// nominally the false-alarm probability 0.2, was 0.206 with the plan applied open loop
/// (`between_solves = "open_loop"`) and 0.182 with the feedback.
///
/// Nothing is allocated after construction except the first step's lift.
pub struct KalmanEstimator {
    model: Arc<dyn LiftedModel>,
    transform: InputTransform,
    frame_map: Option<FrameMap>,
    filter: LiftedKalmanFilter,
    /// `M_i = C sum_{j < i} A^j B_d`, `i = 1..=max_horizon`: the predicted output response
    /// to a unit disturbance, `3 x n_d` each, flat and row-major.
    response_gains: Vec<f64>,
    n: usize,
    n_d: usize,
    /// Whether the filter runs from a lift of this run.
    started: bool,
    /// The measured poses' noise spread, when `R` is measured from them.
    noise_spread: Option<PoseNoiseSpread>,
    /// `R` as measured from the poses (diagonal), and the variances it is floored at.
    measured_noise: Mat<f64>,
    noise_floor: [f64; POSE_DIM],
    /// The estimate handed out: its `frame` is the frame of the filter's state.
    lifted: LiftedState,
    pose: Pose,
    /// Whether the filter carries the input-only coordinates outside its covariance.
    known_inputs: bool,
    /// Whether a solve starts the deviation covariance ([`StateEstimator::plan_solved`]).
    tracks_deviation: bool,
    /// The lift of the current window, for the input-only coordinates.
    window_lift: LiftedState,
    disturbance_world: Option<[f64; 3]>,
    /// The covariance of the estimated pose's deviation from the open-loop prediction of the
    /// plan solved last from the estimate, world frame, row-major; `None` before a plan.
    deviation_covariance: Option<[f64; POSE_DIM * POSE_DIM]>,
    /// The chi-square quantile the disturbance's statistic must exceed to be used, `None`
    /// without the test (`disturbance_significance = 0` or no disturbance channel).
    significance_threshold: Option<f64>,
    /// The lower quantile an estimate in use must stay above to remain in use
    /// ([`EstimatorConfig::disturbance_release`]; the entry quantile without hysteresis).
    release_threshold: Option<f64>,
    /// Whether the last test let the estimate through.
    disturbance_in_use: bool,
    /// The disturbance the planner extrapolates: the estimate, or zero when not significant.
    disturbance_used: [f64; POSE_DIM],
    /// The output drift's floors of [`EstimatorConfig::model_error`] per pose channel, `None`
    /// when the threshold is off.
    model_error_floor: Option<[f64; POSE_DIM]>,
    /// `M_i d`, `i = 1..=max_horizon`, flat.
    offsets: Vec<f64>,
    /// The frame the position drift is constant in.
    disturbance_frame: DisturbanceFrame,
    /// Whether `d` is a pose drift whose `(x, y)` part turns with the frame (the output
    /// drift); an input offset is frame-free.
    drift_rotates: bool,
    /// With [`HeadingCoordinates::FromYaw`]: the yaw's and the heading's coordinates.
    heading_from_yaw: Option<HeadingOfYaw>,
    /// `G_m = C A^m B_d`, `m = 0..max_horizon`: the impulse responses, `3 x n_d` each, flat
    /// and row-major (`M_i = sum_{m < i} G_m`).
    impulse_gains: Vec<f64>,
    /// With a body-frame drift: the drift at each step of the horizon in the frame of the
    /// current pose, `n_d` each, flat.
    turned_disturbance: Vec<f64>,
    /// The augmented frame map `blockdiag(J, rotation of d)` and its offset.
    map: Mat<f64>,
    map_offset: Vec<f64>,
    moved: Vec<f64>,
    /// A pose drift per step, world frame, known from elsewhere and added to every prior
    /// ([`KalmanEstimator::set_prior_drift`]); `None`: none.
    prior_drift: Option<[f64; POSE_DIM]>,
    /// A pose drift into the lifted state (`C' (C C')^-1`, its yaw column turning the
    /// headings as [`turning_output_drift`]'s), and the state offset it gives.
    drift_into_state: Mat<f64>,
    drift_offset: Vec<f64>,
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

/// Third differences the measured-pose noise spread needs before it replaces the starting
/// `R` (the median of fewer is too coarse).
const NOISE_SPREAD_MIN_SAMPLES: usize = 5;

/// The model's frame map, or the typed error of a lifting that cannot be moved.
fn frame_map_of(model: &dyn LiftedModel) -> Result<Option<FrameMap>, TrackingError> {
    model.frame_map().map_err(
        |error| match error.downcast::<koopman_edmd::KoopmanError>() {
            Ok(error) => TrackingError::Koopman(*error),
            Err(error) => scenario(format!("the model has no frame map: {error}")),
        },
    )
}

/// The model's process noise `Q` (`n x n`), [`DEFAULT_PROCESS_NOISE`] times the identity
/// when it has none.
fn process_noise_of(model: &dyn LiftedModel, n: usize) -> Result<Mat<f64>, TrackingError> {
    match model.process_noise() {
        Some(q) if q.nrows() == n && q.ncols() == n => Ok(q.to_owned()),
        Some(q) => Err(scenario(format!(
            "the model's process noise is {} x {}, expected {n} x {n}",
            q.nrows(),
            q.ncols()
        ))),
        None => Ok(Mat::<f64>::identity(n, n) * DEFAULT_PROCESS_NOISE),
    }
}

/// [`DisturbanceModel::output_drift`] whose yaw channel (output 2) also turns every heading
/// `(cos, sin)` of `frame_map`: at the frame's origin, where a lift in the pose's frame puts the
/// vehicle, the sine's derivative with respect to the yaw is 1 and the cosine's 0.
fn turning_output_drift(
    c: &Mat<f64>,
    frame_map: Option<&FrameMap>,
) -> Result<DisturbanceModel, TrackingError> {
    let mut model = DisturbanceModel::output_drift(c)?;
    turn_headings_with_yaw(&mut model.b_d, frame_map);
    Ok(model)
}

/// Adds to the yaw column (2) of a pose drift's map into the lifted state `b_d` the
/// derivative of every heading `(cos, sin)` of `frame_map` at the frame's origin.
fn turn_headings_with_yaw(b_d: &mut Mat<f64>, frame_map: Option<&FrameMap>) {
    if let Some(frame_map) = frame_map {
        for (sin, derivative) in frame_map.heading_yaw_derivatives_at_origin() {
            b_d[(sin, 2)] += derivative;
        }
    }
}

/// The significance test with hysteresis: a disturbance whose statistic `d' P_d^-1 d` is
/// `statistic` is used when it reaches the `entry` quantile, or when it was in use at the
/// last step (`in_use`) and still reaches the lower `release` one.
fn significant(statistic: f64, in_use: bool, entry: f64, release: f64) -> bool {
    statistic >= if in_use { release } else { entry }
}

/// `diag(C Q C')`: the model's one-step output residual variance, per output.
fn output_variance(c: &Mat<f64>, q: &Mat<f64>) -> Result<Vec<f64>, TrackingError> {
    let covariance = tracking_core::output_covariance(c.as_ref(), q.as_ref())
        .map_err(|error| scenario(format!("the model's process noise: {error}")))?;
    Ok((0..c.nrows())
        .map(|i| covariance[(i, i)].max(f64::MIN_POSITIVE))
        .collect())
}

/// `R_0 = diag(s^2)` of the configured (or starting) standard deviations, and the filter's
/// measurement-noise setting: fixed when given, else estimated from the residuals or (the
/// default) fixed at `R_0` until the poses' spread replaces it.
fn measurement_noise_of(config: &EstimatorConfig) -> (Vec<f64>, MeasurementNoise) {
    let r0: Vec<f64> = config
        .measurement_noise
        .unwrap_or(config.initial_measurement_noise)
        .iter()
        .map(|s| s * s)
        .collect();
    let setting = match (config.measurement_noise, config.measurement_noise_estimate) {
        (None, MeasurementNoiseEstimate::Residuals) => MeasurementNoise::Estimated {
            initial: diagonal(&r0),
            forgetting: config.forgetting,
        },
        _ => MeasurementNoise::Fixed(diagonal(&r0)),
    };
    (r0, setting)
}

/// `P_0 = Q + G R_0 G'`, `G = C' (C C')^-1` (the right inverse of `C`): `C P_0 C' = C Q C' + R_0`,
/// the first lift being one noisy measurement of the pose.
fn initial_state_covariance(q: &Mat<f64>, right_inverse: &Mat<f64>, r0: &[f64]) -> Mat<f64> {
    let n = q.nrows();
    let mut p0 = q.clone();
    for j in 0..n {
        for l in 0..n {
            let mut sum = 0.0;
            for (i, r) in r0.iter().enumerate() {
                sum += right_inverse[(j, i)] * r * right_inverse[(l, i)];
            }
            p0[(j, l)] += sum;
        }
    }
    p0
}

/// Coordinates the inputs alone determine are known from the commands sent: no process
/// noise and no starting uncertainty, so that the filter never moves them to explain a pose
/// innovation (they would otherwise drift with the disturbance, the two being only weakly
/// distinguishable). The full filter still lets the other coordinates' uncertainty reach them
/// through the model's rows for them (on the shipped model they are not exact delays: up to
/// 0.045 from the heading, 0.952 on the constant's own row).
fn clear_input_only(frame_map: Option<&FrameMap>, q: &mut Mat<f64>, p0: &mut Mat<f64>) {
    let Some(map) = frame_map else { return };
    let n = q.nrows();
    for &i in map.input_only() {
        for j in 0..n {
            q[(i, j)] = 0.0;
            q[(j, i)] = 0.0;
            p0[(i, j)] = 0.0;
            p0[(j, i)] = 0.0;
        }
    }
}

fn frame_map_has_input_only(frame_map: Option<&FrameMap>) -> bool {
    frame_map.is_some_and(|map| !map.input_only().is_empty())
}

/// `G_m = M_{m+1} - M_m` (`M_0 = 0`): the impulse responses `C A^m B_d` of the outputs to a
/// disturbance applied at one step, from the step responses `M_i`, in the same layout.
fn impulse_gains_of(response_gains: &[f64], block: usize) -> Vec<f64> {
    (0..response_gains.len())
        .map(|i| match i.checked_sub(block) {
            Some(previous) => response_gains[i] - response_gains[previous],
            None => response_gains[i],
        })
        .collect()
}

/// `o_i = sum_{j < i} G_{i-1-j} d_j` for `i = 1..=horizon` (`o` flat, 3 per step), with
/// `d_j` the disturbance at step `j` in the frame of the current pose: `d` with its position
/// drift `(d_x, d_y)` turned by `turn(j)` (a drift constant in the vehicle's frame, the
/// vehicle's heading then `turn(j)` from the current one). `gains` are the impulse
/// responses `G_m`, `3 x n_d` each; `turned` holds the `d_j`, `n_d` each. With `turn = 0`
/// this is `M_i d`. No allocation.
fn turning_disturbance_offsets(
    gains: &[f64],
    d: &[f64],
    turn: impl Fn(usize) -> f64,
    turned: &mut [f64],
    offsets: &mut [f64],
) {
    let n_d = d.len();
    let horizon = offsets.len() / POSE_DIM;
    if n_d == 0 {
        offsets.iter_mut().for_each(|o| *o = 0.0);
        return;
    }
    for (j, dj) in turned.chunks_exact_mut(n_d).take(horizon).enumerate() {
        dj.copy_from_slice(d);
        if n_d >= 2 {
            let (sin, cos) = turn(j).sin_cos();
            dj[0] = cos * d[0] - sin * d[1];
            dj[1] = sin * d[0] + cos * d[1];
        }
    }
    let block = POSE_DIM * n_d;
    for i in 1..=horizon {
        for r in 0..POSE_DIM {
            let mut sum = 0.0;
            for j in 0..i {
                let g = &gains[(i - 1 - j) * block + r * n_d..][..n_d];
                let dj = &turned[j * n_d..(j + 1) * n_d];
                sum += g.iter().zip(dj).map(|(a, b)| a * b).sum::<f64>();
            }
            offsets[(i - 1) * POSE_DIM + r] = sum;
        }
    }
}

/// Per disturbance channel `i`, the variance in the channel's units of a pose drift per step
/// of variance `pose_variance` (per pose component) along `g_i = M_N e_i / N`, the pose drift
/// per step a unit of the channel amounts to over `N = horizon` steps:
/// `g_i' diag(pose_variance) g_i / (g_i' g_i)^2` (0 for a channel with no effect).
fn horizon_equivalent_variances(
    response_gains: &[f64],
    n_d: usize,
    horizon: usize,
    pose_variance: &[f64],
) -> Vec<f64> {
    let block = &response_gains[(horizon - 1) * POSE_DIM * n_d..horizon * POSE_DIM * n_d];
    (0..n_d)
        .map(|i| {
            let g: [f64; POSE_DIM] = std::array::from_fn(|r| block[r * n_d + i] / horizon as f64);
            let norm_squared: f64 = g.iter().map(|x| x * x).sum();
            let weighted: f64 = g.iter().zip(pose_variance).map(|(x, v)| x * x * v).sum();
            if norm_squared > 0.0 {
                weighted / (norm_squared * norm_squared)
            } else {
                0.0
            }
        })
        .collect()
}

/// `M_i = C W_i`, `W_i = A W_{i-1} + B_d`, `W_0 = 0`, for `i = 1..=max_horizon`: the
/// predicted response `C sum_{j < i} A^j B_d d` of the outputs to a disturbance `d` is
/// `M_i d`. Flat: `max_horizon` blocks of `3 x n_d`, row-major.
fn disturbance_response_gains(
    a: &Mat<f64>,
    c: &Mat<f64>,
    b_d: &Mat<f64>,
    max_horizon: usize,
) -> Vec<f64> {
    let n_d = b_d.ncols();
    let mut w = Mat::<f64>::zeros(a.nrows(), n_d);
    let mut gains = Vec::with_capacity(max_horizon * c.nrows() * n_d);
    for _ in 0..max_horizon {
        w = a * &w + b_d;
        let m = c * &w;
        for r in 0..c.nrows() {
            gains.extend((0..n_d).map(|j| m[(r, j)]));
        }
    }
    gains
}

impl KalmanEstimator {
    /// The estimator on `model` for horizons up to `max_horizon`.
    ///
    /// `Q` is the model's [`LiftedModel::process_noise`] (else [`DEFAULT_PROCESS_NOISE`]
    /// times the identity); `Q_d = ratio diag(C Q C')`, adapted by covariance matching on the
    /// innovations unless `disturbance_forgetting = 0`; `R` as `config` says (by default the
    /// measured poses' own noise spread); the starting covariances are
    /// `P_0 = Q + G R_0 G'`, `G = C' (C C')^-1`, so that `C P_0 C' = C Q C' + R_0` (the lift of
    /// the first window is one noisy measurement) and `P_d0 = 1e-3 diag(R_0)` (for the
    /// input-offset model, `Q_d` and `P_d0` of the pose drift each channel amounts to over
    /// `max_horizon` steps, [`DisturbanceKind::InputOffsetAndLateralDrift`]).
    ///
    /// # Errors
    /// [`TrackingError::Scenario`] for a bad `config`, `max_horizon = 0`, a model whose output
    /// is not the pose,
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
        if max_horizon == 0 {
            return Err(scenario(
                "the kf estimator needs a horizon of at least one step, got 0".to_owned(),
            ));
        }
        let system = LiftedSystem::from_model(&*model);
        let (n, p) = (system.state_dim(), system.output_dim());
        if p != POSE_DIM {
            return Err(scenario(format!(
                "the kf estimator needs a model whose output is the pose (3 components), got {p}"
            )));
        }
        let frame_map = frame_map_of(&*model)?;
        let heading_from_yaw = match config.heading {
            HeadingCoordinates::Filtered => None,
            HeadingCoordinates::FromYaw => HeadingOfYaw::of(frame_map.as_ref(), system.c.as_ref())?,
        };
        let disturbance = match config.disturbance {
            DisturbanceKind::OutputDrift if config.drift_turns_heading => {
                turning_output_drift(&system.c, frame_map.as_ref())?
            }
            DisturbanceKind::OutputDrift => DisturbanceModel::output_drift(&system.c)?,
            DisturbanceKind::InputOffsetAndLateralDrift => {
                DisturbanceModel::input_offset_and_drift(&system, 1)?
            }
            DisturbanceKind::None => DisturbanceModel::none(n, p),
        };
        let n_d = disturbance.b_d.ncols();
        let mut q = process_noise_of(&*model, n)?;
        let c = system.c.clone();
        let output_variance = output_variance(&c, &q)?;
        let model_error_floor = (config.model_error > 0.0
            && config.disturbance == DisturbanceKind::OutputDrift
            && model.process_noise().is_some())
        .then(|| std::array::from_fn(|i| config.model_error * output_variance[i].max(0.0).sqrt()));
        let (r0, measurement_noise) = measurement_noise_of(config);
        let response_gains =
            disturbance_response_gains(&system.a, &system.c, &disturbance.b_d, max_horizon);
        // `Q_d` and `P_d0` in the disturbance's units. The output drift's are the pose
        // variances (`d` is a pose drift per step). An input offset's are those of the pose
        // drift per step it amounts to over the horizon, `g_i = M_N e_i / N`: the variance
        // `v` of a drift spread over the pose as `g_i` is `g_i' diag(v) g_i / (g_i' g_i)^2` in
        // the channel's units, so the random walk of every channel moves the planned poses
        // as the output drift's would.
        let (disturbance_variance, disturbance_start) = match config.disturbance {
            DisturbanceKind::InputOffsetAndLateralDrift => (
                horizon_equivalent_variances(&response_gains, n_d, max_horizon, &output_variance),
                horizon_equivalent_variances(&response_gains, n_d, max_horizon, &r0),
            ),
            _ => (output_variance[..n_d].to_vec(), r0[..n_d].to_vec()),
        };
        let q_d = diagonal(
            &disturbance_variance
                .iter()
                .map(|v| config.disturbance_noise_ratio * v)
                .collect::<Vec<_>>(),
        );
        let right_inverse = DisturbanceModel::output_drift(&system.c)?.b_d;
        let mut p0 = initial_state_covariance(&q, &right_inverse, &r0);
        let known = if config.known_input_coordinates {
            frame_map.as_ref().map_or(&[][..], FrameMap::input_only)
        } else {
            clear_input_only(frame_map.as_ref(), &mut q, &mut p0);
            &[][..]
        };
        let settings = FilterSettings {
            process_noise: q,
            disturbance_noise: q_d,
            disturbance_adaptation: (config.disturbance_forgetting > 0.0).then_some(
                DisturbanceAdaptation {
                    forgetting: config.disturbance_forgetting,
                },
            ),
            measurement_noise,
            initial_state_covariance: p0,
            // A bias present from the start must be learnt faster than `Q_d` alone lets it:
            // `P_d0 = 1e-3 diag(R_0)`, a drift per step of 3 % of the measurement noise's
            // standard deviation. Chosen on the tuning cases among 1e-3 to 1 times `R_0`:
            // larger values learn a bias faster but lock in the first steps' noise.
            initial_disturbance_covariance: diagonal(&disturbance_start) * 1e-3,
            wrapped_outputs: vec![2],
        };
        let significance_threshold = if config.disturbance_significance > 0.0 && n_d > 0 {
            Some(
                event_trigger::chi_square_quantile(n_d, config.disturbance_significance)
                    .map_err(|error| scenario(format!("disturbance_significance: {error}")))?,
            )
        } else {
            None
        };
        let release_threshold = match significance_threshold {
            Some(_) if config.disturbance_release > 0.0 => Some(
                event_trigger::chi_square_quantile(n_d, config.disturbance_release)
                    .map_err(|error| scenario(format!("disturbance_release: {error}")))?,
            ),
            entry => entry,
        };
        let mut filter = LiftedKalmanFilter::with_known_coordinates(
            system,
            disturbance,
            settings,
            known,
            &vec![0.0; n],
        )?;
        let deviation_source = config.trigger_covariance.source();
        if let Some(source) = deviation_source {
            filter.set_deviation_source(source);
        }
        let measures_noise = config.measurement_noise.is_none()
            && config.measurement_noise_estimate == MeasurementNoiseEstimate::PoseDifferences;
        let nx = n + n_d;
        // A known drift turns the headings with the yaw, as the vehicle does.
        let mut drift_into_state = right_inverse;
        turn_headings_with_yaw(&mut drift_into_state, frame_map.as_ref());
        let known_inputs =
            config.known_input_coordinates && frame_map_has_input_only(frame_map.as_ref());
        Ok(Self {
            transform: model.input_transform(),
            model,
            frame_map,
            filter,
            impulse_gains: impulse_gains_of(&response_gains, POSE_DIM * n_d),
            response_gains,
            n,
            n_d,
            started: false,
            noise_spread: measures_noise.then(|| PoseNoiseSpread::new(DEFAULT_SPREAD_WINDOW)),
            measured_noise: diagonal(&r0),
            noise_floor: std::array::from_fn(|i| MEASUREMENT_NOISE_FLOOR * output_variance[i]),
            lifted: LiftedState {
                z: vec![0.0; n],
                frame: None,
            },
            pose: Pose::default(),
            known_inputs,
            tracks_deviation: deviation_source.is_some(),
            window_lift: LiftedState {
                z: vec![0.0; n],
                frame: None,
            },
            disturbance_world: None,
            deviation_covariance: None,
            offsets: vec![0.0; POSE_DIM * max_horizon],
            disturbance_frame: config.disturbance_frame,
            drift_rotates: config.disturbance == DisturbanceKind::OutputDrift,
            heading_from_yaw,
            turned_disturbance: vec![0.0; n_d * max_horizon],
            significance_threshold,
            release_threshold,
            disturbance_in_use: false,
            disturbance_used: [0.0; POSE_DIM],
            model_error_floor,
            map: Mat::zeros(nx, nx),
            map_offset: vec![0.0; nx],
            moved: vec![0.0; n],
            prior_drift: None,
            drift_into_state,
            drift_offset: vec![0.0; n],
        })
    }

    /// The same estimator without the deviation covariance: [`StateEstimator::plan_solved`]
    /// does nothing and `StateEstimate::deviation_covariance` stays `None` (for a controller
    /// whose schedule does not use it; the filter then propagates nothing extra).
    pub fn without_deviation_covariance(mut self) -> Self {
        self.tracks_deviation = false;
        self.filter
            .set_deviation_source(DeviationSource::Innovation);
        self
    }

    /// Sets the pose drift per step (world frame) that every following prior is moved by
    /// through `C' (C C')^-1` (a yaw drift turning the headings with it, as the vehicle
    /// turns), before the measurement update: a disturbance estimated
    /// outside the filter (the RBF observer's, for `[observer] residual = "estimate"`), so
    /// that the filter's estimate does not lag behind it. `None` (the default) adds nothing.
    pub fn set_prior_drift(&mut self, drift: Option<[f64; 3]>) {
        self.prior_drift = drift.filter(|d| d.iter().all(|v| v.is_finite()));
    }

    /// The underlying filter (covariances, NIS, estimated `R`).
    pub fn filter(&self) -> &LiftedKalmanFilter {
        &self.filter
    }

    /// Starts from the lift of the window (into the preallocated buffer: a filter that
    /// starts after the controller's first step, as the observer's of `residual =
    /// "estimate"` does, allocates nothing either).
    fn start(&mut self, context: &ControlContext<'_>) -> Result<(), DynError> {
        self.model
            .lift_into(context.window, &mut self.window_lift)?;
        let lifted = &self.window_lift;
        if lifted.frame.is_some() && self.frame_map.is_none() {
            return Err(Box::new(EstimatorError::Core(
                tracking_core::CoreError::InvalidData {
                    what: "kf estimator",
                    reason: "the model lifts in a pose frame but gives no frame map".to_owned(),
                },
            )));
        }
        self.filter.reset(&lifted.z)?;
        if let Some(spread) = self.noise_spread.as_mut() {
            spread.reset();
            if let Some(pose) = context.window.current().and_then(Pose::from_slice) {
                spread.push(pose.to_array());
            }
        }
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
        self.measure_noise(measured)?;
        let input = self.transform.forward(context.previous_command);
        self.filter.predict(&input)?;
        // The input-only coordinates are known functions of the commands sent: taken from the
        // lift of this window (frame-free, so its frame does not matter), not propagated.
        if self.known_inputs {
            self.model
                .lift_into(context.window, &mut self.window_lift)?;
            self.filter.assign_known_coordinates(&self.window_lift.z)?;
        }
        if let Some([dx, dy, dyaw]) = self.prior_drift {
            let (dx, dy) = match self.lifted.frame {
                Some(origin) => origin.rotate_into(dx, dy),
                None => (dx, dy),
            };
            for (i, offset) in self.drift_offset.iter_mut().enumerate() {
                let g = &self.drift_into_state;
                *offset = g[(i, 0)] * dx + g[(i, 1)] * dy + g[(i, 2)] * dyaw;
            }
            self.filter.shift_state(&self.drift_offset)?;
        }
        let y = match self.lifted.frame {
            Some(origin) => measured.to_frame(origin),
            None => measured,
        };
        self.filter.update(&y.to_array())?;
        Ok(())
    }

    /// With `R` measured from the poses: adds `measured` to the spread and, once it has
    /// enough third differences, sets `R = diag(s_p^2, s_p^2, s_h^2)` floored at
    /// [`MEASUREMENT_NOISE_FLOOR`] times the model's output residual variance.
    fn measure_noise(&mut self, measured: Pose) -> Result<(), DynError> {
        let Some(spread) = self.noise_spread.as_mut() else {
            return Ok(());
        };
        spread.push(measured.to_array());
        if spread.samples() < NOISE_SPREAD_MIN_SAMPLES {
            return Ok(());
        }
        let Some((position, heading)) = spread.pooled_std_devs() else {
            return Ok(());
        };
        for (i, s) in [position, position, heading].into_iter().enumerate() {
            self.measured_noise[(i, i)] = (s * s).max(self.noise_floor[i]);
        }
        self.filter
            .set_measurement_noise(self.measured_noise.as_ref())?;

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
        // A world-fixed drift is seen turned by minus the change of heading in the new frame;
        // a body-fixed one is the same in every frame of the vehicle.
        if self.drift_rotates && self.disturbance_frame == DisturbanceFrame::World {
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
        if let Some(heading) = &self.heading_from_yaw {
            heading.assign(&mut self.moved, self.map.as_mut().submatrix_mut(0, 0, n, n));
        }
        // The offset F(z) - J z, with J z summed column by column of J (plain slices: the
        // checked element access of `faer` costs several times the product itself in the
        // dev profile the closed loops run in); each entry's sum runs over `j` in order.
        let linear = &mut self.map_offset[..n];
        linear.iter_mut().for_each(|v| *v = 0.0);
        for (j, &zj) in z.iter().enumerate() {
            for (value, &jacobian) in linear.iter_mut().zip(&self.map.col_as_slice(j)[..n]) {
                *value += jacobian * zj;
            }
        }
        for (offset, &moved) in linear.iter_mut().zip(&self.moved) {
            *offset = moved - *offset;
        }
        self.filter.transform(&self.map, &self.map_offset)?;
        self.lifted.frame = Some(motion.from_frame(origin));
        Ok(())
    }

    /// The disturbance the planner uses: the filter's estimate when the significance test is
    /// off or passes (`d' P_d^-1 d` above the chi-square quantile), else zero; then
    /// firm-thresholded at the model-error floors when they are set.
    fn select_disturbance(&mut self) {
        self.test_significance();
        if let Some(floors) = self.model_error_floor {
            for (value, floor) in self.disturbance_used.iter_mut().zip(floors) {
                *value = tracking_core::firm_threshold(*value, floor);
            }
        }
    }

    /// [`Self::select_disturbance`]'s significance test: `disturbance_used` is the filter's
    /// estimate, or zero when the test fails.
    fn test_significance(&mut self) {
        let n_d = self.n_d;
        let d = self.filter.disturbance();
        self.disturbance_used[..n_d].copy_from_slice(d);
        let (Some(entry), Some(release)) = (self.significance_threshold, self.release_threshold)
        else {
            return;
        };
        let p = self.filter.covariance();
        let base = p.nrows() - n_d;
        let mut block = [0.0; POSE_DIM * POSE_DIM];
        for i in 0..n_d {
            for j in 0..n_d {
                block[i * n_d + j] = p[(base + i, base + j)];
            }
        }
        // A covariance that is not positive definite gives no test: keep the estimate.
        self.disturbance_in_use = match event_trigger::normalised_deviation(d, &block[..n_d * n_d])
        {
            Ok(statistic) => significant(statistic, self.disturbance_in_use, entry, release),
            Err(_) => true,
        };
        if !self.disturbance_in_use {
            self.disturbance_used.iter_mut().for_each(|v| *v = 0.0);
        }
    }

    /// Writes the estimate handed to the planner: the state, the pose, the world-frame
    /// disturbance and its predicted response.
    fn publish(&mut self, reference: &[tracking_core::ReferenceSample]) -> Result<(), DynError> {
        self.lifted.z.copy_from_slice(self.filter.state());
        let mut y = [0.0; POSE_DIM];
        self.filter.output_estimate(&mut y)?;
        let local = Pose::new(y[0], y[1], y[2]);
        self.pose = match self.lifted.frame {
            Some(origin) => local.from_frame(origin),
            None => local,
        };
        self.select_disturbance();
        let n_d = self.n_d;
        let d = &self.disturbance_used[..n_d];
        // The pose drift per step the disturbance is: itself for the output drift, its
        // one-step response `M_1 d = C B_d d` for the input offsets.
        let pose_drift = if self.drift_rotates {
            (n_d == POSE_DIM).then(|| [d[0], d[1], d[2]])
        } else {
            (n_d > 0).then(|| {
                std::array::from_fn(|r| {
                    let gains = &self.response_gains[r * n_d..(r + 1) * n_d];
                    gains.iter().zip(d).map(|(g, dj)| g * dj).sum()
                })
            })
        };
        self.disturbance_world = pose_drift.map(|[dx, dy, dyaw]| {
            let (dx, dy) = match self.lifted.frame {
                Some(origin) => origin.rotate_out_of(dx, dy),
                None => (dx, dy),
            };
            [dx, dy, dyaw]
        });
        match (self.disturbance_frame, reference.first()) {
            // The vehicle is expected to turn as the reference does: the heading at step `j`
            // of the horizon is the current one plus the reference's change of heading
            // (the reference's yaw is continuous, and its samples are one step apart).
            // (An input offset is frame-free: its response already turns with the vehicle.)
            (DisturbanceFrame::Body, Some(now)) if self.drift_rotates => {
                let last = reference.len() - 1;
                turning_disturbance_offsets(
                    &self.impulse_gains,
                    d,
                    |j| reference[j.min(last)].pose.yaw - now.pose.yaw,
                    &mut self.turned_disturbance,
                    &mut self.offsets,
                );
            }
            _ => {
                for (offset, gains) in self
                    .offsets
                    .iter_mut()
                    .zip(self.response_gains.chunks_exact(n_d.max(1)))
                {
                    *offset = gains.iter().zip(d).map(|(g, dj)| g * dj).sum();
                }
            }
        }
        self.publish_deviation_covariance()?;
        Ok(())
    }

    /// The filter's `C Sigma C'` (the pose deviation from the plan's open-loop prediction, in
    /// the frame of the filter's state) moved into the world frame: the position block
    /// rotated by the frame's heading, the heading row unchanged.
    fn publish_deviation_covariance(&mut self) -> Result<(), DynError> {
        let mut local = [0.0; POSE_DIM * POSE_DIM];
        if !self.filter.deviation_output_covariance(&mut local)? {
            self.deviation_covariance = None;
            return Ok(());
        }
        let (sin, cos) = self
            .lifted
            .frame
            .map_or((0.0, 1.0), |origin| origin.yaw.sin_cos());
        let rotation = [cos, -sin, 0.0, sin, cos, 0.0, 0.0, 0.0, 1.0];
        let mut world = [0.0; POSE_DIM * POSE_DIM];
        for i in 0..POSE_DIM {
            for j in 0..POSE_DIM {
                let mut sum = 0.0;
                for a in 0..POSE_DIM {
                    for b in 0..POSE_DIM {
                        sum += rotation[i * POSE_DIM + a]
                            * local[a * POSE_DIM + b]
                            * rotation[j * POSE_DIM + b];
                    }
                }
                world[i * POSE_DIM + j] = sum;
            }
        }
        self.deviation_covariance = Some(world);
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
        if let Err(error) = stepped.and_then(|()| self.publish(context.reference)) {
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
            deviation_covariance: self.deviation_covariance,
        })
    }

    /// The plan starts from this step's estimate: the deviation covariance restarts at zero.
    fn plan_solved(&mut self) {
        if self.started && self.tracks_deviation {
            self.filter.start_deviation();
            self.deviation_covariance = Some([0.0; POSE_DIM * POSE_DIM]);
        }
    }

    fn reset(&mut self) {
        self.started = false;
        self.disturbance_in_use = false;
        self.disturbance_world = None;
        self.deviation_covariance = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two channels whose pose drift over the horizon is known: channel 0 moves the lateral
    /// position by `i` after `i` steps (the output drift itself: its variance is the lateral
    /// one), channel 1 moves `x` by `2 i` and the heading by `i` (a unit of it is the drift
    /// `(2, 0, 1)` per step, so its variance is `(4 v_x + v_yaw) / 25`).
    /// The kinematic car linearised at the frame's origin, `z = (x, y, yaw, cos, sin)`,
    /// `y+ = y + a sin`: a yaw drift `e` per step that turns the heading moves the predicted
    /// path sideways by `a sum_{j < i} j e = a i (i - 1) / 2 e` after `i` steps (the response
    /// gains `M_i`), and by nothing with the plain output drift.
    #[test]
    fn a_turning_yaw_drift_moves_the_prediction_sideways_as_the_kinematics_do() {
        let advance = 0.5;
        let mut a = Mat::<f64>::identity(5, 5);
        a[(0, 3)] = advance;
        a[(1, 4)] = advance;
        let c = Mat::from_fn(3, 5, |i, j| if i == j { 1.0 } else { 0.0 });
        let map = FrameMap::unscaled_pose(5, Some((3, 4))).expect("map");
        let horizon = 6;
        let turning = turning_output_drift(&c, Some(&map)).expect("drift");
        let plain = DisturbanceModel::output_drift(&c).expect("drift");
        for (model, turns) in [(&turning, true), (&plain, false)] {
            let gains = disturbance_response_gains(&a, &c, &model.b_d, horizon);
            for i in 1..=horizon {
                // M_i row 1 (y), column 2 (the yaw drift); rows and columns of 3 x 3 blocks.
                let sideways = gains[(i - 1) * 9 + 3 + 2];
                let step = i as f64;
                let expected = if turns {
                    advance * step * (step - 1.0) / 2.0
                } else {
                    0.0
                };
                assert!((sideways - expected).abs() < 1e-12, "M_{i}: {sideways}");
                assert!(
                    (gains[(i - 1) * 9 + 8] - step).abs() < 1e-12,
                    "yaw of M_{i}"
                );
            }
        }
    }

    /// The test's two quantiles for three channels, against the published chi-square table
    /// (3 degrees of freedom: 4.642 at 0.80, 0.115 at 0.01), and the hysteresis between them.
    #[test]
    fn the_significance_test_enters_at_its_quantile_and_releases_at_the_lower_one() {
        let entry = event_trigger::chi_square_quantile(3, 0.2).unwrap();
        let release = event_trigger::chi_square_quantile(3, 0.99).unwrap();
        assert!((entry - 4.642).abs() < 1e-3, "{entry}");
        assert!((release - 0.115).abs() < 1e-3, "{release}");
        // Out of use, only the entry quantile lets an estimate in.
        assert!(!significant(3.0, false, entry, release));
        assert!(significant(5.0, false, entry, release));
        // In use, it stays so down to the release quantile.
        assert!(significant(3.0, true, entry, release));
        assert!(significant(0.2, true, entry, release));
        assert!(!significant(0.1, true, entry, release));
        // Without hysteresis the two quantiles are the same.
        assert!(!significant(3.0, true, entry, entry));
    }

    #[test]
    fn the_horizon_equivalent_variances_are_the_least_squares_drift_variances() {
        let (horizon, n_d) = (7, 2);
        let mut gains = vec![0.0; horizon * 3 * n_d];
        for i in 1..=horizon {
            let block = &mut gains[(i - 1) * 3 * n_d..i * 3 * n_d];
            block[n_d] = i as f64; // row y, channel 0
            block[1] = 2.0 * i as f64; // row x, channel 1
            block[2 * n_d + 1] = i as f64; // row yaw, channel 1
        }
        let pose_variance = [4e-6, 9e-6, 1e-7];
        let variances = horizon_equivalent_variances(&gains, n_d, horizon, &pose_variance);
        assert!((variances[0] - 9e-6).abs() < 1e-20);
        assert!((variances[1] - (4.0 * 4e-6 + 1e-7) / 25.0).abs() < 1e-20);
        // A channel with no effect on the pose gets no noise.
        let none =
            horizon_equivalent_variances(&vec![0.0; horizon * 3], 1, horizon, &pose_variance);
        assert_eq!(none, vec![0.0]);
    }

    /// A lifted state `[x, y, yaw, cos, sin, c]` with scales `[2, 3, 0.5, 1, 0.25, 1]`: after
    /// a frame change the heading is the cosine and sine of the new yaw, and the map's rows
    /// for it are their derivatives with respect to the old yaw coordinate, the new yaw
    /// being the old one minus the motion's.
    #[test]
    fn the_heading_from_the_yaw_is_its_cosine_and_sine_with_their_derivatives() {
        let entries = vec![
            FrameEntry::Position {
                x: 0,
                y: 1,
                x_scale: 2.0,
                y_scale: 3.0,
            },
            FrameEntry::Angle {
                index: 2,
                scale: 0.5,
            },
            FrameEntry::Heading {
                cos: 3,
                sin: 4,
                cos_scale: 1.0,
                sin_scale: 0.25,
            },
        ];
        let map = FrameMap::new(6, entries).expect("map");
        // The yaw output reads coordinate 2.
        let c = Mat::from_fn(3, 6, |i, j| if i == j { 1.0 } else { 0.0 });
        let heading = HeadingOfYaw::of(Some(&map), c.as_ref())
            .expect("valid")
            .expect("a heading");
        let motion = Pose::new(0.4, -0.2, 0.3);
        // The heading's direction (0.9 rad) has parted from the yaw's (0.5 rad).
        let yaw_of = |z: &[f64]| z[2] * 0.5;
        let old = [1.0, 2.0, 1.0, 0.9_f64.cos(), 0.9_f64.sin() / 0.25, 1.0];
        let moved_of = |z: &[f64]| {
            let mut moved = z.to_vec();
            map.apply(motion, &mut moved).expect("apply");
            let mut jacobian = Mat::<f64>::zeros(6, 6);
            map.jacobian_into(motion, jacobian.as_mut())
                .expect("jacobian");
            heading.assign(&mut moved, jacobian.as_mut());
            (moved, jacobian)
        };
        let (moved, jacobian) = moved_of(&old);
        let new_yaw = yaw_of(&old) - 0.3;
        assert!((moved[3] - new_yaw.cos()).abs() < 1e-15);
        assert!((moved[4] * 0.25 - new_yaw.sin()).abs() < 1e-15);
        // Central differences of the moved heading in each old coordinate.
        for j in 0..6 {
            let step = 1e-6;
            let (mut up, mut down) = (old, old);
            up[j] += step;
            down[j] -= step;
            let (moved_up, _) = moved_of(&up);
            let (moved_down, _) = moved_of(&down);
            for row in [3, 4] {
                let difference = (moved_up[row] - moved_down[row]) / (2.0 * step);
                assert!(
                    (jacobian[(row, j)] - difference).abs() < 1e-8,
                    "row {row}, column {j}: {} against {difference}",
                    jacobian[(row, j)]
                );
            }
        }
        // A lifting without a heading has nothing to set; a yaw output that reads no angle
        // coordinate (here the heading's cosine) is refused.
        let no_heading = FrameMap::new(
            3,
            vec![FrameEntry::Angle {
                index: 2,
                scale: 1.0,
            }],
        )
        .expect("map");
        let c3 = Mat::<f64>::identity(3, 3);
        assert_eq!(
            HeadingOfYaw::of(Some(&no_heading), c3.as_ref()).expect("valid"),
            None
        );
        let reads_cos = Mat::from_fn(3, 6, |i, j| {
            if (i, j) == (2, 3) || (i < 2 && i == j) {
                1.0
            } else {
                0.0
            }
        });
        let error = HeadingOfYaw::of(Some(&map), reads_cos.as_ref()).expect_err("no angle");
        assert!(
            error.to_string().contains("one angle coordinate"),
            "{error}"
        );
        let config: EstimatorConfig = toml::from_str("heading = \"from_yaw\"").expect("parses");
        assert_eq!(config.heading, HeadingCoordinates::FromYaw);
        assert_eq!(
            EstimatorConfig::default().heading,
            HeadingCoordinates::Filtered
        );
        assert!(toml::from_str::<EstimatorConfig>("heading = \"sideways\"").is_err());
    }

    #[test]
    fn the_input_offset_model_is_a_setting() {
        let config: EstimatorConfig =
            toml::from_str("disturbance = \"input_offset_and_lateral_drift\"").expect("parses");
        assert_eq!(
            config.disturbance,
            DisturbanceKind::InputOffsetAndLateralDrift
        );
        assert!(toml::from_str::<EstimatorConfig>("disturbance = \"input_drift\"").is_err());
    }

    /// A drift turned by `j omega` at step `j` through gains `G_m = I` (the pose integrates
    /// the drift) sums to the arc `sum_{j < i} R(j omega) d`, whose closed form is
    /// `sin(i omega / 2) / sin(omega / 2)` times the unit vector at `(i - 1) omega / 2`.
    #[test]
    fn a_turning_drift_through_an_integrator_sums_to_the_closed_form_arc() {
        let (horizon, omega) = (12, 0.07);
        let identity = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        let gains: Vec<f64> = (0..horizon).flat_map(|_| identity).collect();
        let d = [0.011, -0.004, 2e-4];
        let mut turned = vec![0.0; 3 * horizon];
        let mut offsets = vec![0.0; 3 * horizon];
        turning_disturbance_offsets(&gains, &d, |j| j as f64 * omega, &mut turned, &mut offsets);
        for i in 1..=horizon {
            let length = (i as f64 * omega / 2.0).sin() / (omega / 2.0).sin();
            let (sin, cos) = ((i - 1) as f64 * omega / 2.0).sin_cos();
            let (along, across) = (length * cos, length * sin);
            let expected = [
                along * d[0] - across * d[1],
                across * d[0] + along * d[1],
                i as f64 * d[2],
            ];
            for r in 0..3 {
                let got = offsets[(i - 1) * 3 + r];
                assert!(
                    (got - expected[r]).abs() < 1e-14,
                    "step {i}, output {r}: {got} against {}",
                    expected[r]
                );
            }
        }
    }

    /// On a 4-state system with a coupled disturbance: the impulse responses recovered from
    /// the step responses are `C A^m B_d` computed by matrix powers, and without a turn the
    /// summed offsets are the step responses times `d`, `M_i d`.
    #[test]
    fn without_a_turn_the_offsets_are_the_step_responses_of_the_disturbance() {
        let a = Mat::from_fn(4, 4, |i, j| match (i, j) {
            (0, 0) | (1, 1) => 1.0,
            (0, 3) => 0.1,
            (2, 2) => 0.9,
            (1, 2) => 0.05,
            (3, 3) => 0.8,
            (3, 1) => -0.02,
            _ => 0.0,
        });
        let c = Mat::from_fn(3, 4, |i, j| if i == j { 1.0 } else { 0.0 });
        let b_d = Mat::from_fn(4, 3, |i, j| match (i, j) {
            (0, 0) | (1, 1) | (2, 2) => 1.0,
            (3, 0) => 0.3,
            _ => 0.0,
        });
        let horizon = 8;
        let response = disturbance_response_gains(&a, &c, &b_d, horizon);
        let impulse = impulse_gains_of(&response, 9);
        let mut power = Mat::<f64>::identity(4, 4);
        for m in 0..horizon {
            let g = &c * &power * &b_d;
            for r in 0..3 {
                for k in 0..3 {
                    let got = impulse[m * 9 + r * 3 + k];
                    assert!((got - g[(r, k)]).abs() < 1e-12, "G_{m}[{r}, {k}]: {got}");
                }
            }
            power = &a * &power;
        }
        let d = [0.02, -0.01, 0.003];
        let mut turned = vec![0.0; 3 * horizon];
        let mut offsets = vec![0.0; 3 * horizon];
        turning_disturbance_offsets(&impulse, &d, |_| 0.0, &mut turned, &mut offsets);
        for i in 0..horizon {
            for r in 0..3 {
                let expected: f64 = (0..3).map(|k| response[i * 9 + r * 3 + k] * d[k]).sum();
                assert!((offsets[i * 3 + r] - expected).abs() < 1e-12);
            }
        }
    }
}
