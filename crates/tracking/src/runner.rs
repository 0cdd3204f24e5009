//! The closed-loop runner: plant + controller (+ observer) + reference -> a run log.

use serde::Serialize;
use std::time::{Duration, Instant};
use tracking_core::{
    Command, ControlContext, ControlOutput, Controller, ObservedStep, Observer, Plant, PlantStep,
    Pose, ReferenceSample, SolveMethod, SolveReason, Window, unwrap_angle,
};

/// Settings of one closed-loop run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopConfig {
    /// Control sample time, s (the paper: 0.1 s).
    pub control_dt: f64,
    /// Number of control steps; the paper's 30 s at 0.1 s are 301 steps (t = 0 to 30 s).
    pub steps: usize,
    /// Initial pose of the plant (the paper: the origin, heading +x).
    pub initial_pose: Pose,
    /// Initial speed of the plant, m/s, straight ahead.
    pub initial_speed: f64,
    /// Number of reference samples handed to the controller at each step (at least the
    /// longest horizon + 1).
    pub preview: usize,
}

impl Default for LoopConfig {
    /// The paper's setting: 30 s at 0.1 s from the origin at 5 m/s, 22 samples of preview.
    fn default() -> Self {
        Self {
            control_dt: 0.1,
            steps: 301,
            initial_pose: Pose::default(),
            initial_speed: 5.0,
            preview: 22,
        }
    }
}

/// One control step of a run log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepRecord {
    /// Control step index.
    pub step: usize,
    /// Time, s.
    pub t: f64,
    /// True pose at `t`.
    pub pose: Pose,
    /// Measured pose at `t` (what the controller saw).
    pub measured: Pose,
    /// Reference pose at `t`.
    pub reference: Pose,
    /// Reference command at `t`.
    pub reference_command: Command,
    /// Lateral (cross-track) error of the true pose, m, left of the reference positive.
    pub lateral_error: f64,
    /// Heading error, rad, wrapped.
    pub heading_error: f64,
    /// Distance to the reference point, m.
    pub position_error: f64,
    /// Command applied over `t -> t + dt`.
    pub command: Command,
    /// Whether the optimisation was solved at this step.
    pub solved: bool,
    /// Why it was solved.
    pub reason: Option<SolveReason>,
    /// Whether the solve failed (the controller fell back).
    pub solve_failed: bool,
    /// The method that computed this step's plan and its iterations (`None` without a solve
    /// or when it failed).
    pub method: Option<SolveMethod>,
    /// Horizon of the plan in force after this step.
    pub horizon: usize,
    /// Wall time of the solve, microseconds (0 without a solve).
    pub solve_us: f64,
    /// Wall time of the whole control step, microseconds: the observer's update (when one
    /// runs) and `Controller::control` (trigger, lifting, QP, compensation).
    pub step_us: f64,
    /// Optimal cost of the solve at this step.
    pub cost: Option<f64>,
    /// The fallback the controller took and a skipped compensation, if any, as text
    /// ([`ControlOutput::note`]).
    pub fallback: Option<String>,
    /// Disturbance estimate at this step (world frame, per step): the observer's, handed to
    /// the controller, or the controller's own state estimator's.
    pub d_hat: Option<[f64; 3]>,
    /// True effect of the disturbance over `t -> t + dt` (world frame), from the same state
    /// ([`PlantStep::disturbance_effect`]).
    pub d_true: [f64; 3],
    /// The disturbance's effect over `t -> t + dt` as an output disturbance, against the
    /// plant's undisturbed twin ([`PlantStep::equivalent_disturbance_effect`]).
    pub d_equivalent: [f64; 3],
}

/// The log of one closed-loop run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunLog {
    /// Controller name.
    pub controller: String,
    /// Control sample time, s.
    pub control_dt: f64,
    /// One record per control step.
    pub records: Vec<StepRecord>,
    /// Problems met on the way (observer errors, plant errors), in order.
    pub events: Vec<String>,
}

/// How an event that ended the run early ends (a plant error: the simulation diverged).
const RUN_STOPPED: &str = "; run stopped";

impl RunLog {
    /// The event that stopped the run before its end, if one did: its metrics then cover only
    /// the steps before it, so a caller should not report them as the run's.
    pub fn stopped_by(&self) -> Option<&str> {
        self.events
            .iter()
            .map(String::as_str)
            .find(|event| event.ends_with(RUN_STOPPED))
    }
}

/// Poses and commands before the start of a run, so that models with memory have a full
/// window at step 0: the vehicle is taken to have driven straight at the initial speed.
fn padded_history(config: &LoopConfig, pad: usize) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
    let start = config.initial_pose;
    let (sin, cos) = start.yaw.sin_cos();
    let outputs = (0..=pad)
        .map(|i| {
            let back = (pad - i) as f64 * config.control_dt * config.initial_speed;
            vec![start.x - back * cos, start.y - back * sin, start.yaw]
        })
        .collect();
    let inputs = (0..pad)
        .map(|_| Command::new(config.initial_speed, 0.0).to_vec())
        .collect();
    (outputs, inputs)
}

/// What the closed loop carries from step to step: the measured history (outputs with a
/// continuous yaw, inputs), the true and measured pose, the last command and the observer's
/// last estimate.
struct LoopState {
    outputs: Vec<Vec<f64>>,
    inputs: Vec<Vec<f64>>,
    true_pose: Pose,
    measured: Pose,
    previous_command: Command,
    d_hat: Option<[f64; 3]>,
    /// The observer's estimate, written in place at every step (its output dimension).
    estimate: Vec<f64>,
}

impl LoopState {
    /// The observer's part of step `step`: its initial estimate at step 0, afterwards what it
    /// makes of the step before (from `t_previous`); a failure or a wrong length keeps the last
    /// estimate and is logged in `events`. Returns the time the observer took.
    fn observe(
        &mut self,
        observer: &mut dyn Observer,
        step: usize,
        reference: &dyn Fn(f64) -> ReferenceSample,
        t_previous: f64,
        events: &mut Vec<String>,
    ) -> Duration {
        if step == 0 {
            self.d_hat = Some(first_three(&observer.initial_estimate()).unwrap_or([0.0; 3]));
            return Duration::ZERO;
        }
        let last_reference = reference(t_previous);
        let observed = observed_step(
            step,
            &self.outputs,
            &self.inputs,
            observer.history(),
            &last_reference,
            self.previous_command,
            self.measured,
        );
        let observe_start = Instant::now();
        let observed = observer.observe_into(&observed, &mut self.estimate);
        let observer_time = observe_start.elapsed();
        match observed {
            Ok(()) => match first_three(&self.estimate) {
                Some(estimate) => self.d_hat = Some(estimate),
                None => events.push(format!(
                    "step {step}: observer returned {} values, expected 3",
                    self.estimate.len()
                )),
            },
            Err(error) => events.push(format!("step {step}: observer: {error}")),
        }
        observer_time
    }

    /// Takes the plant's step under `command`: the new true pose, and the measured one appended
    /// to the history with its yaw unwrapped next to the last.
    fn advance(&mut self, result: &PlantStep, command: Command) {
        self.true_pose = result.true_pose;
        let last_yaw = self.outputs[self.outputs.len() - 1][2];
        self.measured = Pose::new(
            result.measured.x,
            result.measured.y,
            unwrap_angle(last_yaw, result.measured.yaw),
        );
        self.outputs.push(self.measured.to_vec());
        self.inputs.push(command.to_vec());
        self.previous_command = command;
    }
}

/// Runs one closed loop. The plant integrates with its own internal steps over each control
/// step; the controller sees the measured pose; the observer (if any) learns from the last
/// step ([`Observer::observe`]) before the controller is asked for the next command.
///
/// The run never panics and never stops early: a plant error ends the run at that step and
/// is recorded in [`RunLog::events`]; observer errors are recorded and the last estimate is
/// kept.
pub fn run_closed_loop(
    plant: &mut dyn Plant,
    controller: &mut dyn Controller,
    mut observer: Option<&mut dyn Observer>,
    reference: &dyn Fn(f64) -> ReferenceSample,
    config: &LoopConfig,
) -> RunLog {
    let dt = config.control_dt;
    let observer_history = observer.as_ref().map_or(0, |o| o.history());
    let pad = controller.history().max(observer_history);
    let (outputs, inputs) = padded_history(config, pad);
    plant.reset(config.initial_pose, config.initial_speed);
    controller.reset();
    if let Some(observer) = observer.as_deref_mut() {
        observer.reset();
    }

    let mut log = RunLog {
        controller: controller.name().to_owned(),
        control_dt: dt,
        records: Vec::with_capacity(config.steps),
        events: Vec::new(),
    };
    let mut state = LoopState {
        outputs,
        inputs,
        true_pose: config.initial_pose,
        measured: config.initial_pose,
        previous_command: Command::new(config.initial_speed, 0.0),
        d_hat: None,
        estimate: vec![0.0; observer.as_ref().map_or(0, |o| o.output_dim())],
    };

    for step in 0..config.steps {
        let t = step as f64 * dt;
        let current = state.outputs.len() - 1;
        let observer_time = match observer.as_deref_mut() {
            Some(observer) => state.observe(observer, step, reference, t - dt, &mut log.events),
            None => Duration::ZERO,
        };

        let preview: Vec<ReferenceSample> = (0..config.preview)
            .map(|i| reference(t + i as f64 * dt))
            .collect();
        let window = Window {
            outputs: &state.outputs[current - controller.history()..=current],
            inputs: &state.inputs[current - controller.history()..current],
        };
        let context = ControlContext {
            step,
            t,
            window,
            reference: &preview,
            disturbance: state.d_hat.as_ref().map(|d| &d[..]),
            previous_command: state.previous_command,
        };
        let control_start = Instant::now();
        let output = controller.control(&context);
        let step_time = observer_time + control_start.elapsed();
        let command = output.command;
        // A controller with its own estimator (kf-*) reports its estimate; an observer's
        // takes precedence (the two do not run together).
        let estimate = state.d_hat.or(output.disturbance_estimate);
        let mut record = step_record(&context, state.true_pose, state.measured, &output, estimate);
        record.step_us = duration_us(step_time);

        match plant.step(command, dt) {
            Ok(result) => {
                record.d_true = result.disturbance_effect;
                record.d_equivalent = result.equivalent_disturbance_effect;
                state.advance(&result, command);
                log.records.push(record);
            }
            Err(error) => {
                log.events
                    .push(format!("step {step}: plant: {error}{RUN_STOPPED}"));
                log.records.push(record);
                break;
            }
        }
    }
    log
}

/// The first three entries of an estimate, when it has them.
pub(crate) fn first_three(estimate: &[f64]) -> Option<[f64; 3]> {
    match estimate {
        [a, b, c, ..] => Some([*a, *b, *c]),
        _ => None,
    }
}

/// The step that ended at `measured` as an observer sees it (the runner's and the live loop's
/// one form): the window of `history` steps up to the pose before it, which is the
/// second-to-last of `outputs` (the last is the new measurement), `command` applied from there.
pub(crate) fn observed_step<'a>(
    step: usize,
    outputs: &'a [Vec<f64>],
    inputs: &'a [Vec<f64>],
    history: usize,
    reference: &'a ReferenceSample,
    command: Command,
    measured: Pose,
) -> ObservedStep<'a> {
    let previous = outputs.len() - 2;
    ObservedStep {
        step,
        window: Window {
            outputs: &outputs[previous - history..=previous],
            inputs: &inputs[previous - history..previous],
        },
        pose: Pose::from_slice(&outputs[previous]).unwrap_or_default(),
        reference,
        command,
        measured,
    }
}

/// The log record of one control step, before the plant moved (`d_true` still zero) and
/// before its time is set (`step_us` zero).
fn step_record(
    context: &ControlContext<'_>,
    true_pose: Pose,
    measured: Pose,
    output: &ControlOutput,
    d_hat: Option<[f64; 3]>,
) -> StepRecord {
    let reference_now = context.reference[0];
    let (lateral_error, heading_error) = true_pose.tracking_errors(reference_now.pose);
    let position_error =
        (true_pose.x - reference_now.pose.x).hypot(true_pose.y - reference_now.pose.y);
    let solve = output.solve.as_ref();
    StepRecord {
        step: context.step,
        t: context.t,
        pose: true_pose,
        measured,
        reference: reference_now.pose,
        reference_command: reference_now.command,
        lateral_error,
        heading_error,
        position_error,
        command: output.command,
        solved: solve.is_some(),
        reason: solve.map(|s| s.reason),
        solve_failed: solve.is_some_and(|s| s.outcome.is_err()),
        method: solve.filter(|s| s.outcome.is_ok()).map(|s| s.method),
        horizon: output.horizon,
        solve_us: solve.map_or(0.0, |s| duration_us(s.solve_time)),
        step_us: 0.0,
        cost: solve.and_then(|s| s.cost),
        fallback: output.note(),
        d_hat,
        d_true: [0.0; 3],
        d_equivalent: [0.0; 3],
    }
}

fn duration_us(duration: Duration) -> f64 {
    duration.as_secs_f64() * 1e6
}

#[cfg(test)]
mod tests {
    use super::*;
    use tracking_core::{DynError, PlantStep};

    /// A plant that moves exactly along its heading with a constant world-frame drift.
    struct StraightPlant {
        pose: Pose,
        drift_y: f64,
    }

    impl Plant for StraightPlant {
        fn pose(&self) -> Pose {
            self.pose
        }
        fn reset(&mut self, pose: Pose, _speed: f64) {
            self.pose = pose;
        }
        fn step(&mut self, command: Command, duration: f64) -> Result<PlantStep, DynError> {
            let (sin, cos) = self.pose.yaw.sin_cos();
            self.pose.x += command.v * cos * duration;
            self.pose.y += command.v * sin * duration + self.drift_y * duration;
            Ok(PlantStep {
                measured: self.pose,
                true_pose: self.pose,
                disturbance_effect: [0.0, self.drift_y * duration, 0.0],
                equivalent_disturbance_effect: [0.0, self.drift_y * duration, 0.0],
            })
        }
    }

    /// Always drives straight at 2 m/s and reports a solve every third step.
    struct Straight;

    impl Controller for Straight {
        fn name(&self) -> &str {
            "straight"
        }
        fn history(&self) -> usize {
            2
        }
        fn control(&mut self, context: &ControlContext<'_>) -> ControlOutput {
            assert_eq!(context.window.outputs.len(), 3);
            ControlOutput {
                command: Command::new(2.0, 0.0),
                solve: (context.step % 3 == 0).then(|| tracking_core::SolveInfo {
                    reason: SolveReason::Periodic,
                    horizon: 5,
                    outcome: Ok(tracking_core::PlanStatus::Solved),
                    cost: Some(1.0),
                    method: tracking_core::SolveMethod::ActiveSet { iterations: 1 },
                    solve_time: Duration::from_micros(10),
                }),
                horizon: 5,
                fallback: None,
                compensation_skipped: None,
                disturbance_estimate: None,
                estimation_failed: None,
            }
        }
        fn reset(&mut self) {}
    }

    #[test]
    fn straight_run_matches_closed_form_and_pads_history() {
        let mut plant = StraightPlant {
            pose: Pose::default(),
            drift_y: 0.1,
        };
        let config = LoopConfig {
            control_dt: 0.1,
            steps: 11,
            initial_pose: Pose::default(),
            initial_speed: 2.0,
            preview: 3,
        };
        let reference = |t: f64| ReferenceSample {
            t,
            pose: Pose::new(2.0 * t, 1.0, 0.0),
            command: Command::new(2.0, 0.0),
            curvature: 0.0,
        };
        let log = run_closed_loop(&mut plant, &mut Straight, None, &reference, &config);
        assert_eq!(log.records.len(), 11);
        let last = &log.records[10];
        // After 10 steps of 0.1 s: x = 2 m/s * 1 s, y = 0.1 m/s * 1 s.
        assert!((last.pose.x - 2.0).abs() < 1e-12);
        assert!((last.pose.y - 0.1).abs() < 1e-12);
        assert!((last.lateral_error - (0.1 - 1.0)).abs() < 1e-12);
        assert_eq!(log.records.iter().filter(|r| r.solved).count(), 4);
        // The controller's solve method reaches the log on the steps it solved, only there.
        for record in &log.records {
            let expected = (record.step % 3 == 0)
                .then_some(tracking_core::SolveMethod::ActiveSet { iterations: 1 });
            assert_eq!(record.method, expected, "step {}", record.step);
        }
        assert!((last.d_true[1] - 0.01).abs() < 1e-12);
    }
}
