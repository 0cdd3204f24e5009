//! The traits the crates compose through (Model, LiftedModel, Planner, Controller, Observer,
//! Plant) and the plain data they exchange.

use crate::data::Window;
use crate::error::{CoreError, DynError};
use crate::frame_map::FrameMap;
use crate::input::{Command, InputBounds, InputTransform};
use crate::lifted::{LiftedMatrices, LiftedState};
use crate::pose::{Pose, wrap_angle};
use faer::{Mat, MatRef};
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::time::Duration;

/// A discrete-time predictor: from a window of measured history and a sequence of future
/// inputs it predicts the outputs that follow. Implemented by the Koopman model, by the local
/// linearization baseline, and by persistence (predict no change).
pub trait Model {
    /// Sample time of the model, s: one prediction step per input.
    fn sample_time(&self) -> f64;
    /// Output dimension (3 for the robot's pose).
    fn output_dim(&self) -> usize;
    /// Physical input dimension (2 for the robot's `(v, delta)`).
    fn input_dim(&self) -> usize;
    /// Number of past samples the model needs in a [`Window`] (0 for a model without memory).
    fn history(&self) -> usize;
    /// Predicts `future_inputs.len()` outputs: entry `i` is the output after inputs
    /// `0..=i` were applied from the window's current sample. Outputs are in the world frame.
    ///
    /// # Errors
    /// A boxed error of the implementing crate for a window or inputs of the wrong shape, or
    /// non-finite values.
    fn predict(
        &self,
        window: Window<'_>,
        future_inputs: &[Vec<f64>],
    ) -> Result<Vec<Vec<f64>>, DynError>;
}

/// A lifted (Koopman) model usable by a model predictive controller:
/// `z+ = A z + B u' + sum_i u'_i N_i z`, `y = C z`, `u' = transform(u)` (eqs. 12, 15, 22).
pub trait LiftedModel: Model + Send + Sync {
    /// `A`, `n_lift x n_lift`.
    fn a(&self) -> MatRef<'_, f64>;
    /// `B`, `n_lift x m`.
    fn b(&self) -> MatRef<'_, f64>;
    /// `C`, `n_out x n_lift`.
    fn c(&self) -> MatRef<'_, f64>;
    /// Bilinear terms `N_i`, one `n_lift x n_lift` matrix per model input; empty for a linear
    /// model.
    fn bilinear(&self) -> &[Mat<f64>] {
        &[]
    }
    /// The map from physical commands to model inputs.
    fn input_transform(&self) -> InputTransform;
    /// Lifts a window of measured history (outputs as poses, inputs as physical commands).
    ///
    /// # Errors
    /// A boxed error of the implementing crate for a window of the wrong shape or with
    /// non-finite values.
    fn lift(&self, window: Window<'_>) -> Result<LiftedState, DynError>;
    /// [`LiftedModel::lift`] into `state`, reusing its vector: an implementor that overrides
    /// it allocates nothing per call once `state.z` has the lifted size (the MPC lifts at
    /// every solve). The default calls [`LiftedModel::lift`].
    ///
    /// # Errors
    /// As [`LiftedModel::lift`].
    fn lift_into(&self, window: Window<'_>, state: &mut LiftedState) -> Result<(), DynError> {
        *state = self.lift(window)?;
        Ok(())
    }

    /// How the lifted state moves when its frame moves ([`FrameMap`]), for a model that
    /// lifts in the frame of a pose (`LiftedState::frame` is `Some`): what a state estimator
    /// needs to carry its estimate from one step's frame to the next. `Ok(None)` (the
    /// default): the model lifts in the world frame, or does not say.
    ///
    /// # Errors
    /// A boxed error of the implementing crate when the lifting has an observable that has no
    /// such map (an RBF of positions, say).
    fn frame_map(&self) -> Result<Option<FrameMap>, DynError> {
        Ok(None)
    }

    /// The covariance `Q` (`n_lift x n_lift`) of the lifted one-step residual measured on runs
    /// held out from the fit, when the model carries it (the process noise of a Kalman filter
    /// on the model); `None` (the default) when unknown.
    fn process_noise(&self) -> Option<MatRef<'_, f64>> {
        None
    }

    /// `A`, `B`, `C` and `N_i` checked to fit together and to be finite.
    ///
    /// # Errors
    /// As [`LiftedMatrices::new`].
    fn matrices(&self) -> Result<LiftedMatrices<'_>, CoreError> {
        LiftedMatrices::new(self.a(), self.b(), self.c(), self.bilinear())
    }

    /// The prediction that follows from [`LiftedModel::lift`] and the matrices: lift the
    /// window, roll `z+ = A z + B u' + sum_i u'_i N_i z` out over the transformed
    /// `future_inputs` (each `(v, delta)`), and map `y = C z` to the world frame when the
    /// model predicts in the frame of the current pose. An implementor's [`Model::predict`]
    /// returns this unless its prediction does more (the Koopman model's rate limits).
    ///
    /// # Errors
    /// The implementor's lift error; [`CoreError::Dimension`] for matrices that do not fit
    /// together, a lifted state of the wrong length or a future input that is not
    /// `(v, delta)`; [`CoreError::NonFinite`] for non-finite matrices or inputs.
    fn predict_by_rollout(
        &self,
        window: Window<'_>,
        future_inputs: &[Vec<f64>],
    ) -> Result<Vec<Vec<f64>>, DynError> {
        let matrices = self.matrices()?;
        let lifted = self.lift(window)?;
        let transform = self.input_transform();
        let mut model_inputs = Vec::with_capacity(future_inputs.len());
        for input in future_inputs {
            let [v, delta] = input[..] else {
                return Err(CoreError::Dimension {
                    what: "future input (v, delta)",
                    expected: 2,
                    got: input.len(),
                }
                .into());
            };
            crate::error::check_finite("future input", input)?;
            model_inputs.push(transform.forward(Command::new(v, delta)).to_vec());
        }
        let outputs = matrices.rollout(&lifted.z, &model_inputs)?;
        Ok(match lifted.frame {
            None => outputs,
            Some(origin) => outputs
                .into_iter()
                .map(|mut y| {
                    if let Some(pose) = Pose::from_slice(&y) {
                        y[..3].copy_from_slice(&pose.from_frame(origin).to_array());
                    }
                    y
                })
                .collect(),
        })
    }
}

/// One sample of a reference trajectory at a control instant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReferenceSample {
    /// Time, s.
    pub t: f64,
    /// Reference pose (yaw continuous along the reference).
    pub pose: Pose,
    /// Reference command `(v_r, delta_r = atan(L kappa))`.
    pub command: Command,
    /// Path curvature, 1/m.
    pub curvature: f64,
}

/// What a [`Planner`] is asked to solve at one control instant.
#[derive(Debug, Clone, Copy)]
pub struct PlanRequest<'a> {
    /// Measured history at the control sample time (outputs are poses `[x, y, yaw]`, inputs are
    /// physical commands `[v, delta]`).
    pub window: Window<'a>,
    /// Reference from the current instant on: `reference[i]` is the reference at step `k + i`;
    /// at least `horizon + 1` entries.
    pub reference: &'a [ReferenceSample],
    /// Prediction horizon `N` in control steps.
    pub horizon: usize,
    /// The command applied over the last step (for input-rate bounds and weights).
    pub previous_command: Command,
    /// Estimated per-step output disturbance `d_hat` (eq. 23), world frame, carried into the
    /// prediction as `y(k + i) += i d_hat`; `None` for the nominal prediction.
    pub disturbance: Option<&'a [f64]>,
    /// A state estimate to plan from instead of the lift of `window` (a Kalman filter's);
    /// `None`: lift the window.
    pub estimate: Option<StateEstimate<'a>>,
}

/// A state estimate a planner plans from: the lifted state with its frame, the estimated pose
/// and the predicted response of the estimated disturbance.
#[derive(Debug, Clone, Copy)]
pub struct StateEstimate<'a> {
    /// The estimated lifted state, in the frame `lifted.frame` (as a lift would be).
    pub lifted: &'a LiftedState,
    /// The estimated pose, world frame.
    pub pose: Pose,
    /// The response of the estimated disturbance on the outputs, in the frame of `lifted`:
    /// entries `(i - 1) n_out .. i n_out` are added to the prediction of `y(k + i)`, for `i`
    /// up to `output_offsets.len() / n_out` (empty: no offset).
    pub output_offsets: &'a [f64],
    /// The estimated per-step output disturbance, world frame (what logs and metrics score),
    /// when the estimator has one.
    pub disturbance: Option<[f64; 3]>,
    /// The covariance of the estimated pose's deviation from the open-loop prediction of the
    /// plan solved last from this estimator's estimate (`StateEstimator::plan_solved`), under
    /// the hypothesis that the model is right: `3 x 3` over `(x, y, yaw)`, world frame,
    /// row-major. `None` when the estimator does not track it or no plan was solved from its
    /// estimate since it (re)started. The noise-aware trigger normalises its deviation by it.
    pub deviation_covariance: Option<[f64; 9]>,
}

/// How a plan was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlanStatus {
    /// Solved (by any of the planner's methods, [`SolveMethod`]).
    Solved,
    /// The unconstrained minimiser satisfied every constraint and was used directly.
    FastPath,
    /// Solved, but the terminal set was out of reach: a penalised slack was used.
    SolvedWithSlack,
    /// The solver stopped early with a usable but inaccurate solution.
    Inaccurate,
}

/// Which of a planner's methods computed a plan, with its iterations: what a solve's time is
/// made of (a bounded solve's limit, `active_set_steps` in `mpc-qp`, is chosen from these).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SolveMethod {
    /// No iterations: the unconstrained minimiser satisfied every constraint.
    #[default]
    Direct,
    /// An active-set method, after this many iterations (rows added, dropped or swapped).
    ActiveSet {
        /// Iterations, at least 1.
        iterations: u32,
    },
    /// An interior-point method (the fallback when the active-set method could not certify
    /// its point), after this many iterations.
    InteriorPoint {
        /// Iterations.
        iterations: u32,
    },
}

impl SolveMethod {
    /// The method's name as logs write it: `direct`, `active_set` or `interior_point`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Direct => "direct",
            Self::ActiveSet { .. } => "active_set",
            Self::InteriorPoint { .. } => "interior_point",
        }
    }

    /// The iterations (0 for [`SolveMethod::Direct`]).
    pub fn iterations(self) -> u32 {
        match self {
            Self::Direct => 0,
            Self::ActiveSet { iterations } | Self::InteriorPoint { iterations } => iterations,
        }
    }
}

/// An optimal plan over the horizon.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Physical commands `u*(k..k+N-1)`.
    pub commands: Vec<Command>,
    /// Predicted outputs `y*(k+1..k+N)` in the world frame (with the disturbance offset when
    /// one was given).
    pub predicted: Vec<Pose>,
    /// Optimal cost `J` of eq. (33).
    pub cost: f64,
    /// How the plan was obtained.
    pub status: PlanStatus,
    /// Which method computed it, and its iterations.
    pub method: SolveMethod,
    /// Wall time of the update and solve.
    pub solve_time: Duration,
}

/// What a [`Planner`] is told at a step where the controller applies its stored plan instead
/// of solving (APET-MPC between two solves): enough to correct the plan's command for the
/// deviation of the current state from the one the plan predicted for this step.
#[derive(Debug, Clone, Copy)]
pub struct BetweenSolves<'a> {
    /// Steps since the plan was solved, `i >= 1`: the plan's command `i` is due.
    pub index: usize,
    /// Measured history at the control sample time, as a [`PlanRequest`] has it.
    pub window: Window<'a>,
    /// The controller's state estimate, when it runs an estimator (the planner then uses it
    /// instead of the lift of `window`, as a solve would).
    pub estimate: Option<StateEstimate<'a>>,
    /// The disturbance estimate a solve at this step would be given
    /// ([`PlanRequest::disturbance`]), so that the correction can tell the drift the plan
    /// already predicted from the one it did not.
    pub disturbance: Option<&'a [f64]>,
    /// The stored plan's commands (the planner checks that they are those of its last solve).
    pub planned: &'a [Command],
    /// The command applied over the last step.
    pub previous_command: Command,
}

/// Solves the finite-horizon problem of eq. (36) on demand: the part of an MPC that
/// periodic and event-triggered controllers share.
pub trait Planner: Send {
    /// The longest horizon this planner accepts.
    fn max_horizon(&self) -> usize;
    /// The physical command bounds the planner enforces.
    fn bounds(&self) -> InputBounds;
    /// Solves for the given request.
    ///
    /// # Errors
    /// A boxed error of the implementing crate when no usable plan was found (bad request,
    /// solver failure, infeasible problem); callers fall back.
    fn plan(&mut self, request: &PlanRequest<'_>) -> Result<Plan, DynError>;
    /// [`Planner::plan`] into `plan`, reusing its vectors: a planner that overrides it
    /// allocates nothing per solve once `plan` holds `max_horizon` entries of capacity. The
    /// default calls [`Planner::plan`]. On an error `plan` is unspecified.
    ///
    /// # Errors
    /// As [`Planner::plan`], shared: a planner that fails the same way again (a bounded
    /// solver's iteration limit) can hand out the same [`SharedError`] without allocating.
    fn plan_into(&mut self, request: &PlanRequest<'_>, plan: &mut Plan) -> Result<(), SharedError> {
        *plan = self.plan(request).map_err(SharedError::from)?;
        Ok(())
    }
    /// Told before the next [`Planner::plan`] how many control steps have passed since the
    /// plan the controller keeps was solved (`None` when it keeps none: the first solve of a
    /// run), so that the planner can warm-start from what it stored with that plan, shifted
    /// by those steps. The default ignores it.
    fn warm_start(&mut self, elapsed_steps: Option<usize>) {
        let _ = elapsed_steps;
    }
    /// The command to apply at a step between two solves in place of the stored plan's
    /// `request.planned[request.index]` (a feedback on the deviation from the plan's
    /// prediction), or `None` to apply the stored command as it is. The controller clamps
    /// it into the bounds and rate bounds like any command. It must not allocate once the
    /// planner is built. The default: `None` (the plan open loop, as the paper has it).
    fn between_solves(&mut self, request: &BetweenSolves<'_>) -> Option<Command> {
        let _ = request;
        None
    }
}

impl<P: Planner + ?Sized> Planner for Box<P> {
    fn max_horizon(&self) -> usize {
        (**self).max_horizon()
    }
    fn bounds(&self) -> InputBounds {
        (**self).bounds()
    }
    fn plan(&mut self, request: &PlanRequest<'_>) -> Result<Plan, DynError> {
        (**self).plan(request)
    }
    fn plan_into(&mut self, request: &PlanRequest<'_>, plan: &mut Plan) -> Result<(), SharedError> {
        (**self).plan_into(request, plan)
    }
    fn warm_start(&mut self, elapsed_steps: Option<usize>) {
        (**self).warm_start(elapsed_steps);
    }
    fn between_solves(&mut self, request: &BetweenSolves<'_>) -> Option<Command> {
        (**self).between_solves(request)
    }
}

/// Why a controller solved its optimisation problem at a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SolveReason {
    /// First step of a run.
    Initial,
    /// Periodic MPC: every step.
    Periodic,
    /// The deviation from the stored prediction reached the threshold of eq. (37).
    Threshold,
    /// The stored plan was used up (the event interval reached `N_{k_j}`).
    PlanExhausted,
}

/// An error shared between clones of a log record: the typed error of the crate that raised
/// it, recoverable with [`SharedError::downcast_ref`]. Two shared errors compare equal when
/// their messages do.
#[derive(Debug, Clone)]
pub struct SharedError(pub Arc<dyn std::error::Error + Send + Sync + 'static>);

impl SharedError {
    /// The error as the implementing crate's type `E`, when it is one.
    pub fn downcast_ref<E: std::error::Error + 'static>(&self) -> Option<&E> {
        self.0.downcast_ref::<E>()
    }
}

impl From<DynError> for SharedError {
    fn from(error: DynError) -> Self {
        Self(Arc::from(error))
    }
}

impl PartialEq for SharedError {
    fn eq(&self, other: &Self) -> bool {
        self.0.to_string() == other.0.to_string()
    }
}

impl std::fmt::Display for SharedError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.fmt(f)
    }
}

/// Why a solve gave no usable plan.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SolveFailure {
    /// The planner returned an error (its crate's typed error inside).
    #[error("solve failed: {0}")]
    Planner(SharedError),
    /// The planner returned a plan without commands.
    #[error("the planner returned an empty plan")]
    EmptyPlan,
    /// The plan's commands and predicted outputs differ in number.
    #[error("the plan has {commands} commands but {predicted} predicted outputs")]
    PredictionLength {
        /// Commands in the plan.
        commands: usize,
        /// Predicted outputs in the plan.
        predicted: usize,
    },
    /// The plan reaches beyond the reference handed to the controller.
    #[error("the plan has {horizon} steps but the reference only {samples} samples")]
    ReferenceTooShort {
        /// Steps in the plan.
        horizon: usize,
        /// Reference samples available.
        samples: usize,
    },
    /// The plan holds a NaN or infinite command or prediction.
    #[error("the plan holds non-finite values")]
    NonFinitePlan,
    /// Fewer than two reference samples: no horizon of at least one step fits.
    #[error("the reference has fewer than two samples")]
    NoHorizon,
}

/// Why a controller did not apply a fresh plan at a step that needed one.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FallbackCause {
    /// The solve gave no usable plan.
    #[error("{0}")]
    SolveFailed(SolveFailure),
    /// The context held no reference sample.
    #[error("no reference sample")]
    NoReference,
}

/// The fallback a controller took, with its cause.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Fallback {
    /// The command of step `step` of the stored plan was applied.
    #[error("{cause}; applying step {step} of the stored plan")]
    StoredPlan {
        /// Index of the applied command in the stored plan.
        step: usize,
        /// Why.
        cause: FallbackCause,
    },
    /// [`saturated_local_law`] was applied.
    #[error("{cause}; applying the saturated local law")]
    LocalLaw {
        /// Why.
        cause: FallbackCause,
    },
    /// Neither a plan step nor the local law (no finite measured pose or no reference): the
    /// previous command was held, clamped into the bounds.
    #[error("{cause}; holding the previous command")]
    HeldCommand {
        /// Why.
        cause: FallbackCause,
    },
}

impl Fallback {
    /// The cause of the fallback.
    pub fn cause(&self) -> &FallbackCause {
        match self {
            Self::StoredPlan { cause, .. }
            | Self::LocalLaw { cause }
            | Self::HeldCommand { cause } => cause,
        }
    }
}

/// Log record of one solve.
#[derive(Debug, Clone, PartialEq)]
pub struct SolveInfo {
    /// Why the solve happened.
    pub reason: SolveReason,
    /// Horizon used.
    pub horizon: usize,
    /// Outcome: `Ok(status)`, or `Err(failure)` when the solve gave no usable plan and the
    /// controller fell back.
    pub outcome: Result<PlanStatus, SolveFailure>,
    /// Optimal cost `V(k_j)`, when solved.
    pub cost: Option<f64>,
    /// The method that computed the plan and its iterations, when solved
    /// ([`SolveMethod::Direct`] for a failed solve).
    pub method: SolveMethod,
    /// Wall time of the planner call.
    pub solve_time: Duration,
}

/// What the closed-loop runner hands a controller at each control step.
#[derive(Debug, Clone, Copy)]
pub struct ControlContext<'a> {
    /// Control step index `k`.
    pub step: usize,
    /// Time, s.
    pub t: f64,
    /// Measured history at the control sample time, padded at the start of a run.
    pub window: Window<'a>,
    /// Reference from the current instant on (`reference[0]` is at `t`).
    pub reference: &'a [ReferenceSample],
    /// Disturbance estimate `d_hat` (world frame, per control step), when an observer runs.
    pub disturbance: Option<&'a [f64]>,
    /// The command applied over the last step.
    pub previous_command: Command,
}

/// What a controller returns at each control step.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlOutput {
    /// The command to apply, inside the physical bounds.
    pub command: Command,
    /// The solve made at this step, if any.
    pub solve: Option<SolveInfo>,
    /// Horizon of the plan in force after this step.
    pub horizon: usize,
    /// Set when the controller fell back (stored plan, local law or held command).
    pub fallback: Option<Fallback>,
    /// Set when the input-side compensation of the disturbance estimate could not be
    /// computed at this step and the uncompensated command was applied.
    pub compensation_skipped: Option<SharedError>,
    /// The controller's own disturbance estimate at this step (world frame, per control
    /// step), when it runs a state estimator.
    pub disturbance_estimate: Option<[f64; 3]>,
    /// Set when the controller's state estimator failed at this step and it planned from the
    /// lift of the measured window instead.
    pub estimation_failed: Option<SharedError>,
}

impl ControlOutput {
    /// The fallback and a skipped compensation as one line of text, as logs write it
    /// (`None` when neither happened).
    pub fn note(&self) -> Option<String> {
        let compensation = self
            .compensation_skipped
            .as_ref()
            .map(|error| format!("input-side compensation skipped: {error}"));
        let estimation = self
            .estimation_failed
            .as_ref()
            .map(|error| format!("state estimate not used: {error}"));
        let notes: Vec<String> = self
            .fallback
            .as_ref()
            .map(ToString::to_string)
            .into_iter()
            .chain(compensation)
            .chain(estimation)
            .collect();
        (!notes.is_empty()).then(|| notes.join("; "))
    }
}

/// A feedback controller. It never fails: when its optimisation cannot give a control it
/// falls back (the rest of the stored plan, then [`saturated_local_law`]) and says so in
/// [`ControlOutput::fallback`].
pub trait Controller: Send {
    /// Short name (`mpc`, `apet-mpc`, ...).
    fn name(&self) -> &str;
    /// Number of past samples the controller's model needs in the window.
    fn history(&self) -> usize;
    /// Computes the command for this step.
    fn control(&mut self, context: &ControlContext<'_>) -> ControlOutput;
    /// Forgets stored plans and state, for a new run.
    fn reset(&mut self);
}

impl<C: Controller + ?Sized> Controller for Box<C> {
    fn name(&self) -> &str {
        (**self).name()
    }
    fn history(&self) -> usize {
        (**self).history()
    }
    fn control(&mut self, context: &ControlContext<'_>) -> ControlOutput {
        (**self).control(context)
    }
    fn reset(&mut self) {
        (**self).reset();
    }
}

/// What an observer sees of one control step `k -> k+1`, after the plant moved.
#[derive(Debug, Clone, Copy)]
pub struct ObservedStep<'a> {
    /// Control step `k + 1` at which the observation arrives.
    pub step: usize,
    /// Measured history up to step `k` (the observer's [`Observer::history`] past samples).
    pub window: Window<'a>,
    /// Measured pose at `k`.
    pub pose: Pose,
    /// Reference at `k`.
    pub reference: &'a ReferenceSample,
    /// Command applied over `k -> k+1`.
    pub command: Command,
    /// Measured pose at `k + 1`.
    pub measured: Pose,
}

/// An online disturbance estimator as the closed-loop runner drives it: after each step it
/// sees what happened ([`ObservedStep`]) and returns the estimate `d_hat` the controller uses
/// at the next step (world frame, per control step). The RBF observer of eq. (23)-(27)
/// implements it; a Kalman filter would be a second impl.
pub trait Observer: Send {
    /// Short name (`rbf`, ...).
    fn name(&self) -> &str;
    /// Dimension of the estimated disturbance (3 for the pose).
    fn output_dim(&self) -> usize;
    /// Number of past samples the observer needs in [`ObservedStep::window`].
    fn history(&self) -> usize;
    /// The estimate before any observation (the first step of a run).
    fn initial_estimate(&self) -> Vec<f64> {
        vec![0.0; self.output_dim()]
    }
    /// Learns from one step and writes the updated estimate into `estimate` (length
    /// [`Observer::output_dim`]): the call the runner and the live loop make, so that an
    /// observer allocates nothing per step.
    ///
    /// # Errors
    /// A boxed error of the implementing crate for wrong lengths (of `estimate` too, as
    /// [`CoreError::Dimension`]) or non-finite values; the runner logs it and keeps the last
    /// estimate.
    fn observe_into(
        &mut self,
        step: &ObservedStep<'_>,
        estimate: &mut [f64],
    ) -> Result<(), DynError>;
    /// [`Observer::observe_into`] into a new vector of [`Observer::output_dim`] values.
    ///
    /// # Errors
    /// As [`Observer::observe_into`].
    fn observe(&mut self, step: &ObservedStep<'_>) -> Result<Vec<f64>, DynError> {
        let mut estimate = vec![0.0; self.output_dim()];
        self.observe_into(step, &mut estimate)?;
        Ok(estimate)
    }
    /// Forgets what was learnt, for a new run.
    fn reset(&mut self);
}

/// What a plant reports after one held command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantStep {
    /// Measured pose (with measurement noise, when configured).
    pub measured: Pose,
    /// True pose.
    pub true_pose: Pose,
    /// True effect of the injected disturbance over this step: the pose reached minus the pose
    /// the same step reaches from the same state without the disturbance (yaw difference not
    /// wrapped), world frame.
    pub disturbance_effect: [f64; 3],
    /// The injected disturbance's effect as an output disturbance over this step: this step's
    /// pose change minus that of an undisturbed twin of the plant (the same vehicle, started
    /// with it at the last reset and driven by the same commands, without the disturbance),
    /// each displacement taken in its vehicle's frame at the step's start and turned into the
    /// world by the plant's heading there; yaw, the difference of the two yaw changes. It
    /// includes what the disturbance has built up in the velocities (the drift a side force
    /// has caused), which [`PlantStep::disturbance_effect`] from the same state leaves out;
    /// for a disturbance that moves only the pose the two agree.
    pub equivalent_disturbance_effect: [f64; 3],
}

/// A simulated or real vehicle that takes physical commands.
pub trait Plant: Send {
    /// The true pose.
    fn pose(&self) -> Pose;
    /// Puts the plant at `pose`, moving straight at `speed`, with disturbances and noise
    /// restarted from their seeds.
    fn reset(&mut self, pose: Pose, speed: f64);
    /// Holds `command` for `duration` seconds (integrating with the plant's own internal
    /// steps) and reports the result.
    ///
    /// # Errors
    /// A boxed error of the implementing crate for a non-finite command or a duration that is
    /// not positive, or when the state becomes non-finite.
    fn step(&mut self, command: Command, duration: f64) -> Result<PlantStep, DynError>;
}

/// Lookahead of [`saturated_local_law`], in seconds of travel at the reference speed.
pub const LOCAL_LAW_LOOKAHEAD_S: f64 = 2.0;

/// The shortest lookahead distance of [`saturated_local_law`], m: keeps the guidance angle
/// defined at standstill.
pub const LOCAL_LAW_MIN_LOOKAHEAD_M: f64 = 1.0;

/// A saturated local feedback law, the last fallback of every controller: line-of-sight
/// guidance (Fossen, *Handbook of Marine Craft Hydrodynamics and Motion Control*, 2011,
/// section 10.3). The vehicle heads for the path point a lookahead `Delta` ahead of the
/// reference, `yaw_d = -atan(e_lat / Delta)` relative to the reference heading, with
/// `Delta = max(LOCAL_LAW_LOOKAHEAD_S v_r, LOCAL_LAW_MIN_LOOKAHEAD_M)`, and steers on the
/// heading error with a unit gain: `delta = delta_r - (e_yaw - yaw_d)` at the reference speed,
/// clamped into `bounds` (and its rate bounds relative to `previous`). It needs no model and
/// no solver, so it is always available.
///
/// Why this form: the lateral term is bounded by the geometry (`|yaw_d| < pi / 2`), so a
/// large offset asks for a bounded approach angle instead of full lock. A proportional law on
/// the lateral and heading errors (`0.5 e_lat + 1.0 e_yaw`, the earlier form) demands steering
/// faster than the default rate bound of 0.03 rad per 0.1 s can deliver and, rate-limited,
/// settles into a limit cycle of +-1.4 rad in heading from 5 m off a line (test
/// `local_law_converges_under_the_steering_rate_bound`).
pub fn saturated_local_law(
    pose: Pose,
    reference: &ReferenceSample,
    previous: Command,
    bounds: &InputBounds,
) -> Command {
    let (lateral, heading) = pose.tracking_errors(reference.pose);
    let lateral = if lateral.is_finite() { lateral } else { 0.0 };
    let heading = if heading.is_finite() {
        wrap_angle(heading)
    } else {
        0.0
    };
    let speed = if reference.command.v.is_finite() {
        reference.command.v.abs()
    } else {
        0.0
    };
    let lookahead = (LOCAL_LAW_LOOKAHEAD_S * speed).max(LOCAL_LAW_MIN_LOOKAHEAD_M);
    let desired_heading = -(lateral / lookahead).atan();
    let delta = reference.command.delta - wrap_angle(heading - desired_heading);
    bounds.clamp_with_rate(Command::new(reference.command.v, delta), previous)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn local_law_steers_towards_the_reference_and_saturates() {
        let reference = ReferenceSample {
            t: 0.0,
            pose: Pose::new(0.0, 5.0, 0.0),
            command: Command::new(5.0, 0.0),
            curvature: 0.0,
        };
        let bounds = InputBounds {
            delta_max: 0.3,
            ..InputBounds::default()
        };
        // 5 m to the right of a line heading +x: steer left (positive), saturated.
        let command = saturated_local_law(
            Pose::new(0.0, 0.0, 0.0),
            &reference,
            Command::default(),
            &bounds,
        );
        assert!((command.delta - 0.3).abs() < 1e-12);
        assert!((command.v - 5.0).abs() < 1e-12);
        let nan = saturated_local_law(
            Pose::new(f64::NAN, 0.0, 0.0),
            &reference,
            Command::default(),
            &bounds,
        );
        assert!(nan.delta.is_finite());
    }

    #[test]
    fn local_law_on_the_path_returns_the_reference_command() {
        let reference = ReferenceSample {
            t: 0.0,
            pose: Pose::new(3.0, 4.0, 0.7),
            command: Command::new(4.0, 0.12),
            curvature: 0.0,
        };
        let command = saturated_local_law(
            reference.pose,
            &reference,
            Command::new(4.0, 0.1),
            &InputBounds::default(),
        );
        assert!((command.v - 4.0).abs() < 1e-12);
        assert!((command.delta - 0.12).abs() < 1e-12);
        // 1 m to the left of the path at 4 m/s: the guidance angle is atan(1 / 8) to the right.
        let left = Pose::new(3.0 - 0.7_f64.sin(), 4.0 + 0.7_f64.cos(), 0.7);
        let command = saturated_local_law(
            left,
            &reference,
            Command::new(4.0, 0.0),
            &InputBounds::default(),
        );
        assert!((command.delta - (0.12 - (1.0_f64 / 8.0).atan())).abs() < 1e-12);
    }

    /// A kinematic bicycle (wheelbase 2.6 m) under the law, commands held for 0.1 s with the
    /// default steering-rate bound of 0.03 rad per step and 0.5 rad of lock, from 5 m off a
    /// straight line and from 0.5 rad of heading error, at 3, 5 and 8 m/s: the path is reached
    /// (lateral error below 5 cm after 20 s) and stays reached.
    #[test]
    fn local_law_converges_under_the_steering_rate_bound() {
        let bounds = InputBounds {
            delta_max: 0.5,
            ddelta_max: Some(0.03),
            ..InputBounds::default()
        };
        let wheelbase = 2.6;
        for speed in [3.0, 5.0, 8.0] {
            for (offset, heading) in [(-5.0, 0.0), (5.0, 0.0), (0.0, 0.5)] {
                let (mut x, mut y, mut yaw) = (0.0_f64, offset, heading);
                let mut previous = Command::new(speed, 0.0);
                let mut worst_late: f64 = 0.0;
                for step in 0..400 {
                    let t = f64::from(step) * 0.1;
                    let reference = ReferenceSample {
                        t,
                        pose: Pose::new(speed * t, 0.0, 0.0),
                        command: Command::new(speed, 0.0),
                        curvature: 0.0,
                    };
                    let command =
                        saturated_local_law(Pose::new(x, y, yaw), &reference, previous, &bounds);
                    assert!((command.delta - previous.delta).abs() <= 0.03 + 1e-12);
                    previous = command;
                    for _ in 0..10 {
                        x += 0.01 * command.v * yaw.cos();
                        y += 0.01 * command.v * yaw.sin();
                        yaw += 0.01 * command.v / wheelbase * command.delta.tan();
                    }
                    if t >= 20.0 {
                        worst_late = worst_late.max(y.abs());
                    }
                }
                assert!(
                    worst_late < 0.05,
                    "speed {speed}, offset {offset}, heading {heading}: {worst_late} m late"
                );
            }
        }
    }
}
