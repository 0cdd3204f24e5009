//! The controller in a robot's own loop: build any registered controller by name from a
//! scenario and a model file, then step it with time-stamped poses ([`LiveController::step`]).
//!
//! # The time rule
//!
//! The controller runs on a grid of control instants `t0 + k dt` (`dt` the model's sample
//! time, which must equal the scenario's `run.control_dt`), where `t0` is the stamp of the
//! first pose (or of the pose that restarted the history). With `tol = jitter_tolerance * dt`:
//!
//! - A pose stamped `s` makes every instant `t_m <= s + tol` not yet computed *due*. When none
//!   is due (a pose between instants, as a stream faster than the grid gives), the command in
//!   force is returned again ([`LiveStatus::Holding`]) and the pose is kept for the next
//!   interpolation.
//! - The pose at each due instant is interpolated linearly in time between the previous pose
//!   and this one (yaw unwrapped), extrapolated when the stamp is early by at most `tol`.
//! - One command is computed per call, for the latest due instant; due instants before it
//!   (a dropped pose) enter the history with the command that was held over them
//!   ([`LiveStatus::Computed`] with `missed > 0`), and the observer sees each of them.
//! - A stamp more than `tol` after the latest due instant (a stream whose rate is not a
//!   multiple of the grid's, such as 25 Hz poses on a 10 Hz grid, or a clock that drifts)
//!   still brackets that instant with the previous pose: its pose is interpolated as above and
//!   its command computed now, late by the stamp's offset ([`LiveStatus::Computed`] with
//!   `late > 0`). The lateness is at most the pose period. A stream slower than the grid
//!   (8 Hz poses on a 10 Hz grid) also misses instants: the controller then runs at the pose
//!   rate on a model of the grid's, which the closed loop pays for (every controller but
//!   periodic MPC degrades markedly at 7 to 8 Hz on a 10 Hz model); [`run_pose_stream`]
//!   counts the instants missed, and `own_loop` warns of them.
//! - More than `max_gap_steps` due instants (a gap in the stream) restart the history at this
//!   pose ([`LiveStatus::Restarted`]): the grid starts again at its stamp, the history is
//!   seeded as if the robot had driven straight at its speed with the command in force held
//!   (the steering is not reset to zero), and the controller and observer are reset. The
//!   reference keeps its time origin (the first pose's stamp).
//!
//! With stamps exactly on the grid the step API hands the controller the same contexts as
//! [`crate::runner::run_closed_loop`] (tested to agree on a closed loop).
//!
//! # Allocation
//!
//! [`LiveController::step`] allocates nothing of its own: the history is a ring of pre-sized
//! vectors rotated in place, the reference preview a pre-sized buffer filled in place, and
//! errors hold numbers only. What the controller and observer do inside
//! [`Controller::control`] and [`Observer::observe`] is theirs.

use crate::compose::{ControllerKind, build_controller};
use crate::error::TrackingError;
use crate::runner::{first_three, observed_step};
use crate::scenario::{Scenario, reference_speed};
use koopman_edmd::KoopmanModel;
use std::path::Path;
use std::sync::Arc;
use tracking_core::{
    Command, ControlContext, Controller, Fallback, LiftedModel, Observer, Pose, ReferenceSample,
    SolveInfo, Window, unwrap_angle,
};
use vehicle_sim::Reference;

/// The controller [`LiveController::from_files`] builds when none is named: the paper's
/// proposal, APET-MPC compensating the RBF observer's estimate.
pub const DEFAULT_CONTROLLER: &str = "rbf-apet-mpc";

/// Settings of the time rule (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LiveConfig {
    /// How far a stamp may lie from a grid instant and still count as on it, as a fraction of
    /// the control step, in `(0, 0.5)`. Default 0.15 (15 ms at 0.1 s: seven times a 2 ms
    /// jitter, and clear of the 20 ms by which the poses of a 50 Hz stream miss the 10 Hz
    /// grid). For a stream faster than the grid keep it below the pose period, so that an
    /// instant is computed from the pose nearest it or the one just after.
    pub jitter_tolerance: f64,
    /// Most grid instants one pose may make due before the history restarts (a gap in the
    /// stream). Default 5, the gap of the recording import.
    pub max_gap_steps: usize,
}

impl Default for LiveConfig {
    fn default() -> Self {
        Self {
            jitter_tolerance: 0.15,
            max_gap_steps: 5,
        }
    }
}

impl LiveConfig {
    /// Checks the ranges.
    ///
    /// # Errors
    /// [`TrackingError::LiveSetting`] naming the setting.
    pub fn validate(&self) -> Result<(), TrackingError> {
        if !(self.jitter_tolerance > 0.0 && self.jitter_tolerance < 0.5) {
            return Err(TrackingError::LiveSetting {
                name: "jitter_tolerance",
                value: self.jitter_tolerance,
                reason: "must lie in (0, 0.5) control steps",
            });
        }
        if self.max_gap_steps == 0 {
            return Err(TrackingError::LiveSetting {
                name: "max_gap_steps",
                value: 0.0,
                reason: "must be at least 1",
            });
        }
        Ok(())
    }
}

/// The reference path the controller tracks.
#[derive(Debug, Clone, PartialEq)]
pub enum LiveReference {
    /// The scenario's `[reference]`.
    Scenario,
    /// Samples given by the caller, at increasing times from the reference's time origin
    /// (the first pose's stamp is `t = 0`), interpolated linearly in time; before the first and
    /// after the last the path goes straight on along the end sample's heading at its speed.
    Samples(Vec<ReferenceSample>),
}

/// A reference the step can sample without allocating.
#[derive(Debug, Clone)]
enum ReferenceSource {
    Path(Reference),
    Samples(Vec<ReferenceSample>),
}

impl ReferenceSource {
    fn sample(&self, t: f64) -> ReferenceSample {
        match self {
            Self::Path(reference) => reference.sample(t),
            Self::Samples(samples) => sample_between(samples, t),
        }
    }
}

/// The caller's samples at `t`: linear in time between neighbours, straight on at the ends.
fn sample_between(samples: &[ReferenceSample], t: f64) -> ReferenceSample {
    let first = samples[0];
    let last = samples[samples.len() - 1];
    let straight = |end: ReferenceSample| {
        let s = end.command.v * (t - end.t);
        let (sin, cos) = end.pose.yaw.sin_cos();
        ReferenceSample {
            t,
            pose: Pose::new(end.pose.x + s * cos, end.pose.y + s * sin, end.pose.yaw),
            command: Command::new(end.command.v, 0.0),
            curvature: 0.0,
        }
    };
    if t <= first.t {
        return if t == first.t { first } else { straight(first) };
    }
    if t >= last.t {
        return if t == last.t { last } else { straight(last) };
    }
    let upper = samples.partition_point(|sample| sample.t <= t);
    let (a, b) = (samples[upper - 1], samples[upper]);
    let w = (t - a.t) / (b.t - a.t);
    let mix = |p: f64, q: f64| (1.0 - w) * p + w * q;
    ReferenceSample {
        t,
        pose: Pose::new(
            mix(a.pose.x, b.pose.x),
            mix(a.pose.y, b.pose.y),
            mix(a.pose.yaw, b.pose.yaw),
        ),
        command: Command::new(
            mix(a.command.v, b.command.v),
            mix(a.command.delta, b.command.delta),
        ),
        curvature: mix(a.curvature, b.curvature),
    }
}

/// Checks the caller's reference samples: at least two, finite, strictly increasing times.
fn check_samples(samples: &[ReferenceSample]) -> Result<(), TrackingError> {
    let invalid = |reason: String| Err(TrackingError::Reference { reason });
    if samples.len() < 2 {
        return invalid(format!(
            "{} samples given; a reference needs at least two",
            samples.len()
        ));
    }
    for (index, sample) in samples.iter().enumerate() {
        let values = [
            sample.t,
            sample.pose.x,
            sample.pose.y,
            sample.pose.yaw,
            sample.command.v,
            sample.command.delta,
            sample.curvature,
        ];
        if values.iter().any(|v| !v.is_finite()) {
            return invalid(format!("sample {index} holds a non-finite value"));
        }
        if index > 0 && sample.t <= samples[index - 1].t {
            return invalid(format!(
                "sample {index} at t = {} s does not follow t = {} s: times must increase",
                sample.t,
                samples[index - 1].t
            ));
        }
    }
    Ok(())
}

/// One time-stamped measurement from the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// Time stamp, s (any origin; stamps must increase).
    pub t: f64,
    /// Measured pose (world frame; the yaw may wrap, it is unwrapped against the last one).
    pub pose: Pose,
    /// Measured speed, m/s, when known: it seeds the history at a start or restart (the
    /// reference speed otherwise, or the speed between the last two poses at a restart). A
    /// negative one (reversing, or odometry's noise at rest) seeds it at rest: the
    /// controllers track forward.
    pub speed: Option<f64>,
}

/// Why the history restarted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RestartCause {
    /// The pose made more than `max_gap_steps` grid instants due.
    Gap {
        /// Grid instants it made due.
        steps: usize,
    },
}

/// What a step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LiveStatus {
    /// The first pose: the history was seeded from it and the first command computed.
    Started,
    /// A command was computed for the latest due grid instant.
    Computed {
        /// Due instants before it that no pose came for; the held command entered the
        /// history over them.
        missed: usize,
        /// How late the command is, s: the stamp minus the instant when that is more than
        /// the jitter tolerance, else 0.
        late: f64,
    },
    /// No grid instant was due: the command in force is returned again.
    Holding,
    /// The history restarted at this pose and a command was computed for it.
    Restarted {
        /// Why.
        cause: RestartCause,
    },
}

/// What [`LiveController::step`] returns.
#[derive(Debug, Clone, PartialEq)]
pub struct LiveOutput {
    /// The command to apply from now until the next one.
    pub command: Command,
    /// What the step did.
    pub status: LiveStatus,
    /// The fallback the controller took at this instant, if any (a failed solve, ...).
    pub fallback: Option<Fallback>,
    /// The solve made at this instant, if any.
    pub solve: Option<SolveInfo>,
    /// Time of the grid instant the command was computed for, on the reference's clock (s
    /// since the first pose).
    pub instant: f64,
    /// Index of that instant since the history (re)started.
    pub step: usize,
}

/// Where the loop stands between calls.
#[derive(Debug, Clone, Copy)]
struct LoopState {
    /// Stamp of the first pose: the reference's time origin.
    origin: f64,
    /// Stamp of the grid's instant 0 (the first pose, or the pose of the last restart).
    grid_start: f64,
    /// Index of the last instant computed.
    step: usize,
    /// The last pose received and its stamp (yaw unwrapped).
    last_t: f64,
    last_pose: Pose,
    /// The command in force and the instant it was computed for.
    command: Command,
    instant: f64,
    /// The disturbance estimate handed to the controller, when an observer runs.
    d_hat: Option<[f64; 3]>,
}

/// A registered controller driven by time-stamped poses (see the module documentation).
pub struct LiveController {
    kind: ControllerKind,
    controller: Box<dyn Controller>,
    observer: Option<Box<dyn Observer>>,
    reference: ReferenceSource,
    reference_speed: f64,
    dt: f64,
    config: LiveConfig,
    /// `history + 2` measured outputs, oldest first (the last two steps for the observer).
    outputs: Vec<Vec<f64>>,
    /// `history + 1` commands; `inputs[i]` was held from `outputs[i]` to `outputs[i + 1]`.
    inputs: Vec<Vec<f64>>,
    /// The reference preview, refilled at every computed instant.
    preview: Vec<ReferenceSample>,
    /// The observer's estimate, written in place at every step (its output dimension).
    estimate: Vec<f64>,
    state: Option<LoopState>,
    /// What the scenario asks of the model beyond its training data
    /// ([`crate::scenario::model_warnings`]; known when built from files).
    model_warnings: Vec<String>,
}

// The controller and observer are trait objects without `Debug`: what a user inspecting the
// loop needs is which controller it is and where its grid stands.
impl std::fmt::Debug for LiveController {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let state = self
            .state
            .map(|state| (state.grid_start, state.step, state.command));
        f.debug_struct("LiveController")
            .field("controller", &self.kind.name())
            .field("observer", &self.observer.is_some())
            .field("dt", &self.dt)
            .field("config", &self.config)
            .field("grid_start_step_command", &state)
            .finish_non_exhaustive()
    }
}

impl LiveController {
    /// Controller `kind` of [`crate::CONTROLLERS`] for `scenario` (its `[controller]`,
    /// `[observer]`, plant bounds and `run.control_dt`) on `model`, tracking `reference`.
    ///
    /// # Errors
    /// [`TrackingError::ModelMismatch`] when the model's sample time is not the scenario's
    /// control step or it does not map `(v, delta)` to `(x, y, yaw)`;
    /// [`TrackingError::Reference`] for invalid reference samples;
    /// [`TrackingError::LiveSetting`] for `config` out of range; the error of the crate that
    /// rejected the controller's configuration.
    pub fn new(
        scenario: &Scenario,
        model: Arc<dyn LiftedModel>,
        kind: ControllerKind,
        reference: LiveReference,
        config: LiveConfig,
    ) -> Result<Self, TrackingError> {
        config.validate()?;
        scenario.validate()?;
        crate::compose::check_model_fits(scenario, model.as_ref())?;
        let dt = scenario.run.control_dt;
        let (reference, reference_speed) = match reference {
            LiveReference::Scenario => (
                ReferenceSource::Path(
                    scenario
                        .reference
                        .build(scenario.plant.preset.wheelbase())?,
                ),
                reference_speed(&scenario.reference),
            ),
            LiveReference::Samples(samples) => {
                check_samples(&samples)?;
                let speed = samples[0].command.v;
                (ReferenceSource::Samples(samples), speed)
            }
        };
        let setup = build_controller(kind, scenario, &scenario.controller, model)?;
        let observer_history = setup.observer.as_ref().map_or(0, |o| o.history());
        let estimate_len = setup.observer.as_ref().map_or(0, |o| o.output_dim());
        let pad = setup.controller.history().max(observer_history);
        let preview_len = scenario.controller.mpc.max_horizon + 2;
        Ok(Self {
            kind,
            controller: setup.controller,
            observer: setup.observer,
            reference,
            reference_speed,
            dt,
            config,
            outputs: vec![vec![0.0; 3]; pad + 2],
            inputs: vec![vec![0.0; 2]; pad + 1],
            estimate: vec![0.0; estimate_len],
            preview: vec![
                ReferenceSample {
                    t: 0.0,
                    pose: Pose::default(),
                    command: Command::default(),
                    curvature: 0.0,
                };
                preview_len
            ],
            state: None,
            model_warnings: Vec::new(),
        })
    }

    /// Reads the scenario file and the model file (`.bin`, or `.json`) and builds controller
    /// `controller` ([`DEFAULT_CONTROLLER`] when `None`) tracking the scenario's reference.
    ///
    /// # Errors
    /// [`TrackingError::Io`] for a file that cannot be read; [`TrackingError::Scenario`] for
    /// an invalid scenario (unknown keys named with their line);
    /// [`TrackingError::ModelFile`] for a file that is not a model, is corrupted or of
    /// another format; [`TrackingError::UnknownController`] listing the known names; as
    /// [`LiveController::new`].
    pub fn from_files(
        scenario: &Path,
        model: &Path,
        controller: Option<&str>,
        config: LiveConfig,
    ) -> Result<Self, TrackingError> {
        let kind = ControllerKind::by_name(controller.unwrap_or(DEFAULT_CONTROLLER))?;
        let scenario = Scenario::from_file(scenario)?;
        let model = read_model(model)?;
        let model_warnings = crate::scenario::model_warnings(&scenario, &model);
        let mut live = Self::new(
            &scenario,
            Arc::new(model),
            kind,
            LiveReference::Scenario,
            config,
        )?;
        live.model_warnings = model_warnings;
        Ok(live)
    }

    /// What the scenario asks of the model beyond the data it was fitted on (a reference
    /// speed outside its training speeds), for the caller to show; empty when built by
    /// [`LiveController::new`], which gets the model without its training record.
    pub fn model_warnings(&self) -> &[String] {
        &self.model_warnings
    }

    /// The controller's registry entry.
    pub fn kind(&self) -> ControllerKind {
        self.kind
    }

    /// The control step, s.
    pub fn control_dt(&self) -> f64 {
        self.dt
    }

    /// Forgets the history, the stored plan and what the observer learnt: the next pose
    /// starts afresh (and sets the reference's time origin again).
    pub fn reset(&mut self) {
        self.state = None;
        self.controller.reset();
        if let Some(observer) = self.observer.as_deref_mut() {
            observer.reset();
        }
    }

    /// Steps the loop with one measurement (see the module documentation for the rule).
    ///
    /// # Errors
    /// [`TrackingError::NonFiniteMeasurement`] for a NaN or infinite stamp, pose or speed;
    /// [`TrackingError::StampRepeated`] and [`TrackingError::StampBackwards`] for a stamp
    /// that does not follow the previous one. The loop's state is unchanged by an error.
    pub fn step(&mut self, measurement: &Measurement) -> Result<LiveOutput, TrackingError> {
        check_measurement(measurement)?;
        let Some(state) = self.state else {
            return Ok(self.restart(measurement, measurement.t, None, LiveStatus::Started));
        };
        let t = measurement.t;
        if t == state.last_t {
            return Err(TrackingError::StampRepeated { t });
        }
        if t < state.last_t {
            return Err(TrackingError::StampBackwards {
                previous: state.last_t,
                t,
            });
        }
        let pose = Pose::new(
            measurement.pose.x,
            measurement.pose.y,
            unwrap_angle(state.last_pose.yaw, measurement.pose.yaw),
        );
        let tolerance = self.config.jitter_tolerance * self.dt;
        let due = ((t + tolerance - state.grid_start) / self.dt).floor();
        // `due` is at least `state.step` here: the last computed instant lies at or before
        // the last stamp plus the tolerance, which `t` exceeds.
        let due = due.max(0.0) as usize;
        if due <= state.step {
            self.state = Some(LoopState {
                last_t: t,
                last_pose: pose,
                ..state
            });
            return Ok(LiveOutput {
                command: state.command,
                status: LiveStatus::Holding,
                fallback: None,
                solve: None,
                instant: state.instant,
                step: state.step,
            });
        }
        let crossed = due - state.step;
        if crossed > self.config.max_gap_steps {
            let cause = RestartCause::Gap { steps: crossed };
            return Ok(self.restart(measurement, state.origin, Some(state), cause.into()));
        }
        // The previous stamp lies before the instant (it was not due then), so the instant's
        // pose is interpolated between the two even when this stamp is late.
        let offset = t - (state.grid_start + due as f64 * self.dt);
        let late = if offset > tolerance { offset } else { 0.0 };

        let mut state = state;
        let mut output = None;
        for instant_index in state.step + 1..=due {
            let grid_t = state.grid_start + instant_index as f64 * self.dt;
            // Past 1 this extrapolates an early stamp; two stamps a few microseconds apart
            // would carry it a thousand times their difference, so it goes at most the
            // bracket's own length beyond the stamp.
            let w = ((grid_t - state.last_t) / (t - state.last_t)).min(2.0);
            let mix = |a: f64, b: f64| (1.0 - w) * a + w * b;
            let at_instant = Pose::new(
                mix(state.last_pose.x, pose.x),
                mix(state.last_pose.y, pose.y),
                mix(state.last_pose.yaw, pose.yaw),
            );
            self.push_history(at_instant, state.command);
            let reference_t = grid_t - state.origin;
            self.observe(instant_index, reference_t, &mut state);
            if instant_index == due {
                output = Some(self.control(instant_index, reference_t, &mut state));
            }
        }
        state.step = due;
        state.last_t = t;
        state.last_pose = pose;
        self.state = Some(state);
        let (fallback, solve) = output.unwrap_or((None, None));
        Ok(LiveOutput {
            command: state.command,
            status: LiveStatus::Computed {
                missed: crossed - 1,
                late,
            },
            fallback,
            solve,
            instant: state.instant,
            step: state.step,
        })
    }

    /// Starts the grid at `measurement` (the first pose, or a restart) and computes its
    /// command; `origin` is the reference's time origin, `previous` the state before a
    /// restart.
    fn restart(
        &mut self,
        measurement: &Measurement,
        origin: f64,
        previous: Option<LoopState>,
        status: LiveStatus,
    ) -> LiveOutput {
        let t = measurement.t;
        let pose = match previous {
            Some(state) => Pose::new(
                measurement.pose.x,
                measurement.pose.y,
                unwrap_angle(state.last_pose.yaw, measurement.pose.yaw),
            ),
            None => measurement.pose,
        };
        // The speed the history is seeded with: measured, else the last two poses', else the
        // reference's.
        let speed = measurement
            .speed
            .or_else(|| {
                previous.and_then(|state| {
                    let elapsed = t - state.last_t;
                    let distance = (pose.x - state.last_pose.x).hypot(pose.y - state.last_pose.y);
                    let speed = distance / elapsed;
                    speed.is_finite().then_some(speed)
                })
            })
            .unwrap_or(self.reference_speed)
            .max(0.0);
        // The steering in force is kept through a restart: the actuator is still there, and a
        // history seeded at zero steering would make the controller ramp back from zero.
        let steering = previous.map_or(0.0, |state| state.command.delta);
        self.seed_history(pose, Command::new(speed, steering));
        self.controller.reset();
        let mut d_hat = None;
        if let Some(observer) = self.observer.as_deref_mut() {
            observer.reset();
            d_hat = Some(first_three(&observer.initial_estimate()).unwrap_or([0.0; 3]));
        }
        let mut state = LoopState {
            origin,
            grid_start: t,
            step: 0,
            last_t: t,
            last_pose: pose,
            command: Command::new(speed, steering),
            instant: t - origin,
            d_hat,
        };
        let (fallback, solve) = self.control(0, t - origin, &mut state);
        self.state = Some(state);
        LiveOutput {
            command: state.command,
            status,
            fallback,
            solve,
            instant: state.instant,
            step: 0,
        }
    }

    /// Fills the history as if the robot had driven straight into `pose` at `held.v` with
    /// `held` applied throughout, as the closed-loop runner pads the start of a run (with
    /// zero steering there).
    fn seed_history(&mut self, pose: Pose, held: Command) {
        let (sin, cos) = pose.yaw.sin_cos();
        let last = self.outputs.len() - 1;
        for (i, output) in self.outputs.iter_mut().enumerate() {
            let back = (last - i) as f64 * self.dt * held.v;
            output.copy_from_slice(&[pose.x - back * cos, pose.y - back * sin, pose.yaw]);
        }
        for input in &mut self.inputs {
            input.copy_from_slice(&[held.v, held.delta]);
        }
    }

    /// Appends a measured pose and the command held into it, dropping the oldest of each
    /// (the ring is rotated in place: no allocation).
    fn push_history(&mut self, pose: Pose, held: Command) {
        self.outputs.rotate_left(1);
        let last = self.outputs.len() - 1;
        self.outputs[last].copy_from_slice(&pose.to_array());
        self.inputs.rotate_left(1);
        let last = self.inputs.len() - 1;
        self.inputs[last].copy_from_slice(&[held.v, held.delta]);
    }

    /// Hands the observer the step that ended at instant `step` (`t` on the reference clock).
    fn observe(&mut self, step: usize, t: f64, state: &mut LoopState) {
        let Some(observer) = self.observer.as_deref_mut() else {
            return;
        };
        let last_reference = self.reference.sample(t - self.dt);
        let measured = self.outputs.last().and_then(|pose| Pose::from_slice(pose));
        let observed = observed_step(
            step,
            &self.outputs,
            &self.inputs,
            observer.history(),
            &last_reference,
            state.command,
            measured.unwrap_or_default(),
        );
        // An observer error keeps the last estimate, as in the closed-loop runner.
        if observer.observe_into(&observed, &mut self.estimate).is_ok() {
            if let Some(estimate) = first_three(&self.estimate) {
                state.d_hat = Some(estimate);
            }
        }
    }

    /// Computes the command at instant `step` (`t` on the reference clock) into `state`.
    fn control(
        &mut self,
        step: usize,
        t: f64,
        state: &mut LoopState,
    ) -> (Option<Fallback>, Option<SolveInfo>) {
        for (i, sample) in self.preview.iter_mut().enumerate() {
            *sample = self.reference.sample(t + i as f64 * self.dt);
        }
        let current = self.outputs.len() - 1;
        let history = self.controller.history();
        let context = ControlContext {
            step,
            t,
            window: Window {
                outputs: &self.outputs[current - history..=current],
                inputs: &self.inputs[current - history..current],
            },
            reference: &self.preview,
            disturbance: state.d_hat.as_ref().map(|d| &d[..]),
            previous_command: state.command,
        };
        let output = self.controller.control(&context);
        state.command = output.command;
        state.instant = t;
        (output.fallback, output.solve)
    }
}

impl From<RestartCause> for LiveStatus {
    fn from(cause: RestartCause) -> Self {
        Self::Restarted { cause }
    }
}

/// Reads a model file: JSON for a `.json` name, the binary model format otherwise.
///
/// # Errors
/// [`TrackingError::Io`] when it cannot be read, [`TrackingError::ModelFile`] when it does not
/// decode as a model.
pub fn read_model(path: &Path) -> Result<KoopmanModel, TrackingError> {
    let bytes = std::fs::read(path).map_err(|source| TrackingError::Io {
        path: path.to_owned(),
        source,
    })?;
    let model = if path.extension().is_some_and(|e| e == "json") {
        KoopmanModel::from_json(&String::from_utf8_lossy(&bytes))
    } else {
        KoopmanModel::from_bytes(&bytes)
    };
    model.map_err(|source| TrackingError::ModelFile {
        path: path.to_owned(),
        source,
    })
}

/// Checks that a measurement is finite.
fn check_measurement(measurement: &Measurement) -> Result<(), TrackingError> {
    let Measurement { t, pose, speed } = *measurement;
    let values = [
        ("time stamp", t),
        ("x", pose.x),
        ("y", pose.y),
        ("yaw", pose.yaw),
        ("speed", speed.unwrap_or(0.0)),
    ];
    match values.iter().find(|(_, value)| !value.is_finite()) {
        Some(&(what, value)) => Err(TrackingError::NonFiniteMeasurement { what, value }),
        None => Ok(()),
    }
}

/// What [`run_pose_stream`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StreamSummary {
    /// Poses read.
    pub poses: usize,
    /// Poses that computed a command (the first one and restarts included).
    pub computed: usize,
    /// Poses between grid instants, answered with the command in force.
    pub holding: usize,
    /// Restarts of the history (gaps in the stream).
    pub restarts: usize,
    /// Computed commands that came from a fallback.
    pub fallbacks: usize,
    /// Computed commands that were late for their instant (a stamp more than the jitter
    /// tolerance after it).
    pub late: usize,
    /// Grid instants no pose came for (a stream slower than the grid, or dropped poses):
    /// the history held the command over them and no command was computed for them.
    pub missed: usize,
}

/// The header a pose stream may start with, without and with the speed.
const POSE_HEADERS: [&str; 2] = ["t,x,y,yaw", "t,x,y,yaw,v"];

/// The UTF-8 byte-order mark, which spreadsheet exports put at the start of a file. The
/// data-set reader (the `csv` crate) skips it there only, and so does the pose stream.
const BYTE_ORDER_MARK: char = '\u{feff}';

/// What one line of a pose stream is.
enum PoseLine {
    /// Blank or a `#` comment.
    Skipped,
    /// The header.
    Header,
    /// A pose.
    Pose(Measurement),
}

/// The fields of one line (already trimmed, without its newline), split as the data-set
/// reader splits a row: by the `csv` crate, so that a quoted field (`"t"`, `"0.1"`, `""`
/// for a quote) reads as the data-set reader reads it, each field trimmed of whitespace (the
/// crate trims a `StringRecord` as `str::trim` does). A line is one record: a quoted field
/// does not run on into the next line.
fn split_fields(line: &str) -> Result<csv::StringRecord, String> {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .trim(csv::Trim::All)
        // Only a newline ends a record, as `read_line` splits the stream; a lone `\r` stays in
        // its field (and is trimmed at the end of a line).
        .terminator(csv::Terminator::Any(b'\n'))
        .buffer_capacity(line.len() + 1)
        .from_reader(line.as_bytes());
    let mut record = csv::StringRecord::new();
    reader
        .read_record(&mut record)
        .map_err(|error| format!("malformed csv: {error}"))?;
    if reader
        .read_record(&mut csv::StringRecord::new())
        .map_err(|error| format!("malformed csv: {error}"))?
    {
        return Err("holds more than one line".to_owned());
    }
    Ok(record)
}

/// Reads one line of a pose stream (see [`parse_pose_line`]).
fn classify_pose_line(
    line: &str,
    number: usize,
    header_allowed: bool,
) -> Result<PoseLine, TrackingError> {
    // Only the stream's first byte may be the mark, as for the data-set reader.
    let line = match number {
        1 => line.strip_prefix(BYTE_ORDER_MARK).unwrap_or(line),
        _ => line,
    };
    let line = line.trim();
    if line.is_empty() || line.starts_with('#') {
        return Ok(PoseLine::Skipped);
    }
    let invalid = |reason: String| TrackingError::PoseLine {
        line: number,
        reason,
    };
    if line.starts_with(BYTE_ORDER_MARK) {
        return Err(invalid(
            "starts with a byte-order mark (U+FEFF), which only the first byte of the stream may be"
                .to_owned(),
        ));
    }
    let fields = split_fields(line).map_err(invalid)?;
    let starts_with_number = fields
        .get(0)
        .is_some_and(|field| field.parse::<f64>().is_ok());
    if header_allowed && !starts_with_number {
        let header: String = fields.iter().collect::<Vec<_>>().join(",");
        return if POSE_HEADERS.contains(&header.as_str()) {
            Ok(PoseLine::Header)
        } else {
            Err(invalid(format!(
                "header {line:?}: expected t,x,y,yaw or t,x,y,yaw,v"
            )))
        };
    }
    let mut values = [0.0; 5];
    for (index, field) in fields.iter().enumerate().take(values.len()) {
        values[index] = field.parse::<f64>().map_err(|_| {
            invalid(format!(
                "field {} ({}) = {:?} is not a number",
                index + 1,
                ["t", "x", "y", "yaw", "v"][index],
                field
            ))
        })?;
    }
    let count = fields.len();
    if !(4..=5).contains(&count) {
        return Err(invalid(format!(
            "{count} fields; expected t,x,y,yaw or t,x,y,yaw,v"
        )));
    }
    let [t, x, y, yaw, v] = values;
    Ok(PoseLine::Pose(Measurement {
        t,
        pose: Pose::new(x, y, yaw),
        speed: (count == 5).then_some(v),
    }))
}

/// Parses one line `t,x,y,yaw[,v]` of a pose stream (`number` from 1, for the error); `None`
/// for a blank line, a `#` comment, or a header when `header_allowed` (before any pose).
///
/// Fields are split and unquoted as the data-set reader ([`crate::dataset_csv`]) does: a
/// field may be quoted (`"t","x",...`, `"0.1"`), and spaces around a field are ignored. Line
/// 1 may open with a UTF-8 byte-order mark.
///
/// # Errors
/// [`TrackingError::PoseLine`] naming the line for a wrong number of fields or a field that
/// is not a number, a header other than `t,x,y,yaw[,v]`, or a byte-order mark past line 1.
pub fn parse_pose_line(
    line: &str,
    number: usize,
    header_allowed: bool,
) -> Result<Option<Measurement>, TrackingError> {
    Ok(match classify_pose_line(line, number, header_allowed)? {
        PoseLine::Pose(measurement) => Some(measurement),
        PoseLine::Skipped | PoseLine::Header => None,
    })
}

/// Opens a pose file for [`run_pose_stream`].
///
/// # Errors
/// [`TrackingError::Io`] naming the path when it cannot be opened or is a directory. A
/// directory opens on Unix and fails only at the first read, after the command header is
/// written, and without the path: it is refused here, before anything is written.
pub fn open_pose_file(path: &Path) -> Result<std::io::BufReader<std::fs::File>, TrackingError> {
    let io = |source: std::io::Error| TrackingError::Io {
        path: path.to_owned(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    if file.metadata().map_err(io)?.is_dir() {
        return Err(io(std::io::Error::new(
            std::io::ErrorKind::IsADirectory,
            "is a directory, not a pose file",
        )));
    }
    Ok(std::io::BufReader::new(file))
}

/// The `status` field of a command line: `started`, `computed`, `computed;missed=N`,
/// `computed;late=S` (or `computed;missed=N;late=S`), `holding` or `restarted;gap=N`,
/// followed by `;fallback=KIND`
/// (`stored_plan`, `local_law`, `held_command`) when the controller fell back.
pub fn status_text(output: &LiveOutput) -> impl std::fmt::Display + '_ {
    struct Status<'a>(&'a LiveOutput);
    impl std::fmt::Display for Status<'_> {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            match self.0.status {
                LiveStatus::Started => f.write_str("started")?,
                LiveStatus::Computed { missed, late } => {
                    f.write_str("computed")?;
                    if missed > 0 {
                        write!(f, ";missed={missed}")?;
                    }
                    if late > 0.0 {
                        write!(f, ";late={late:.4}")?;
                    }
                }
                LiveStatus::Holding => f.write_str("holding")?,
                LiveStatus::Restarted {
                    cause: RestartCause::Gap { steps },
                } => write!(f, "restarted;gap={steps}")?,
            }
            match &self.0.fallback {
                None => Ok(()),
                Some(Fallback::StoredPlan { .. }) => f.write_str(";fallback=stored_plan"),
                Some(Fallback::LocalLaw { .. }) => f.write_str(";fallback=local_law"),
                Some(Fallback::HeldCommand { .. }) => f.write_str(";fallback=held_command"),
            }
        }
    }
    Status(output)
}

/// A robot node's loop over text: reads `t,x,y,yaw[,v]` lines from `input` (an optional
/// header, blank lines and `#` comments skipped; fields read as [`parse_pose_line`] reads
/// them), steps `controller` with each, and writes
/// `t,v,delta,status` (after a header line) to `output`, flushed line by line.
///
/// # Errors
/// [`TrackingError::PoseLine`] naming the first bad line (malformed, non-finite, a stamp
/// that repeats or goes back); the commands of the lines before it are written.
/// [`TrackingError::PoseStream`] when reading or writing fails.
/// [`TrackingError::NoPoses`] when the stream ends without a pose (an empty file is a
/// mistake to name, not a run of no steps).
pub fn run_pose_stream(
    controller: &mut LiveController,
    mut input: impl std::io::BufRead,
    mut output: impl std::io::Write,
) -> Result<StreamSummary, TrackingError> {
    let mut summary = StreamSummary::default();
    writeln!(output, "t,v,delta,status").map_err(TrackingError::PoseStream)?;
    let mut line = String::new();
    let mut number = 0;
    let mut header_seen = false;
    loop {
        line.clear();
        if input
            .read_line(&mut line)
            .map_err(TrackingError::PoseStream)?
            == 0
        {
            break;
        }
        number += 1;
        let header_allowed = summary.poses == 0 && !header_seen;
        let measurement = match classify_pose_line(&line, number, header_allowed)? {
            PoseLine::Pose(measurement) => measurement,
            PoseLine::Header => {
                header_seen = true;
                continue;
            }
            PoseLine::Skipped => continue,
        };
        let result = controller
            .step(&measurement)
            .map_err(|error| TrackingError::PoseLine {
                line: number,
                reason: error.to_string(),
            })?;
        summary.poses += 1;
        match result.status {
            LiveStatus::Holding => summary.holding += 1,
            LiveStatus::Restarted { .. } => {
                summary.restarts += 1;
                summary.computed += 1;
            }
            LiveStatus::Computed { missed, late } => {
                summary.computed += 1;
                summary.missed += missed;
                summary.late += usize::from(late > 0.0);
            }
            LiveStatus::Started => summary.computed += 1,
        }
        if result.fallback.is_some() {
            summary.fallbacks += 1;
        }
        writeln!(
            output,
            "{},{},{},{}",
            measurement.t,
            result.command.v,
            result.command.delta,
            status_text(&result)
        )
        .and_then(|()| output.flush())
        .map_err(TrackingError::PoseStream)?;
    }
    if summary.poses == 0 {
        return Err(TrackingError::NoPoses { lines: number });
    }
    Ok(summary)
}
