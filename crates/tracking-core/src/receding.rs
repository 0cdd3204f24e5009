//! The one receding-horizon controller of the workspace, [`RecedingHorizon`]: it owns the
//! stored plan, the plan checks, the fallback chain and the disturbance compensation; a
//! [`SolveSchedule`] says when to solve and at which horizon (every step for periodic MPC,
//! eq. (37) and the horizon policy for APET-MPC).

use crate::data::Window;
use crate::error::DynError;
use crate::input::{Command, InputBounds};
use crate::pose::Pose;
use crate::traits::{
    BetweenSolves, ControlContext, ControlOutput, Controller, Fallback, FallbackCause, Plan,
    PlanRequest, Planner, ReferenceSample, SharedError, SolveFailure, SolveInfo, SolveReason,
    StateEstimate, saturated_local_law,
};
use std::time::Instant;

/// The plan in force: solved at step `solved_at` for the reference it was solved with.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredPlan {
    /// Control step the plan was solved at (`k_j`).
    pub solved_at: usize,
    /// Commands `u*(k_j + i | k_j)`, `i = 0..horizon`.
    pub commands: Vec<Command>,
    /// Predicted poses `y*(k_j + i | k_j)`, `i = 1..=horizon`, world frame.
    pub predicted: Vec<Pose>,
    /// `reference[i]` is the reference at `solved_at + i`, `i = 0..=horizon`.
    pub reference: Vec<ReferenceSample>,
}

impl StoredPlan {
    /// Number of steps of the plan.
    pub fn horizon(&self) -> usize {
        self.commands.len()
    }

    /// `y_e*(k_j + i | k_j)` (prediction minus reference, yaw not wrapped), `i = 1..=horizon`.
    pub fn predicted_errors(&self) -> Vec<[f64; 3]> {
        let mut errors = Vec::with_capacity(self.predicted.len());
        self.predicted_errors_into(&mut errors);
        errors
    }

    /// [`StoredPlan::predicted_errors`] into `out`, reusing its vector.
    pub fn predicted_errors_into(&self, out: &mut Vec<[f64; 3]>) {
        out.clear();
        out.extend(
            self.predicted
                .iter()
                .zip(self.reference.iter().skip(1))
                .map(|(p, r)| [p.x - r.pose.x, p.y - r.pose.y, p.yaw - r.pose.yaw]),
        );
    }

    /// Index of the plan's command for `step`, when the plan still covers it.
    pub fn index_at(&self, step: usize) -> Option<usize> {
        let index = step.checked_sub(self.solved_at)?;
        (index < self.horizon()).then_some(index)
    }
}

/// What a schedule sees at a control step.
#[derive(Debug, Clone, Copy)]
pub struct ScheduleContext<'a> {
    /// Control step `k`.
    pub step: usize,
    /// Time, s.
    pub t: f64,
    /// The measured pose, when it is finite.
    pub measured: Option<Pose>,
    /// The reference at `k`.
    pub reference: &'a ReferenceSample,
    /// The plan in force, if any.
    pub plan: Option<&'a StoredPlan>,
    /// The covariance of `measured`'s deviation from the plan's open-loop prediction when the
    /// controller's state estimator tracks it ([`StateEstimate::deviation_covariance`]:
    /// `(x, y, yaw)`, world frame, row-major); `None` otherwise (no estimator, or none that
    /// tracks it, or a plan not solved from its estimate).
    pub deviation_covariance: Option<[f64; 9]>,
}

/// What a schedule decided at a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScheduleDecision {
    /// Apply the stored plan's command for this step.
    ApplyStored,
    /// Solve now, for `horizon` steps (the controller clips it to the planner's maximum and
    /// to the reference it was given).
    Solve {
        /// Why.
        reason: SolveReason,
        /// Requested horizon.
        horizon: usize,
    },
}

/// When a [`RecedingHorizon`] controller solves and at which horizon.
pub trait SolveSchedule: Send {
    /// The controller's name (`mpc`, `apet-mpc`, ...).
    fn name(&self) -> &str;
    /// The longest horizon the schedule asks for.
    fn max_horizon(&self) -> usize;
    /// Decides whether to solve at this step. [`ScheduleDecision::ApplyStored`] is only
    /// honoured when the stored plan covers the step; otherwise the controller solves with
    /// [`SolveReason::PlanExhausted`] at [`SolveSchedule::max_horizon`].
    fn decide(&mut self, context: &ScheduleContext<'_>) -> ScheduleDecision;
    /// Told the outcome of every solve the schedule asked for (the horizon is the one used).
    fn record(&mut self, solve: &SolveInfo);
    /// Forgets its state, for a new run.
    fn reset(&mut self);
}

/// Periodic MPC: a solve at every step with the fixed horizon.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EveryStep {
    horizon: usize,
    solves: usize,
}

impl EveryStep {
    /// Solves every step for `horizon` steps.
    pub fn new(horizon: usize) -> Self {
        Self { horizon, solves: 0 }
    }

    /// Solves since the last reset.
    pub fn solves(&self) -> usize {
        self.solves
    }
}

impl SolveSchedule for EveryStep {
    fn name(&self) -> &str {
        "mpc"
    }
    fn max_horizon(&self) -> usize {
        self.horizon
    }
    fn decide(&mut self, context: &ScheduleContext<'_>) -> ScheduleDecision {
        let reason = if self.solves == 0 && context.step == 0 {
            SolveReason::Initial
        } else {
            SolveReason::Periodic
        };
        ScheduleDecision::Solve {
            reason,
            horizon: self.horizon,
        }
    }
    fn record(&mut self, _solve: &SolveInfo) {
        self.solves += 1;
    }
    fn reset(&mut self) {
        self.solves = 0;
    }
}

/// Compensation of a disturbance estimate, applied by [`RecedingHorizon`].
pub trait Compensator: Send {
    /// Whether the planner predicts with the estimate (`y(k+i) += i d_hat`).
    fn prediction_side(&self) -> bool;
    /// The corrected command for the (already bounded) `command`, when the input-side
    /// correction is applied; `Ok(None)` when it is not.
    ///
    /// # Errors
    /// A boxed error of the implementing crate when the correction cannot be computed; the
    /// controller then applies `command` and reports it in
    /// [`ControlOutput::compensation_skipped`].
    fn correct(
        &mut self,
        window: Window<'_>,
        disturbance: &[f64],
        command: Command,
        previous: Command,
        bounds: &InputBounds,
    ) -> Result<Option<Command>, DynError>;
    /// Forgets its state, for a new run.
    fn reset(&mut self) {}
}

/// A state estimator run by [`RecedingHorizon`] at every control step, before the schedule
/// decides: the planner then plans from its estimate instead of the lift of the measured
/// window, and the schedule and the fallback law see the estimated pose.
pub trait StateEstimator: Send {
    /// Takes this step's measurement: `context.window`'s current sample is the measured pose
    /// at `k`, `context.previous_command` the command applied over `k - 1 -> k`.
    ///
    /// # Errors
    /// A boxed error of the implementing crate when no estimate can be formed at this step;
    /// the controller then plans from the lift of the window and says so in
    /// [`ControlOutput::estimation_failed`].
    fn update(&mut self, context: &ControlContext<'_>) -> Result<(), DynError>;
    /// The estimate after the last successful [`StateEstimator::update`].
    fn estimate(&self) -> Option<StateEstimate<'_>>;
    /// Told that a plan was solved at this step from [`StateEstimator::estimate`], after the
    /// step's [`StateEstimator::update`]: an estimator that tracks the covariance of its
    /// estimate's deviation from that plan's open-loop prediction
    /// ([`StateEstimate::deviation_covariance`]) restarts it at zero here. It must not
    /// allocate. The default does nothing.
    fn plan_solved(&mut self) {}
    /// Forgets its state, for a new run.
    fn reset(&mut self);
}

/// A receding-horizon controller over any [`Planner`], solving when its [`SolveSchedule`]
/// says so and applying the stored plan in between, each stored command corrected by
/// [`Planner::between_solves`] when the planner gives a correction (a finite one).
///
/// Plans are checked (non-empty, as many predictions as commands, inside the reference,
/// finite). When a solve gives no usable plan the controller applies the rest of the stored
/// plan while any remains, else [`saturated_local_law`] at the measured pose, else (no finite
/// measured pose) the previous command; the cause is reported as a typed [`Fallback`]. Every
/// command is clamped into the planner's bounds and rate bounds. With a [`Compensator`] the
/// disturbance estimate reaches the planner only on the prediction side, and the input-side
/// correction is applied to every command. It never panics.
pub struct RecedingHorizon<P: Planner, S: SolveSchedule> {
    planner: P,
    schedule: S,
    compensator: Option<Box<dyn Compensator>>,
    estimator: Option<Box<dyn StateEstimator>>,
    name: String,
    history: usize,
    /// The plan in force when `in_force`; its vectors are kept (and refilled by the next
    /// successful solve) when it is not.
    stored: StoredPlan,
    in_force: bool,
    /// The plan a solve writes into. Both buffers are sized for the longest horizon when
    /// the controller is built, so that a control step allocates nothing.
    scratch: Plan,
}

/// A plan with room for `horizon` steps.
fn plan_with_capacity(horizon: usize) -> Plan {
    Plan {
        commands: Vec::with_capacity(horizon),
        predicted: Vec::with_capacity(horizon),
        cost: 0.0,
        status: crate::traits::PlanStatus::Solved,
        method: crate::traits::SolveMethod::Direct,
        solve_time: std::time::Duration::ZERO,
    }
}

/// A stored plan with room for `horizon` steps.
fn stored_with_capacity(horizon: usize) -> StoredPlan {
    StoredPlan {
        solved_at: 0,
        commands: Vec::with_capacity(horizon),
        predicted: Vec::with_capacity(horizon),
        reference: Vec::with_capacity(horizon + 1),
    }
}

impl<P: Planner, S: SolveSchedule> RecedingHorizon<P, S> {
    /// A controller over `planner` solving as `schedule` says; `history` is the number of
    /// past samples the planner's model needs in a window. Its name is the schedule's.
    pub fn new(planner: P, schedule: S, history: usize) -> Self {
        let name = schedule.name().to_owned();
        let longest = planner.max_horizon().max(schedule.max_horizon());
        Self {
            planner,
            schedule,
            compensator: None,
            estimator: None,
            name,
            history,
            stored: stored_with_capacity(longest),
            in_force: false,
            scratch: plan_with_capacity(longest),
        }
    }

    /// The same controller with a disturbance compensation; its name gets the prefix
    /// `prefix` (`rbf-` for the RBF observer's).
    pub fn with_compensator(mut self, compensator: Box<dyn Compensator>, prefix: &str) -> Self {
        self.compensator = Some(compensator);
        self.name = format!("{prefix}{}", self.schedule.name());
        self
    }

    /// The same controller planning from a state estimate (see [`StateEstimator`]); its name
    /// gets the prefix `prefix` (`kf-` for the Kalman filter's).
    pub fn with_estimator(mut self, estimator: Box<dyn StateEstimator>, prefix: &str) -> Self {
        self.estimator = Some(estimator);
        self.name = format!("{prefix}{}", self.schedule.name());
        self
    }

    /// The planner.
    pub fn planner(&self) -> &P {
        &self.planner
    }

    /// The schedule.
    pub fn schedule(&self) -> &S {
        &self.schedule
    }

    /// The plan in force.
    pub fn stored_plan(&self) -> Option<&StoredPlan> {
        self.in_force.then_some(&self.stored)
    }

    /// Horizon of the plan in force (0 when there is none).
    pub fn horizon(&self) -> usize {
        self.stored_plan().map_or(0, StoredPlan::horizon)
    }

    /// The fallback for `step`: the stored plan's command, else the local law, else the
    /// previous command; all clamped.
    fn fallback(
        &self,
        step: usize,
        context: &ControlContext<'_>,
        measured: Option<Pose>,
        bounds: &InputBounds,
        cause: FallbackCause,
    ) -> (Command, Fallback) {
        let previous = context.previous_command;
        if let Some((plan, index)) = self
            .stored_plan()
            .and_then(|plan| plan.index_at(step).map(|index| (plan, index)))
        {
            return (
                bounds.clamp_with_rate(plan.commands[index], previous),
                Fallback::StoredPlan { step: index, cause },
            );
        }
        match (context.reference.first(), measured) {
            (Some(reference), Some(pose)) => (
                saturated_local_law(pose, reference, previous, bounds),
                Fallback::LocalLaw { cause },
            ),
            _ => (
                bounds.clamp_with_rate(previous, previous),
                Fallback::HeldCommand { cause },
            ),
        }
    }

    /// Solves for `horizon` steps and checks the plan.
    fn solve(
        &mut self,
        context: &ControlContext<'_>,
        horizon: usize,
        disturbance: Option<&[f64]>,
        estimate: Option<StateEstimate<'_>>,
    ) -> (Result<(), SolveFailure>, std::time::Duration) {
        if horizon == 0 {
            return (Err(SolveFailure::NoHorizon), std::time::Duration::ZERO);
        }
        let request = PlanRequest {
            window: context.window,
            reference: context.reference,
            horizon,
            previous_command: context.previous_command,
            disturbance,
            estimate,
        };
        // The planner warm-starts from what it stored with the plan in force, shifted by the
        // steps since it was solved (one for periodic MPC, the gap for APET-MPC).
        let elapsed_steps = self
            .stored_plan()
            .map(|plan| context.step.saturating_sub(plan.solved_at));
        let start = Instant::now();
        self.planner.warm_start(elapsed_steps);
        let planned = self.planner.plan_into(&request, &mut self.scratch);
        let elapsed = start.elapsed();
        let checked = planned
            .map_err(SolveFailure::Planner)
            .and_then(|()| check_plan(&self.scratch, context.reference.len()));
        (checked, elapsed)
    }

    /// The planner's correction of the stored plan's command at a step between solves
    /// ([`Planner::between_solves`]), when it gives a finite one.
    fn between_solves(
        &mut self,
        context: &ControlContext<'_>,
        disturbance: Option<&[f64]>,
        estimate: Option<StateEstimate<'_>>,
    ) -> Option<Command> {
        let request = BetweenSolves {
            index: context.step.checked_sub(self.stored.solved_at)?,
            window: context.window,
            estimate,
            disturbance,
            planned: &self.stored.commands,
            previous_command: context.previous_command,
        };
        self.planner
            .between_solves(&request)
            .filter(|command| command.v.is_finite() && command.delta.is_finite())
    }

    /// The command of this step before compensation.
    fn nominal(
        &mut self,
        context: &ControlContext<'_>,
        measured: Option<Pose>,
        bounds: &InputBounds,
        disturbance: Option<&[f64]>,
        estimate: Option<StateEstimate<'_>>,
    ) -> (Command, Option<SolveInfo>, Option<Fallback>) {
        let previous = context.previous_command;
        let Some(reference_now) = context.reference.first() else {
            let (command, fallback) = self.fallback(
                context.step,
                context,
                measured,
                bounds,
                FallbackCause::NoReference,
            );
            return (command, None, Some(fallback));
        };
        let decision = self.schedule.decide(&ScheduleContext {
            step: context.step,
            t: context.t,
            measured,
            reference: reference_now,
            plan: self.in_force.then_some(&self.stored),
            // The covariance holds for the estimated pose only (the one `measured` then is).
            deviation_covariance: estimate
                .filter(|estimate| measured == Some(estimate.pose))
                .and_then(|estimate| estimate.deviation_covariance),
        });
        let covered = self
            .stored_plan()
            .and_then(|plan| plan.index_at(context.step).map(|i| plan.commands[i]));
        let (reason, requested) = match (decision, covered) {
            (ScheduleDecision::ApplyStored, Some(command)) => {
                let command = self
                    .between_solves(context, disturbance, estimate)
                    .unwrap_or(command);
                return (bounds.clamp_with_rate(command, previous), None, None);
            }
            (ScheduleDecision::ApplyStored, None) => {
                (SolveReason::PlanExhausted, self.schedule.max_horizon())
            }
            (ScheduleDecision::Solve { reason, horizon }, _) => (reason, horizon),
        };
        let horizon = requested
            .min(self.planner.max_horizon())
            .min(context.reference.len().saturating_sub(1));
        let (result, solve_time) = self.solve(context, horizon, disturbance, estimate);
        let mut info = SolveInfo {
            reason,
            horizon,
            outcome: Err(SolveFailure::NoHorizon),
            cost: None,
            method: crate::traits::SolveMethod::Direct,
            solve_time,
        };
        let (command, fallback) = match result {
            Ok(()) => {
                let plan = &self.scratch;
                info.outcome = Ok(plan.status);
                info.cost = Some(plan.cost);
                info.method = plan.method;
                let command = bounds.clamp_with_rate(plan.commands[0], previous);
                let plan_horizon = plan.commands.len();
                let stored = &mut self.stored;
                stored.solved_at = context.step;
                stored.commands.clear();
                stored.commands.extend_from_slice(&plan.commands);
                stored.predicted.clear();
                stored.predicted.extend_from_slice(&plan.predicted);
                stored.reference.clear();
                stored
                    .reference
                    .extend_from_slice(&context.reference[..=plan_horizon]);
                self.in_force = true;
                (command, None)
            }
            Err(failure) => {
                info.outcome = Err(failure.clone());
                let (command, fallback) = self.fallback(
                    context.step,
                    context,
                    measured,
                    bounds,
                    FallbackCause::SolveFailed(failure),
                );
                if !matches!(fallback, Fallback::StoredPlan { .. }) {
                    self.in_force = false;
                }
                (command, Some(fallback))
            }
        };
        self.schedule.record(&info);
        (command, Some(info), fallback)
    }
}

/// Checks a plan's shape and values against the reference it was solved for.
fn check_plan(plan: &Plan, reference_len: usize) -> Result<(), SolveFailure> {
    let horizon = plan.commands.len();
    if horizon == 0 {
        return Err(SolveFailure::EmptyPlan);
    }
    if plan.predicted.len() != horizon {
        return Err(SolveFailure::PredictionLength {
            commands: horizon,
            predicted: plan.predicted.len(),
        });
    }
    if horizon + 1 > reference_len {
        return Err(SolveFailure::ReferenceTooShort {
            horizon,
            samples: reference_len,
        });
    }
    let finite = plan
        .commands
        .iter()
        .all(|c| c.v.is_finite() && c.delta.is_finite())
        && plan
            .predicted
            .iter()
            .all(|p| p.x.is_finite() && p.y.is_finite() && p.yaw.is_finite());
    if finite {
        Ok(())
    } else {
        Err(SolveFailure::NonFinitePlan)
    }
}

impl<P: Planner, S: SolveSchedule> Controller for RecedingHorizon<P, S> {
    fn name(&self) -> &str {
        &self.name
    }

    fn history(&self) -> usize {
        self.history
    }

    fn control(&mut self, context: &ControlContext<'_>) -> ControlOutput {
        let bounds = self.planner.bounds();
        // A non-finite previous command would poison the rate clamp; the bounds' clamp maps
        // it to a finite command inside the bounds (and leaves an admissible one unchanged).
        let context = &ControlContext {
            previous_command: bounds.clamp(context.previous_command),
            ..*context
        };
        let measured = context
            .window
            .current()
            .and_then(Pose::from_slice)
            .filter(|p| p.x.is_finite() && p.y.is_finite() && p.yaw.is_finite());
        let planner_disturbance = match &self.compensator {
            Some(compensator) if !compensator.prediction_side() => None,
            _ => context.disturbance,
        };
        // The estimator is taken out while the controller plans from its estimate, which
        // borrows it (moving the box allocates nothing).
        let mut estimator = self.estimator.take();
        let mut estimation_failed = None;
        let estimate = match estimator.as_mut() {
            Some(estimator) => match estimator.update(context) {
                Ok(()) => estimator.estimate(),
                Err(error) => {
                    estimation_failed = Some(SharedError::from(error));
                    None
                }
            },
            None => None,
        };
        let measured = estimate
            .map(|estimate| estimate.pose)
            .filter(|p| p.x.is_finite() && p.y.is_finite() && p.yaw.is_finite())
            .or(measured);
        let disturbance_estimate = estimate.and_then(|estimate| estimate.disturbance);
        let planned_from_estimate = estimate.is_some();
        let (mut command, solve, fallback) =
            self.nominal(context, measured, &bounds, planner_disturbance, estimate);
        // A plan solved from the estimate is the one the estimator's deviation covariance
        // must now refer to.
        if planned_from_estimate
            && solve.as_ref().is_some_and(|solve| solve.outcome.is_ok())
            && let Some(estimator) = estimator.as_mut()
        {
            estimator.plan_solved();
        }
        self.estimator = estimator;
        let mut compensation_skipped = None;
        if let (Some(compensator), Some(disturbance)) =
            (self.compensator.as_mut(), context.disturbance)
        {
            match compensator.correct(
                context.window,
                disturbance,
                command,
                context.previous_command,
                &bounds,
            ) {
                Ok(Some(corrected)) => command = corrected,
                Ok(None) => {}
                Err(error) => compensation_skipped = Some(SharedError::from(error)),
            }
        }
        ControlOutput {
            command,
            solve,
            horizon: self.horizon(),
            fallback,
            compensation_skipped,
            disturbance_estimate,
            estimation_failed,
        }
    }

    fn reset(&mut self) {
        self.in_force = false;
        if let Some(estimator) = self.estimator.as_mut() {
            estimator.reset();
        }
        self.schedule.reset();
        if let Some(compensator) = self.compensator.as_mut() {
            compensator.reset();
        }
    }
}
