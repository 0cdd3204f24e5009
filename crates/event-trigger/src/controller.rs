//! APET-MPC (Algorithm 1): the trigger of eq. (37), the minimum gap and the horizon policy as
//! a [`SolveSchedule`] ([`ApetSchedule`]) of the workspace's one receding-horizon controller,
//! `tracking_core::RecedingHorizon`.

use crate::deviation::DeviationMeasure;
use crate::error::TriggerError;
use crate::horizon::{HorizonPolicy, TerminalRegion};
use crate::noise::{
    Covariance3, DEFAULT_SPREAD_WINDOW, MeasurementNoise, PredictionNoise, chi_square_quantile,
    normalised_deviation, path_frame_deviation,
};
use crate::threshold::{ThresholdRule, TriggerThreshold};
use serde::{Deserialize, Serialize};
use std::time::Duration;
use tracking_core::{CoreError, PoseNoiseSpread};
use tracking_core::{
    PlanStatus, Planner, RecedingHorizon, ScheduleContext, ScheduleDecision, SolveFailure,
    SolveInfo, SolveMethod, SolveReason, SolveSchedule,
};

/// Configuration of [`ApetMpc`], under the paper's names in a scenario file (`sigma`,
/// `N_min`; the paper-form threshold's `L_f`, `epsilon_bar`). The longest horizon `N_0` and
/// the terminal region (P, lambda) are the planner's, given to [`apet_mpc`], not stored here
/// again.
///
/// The default trigger is noise-aware: the lateral and heading deviation from the stored
/// prediction, normalised by its noise-only covariance, against a chi-square quantile
/// (`deviation = "normalised"`, `threshold.kind = "chi_square"`). The paper's form is
/// `deviation = "euclidean"` (or a weighted or path-frame metric) with
/// `threshold.kind = "lipschitz"`; the two halves must match.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ApetConfig {
    /// What the deviation is compared with. Default: [`ThresholdRule::default`], chi-square
    /// at a false-alarm probability of 0.2 per check.
    pub threshold: ThresholdRule,
    /// Distance between measured and predicted pose. Default: [`DeviationMeasure::Normalised`].
    pub deviation: DeviationMeasure,
    /// The pose measurement noise the normalised deviation assumes. Default:
    /// [`MeasurementNoise::Estimated`] online from the measured poses.
    pub measurement_noise: MeasurementNoise,
    /// `sigma`, the minimum number of steps between solves (Remark 1). Default: 3, the
    /// smallest gap that keeps the solves at most a third of periodic MPC's even when every
    /// check fires (at 2 they reach half); the paper's 4 is [`ApetConfig::paper`]. On
    /// noise-free runs with model error every check fires, so the gap, not the threshold,
    /// sets the open-loop stretch the tracking pays for (docs/notes/event-trigger-tuning.md,
    /// "Diagnosis: what fires, and what the trigger cannot fix").
    #[serde(rename = "sigma")]
    pub min_gap: usize,
    /// `N_min`, the lowest horizon. Default: 15 (at 0.1 s, a 1.5 s preview; the paper's text
    /// says 5, see [`ApetConfig::paper`], which the field notes found too short a preview for
    /// the double lane change at 5 m/s).
    #[serde(rename = "N_min")]
    pub floor: usize,
    /// Steps added when the horizon grows back ([`HorizonPolicy::grown`]). Default: 20
    /// (straight back to `N_0` for the paper's `N_0 = 20`).
    pub growth_step: usize,
    /// Whether the horizon may grow back at all. Default `true`. `false` is the paper's
    /// literal rule: eq. (39)'s upper half, `N_{j+1} <= N_j`, always holds, so the horizon
    /// only shrinks (where [`HorizonPolicy::next`] would grow it, or after a failed solve, it
    /// stays, `L = 0`).
    pub regrowth: bool,
}

impl Default for ApetConfig {
    fn default() -> Self {
        Self {
            threshold: ThresholdRule::default(),
            deviation: DeviationMeasure::default(),
            measurement_noise: MeasurementNoise::default(),
            min_gap: 3,
            floor: 15,
            growth_step: 20,
            regrowth: true,
        }
    }
}

impl ApetConfig {
    /// The paper's literal settings: the Euclidean deviation, `sigma = 4`, horizon floor 5, no
    /// regrowth (eq. 39: the horizon only shrinks); the threshold, which the paper does not
    /// give, stays at its default.
    pub fn paper() -> Self {
        Self {
            threshold: ThresholdRule::Lipschitz(TriggerThreshold::default()),
            deviation: DeviationMeasure::Euclidean,
            min_gap: 4,
            floor: 5,
            regrowth: false,
            ..Self::default()
        }
    }

    /// `self` with the paper's literal trigger settings (Euclidean deviation, `sigma`,
    /// floor); an eq. (37) threshold of `self` is kept, a chi-square one becomes
    /// [`TriggerThreshold::default`]; the growth step is kept.
    pub fn with_paper_trigger(&self) -> Self {
        let paper = Self::paper();
        let threshold = match self.threshold {
            ThresholdRule::Lipschitz(_) => self.threshold,
            ThresholdRule::ChiSquare { .. } => paper.threshold,
        };
        Self {
            threshold,
            deviation: paper.deviation,
            min_gap: paper.min_gap,
            floor: paper.floor,
            ..*self
        }
    }

    /// The horizon policy for a planner whose longest horizon is `initial` (`N_0`) and whose
    /// terminal region is `terminal`.
    pub fn horizon_policy(&self, initial: usize, terminal: TerminalRegion) -> HorizonPolicy {
        HorizonPolicy {
            initial,
            floor: self.floor,
            terminal,
            growth_step: self.growth_step,
        }
    }

    /// Checks every part, and `1 <= min_gap <= floor` (Remark 1: `sigma <= T <= N_{k_j}`, so
    /// a plan must last at least the minimum gap).
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) naming the bad value.
    pub fn validate(&self) -> Result<(), TriggerError> {
        self.threshold.validate()?;
        self.deviation.validate()?;
        self.measurement_noise.validate()?;
        let normalised = matches!(self.deviation, DeviationMeasure::Normalised);
        let chi_square = matches!(self.threshold, ThresholdRule::ChiSquare { .. });
        if normalised != chi_square {
            return Err(TriggerError::Mismatch {
                deviation: if normalised { "normalised" } else { "a metric" },
                threshold: if chi_square {
                    "chi_square"
                } else {
                    "lipschitz"
                },
            });
        }
        if self.growth_step == 0 {
            return Err(TriggerError::Core(CoreError::InvalidParameter {
                name: "growth_step",
                value: 0.0,
                reason: "must be at least 1",
            }));
        }
        // The floor first: the gap's range is given by it.
        if self.floor == 0 {
            return Err(TriggerError::Core(CoreError::InvalidParameter {
                name: "floor",
                value: 0.0,
                reason: "must be at least 1",
            }));
        }
        if self.min_gap == 0 || self.min_gap > self.floor {
            return Err(TriggerError::Core(CoreError::InvalidParameter {
                name: "sigma",
                value: self.min_gap as f64,
                reason: "must lie in [1, N_min]",
            }));
        }
        Ok(())
    }
}

/// One solve of an [`ApetMpc`], kept in its schedule's trigger log.
#[derive(Debug, Clone, PartialEq)]
pub struct TriggerRecord {
    /// Control step `k_j`.
    pub step: usize,
    /// Time, s.
    pub t: f64,
    /// Why the solve happened.
    pub reason: SolveReason,
    /// Steps since the stored plan was solved (`T` of eq. 34), when there was one.
    pub interval: Option<usize>,
    /// The deviation `y_tilde(k_j + T | k_j)` that fired a threshold solve.
    pub deviation: Option<f64>,
    /// The threshold of eq. (37) it reached.
    pub threshold: Option<f64>,
    /// `N_hat` of the previous plan, when it entered the terminal region.
    pub n_hat: Option<usize>,
    /// Horizon used.
    pub horizon: usize,
    /// `Ok(status)`, or `Err(failure)` when no usable plan came back.
    pub outcome: Result<PlanStatus, SolveFailure>,
    /// Optimal cost `V(k_j)` when solved.
    pub cost: Option<f64>,
    /// The method that computed the plan, and its iterations.
    pub method: SolveMethod,
    /// Wall time of the planner call.
    pub solve_time: Duration,
}

impl TriggerRecord {
    /// The record as the shared [`SolveInfo`].
    pub fn solve_info(&self) -> SolveInfo {
        SolveInfo {
            reason: self.reason,
            horizon: self.horizon,
            outcome: self.outcome.clone(),
            cost: self.cost,
            method: self.method,
            solve_time: self.solve_time,
        }
    }
}

/// What the trigger saw when it asked for a solve, until the outcome is recorded.
#[derive(Debug, Clone, Copy)]
struct PendingSolve {
    step: usize,
    t: f64,
    interval: Option<usize>,
    deviation: Option<f64>,
    threshold: Option<f64>,
    n_hat: Option<usize>,
}

/// Why a solve fires: `(reason, interval, deviation, threshold)`.
type TriggerFired = (SolveReason, Option<usize>, Option<f64>, Option<f64>);

/// APET-MPC's schedule, Algorithm 1: solve at `k_0`; while the trigger does not fire apply
/// the stored plan's inputs `u*(k_j + i | k_j)` (eq. 40); re-solve, with the horizon of
/// [`HorizonPolicy::next`], when
/// - the plan is used up (`i = N_{k_j}`), or
/// - `i >= sigma` and the deviation of the measured pose from `y*(k_j + i | k_j)` reaches the
///   threshold of eq. (37) with `T = i` (a non-finite measured pose counts as reaching it).
///
/// The normalised deviation's covariance is the context's `deviation_covariance` when the
/// controller's state estimator gives one (the `kf-*` controllers: the filter's own covariance
/// of its estimate's deviation from the plan); otherwise the [`PredictionNoise`] with the
/// measurement noise of [`ApetConfig::measurement_noise`].
///
/// Checks happen only at control steps, and no threshold solve comes sooner than `sigma`
/// steps after the plan in force was solved, so there is no Zeno behaviour (Remark 1). After
/// a failed solve the next attempt comes at the next step the trigger fires (the gap counts
/// from the last successful solve), with its horizon grown back ([`HorizonPolicy::grown`]),
/// so that a shrunk horizon cannot keep the problem infeasible.
#[derive(Debug, Clone)]
pub struct ApetSchedule {
    config: ApetConfig,
    policy: HorizonPolicy,
    noise: PredictionNoise,
    spread: PoseNoiseSpread,
    quantile: f64,
    failed_horizon: Option<usize>,
    pending: Option<PendingSolve>,
    triggers: Vec<TriggerRecord>,
    /// `y_e*` of the stored plan, reused at every solve (sized for `N_0`).
    predicted_errors: Vec<[f64; 3]>,
}

/// Solves the trigger log has room for when the schedule is built: a control step allocates
/// nothing until a run has solved this often (3000 control steps at APET-MPC's usual one
/// solve in 4 to 8).
pub const TRIGGER_LOG_CAPACITY: usize = 512;

impl ApetSchedule {
    /// The schedule of `config` for a planner whose longest horizon is `initial` (`N_0`)
    /// and whose terminal region is `terminal`.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) from
    /// [`ApetConfig::validate`] and [`HorizonPolicy::validate`] (`N_0` of 0, `N_min` above
    /// `N_0`, a bad terminal region).
    pub fn new(
        config: ApetConfig,
        initial: usize,
        terminal: TerminalRegion,
    ) -> Result<Self, TriggerError> {
        Self::with_prediction_noise(
            config,
            initial,
            terminal,
            PredictionNoise::measurement_only(initial),
        )
    }

    /// As [`ApetSchedule::new`], with the noise-only covariance of the stored prediction's
    /// error that the normalised deviation uses (from the model:
    /// [`PredictionNoise::from_model`]). [`ApetSchedule::new`] takes
    /// [`PredictionNoise::measurement_only`].
    ///
    /// # Errors
    /// As [`ApetSchedule::new`]; [`CoreError::InvalidParameter`] when `noise` covers fewer
    /// steps than `initial`.
    pub fn with_prediction_noise(
        config: ApetConfig,
        initial: usize,
        terminal: TerminalRegion,
        noise: PredictionNoise,
    ) -> Result<Self, TriggerError> {
        config.validate()?;
        let policy = config.horizon_policy(initial, terminal);
        policy.validate()?;
        if noise.horizon() < initial {
            return Err(TriggerError::Core(CoreError::InvalidParameter {
                name: "prediction noise horizon",
                value: noise.horizon() as f64,
                reason: "must cover N_0",
            }));
        }
        let quantile = match config.threshold {
            ThresholdRule::ChiSquare { false_alarm } => chi_square_quantile(2, false_alarm)?,
            ThresholdRule::Lipschitz(_) => f64::NAN,
        };
        Ok(Self {
            config,
            policy,
            noise,
            spread: PoseNoiseSpread::new(DEFAULT_SPREAD_WINDOW),
            quantile,
            failed_horizon: None,
            pending: None,
            triggers: Vec::with_capacity(TRIGGER_LOG_CAPACITY),
            predicted_errors: Vec::with_capacity(initial),
        })
    }

    /// Every solve since the last reset, in order.
    pub fn triggers(&self) -> &[TriggerRecord] {
        &self.triggers
    }

    /// The configuration.
    pub fn config(&self) -> &ApetConfig {
        &self.config
    }

    /// The horizon policy (the configuration's floor and growth with the planner's `N_0` and
    /// terminal region).
    pub fn horizon_policy(&self) -> &HorizonPolicy {
        &self.policy
    }

    /// The estimated pose noise standard deviations `(position per axis, heading)` so far
    /// (`None` before the fourth measured pose), or the fixed ones of the configuration.
    pub fn measurement_noise(&mut self) -> Option<(f64, f64)> {
        match self.config.measurement_noise {
            MeasurementNoise::Estimated => self.spread.pooled_std_devs(),
            MeasurementNoise::Fixed { position, heading } => Some((position, heading)),
        }
    }

    /// The deviation of `measured` from the plan's prediction `interval` steps after its
    /// solve and the threshold it is compared with. With `estimated` (the state estimator's
    /// covariance of its pose's deviation from the plan, world frame) the normalised form
    /// uses it in place of the prediction noise and the measurement noise.
    fn deviation(
        &mut self,
        measured: tracking_core::Pose,
        plan: &tracking_core::StoredPlan,
        path: tracking_core::Pose,
        interval: usize,
        estimated: Option<&Covariance3>,
    ) -> (f64, f64) {
        let predicted = plan.predicted[interval - 1];
        match self.config.threshold {
            ThresholdRule::Lipschitz(threshold) => (
                self.config.deviation.distance(measured, predicted, path),
                threshold.at(interval),
            ),
            ThresholdRule::ChiSquare { .. } => {
                if let Some(covariance) = estimated {
                    return (
                        self.normalised(measured, predicted, covariance, path.yaw, 0.0),
                        self.quantile,
                    );
                }
                let Some((position, heading)) = self.measurement_noise() else {
                    // No noise estimate yet (fewer than four poses measured): the metric
                    // deviation must be exactly zero not to fire.
                    let distance = self.config.deviation.distance(measured, predicted, path);
                    return (
                        if distance > 0.0 { f64::INFINITY } else { 0.0 },
                        self.quantile,
                    );
                };
                let covariance =
                    self.noise
                        .covariance(interval, position * position, heading * heading);
                let frame_yaw = plan.reference.first().map_or(path.yaw, |r| r.pose.yaw);
                (
                    self.normalised(measured, predicted, &covariance, path.yaw, frame_yaw),
                    self.quantile,
                )
            }
        }
    }

    /// `e' S^-1 e` of the lateral and heading part of `measured - predicted` across the
    /// path heading `path_yaw`, with `S` from `covariance` (over `(x, y, yaw)` in a frame of
    /// heading `frame_yaw`).
    fn normalised(
        &self,
        measured: tracking_core::Pose,
        predicted: tracking_core::Pose,
        covariance: &Covariance3,
        path_yaw: f64,
        frame_yaw: f64,
    ) -> f64 {
        let difference = [
            measured.x - predicted.x,
            measured.y - predicted.y,
            tracking_core::wrap_angle(measured.yaw - predicted.yaw),
        ];
        let (e, mut s) = path_frame_deviation(difference, covariance, path_yaw, frame_yaw);
        // A relative floor keeps a noiseless run's covariance positive definite.
        let floor = 1e-12 * (1.0 + s[0] + s[3]);
        s[0] += floor;
        s[3] += floor;
        normalised_deviation(&e, &s).unwrap_or(f64::INFINITY)
    }

    /// Why to solve now, if at all.
    fn trigger(&mut self, context: &ScheduleContext<'_>) -> Option<TriggerFired> {
        let Some(plan) = context.plan else {
            let reason = if self.triggers.is_empty() {
                SolveReason::Initial
            } else {
                SolveReason::PlanExhausted
            };
            return Some((reason, None, None, None));
        };
        let interval = context.step.saturating_sub(plan.solved_at);
        if context.step < plan.solved_at || interval >= plan.horizon() {
            return Some((SolveReason::PlanExhausted, Some(interval), None, None));
        }
        if interval >= self.config.min_gap {
            let (deviation, threshold) = match context.measured {
                Some(pose) => self.deviation(
                    pose,
                    plan,
                    context.reference.pose,
                    interval,
                    context.deviation_covariance.as_ref(),
                ),
                None => (f64::INFINITY, 0.0),
            };
            if deviation >= threshold {
                return Some((
                    SolveReason::Threshold,
                    Some(interval),
                    Some(deviation),
                    Some(threshold),
                ));
            }
        }
        None
    }

    /// Horizon for a solve now, and `N_hat` of the plan in force.
    fn solve_horizon(
        &mut self,
        context: &ScheduleContext<'_>,
        interval: Option<usize>,
    ) -> (usize, Option<usize>) {
        let policy = &self.policy;
        let errors = &mut self.predicted_errors;
        let (mut horizon, n_hat) = match (context.plan, interval) {
            (Some(plan), Some(interval)) => {
                let stored = plan.horizon();
                let reference = context.reference.pose;
                let measured_error = context.measured.map_or([f64::INFINITY; 3], |pose| {
                    [
                        pose.x - reference.x,
                        pose.y - reference.y,
                        pose.yaw - reference.yaw,
                    ]
                });
                plan.predicted_errors_into(errors);
                let update = policy.next(stored, interval, errors, measured_error);
                if self.config.regrowth {
                    (update.horizon, update.n_hat)
                } else {
                    (update.horizon.min(stored), update.n_hat)
                }
            }
            _ => (policy.initial, None),
        };
        if let Some(failed) = self.failed_horizon {
            horizon = if self.config.regrowth {
                horizon.max(policy.grown(failed))
            } else {
                // Without regrowth a failed solve's horizon is kept, not grown.
                failed.clamp(policy.floor, policy.initial)
            };
        }
        (horizon, n_hat)
    }
}

impl SolveSchedule for ApetSchedule {
    fn name(&self) -> &str {
        "apet-mpc"
    }

    fn max_horizon(&self) -> usize {
        self.policy.initial
    }

    fn decide(&mut self, context: &ScheduleContext<'_>) -> ScheduleDecision {
        if let Some(pose) = context.measured {
            self.spread.push(pose.to_array());
        } else {
            self.spread.push([f64::NAN; 3]);
        }
        let Some((reason, interval, deviation, threshold)) = self.trigger(context) else {
            return ScheduleDecision::ApplyStored;
        };
        let (horizon, n_hat) = self.solve_horizon(context, interval);
        self.pending = Some(PendingSolve {
            step: context.step,
            t: context.t,
            interval,
            deviation,
            threshold,
            n_hat,
        });
        ScheduleDecision::Solve { reason, horizon }
    }

    fn record(&mut self, solve: &SolveInfo) {
        self.failed_horizon = solve.outcome.is_err().then_some(solve.horizon.max(1));
        let pending = self.pending.take();
        self.triggers.push(TriggerRecord {
            step: pending.map_or(0, |p| p.step),
            t: pending.map_or(0.0, |p| p.t),
            reason: solve.reason,
            interval: pending.and_then(|p| p.interval),
            deviation: pending.and_then(|p| p.deviation),
            threshold: pending.and_then(|p| p.threshold),
            n_hat: pending.and_then(|p| p.n_hat),
            horizon: solve.horizon,
            outcome: solve.outcome.clone(),
            cost: solve.cost,
            method: solve.method,
            solve_time: solve.solve_time,
        });
    }

    fn reset(&mut self) {
        self.failed_horizon = None;
        self.pending = None;
        self.spread.reset();
        self.triggers.clear();
    }
}

/// APET-MPC, Algorithm 1: the workspace's receding-horizon controller with the
/// [`ApetSchedule`]. The context's disturbance estimate is passed into every solve, so the
/// stored prediction carries it too; the fallback chain is `RecedingHorizon`'s.
pub type ApetMpc<P> = RecedingHorizon<P, ApetSchedule>;

/// An APET-MPC over `planner`, whose longest horizon is `N_0` and whose terminal region is
/// `terminal`; `history` is the number of past samples its model needs in the window.
///
/// # Errors
/// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) from
/// [`ApetSchedule::new`]; [`TriggerError::Core`] when the planner's bounds are invalid.
pub fn apet_mpc<P: Planner>(
    planner: P,
    config: ApetConfig,
    terminal: TerminalRegion,
    history: usize,
) -> Result<ApetMpc<P>, TriggerError> {
    let noise = PredictionNoise::measurement_only(planner.max_horizon());
    apet_mpc_with_noise(planner, config, terminal, history, noise)
}

/// As [`apet_mpc`], with the noise-only covariance of the stored prediction's error that
/// the normalised deviation uses ([`PredictionNoise::from_model`] for the planner's model).
///
/// # Errors
/// As [`ApetSchedule::with_prediction_noise`]; [`TriggerError::Core`] when the planner's
/// bounds are invalid.
pub fn apet_mpc_with_noise<P: Planner>(
    planner: P,
    config: ApetConfig,
    terminal: TerminalRegion,
    history: usize,
    noise: PredictionNoise,
) -> Result<ApetMpc<P>, TriggerError> {
    let schedule =
        ApetSchedule::with_prediction_noise(config, planner.max_horizon(), terminal, noise)?;
    planner.bounds().validate()?;
    Ok(RecedingHorizon::new(planner, schedule, history))
}
