//! `PeriodicMpc`: the standard MPC loop (solve every step with a fixed horizon, apply the first
//! input), with the fallback chain every controller of the workspace follows.

use crate::error::MpcError;
use tracking_core::{
    Command, ControlContext, ControlOutput, Controller, Plan, PlanRequest, Planner, Pose,
    SolveInfo, SolveReason, saturated_local_law,
};

/// Periodic (standard) MPC over any [`Planner`]: one solve per control step with a fixed
/// horizon; the first command of the plan is applied.
///
/// When a solve fails it applies the next command of the last successful plan, and once that
/// plan is used up [`saturated_local_law`]; the event is reported in
/// [`ControlOutput::fallback`] and in [`SolveInfo::outcome`]. Every command returned is clamped
/// into the planner's bounds (and rate bounds relative to the previous command). It never
/// panics.
#[derive(Debug)]
pub struct PeriodicMpc<P: Planner> {
    planner: P,
    horizon: usize,
    history: usize,
    stored: Option<Plan>,
    next_index: usize,
    solves: usize,
}

impl<P: Planner> PeriodicMpc<P> {
    /// A periodic MPC solving with `horizon` steps; `history` is the number of past samples
    /// the planner's model needs in a window (for [`crate::LiftedMpc`], its `history()`).
    ///
    /// # Errors
    /// [`MpcError::HorizonOutOfRange`] when `horizon` is 0 or above the planner's maximum.
    pub fn new(planner: P, horizon: usize, history: usize) -> Result<Self, MpcError> {
        if horizon == 0 || horizon > planner.max_horizon() {
            return Err(MpcError::HorizonOutOfRange {
                horizon,
                max_horizon: planner.max_horizon(),
            });
        }
        Ok(Self {
            planner,
            horizon,
            history,
            stored: None,
            next_index: 0,
            solves: 0,
        })
    }

    /// The planner.
    pub fn planner(&self) -> &P {
        &self.planner
    }

    /// The fixed horizon.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// Solves since the last reset.
    pub fn solves(&self) -> usize {
        self.solves
    }

    fn fallback(&mut self, context: &ControlContext<'_>, reason: &str) -> (Command, String) {
        if let Some(plan) = &self.stored {
            if let Some(command) = plan.commands.get(self.next_index) {
                let message = format!(
                    "{reason}; applied step {} of the previous plan",
                    self.next_index
                );
                self.next_index += 1;
                return (*command, message);
            }
        }
        let pose = context
            .window
            .current()
            .and_then(Pose::from_slice)
            .unwrap_or_default();
        let command = match context.reference.first() {
            Some(reference) => saturated_local_law(
                pose,
                reference,
                context.previous_command,
                &self.planner.bounds(),
            ),
            None => context.previous_command,
        };
        (
            command,
            format!("{reason}; applied the saturated local law"),
        )
    }
}

impl<P: Planner> Controller for PeriodicMpc<P> {
    fn name(&self) -> &str {
        "mpc"
    }

    fn history(&self) -> usize {
        self.history
    }

    fn control(&mut self, context: &ControlContext<'_>) -> ControlOutput {
        let bounds = self.planner.bounds();
        // A non-finite previous command would poison the rate clamp; the bounds' clamp maps
        // it to a finite command inside the bounds.
        let previous = bounds.clamp(context.previous_command);
        let context = &ControlContext {
            previous_command: previous,
            ..*context
        };
        let request = PlanRequest {
            window: context.window,
            reference: context.reference,
            horizon: self.horizon,
            previous_command: context.previous_command,
            disturbance: context.disturbance,
        };
        let reason = if self.solves == 0 && context.step == 0 {
            SolveReason::Initial
        } else {
            SolveReason::Periodic
        };
        self.solves += 1;
        match self.planner.plan(&request) {
            Ok(plan) if !plan.commands.is_empty() => {
                let command = bounds.clamp_with_rate(plan.commands[0], context.previous_command);
                let solve = SolveInfo {
                    reason,
                    horizon: self.horizon,
                    outcome: Ok(plan.status),
                    cost: Some(plan.cost),
                    iterations: plan.iterations,
                    solve_time: plan.solve_time,
                };
                self.stored = Some(plan);
                self.next_index = 1;
                ControlOutput {
                    command,
                    solve: Some(solve),
                    horizon: self.horizon,
                    fallback: None,
                }
            }
            outcome => {
                let message = match outcome {
                    Ok(_) => "planner returned an empty plan".to_owned(),
                    Err(error) => format!("solve failed: {error}"),
                };
                let (command, fallback) = self.fallback(context, &message);
                ControlOutput {
                    command: bounds.clamp_with_rate(command, context.previous_command),
                    solve: Some(SolveInfo {
                        reason,
                        horizon: self.horizon,
                        outcome: Err(message),
                        cost: None,
                        iterations: 0,
                        solve_time: std::time::Duration::ZERO,
                    }),
                    horizon: self.horizon,
                    fallback: Some(fallback),
                }
            }
        }
    }

    fn reset(&mut self) {
        self.stored = None;
        self.next_index = 0;
        self.solves = 0;
    }
}
