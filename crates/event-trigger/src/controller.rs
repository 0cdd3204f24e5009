//! APET-MPC (Algorithm 1): an event-triggered MPC with an adaptive horizon around any
//! [`Planner`], as a [`Controller`].

use crate::deviation::DeviationMeasure;
use crate::error::TriggerError;
use crate::horizon::HorizonPolicy;
use crate::threshold::TriggerThreshold;
use serde::{Deserialize, Serialize};
use std::time::{Duration, Instant};
use tracking_core::CoreError;
use tracking_core::{
    Command, ControlContext, ControlOutput, Controller, DynError, InputBounds, Plan, PlanRequest,
    PlanStatus, Planner, Pose, ReferenceSample, SolveInfo, SolveReason, saturated_local_law,
};

/// Configuration of [`ApetMpc`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ApetConfig {
    /// Threshold of eq. (37). Default: [`TriggerThreshold::default`].
    pub threshold: TriggerThreshold,
    /// Distance between measured and predicted pose. Default: the path-frame form.
    pub deviation: DeviationMeasure,
    /// `sigma`, the minimum number of steps between solves (Remark 1). Default: the paper's 4.
    pub min_gap: usize,
    /// Horizon rules. Default: [`HorizonPolicy::default`] (`N_0 = 20`, floor 10).
    pub horizon: HorizonPolicy,
}

impl Default for ApetConfig {
    fn default() -> Self {
        Self {
            threshold: TriggerThreshold::default(),
            deviation: DeviationMeasure::default(),
            min_gap: 4,
            horizon: HorizonPolicy::default(),
        }
    }
}

impl ApetConfig {
    /// The paper's literal settings: the Euclidean deviation, `sigma = 4`, horizon floor 5,
    /// `N_0 = 20`, `P = diag(0.5, 0.5, 0.5)`, `lambda = 0.05`; the threshold, which the paper
    /// does not give, stays at its default.
    pub fn paper() -> Self {
        Self {
            deviation: DeviationMeasure::Euclidean,
            horizon: HorizonPolicy::paper(),
            ..Self::default()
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
        self.horizon.validate()?;
        if self.min_gap == 0 || self.min_gap > self.horizon.floor {
            return Err(TriggerError::Core(CoreError::InvalidParameter {
                name: "min_gap",
                value: self.min_gap as f64,
                reason: "must lie in [1, horizon floor]",
            }));
        }
        Ok(())
    }
}

/// One solve of [`ApetMpc`], kept in its trigger log.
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
    /// Horizon requested.
    pub horizon: usize,
    /// `Ok(status)`, or `Err(message)` when the planner failed.
    pub outcome: Result<PlanStatus, String>,
    /// Optimal cost `V(k_j)` when solved.
    pub cost: Option<f64>,
    /// Solver iterations.
    pub iterations: u32,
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
            iterations: self.iterations,
            solve_time: self.solve_time,
        }
    }
}

/// The plan in force: solved at `solved_at` with the reference it was solved for.
#[derive(Debug, Clone)]
struct StoredPlan {
    solved_at: usize,
    commands: Vec<Command>,
    predicted: Vec<Pose>,
    /// `reference[i]` is the reference at `solved_at + i`, `i = 0..=horizon`.
    reference: Vec<ReferenceSample>,
}

impl StoredPlan {
    fn horizon(&self) -> usize {
        self.commands.len()
    }

    /// `y_e*(k_j + i | k_j)` for `i = 1..=horizon`.
    fn predicted_errors(&self) -> Vec<[f64; 3]> {
        self.predicted
            .iter()
            .zip(self.reference.iter().skip(1))
            .map(|(p, r)| [p.x - r.pose.x, p.y - r.pose.y, p.yaw - r.pose.yaw])
            .collect()
    }
}

/// What the trigger decided at a step.
enum Decision {
    Apply(usize),
    Solve {
        reason: SolveReason,
        interval: Option<usize>,
        deviation: Option<f64>,
        threshold: Option<f64>,
    },
}

/// A [`Planner`] behind a box, for [`ApetMpc`] over a planner chosen at run time.
pub struct BoxedPlanner(pub Box<dyn Planner>);

impl Planner for BoxedPlanner {
    fn max_horizon(&self) -> usize {
        self.0.max_horizon()
    }
    fn bounds(&self) -> InputBounds {
        self.0.bounds()
    }
    fn plan(&mut self, request: &PlanRequest<'_>) -> Result<Plan, DynError> {
        self.0.plan(request)
    }
}

/// APET-MPC, Algorithm 1: solve at `k_0`; while the trigger does not fire apply the stored
/// plan's inputs `u*(k_j + i | k_j)` (eq. 40); re-solve, with the horizon of
/// [`HorizonPolicy::next`], when
/// - the plan is used up (`i = N_{k_j}`), or
/// - `i >= sigma` and the deviation of the measured pose from `y*(k_j + i | k_j)` reaches the
///   threshold of eq. (37) with `T = i`.
///
/// Checks happen only at control steps, and no threshold solve comes sooner than `sigma`
/// steps after the plan in force was solved, so there is no Zeno behaviour (Remark 1). The
/// context's disturbance estimate is passed into every [`PlanRequest`], so the stored
/// prediction carries it too.
///
/// On a failed solve the rest of the stored plan is applied while any remains, else
/// [`saturated_local_law`]; the failure is logged, the next attempt comes at the next step
/// the trigger fires (the gap counts from the last successful solve), and its horizon is
/// grown back ([`HorizonPolicy::grown`]), so that a shrunk horizon cannot keep the problem
/// infeasible. The controller never panics.
pub struct ApetMpc<P: Planner> {
    planner: P,
    config: ApetConfig,
    history: usize,
    stored: Option<StoredPlan>,
    failed_horizon: Option<usize>,
    triggers: Vec<TriggerRecord>,
}

impl<P: Planner> ApetMpc<P> {
    /// Wraps `planner`; `history` is the number of past samples its model needs in the
    /// window (what [`Controller::history`] reports).
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) from [`ApetConfig::validate`], or when the initial
    /// horizon exceeds the planner's `max_horizon`; [`TriggerError::Core`] when the planner's
    /// bounds are invalid.
    pub fn new(planner: P, config: ApetConfig, history: usize) -> Result<Self, TriggerError> {
        config.validate()?;
        if config.horizon.initial > planner.max_horizon() {
            return Err(TriggerError::Core(CoreError::InvalidParameter {
                name: "initial horizon",
                value: config.horizon.initial as f64,
                reason: "exceeds the planner's max_horizon",
            }));
        }
        planner.bounds().validate()?;
        Ok(Self {
            planner,
            config,
            history,
            stored: None,
            failed_horizon: None,
            triggers: Vec::new(),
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

    /// The wrapped planner.
    pub fn planner(&self) -> &P {
        &self.planner
    }

    /// Horizon of the plan in force (0 when there is none).
    pub fn horizon(&self) -> usize {
        self.stored.as_ref().map_or(0, StoredPlan::horizon)
    }

    fn decide(&self, step: usize, measured: Option<Pose>, path: Pose) -> Decision {
        let Some(plan) = &self.stored else {
            return Decision::Solve {
                reason: if self.triggers.is_empty() {
                    SolveReason::Initial
                } else {
                    SolveReason::PlanExhausted
                },
                interval: None,
                deviation: None,
                threshold: None,
            };
        };
        let interval = step.saturating_sub(plan.solved_at);
        if step < plan.solved_at || interval >= plan.horizon() {
            return Decision::Solve {
                reason: SolveReason::PlanExhausted,
                interval: Some(interval),
                deviation: None,
                threshold: None,
            };
        }
        if interval >= self.config.min_gap {
            let deviation = measured.map_or(f64::INFINITY, |pose| {
                self.config
                    .deviation
                    .distance(pose, plan.predicted[interval - 1], path)
            });
            let threshold = self.config.threshold.at(interval);
            if deviation >= threshold {
                return Decision::Solve {
                    reason: SolveReason::Threshold,
                    interval: Some(interval),
                    deviation: Some(deviation),
                    threshold: Some(threshold),
                };
            }
        }
        Decision::Apply(interval)
    }

    /// Horizon for a solve now, and `N_hat` of the plan in force.
    fn solve_horizon(
        &self,
        reason: SolveReason,
        interval: Option<usize>,
        measured: Option<Pose>,
        reference: &ReferenceSample,
    ) -> (usize, Option<usize>) {
        let policy = &self.config.horizon;
        let (mut horizon, n_hat) = match (&self.stored, reason, interval) {
            (Some(plan), _, Some(interval)) => {
                let measured_error = measured.map_or([f64::INFINITY; 3], |pose| {
                    [
                        pose.x - reference.pose.x,
                        pose.y - reference.pose.y,
                        pose.yaw - reference.pose.yaw,
                    ]
                });
                let update = policy.next(
                    plan.horizon(),
                    interval,
                    &plan.predicted_errors(),
                    measured_error,
                );
                (update.horizon, update.n_hat)
            }
            _ => (policy.initial, None),
        };
        if let Some(failed) = self.failed_horizon {
            horizon = horizon.max(policy.grown(failed));
        }
        (horizon, n_hat)
    }

    fn fallback_command(
        &self,
        interval: Option<usize>,
        context: &ControlContext<'_>,
        measured: Option<Pose>,
        bounds: &InputBounds,
    ) -> (Command, String) {
        if let (Some(plan), Some(i)) = (&self.stored, interval) {
            if i < plan.horizon() && context.step >= plan.solved_at {
                return (
                    bounds.clamp_with_rate(plan.commands[i], context.previous_command),
                    format!("applying step {i} of the stored plan"),
                );
            }
        }
        let command = match (context.reference.first(), measured) {
            (Some(reference), Some(pose)) => {
                saturated_local_law(pose, reference, context.previous_command, bounds)
            }
            _ => bounds.clamp_with_rate(context.previous_command, context.previous_command),
        };
        (command, "applying the saturated local law".to_owned())
    }
}

/// Checks a plan's shape and values; returns its usable horizon.
fn check_plan(plan: &Plan, reference_len: usize) -> Result<usize, String> {
    let horizon = plan.commands.len();
    if horizon == 0 {
        return Err("the planner returned an empty plan".to_owned());
    }
    if plan.predicted.len() != horizon {
        return Err(format!(
            "the plan has {horizon} commands but {} predicted outputs",
            plan.predicted.len()
        ));
    }
    if horizon + 1 > reference_len {
        return Err(format!(
            "the plan has {horizon} steps but the reference only {reference_len} samples"
        ));
    }
    let finite = plan
        .commands
        .iter()
        .all(|c| c.v.is_finite() && c.delta.is_finite())
        && plan
            .predicted
            .iter()
            .all(|p| p.x.is_finite() && p.y.is_finite() && p.yaw.is_finite());
    if !finite {
        return Err("the plan holds non-finite values".to_owned());
    }
    Ok(horizon)
}

impl<P: Planner> Controller for ApetMpc<P> {
    fn name(&self) -> &str {
        "apet-mpc"
    }

    fn history(&self) -> usize {
        self.history
    }

    fn control(&mut self, context: &ControlContext<'_>) -> ControlOutput {
        let bounds = self.planner.bounds();
        let measured = context
            .window
            .current()
            .and_then(Pose::from_slice)
            .filter(|p| p.x.is_finite() && p.y.is_finite() && p.yaw.is_finite());
        let Some(reference_now) = context.reference.first().copied() else {
            let (command, note) = self.fallback_command(
                self.stored
                    .as_ref()
                    .map(|p| context.step.saturating_sub(p.solved_at)),
                context,
                measured,
                &bounds,
            );
            return ControlOutput {
                command,
                solve: None,
                horizon: self.horizon(),
                fallback: Some(format!("no reference sample; {note}")),
            };
        };
        let (reason, interval, deviation, threshold) =
            match self.decide(context.step, measured, reference_now.pose) {
                Decision::Apply(i) => {
                    let plan = self.stored.as_ref().map(|p| p.commands[i]);
                    let command = plan.map_or(context.previous_command, |c| {
                        bounds.clamp_with_rate(c, context.previous_command)
                    });
                    return ControlOutput {
                        command,
                        solve: None,
                        horizon: self.horizon(),
                        fallback: None,
                    };
                }
                Decision::Solve {
                    reason,
                    interval,
                    deviation,
                    threshold,
                } => (reason, interval, deviation, threshold),
            };
        let (horizon, n_hat) = self.solve_horizon(reason, interval, measured, &reference_now);
        let horizon = horizon
            .min(self.planner.max_horizon())
            .min(context.reference.len().saturating_sub(1));
        let mut record = TriggerRecord {
            step: context.step,
            t: context.t,
            reason,
            interval,
            deviation,
            threshold,
            n_hat,
            horizon,
            outcome: Err(String::new()),
            cost: None,
            iterations: 0,
            solve_time: Duration::ZERO,
        };
        let result = if horizon == 0 {
            Err("the reference has fewer than two samples".to_owned())
        } else {
            let request = PlanRequest {
                window: context.window,
                reference: context.reference,
                horizon,
                previous_command: context.previous_command,
                disturbance: context.disturbance,
            };
            let start = Instant::now();
            let planned = self.planner.plan(&request);
            record.solve_time = start.elapsed();
            planned
                .map_err(|e| e.to_string())
                .and_then(|plan| check_plan(&plan, context.reference.len()).map(|_| plan))
        };
        let (command, fallback) = match result {
            Ok(plan) => {
                record.outcome = Ok(plan.status);
                record.cost = Some(plan.cost);
                record.iterations = plan.iterations;
                let command = bounds.clamp_with_rate(plan.commands[0], context.previous_command);
                let plan_horizon = plan.commands.len();
                self.stored = Some(StoredPlan {
                    solved_at: context.step,
                    commands: plan.commands,
                    predicted: plan.predicted,
                    reference: context.reference[..=plan_horizon].to_vec(),
                });
                self.failed_horizon = None;
                (command, None)
            }
            Err(message) => {
                self.failed_horizon = Some(horizon.max(1));
                let (command, note) = self.fallback_command(interval, context, measured, &bounds);
                let plan_remains = match (&self.stored, interval) {
                    (Some(plan), Some(i)) => i < plan.horizon(),
                    _ => false,
                };
                if !plan_remains {
                    self.stored = None;
                }
                let fallback = format!("solve failed ({message}); {note}");
                record.outcome = Err(message);
                (command, Some(fallback))
            }
        };
        let solve = record.solve_info();
        self.triggers.push(record);
        ControlOutput {
            command,
            solve: Some(solve),
            horizon: self.horizon(),
            fallback,
        }
    }

    fn reset(&mut self) {
        self.stored = None;
        self.failed_horizon = None;
        self.triggers.clear();
    }
}
