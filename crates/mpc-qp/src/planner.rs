//! `LiftedMpc`: the condensed MPC of eqs. (32)-(36) on a lifted model, as a
//! [`tracking_core::Planner`].

use crate::config::{BetweenSolvesMode, CheckedWeights, DisturbanceResponse, MpcConfig};
use crate::dense::columns_times;
use crate::error::{MpcError, check_finite};
use crate::feedback::PlanFeedback;
use crate::prediction::Prediction;
use crate::qp::{
    ActiveSet, CondensedQp, QpInput, QpParameters, QpSolution, SolvePath, TerminalSet,
};
use faer::linalg::solvers::DenseSolveCore;
use faer::{Mat, MatRef, Side};
use std::sync::Arc;
use std::time::Instant;
use tracking_core::CoreError;
use tracking_core::{
    BetweenSolves, Command, DynError, InputBounds, InputTransform, LiftedModel, LiftedState,
    LinearInputConstraint, Plan, PlanRequest, PlanStatus, Planner, Pose, PoseFrame, SharedError,
    SolveMethod, unwrap_angle,
};

/// Output dimension the planner works with: the pose `(x, y, yaw)`.
const N_OUT: usize = 3;
/// Model-input dimension: the two entries of `u' = transform(v, delta)`.
const N_IN: usize = 2;

/// Condensed MPC on a lifted model (eqs. 32 to 36).
///
/// At each request it lifts the window (`z = psi(window)`), predicts
/// `Y = F z + Theta U + D` over the requested horizon `N` (eq. 32, `D` the disturbance offsets
/// `i d`), and minimises the cost of eq. (33) in model-input space `u' = transform(u)` under the
/// magnitude and rate bounds and the terminal set `||y_e(N)||_P <= lambda` of eq. (36), softened
/// by a penalised slack. The returned commands are physical (after the inverse transform and
/// clamped into the bounds); the predictions are in the world frame.
///
/// `F` and `Theta` are built once at the longest horizon (a shorter horizon uses their leading
/// blocks); the QP of each horizon `1..=max_horizon` (Hessian, Cholesky factor, clarabel solver)
/// is built with the planner, so that no solve pays for it (APET-MPC's first solve at a new
/// horizon would otherwise cost a build).
///
/// Warm start: with each successful plan the planner stores the solve's active rows by step
/// ([`crate::ActiveSet`]); told by [`Planner::warm_start`] how many steps have passed since, it
/// starts the next solve, at whatever horizon, from that set shifted by those steps.
///
/// Between solves ([`Planner::between_solves`], with [`MpcConfig::between_solves`] =
/// [`BetweenSolvesMode::Feedback`]): the stored plan's command `u*(i)` at step `i` after the
/// solve becomes `u*(i) + K_(N-i) (z - z*_i) + K^u_(N-i) (u'(i-1) - u*(i-1))` in the model
/// input, mapped back to `(v, delta)`: `z` the lift of the current window (or the state
/// estimate) moved into the plan's frame ([`LiftedModel::frame_map`]), `z*_i` the plan's
/// predicted lifted state, `K` the first-move gains of the unconstrained problem of the
/// remaining horizon `N - i`, precomputed per horizon when the planner is built. Without
/// active constraints that is the first move of a fresh solve of the plan's remaining
/// problem from the current state (module `feedback` gives the reasons); where the plan has
/// an active input or rate row at step `i` or later, the stored command is applied as it is
/// ([`BetweenSolvesMode::FeedbackAlways`] corrects there too). A model that lifts in a pose
/// frame but has no frame map gets no feedback.
///
/// A request with a [`tracking_core::StateEstimate`] is planned from the estimated lifted
/// state and pose instead of the lift of the window, with the estimate's disturbance
/// response added to the free response.
///
/// Frames: when the model lifts into the frame of the current pose (`LiftedState::frame` is
/// `Some(origin)`), the reference poses are moved into that frame with [`Pose::to_frame`] and the
/// disturbance is rotated into it; predictions are moved back. Reference yaw is shifted by a
/// multiple of `2 pi` to be continuous with the current yaw, so that yaw errors are effectively
/// wrapped to `(-pi, pi]`.
pub struct LiftedMpc {
    model: Arc<dyn LiftedModel>,
    config: MpcConfig,
    transform: InputTransform,
    prediction: Prediction,
    weights: CheckedWeights,
    /// The same weights as fixed-size arrays, for the plan's cost.
    cost_weights: CostWeights,
    terminal: Option<TerminalSet>,
    magnitude: Vec<LinearInputConstraint>,
    rate_bounds: [Option<f64>; N_IN],
    problems: Vec<Option<CondensedQp>>,
    /// Active rows of the last successful solve, by step.
    stored_active: Option<ActiveSet>,
    /// Steps since the stored plan, told by [`Planner::warm_start`] for the next solve.
    pending_warm_start: Option<Option<usize>>,
    /// `F` of the longest horizon, `n_out N x n_lift` by columns (a horizon `n` uses the
    /// first `n_out n` entries of each): [`columns_times`] forms `F z` with eight rows'
    /// sums in registers at once, each in the order of a sequential dot product.
    free_map: Vec<f64>,
    /// `Theta` of the longest horizon, `n_out N x m N` by columns, the same way.
    theta_columns: Vec<f64>,
    /// With [`DisturbanceResponse::Lifted`]: `G_i = sum_{j < i} C A^j B_d`, `i = 1..=N` of the
    /// longest horizon, row-major `n_out N x n_out`, the free response's disturbance part being
    /// `G d`; `None`: the ramp `i d`.
    drift_response: Option<Vec<f64>>,
    /// Buffers of one solve, sized for the longest horizon when the planner is built, so
    /// that a solve allocates nothing.
    work: Prepared,
    solution: QpSolution,
    shifted_active: ActiveSet,
    /// With `interior_point_fallback` off: the free rows a solve stopped at (its iteration
    /// limit) and the steps since the stored plan then (`None`: no plan in force). The next
    /// attempt starts from them, shifted by the steps between the two, so that a run of
    /// stopped solves carries its work on instead of starting each from the stored set or
    /// from nothing again.
    stopped_active: ActiveSet,
    stopped_elapsed: Option<Option<usize>>,
    /// The feedback between solves, when configured.
    feedback: Option<PlanFeedback>,
    /// Told of every solve when set ([`LiftedMpc::set_recorder`]; only the fixture generator
    /// sets one): with none, a solve pays one branch for it.
    recorder: Option<Box<dyn SolveRecorder>>,
    /// The rows the last warm start gave the solver, filled only for the recorder.
    recorded_guess: Vec<usize>,
    /// The last error [`Planner::plan_into`] handed out, given again for the same error.
    last_error: Option<SharedError>,
}

/// One solve of a [`LiftedMpc`] as its QP saw it, handed to a [`SolveRecorder`]: enough to
/// rebuild the QP ([`CondensedQp::new`] of `parameters`) and solve it again from the same start.
pub struct SolveRecord<'a> {
    /// The horizon `N` of the solve.
    pub horizon: usize,
    /// The QP of that horizon (`Theta` its block Toeplitz prediction matrix).
    pub parameters: QpParameters<'a>,
    /// The rows (numbered as in [`crate::ConstraintLayout`], in the order given) the planner's
    /// warm start gave the solver ([`CondensedQp::set_active_set_guess`] with them starts the
    /// same solve); `None` when no [`Planner::warm_start`] preceded the solve and the problem
    /// used its own step-to-step warm start.
    pub guess: Option<&'a [usize]>,
    /// The solve's input.
    pub input: QpInput<'a>,
    /// What the solve gave.
    pub solution: &'a QpSolution,
}

/// Told of every solve of the [`LiftedMpc`] it is set on ([`LiftedMpc::set_recorder`]), after
/// the QP is solved and before the plan is formed: how `cargo xtask fixtures` captures the
/// QPs of a closed-loop run. It only reads.
pub trait SolveRecorder: Send {
    /// One solve.
    fn record(&mut self, solve: &SolveRecord<'_>);
}

impl std::fmt::Debug for LiftedMpc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiftedMpc")
            .field("config", &self.config)
            .field("transform", &self.transform)
            .field("built_horizons", &self.built_horizons())
            .finish_non_exhaustive()
    }
}

/// One step of the planner's work, before the solve.
#[derive(Default)]
struct Prepared {
    horizon: usize,
    frame: Option<Pose>,
    current: Pose,
    references: Vec<Pose>,
    free_response: Vec<f64>,
    reference_outputs: Vec<f64>,
    reference_inputs: Vec<f64>,
    previous_input: [f64; N_IN],
    previous_command: Command,
    /// The predicted outputs of the solution, `n_out N`.
    outputs: Vec<f64>,
    /// The lifted window.
    lifted: LiftedState,
    /// The lifted state the solve started from (the lift's or the estimate's).
    initial: Vec<f64>,
    /// The free response's disturbance part `D` (`i d` plus the estimate's offsets), `n_out N`.
    offsets: Vec<f64>,
}

impl LiftedMpc {
    /// Builds the planner for `model` with `config`.
    ///
    /// # Errors
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) when the model's output dimension is not 3, its input dimension
    /// not 2, or its matrices are inconsistent; [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for non-finite model
    /// entries; [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter)
    /// for a sample time that is not positive and finite; the errors of
    /// [`MpcConfig::validate`].
    pub fn new(model: Arc<dyn LiftedModel>, config: MpcConfig) -> Result<Self, MpcError> {
        if model.c().nrows() != N_OUT {
            return Err(MpcError::Core(CoreError::Dimension {
                what: "model output dimension (rows of C)",
                expected: N_OUT,
                got: model.c().nrows(),
            }));
        }
        if model.b().ncols() != N_IN {
            return Err(MpcError::Core(CoreError::Dimension {
                what: "model input dimension (columns of B)",
                expected: N_IN,
                got: model.b().ncols(),
            }));
        }
        // The planner's steps are the model's: a model without a real sample time is broken
        // even when its matrices are finite.
        let sample_time = model.sample_time();
        if !(sample_time.is_finite() && sample_time > 0.0) {
            return Err(MpcError::Core(CoreError::InvalidParameter {
                name: "model sample time",
                value: sample_time,
                reason: "must be positive and finite",
            }));
        }
        let weights = config.checked(N_OUT, N_IN)?;
        let transform = model.input_transform();
        let nominal_input = transform.forward(config.nominal_command);
        let prediction = Prediction::new(
            model.a(),
            model.b(),
            model.c(),
            model.bilinear(),
            &nominal_input,
            config.max_horizon,
        )?;
        let terminal = match config.terminal_radius {
            Some(radius) => {
                let llt =
                    weights
                        .p
                        .llt(Side::Lower)
                        .map_err(|_| MpcError::NotPositiveDefinite {
                            what: "terminal_weight P",
                            required: "definite",
                            min_eigenvalue: f64::NAN,
                        })?;
                Some(TerminalSet {
                    factor_transpose: llt.L().transpose().to_owned(),
                    radius,
                })
            }
            None => None,
        };
        let magnitude = transform.magnitude_constraints(&config.bounds);
        let rate_bounds = transform.rate_bounds(&config.bounds, config.nominal_command.v);
        let problems = (0..config.max_horizon).map(|_| None).collect();
        let longest = config.max_horizon;
        let (f, theta) = (prediction.free_response(longest), prediction.theta(longest));
        let column_major = |m: faer::MatRef<'_, f64>| -> Vec<f64> {
            (0..m.ncols())
                .flat_map(|c| (0..m.nrows()).map(move |r| m[(r, c)]))
                .collect()
        };
        let free_map = column_major(f);
        let theta_columns = column_major(theta);
        let drift_response = match config.disturbance_response {
            DisturbanceResponse::Ramp => None,
            DisturbanceResponse::Lifted => Some(lifted_drift_response(&*model, f)?),
        };
        let work = Prepared {
            references: Vec::with_capacity(longest + 1),
            free_response: Vec::with_capacity(N_OUT * longest),
            reference_outputs: Vec::with_capacity(N_OUT * longest),
            reference_inputs: Vec::with_capacity(N_IN * longest),
            outputs: Vec::with_capacity(N_OUT * longest),
            initial: Vec::with_capacity(model.a().nrows()),
            offsets: Vec::with_capacity(N_OUT * longest),
            ..Prepared::default()
        };
        let mut solution = QpSolution::empty();
        solution.inputs.reserve(N_IN * longest);
        let mut planner = Self {
            model,
            config,
            transform,
            prediction,
            cost_weights: CostWeights::new(&weights),
            weights,
            terminal,
            magnitude,
            rate_bounds,
            problems,
            stored_active: None,
            pending_warm_start: None,
            free_map,
            theta_columns,
            drift_response,
            work,
            solution,
            shifted_active: ActiveSet::default(),
            stopped_active: ActiveSet::default(),
            stopped_elapsed: None,
            feedback: None,
            recorder: None,
            recorded_guess: Vec::new(),
            last_error: None,
        };
        let mut rows = 0;
        for horizon in 1..=planner.config.max_horizon {
            let layout = planner.problem(horizon)?.layout();
            let end = layout
                .terminal
                .as_ref()
                .map_or(layout.rate.end + 1, |range| range.end);
            rows = rows.max(end);
        }
        // Room for every row's dual and slack, and every active row, at any horizon.
        planner.solution.duals.reserve(rows);
        planner.solution.primal_slacks.reserve(rows);
        planner.shifted_active.constraints.reserve(rows);
        planner.stopped_active.constraints.reserve(rows);
        planner.stored_active = Some(ActiveSet {
            constraints: Vec::with_capacity(rows),
            horizon: 0,
        });
        if planner.config.between_solves != BetweenSolvesMode::OpenLoop {
            let hessians: Vec<_> = planner
                .problems
                .iter()
                .flatten()
                .map(CondensedQp::hessian)
                .collect();
            planner.feedback = Some(PlanFeedback::new(
                &*planner.model,
                &nominal_input,
                &planner.prediction,
                &planner.weights,
                &hessians,
                planner.config.between_solves == BetweenSolvesMode::FeedbackAlways,
            )?);
        }
        Ok(planner)
    }

    /// Sets the recorder told of every later solve ([`SolveRecorder`]), replacing any earlier
    /// one. A recorder allocates what it keeps; the planner's own buffers stay as they are.
    pub fn set_recorder(&mut self, recorder: Box<dyn SolveRecorder>) {
        self.recorder = Some(recorder);
    }

    /// The configuration the planner was built with.
    pub fn config(&self) -> &MpcConfig {
        &self.config
    }

    /// The model's input transform (the QP works in `u' = transform(u)`).
    pub fn input_transform(&self) -> InputTransform {
        self.transform
    }

    /// Number of past samples the model needs in a window.
    pub fn history(&self) -> usize {
        self.model.history()
    }

    /// The prediction matrices `F`, `Theta` of eq. (32) at the longest horizon.
    pub fn prediction(&self) -> &Prediction {
        &self.prediction
    }

    /// Horizons whose QP has been built so far.
    pub fn built_horizons(&self) -> Vec<usize> {
        (1..=self.problems.len())
            .filter(|&n| self.problems[n - 1].is_some())
            .collect()
    }

    /// The QP of `horizon` (built with the planner; rebuilt here only if missing).
    ///
    /// # Errors
    /// [`MpcError::HorizonOutOfRange`], or the errors of [`CondensedQp::new`].
    pub fn problem(&mut self, horizon: usize) -> Result<&mut CondensedQp, MpcError> {
        if horizon == 0 || horizon > self.config.max_horizon {
            return Err(MpcError::HorizonOutOfRange {
                horizon,
                max_horizon: self.config.max_horizon,
            });
        }
        if self.problems[horizon - 1].is_none() {
            let problem = CondensedQp::new(&self.parameters(horizon))?;
            self.problems[horizon - 1] = Some(problem);
        }
        match &mut self.problems[horizon - 1] {
            Some(problem) => Ok(problem),
            None => Err(MpcError::HorizonOutOfRange {
                horizon,
                max_horizon: self.config.max_horizon,
            }),
        }
    }

    /// Solves `request`, returning the crate's typed error (the [`Planner`] impl boxes it).
    ///
    /// # Errors
    /// [`MpcError::HorizonOutOfRange`], [`MpcError::ReferenceTooShort`], [`CoreError::Dimension`](tracking_core::CoreError::Dimension)
    /// or [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for a bad request; [`MpcError::Lift`] when the model cannot
    /// lift the window; the solver errors of [`CondensedQp::solve_with_solver`].
    pub fn solve(&mut self, request: &PlanRequest<'_>) -> Result<Plan, MpcError> {
        let mut plan = Plan {
            commands: Vec::new(),
            predicted: Vec::new(),
            cost: 0.0,
            status: tracking_core::PlanStatus::Solved,
            method: tracking_core::SolveMethod::Direct,
            solve_time: std::time::Duration::ZERO,
        };
        self.solve_into(request, &mut plan)?;
        Ok(plan)
    }

    /// [`LiftedMpc::solve`] into `plan`, reusing its vectors and the planner's own buffers:
    /// after the planner is built nothing is allocated on the fast path and the active-set
    /// path (clarabel, the last resort, may allocate).
    ///
    /// # Errors
    /// As [`LiftedMpc::solve`].
    pub fn solve_into(
        &mut self,
        request: &PlanRequest<'_>,
        plan: &mut Plan,
    ) -> Result<(), MpcError> {
        let mut prepared = std::mem::take(&mut self.work);
        let outcome = self.solve_prepared(request, &mut prepared, plan);
        self.work = prepared;
        outcome
    }

    fn solve_prepared(
        &mut self,
        request: &PlanRequest<'_>,
        prepared: &mut Prepared,
        plan: &mut Plan,
    ) -> Result<(), MpcError> {
        self.prepare(request, prepared)?;
        let horizon = prepared.horizon;
        let input = QpInput {
            free_response: &prepared.free_response,
            reference_outputs: &prepared.reference_outputs,
            reference_inputs: &prepared.reference_inputs,
            previous_input: &prepared.previous_input,
        };
        let pending = self.pending_warm_start.take();
        let mut shifted = std::mem::take(&mut self.shifted_active);
        let mut solution = std::mem::replace(&mut self.solution, QpSolution::empty());
        let mut stored = self.stored_active.take();
        let terminal_hard = self.config.terminal_hard;
        // A stopped attempt `since` steps ago, after the same stored plan or with none in
        // force (a controller with no plan then attempts at every step): go on from it.
        let stopped_since = match (pending, self.stopped_elapsed.take()) {
            (Some(Some(elapsed)), Some(Some(stopped))) if elapsed > stopped => {
                Some(elapsed - stopped)
            }
            (Some(None), Some(None)) => Some(1),
            _ => None,
        };
        let mut stopped = std::mem::take(&mut self.stopped_active);
        let problem = self.problem(horizon)?;
        // Whether the solve starts from `shifted` (for the recorder).
        let warm_started = match (pending, &stored, stopped_since) {
            (_, _, Some(since)) => {
                stopped.shifted_into(since, &mut shifted);
                problem.warm_start(&shifted);
                true
            }
            (Some(Some(elapsed)), Some(active), None) => {
                active.shifted_into(elapsed, &mut shifted);
                problem.warm_start(&shifted);
                true
            }
            // No plan in force (a new run): start from the unconstrained optimum, not from
            // whatever this horizon's problem remembers of an earlier run.
            (Some(None), _, None) => {
                shifted.constraints.clear();
                problem.warm_start(&shifted);
                true
            }
            // Called directly, not by a controller: the problem's own step-to-step warm start.
            _ => false,
        };
        let start = Instant::now();
        let solved = problem.solve_into(&input, &mut solution);
        let solve_time = start.elapsed();
        if let Err(error) = solved {
            if let (MpcError::ActiveSetStopped { .. }, Some(elapsed)) = (&error, pending) {
                problem.active_set_into(&mut stopped);
                self.stopped_elapsed = Some(elapsed);
            }
            self.stopped_active = stopped;
            self.stored_active = stored;
            self.shifted_active = shifted;
            self.solution = solution;
            return Err(error);
        }
        if self.recorder.is_some() {
            let guess = warm_started.then_some(&shifted);
            self.record(horizon, guess, &input, &solution);
        }
        let problem = self.problem(horizon)?;
        if terminal_hard && solution.status == PlanStatus::SolvedWithSlack {
            // The plan the controller keeps stays the one its stored active set belongs to.
            let status = format!(
                "TerminalSetOutOfReach (hard terminal constraint, slack {:.3e})",
                solution.slack
            );
            self.stopped_active = stopped;
            self.stored_active = stored;
            self.shifted_active = shifted;
            self.solution = solution;
            return Err(MpcError::Infeasible { status });
        }
        let active = stored.get_or_insert_with(ActiveSet::default);
        problem.active_set_into(active);
        // The last step with an active row: up to it the unconstrained gain is not the plan's
        // own law.
        let constrained_through = active.constraints.iter().map(|c| c.step).max();
        self.stopped_active = stopped;
        self.stored_active = stored;
        self.shifted_active = shifted;
        self.finish(prepared, &solution, solve_time, plan);
        if let Some(feedback) = self.feedback.as_mut() {
            feedback.remember(
                prepared.frame,
                &prepared.initial,
                &prepared.offsets,
                &solution.inputs,
                &plan.commands,
                constrained_through,
            );
        }
        self.solution = solution;
        Ok(())
    }

    /// `error` shared: the last one handed out again when it is the same error (a bounded
    /// solver stopping at its limit step after step allocates nothing), else a new one.
    fn shared_error(&mut self, error: MpcError) -> SharedError {
        let repeated = self
            .last_error
            .as_ref()
            .filter(|last| last.downcast_ref::<MpcError>() == Some(&error));
        if let Some(last) = repeated {
            return last.clone();
        }
        let shared = SharedError(Arc::new(error));
        self.last_error = Some(shared.clone());
        shared
    }

    /// The QP of `horizon` (`1..=max_horizon`) as [`CondensedQp::new`] takes it.
    fn parameters(&self, horizon: usize) -> QpParameters<'_> {
        QpParameters {
            theta: self.prediction.theta(horizon),
            n_out: N_OUT,
            n_in: N_IN,
            output_weight: self.weights.q.as_ref(),
            terminal_weight: self.weights.p.as_ref(),
            input_weight: self.weights.r.as_ref(),
            rate_weight: self.weights.rate.as_ref().map(Mat::as_ref),
            magnitude: &self.magnitude,
            rate_bounds: &self.rate_bounds,
            terminal: self.terminal.as_ref(),
            slack_penalty: self.config.slack_penalty,
            settings: self.config.solver,
        }
    }

    /// Tells the recorder of the solve at `horizon` that started from `guess` (the shifted
    /// stored set, or none for the problem's own warm start).
    fn record(
        &mut self,
        horizon: usize,
        guess: Option<&ActiveSet>,
        input: &QpInput<'_>,
        solution: &QpSolution,
    ) {
        let Some(mut recorder) = self.recorder.take() else {
            return;
        };
        let mut rows = std::mem::take(&mut self.recorded_guess);
        rows.clear();
        if let (Some(active), Some(Some(problem))) = (guess, self.problems.get(horizon - 1)) {
            problem.warm_start_rows(active, &mut rows);
        }
        recorder.record(&SolveRecord {
            horizon,
            parameters: self.parameters(horizon),
            guess: guess.map(|_| rows.as_slice()),
            input: *input,
            solution,
        });
        self.recorded_guess = rows;
        self.recorder = Some(recorder);
    }

    /// The checks of a request: horizon, reference length, the window's shapes and values, the
    /// previous command and the disturbance. Returns the horizon, the current output and the
    /// disturbance (zero when none is given).
    fn checked_request(
        &self,
        request: &PlanRequest<'_>,
    ) -> Result<(usize, [f64; N_OUT], [f64; N_OUT]), MpcError> {
        let horizon = request.horizon;
        if horizon == 0 || horizon > self.config.max_horizon {
            return Err(MpcError::HorizonOutOfRange {
                horizon,
                max_horizon: self.config.max_horizon,
            });
        }
        if request.reference.len() < horizon + 1 {
            return Err(MpcError::ReferenceTooShort {
                needed: horizon + 1,
                got: request.reference.len(),
            });
        }
        let current = request
            .window
            .current()
            .ok_or(MpcError::Core(CoreError::Dimension {
                what: "window outputs",
                expected: self.model.history() + 1,
                got: 0,
            }))?;
        if current.len() != N_OUT {
            return Err(MpcError::Core(CoreError::Dimension {
                what: "current output",
                expected: N_OUT,
                got: current.len(),
            }));
        }
        // The index an error names is the sample's (which pose or command of the window, which
        // reference sample), not the component's within it.
        let at_sample = |what: &'static str, k: usize, values: &[f64]| {
            // The shared check's branch-free pass on the hot path; only its error is renamed.
            check_finite(what, values).map_err(|error| match error {
                CoreError::NonFinite { value, .. } => CoreError::NonFinite {
                    what,
                    index: k,
                    value,
                },
                other => other,
            })
        };
        for (k, output) in request.window.outputs.iter().enumerate() {
            at_sample("window output (index: the sample)", k, output)?;
        }
        for (k, input) in request.window.inputs.iter().enumerate() {
            at_sample("window input (index: the sample)", k, input)?;
        }
        let previous = request.previous_command;
        check_finite("previous command", &[previous.v, previous.delta])?;
        for (k, sample) in request.reference[..=horizon].iter().enumerate() {
            at_sample(
                "reference sample (index: the sample)",
                k,
                &[
                    sample.pose.x,
                    sample.pose.y,
                    sample.pose.yaw,
                    sample.command.v,
                    sample.command.delta,
                ],
            )?;
        }
        let disturbance = match request.disturbance {
            Some(d) => {
                if d.len() != N_OUT {
                    return Err(MpcError::Core(CoreError::Dimension {
                        what: "disturbance",
                        expected: N_OUT,
                        got: d.len(),
                    }));
                }
                check_finite("disturbance", d)?;
                [d[0], d[1], d[2]]
            }
            None => [0.0; N_OUT],
        };

        Ok((horizon, [current[0], current[1], current[2]], disturbance))
    }

    fn prepare(&self, request: &PlanRequest<'_>, prepared: &mut Prepared) -> Result<(), MpcError> {
        let (horizon, current, disturbance) = self.checked_request(request)?;
        // A state estimate replaces the lift of the raw window; its pose is the current one.
        let (lifted, offsets, estimated_pose): (&LiftedState, &[f64], Option<Pose>) =
            match &request.estimate {
                Some(estimate) => (
                    estimate.lifted,
                    estimate.output_offsets,
                    Some(estimate.pose),
                ),
                None => {
                    self.model
                        .lift_into(request.window, &mut prepared.lifted)
                        .map_err(|error| MpcError::Lift(error.into()))?;
                    (&prepared.lifted, &[][..], None)
                }
            };
        if !offsets.is_empty() && offsets.len() < N_OUT * horizon {
            return Err(MpcError::Core(CoreError::Dimension {
                what: "disturbance output offsets of the estimate",
                expected: N_OUT * horizon,
                got: offsets.len(),
            }));
        }
        check_finite("disturbance output offsets", offsets)?;
        let n_lift = self.prediction.free_response(1).ncols();
        if lifted.z.len() != n_lift {
            return Err(MpcError::Core(CoreError::Dimension {
                what: "lifted state",
                expected: n_lift,
                got: lifted.z.len(),
            }));
        }
        check_finite("lifted state", &lifted.z)?;
        prepared.initial.clear();
        prepared.initial.extend_from_slice(&lifted.z);

        let measured =
            estimated_pose.unwrap_or_else(|| Pose::new(current[0], current[1], current[2]));
        let current_pose = frame_references(
            lifted.frame,
            measured,
            &request.reference[..=horizon],
            &mut prepared.references,
        );
        let disturbance = match lifted.frame {
            Some(origin) => {
                let (dx, dy) = origin.rotate_into(disturbance[0], disturbance[1]);
                [dx, dy, disturbance[2]]
            }
            None => disturbance,
        };
        prepared.offsets.clear();
        let response = self.drift_response.as_deref();
        prepared.offsets.extend(
            (0..N_OUT * horizon).map(|r| disturbance_offset(r, disturbance, response, offsets)),
        );
        self.free_response_into(
            horizon,
            &lifted.z,
            &prepared.offsets,
            &mut prepared.free_response,
        );
        let references = &prepared.references;
        prepared.reference_outputs.clear();
        prepared
            .reference_outputs
            .extend(references[1..].iter().flat_map(|pose| pose.to_array()));
        prepared.reference_inputs.clear();
        prepared.reference_inputs.extend(
            request.reference[..horizon]
                .iter()
                .flat_map(|sample| self.transform.forward(sample.command)),
        );
        // Rate rows relative to a previous command outside the magnitude bounds could be
        // infeasible; the plant cannot have been given one by this planner anyway.
        let previous_command = self.config.bounds.clamp(request.previous_command);
        prepared.horizon = horizon;
        prepared.frame = lifted.frame;
        prepared.current = current_pose;
        prepared.previous_input = self.transform.forward(previous_command);
        prepared.previous_command = previous_command;
        Ok(())
    }

    /// `F z + D` over `horizon` steps into `out` (row-major `F` of the longest horizon; `D`
    /// the disturbance part, `n_out horizon` rows, formed once per solve by `prepare`).
    fn free_response_into(
        &self,
        horizon: usize,
        z: &[f64],
        disturbance_part: &[f64],
        out: &mut Vec<f64>,
    ) {
        let stride = N_OUT * self.config.max_horizon;
        out.clear();
        out.resize(N_OUT * horizon, 0.0);
        columns_times(&self.free_map, stride, z, out);
        for (value, offset) in out.iter_mut().zip(disturbance_part) {
            *value += offset;
        }
    }

    fn finish(
        &self,
        prepared: &mut Prepared,
        solution: &QpSolution,
        solve_time: std::time::Duration,
        plan: &mut Plan,
    ) {
        let stride = N_OUT * self.config.max_horizon;
        prepared.outputs.clear();
        prepared.outputs.resize(prepared.free_response.len(), 0.0);
        columns_times(
            &self.theta_columns,
            stride,
            &solution.inputs,
            &mut prepared.outputs,
        );
        for (output, free) in prepared.outputs.iter_mut().zip(&prepared.free_response) {
            *output += free;
        }
        let cost = self.cost(prepared, &prepared.outputs, &solution.inputs);
        plan.predicted.clear();
        let frame = prepared.frame.map(PoseFrame::new);
        plan.predicted
            .extend(prepared.outputs.chunks_exact(N_OUT).map(|y| {
                let pose = Pose::new(y[0], y[1], y[2]);
                match frame {
                    Some(frame) => frame.from_frame(pose),
                    None => pose,
                }
            }));
        let bounds = &self.config.bounds;
        let mut previous = prepared.previous_command;
        plan.commands.clear();
        plan.commands
            .extend(solution.inputs.chunks_exact(N_IN).map(|u| {
                let command = bounds.clamp_with_rate(self.transform.inverse(u), previous);
                previous = command;
                command
            }));
        plan.cost = cost;
        plan.status = solution.status;
        plan.method = match solution.path {
            SolvePath::Unconstrained => SolveMethod::Direct,
            SolvePath::ActiveSet { steps } => SolveMethod::ActiveSet { iterations: steps },
            SolvePath::InteriorPoint => SolveMethod::InteriorPoint {
                iterations: solution.iterations,
            },
        };
        plan.solve_time = solve_time;
    }

    /// Eq. (33) evaluated at the plan, plus the rate term when configured: the terminal
    /// slack's penalty is not part of it.
    fn cost(&self, prepared: &Prepared, outputs: &[f64], inputs: &[f64]) -> f64 {
        let horizon = prepared.horizon;
        let weights = &self.cost_weights;
        let first = prepared.current.to_array();
        let reference = prepared.references[0].to_array();
        let error: [f64; N_OUT] = std::array::from_fn(|k| first[k] - reference[k]);
        let mut cost = quadratic(&weights.q, &error);
        for i in 0..horizon {
            let weight = if i + 1 == horizon {
                &weights.p
            } else {
                &weights.q
            };
            let error: [f64; N_OUT] = std::array::from_fn(|k| {
                outputs[i * N_OUT + k] - prepared.reference_outputs[i * N_OUT + k]
            });
            cost += quadratic(weight, &error);
            let input_error: [f64; N_IN] = std::array::from_fn(|k| {
                inputs[i * N_IN + k] - prepared.reference_inputs[i * N_IN + k]
            });
            cost += quadratic(&weights.r, &input_error);
            if let Some(rate) = &weights.rate {
                let change: [f64; N_IN] = std::array::from_fn(|k| {
                    let before = if i == 0 {
                        prepared.previous_input[k]
                    } else {
                        inputs[(i - 1) * N_IN + k]
                    };
                    inputs[i * N_IN + k] - before
                });
                cost += quadratic(rate, &change);
            }
        }
        cost
    }
}

/// `Q`, `P`, `R` and the rate weight as arrays: the cost of a plan reads them at every step of
/// the horizon, without a matrix type's bounds checks.
#[derive(Debug, Clone)]
struct CostWeights {
    q: [[f64; N_OUT]; N_OUT],
    p: [[f64; N_OUT]; N_OUT],
    r: [[f64; N_IN]; N_IN],
    rate: Option<[[f64; N_IN]; N_IN]>,
}

impl CostWeights {
    fn new(weights: &CheckedWeights) -> Self {
        fn array<const N: usize>(weight: &Mat<f64>) -> [[f64; N]; N] {
            std::array::from_fn(|i| std::array::from_fn(|j| weight[(i, j)]))
        }
        Self {
            q: array(&weights.q),
            p: array(&weights.p),
            r: array(&weights.r),
            rate: weights.rate.as_ref().map(array),
        }
    }
}

/// `e' W e`, the products added row by row.
fn quadratic<const N: usize>(weight: &[[f64; N]; N], e: &[f64; N]) -> f64 {
    let mut sum = 0.0;
    for i in 0..N {
        for j in 0..N {
            sum += e[i] * weight[i][j] * e[j];
        }
    }
    sum
}

/// Row `r` of the free response's disturbance part: `i d` for the output of step `i`
/// (`i = r / n_out + 1`), or row `r` of `G d` with a lifted `response` `G` (row-major,
/// `n_out` columns), plus the estimate's offset of that row (0 past its end).
pub(crate) fn disturbance_offset(
    r: usize,
    disturbance: [f64; N_OUT],
    response: Option<&[f64]>,
    offsets: &[f64],
) -> f64 {
    let drift = match response {
        None => (r / N_OUT + 1) as f64 * disturbance[r % N_OUT],
        Some(response) => {
            let row = &response[N_OUT * r..N_OUT * (r + 1)];
            row.iter().zip(&disturbance).map(|(g, d)| g * d).sum()
        }
    };
    drift + offsets.get(r).copied().unwrap_or(0.0)
}

/// `G_i = sum_{j < i} C A^j B_d` for `i = 1..=N` (`free_map` is `F = [C A; ...; C A^N]`),
/// row-major `n_out N x n_out`. `B_d` enters a drift of the pose `(x, y, yaw)` into the
/// lifted state of a vehicle at the frame's origin (where a lift in the pose's frame puts
/// it): the coordinates `C` reads, through `C' (C C')^-1`, and for the yaw also the sine of
/// each heading `(cos, sin)` (at a yaw of 0 its derivative is 1, the cosine's 0), so that a
/// yaw drift turns the predicted direction of travel.
///
/// # Errors
/// [`CoreError::InvalidData`] when the model has no frame map (it does not lift in the
/// pose's frame) or `C C'` is singular.
fn lifted_drift_response(
    model: &dyn LiftedModel,
    free_map: MatRef<'_, f64>,
) -> Result<Vec<f64>, MpcError> {
    let invalid = |reason: String| {
        MpcError::Core(CoreError::InvalidData {
            what: "mpc.disturbance_response = \"lifted\"",
            reason,
        })
    };
    let frame_map = model
        .frame_map()
        .map_err(|error| invalid(format!("the model has no frame map: {error}")))?
        .ok_or_else(|| invalid("the model does not lift in the frame of the pose".to_owned()))?;
    let c = model.c();
    let gram = c * c.transpose();
    let gram_inverse = gram
        .llt(Side::Lower)
        .map_err(|_| invalid("C C' is singular".to_owned()))?
        .inverse();
    let mut injection: Mat<f64> = c.transpose() * gram_inverse.as_ref();
    for (sin, derivative) in frame_map.heading_yaw_derivatives_at_origin() {
        injection[(sin, 2)] += derivative;
    }
    let steps = free_map.nrows() / N_OUT;
    let mut response = vec![0.0; N_OUT * steps * N_OUT];
    // G_1 = C B_d, G_(i+1) = G_i + (C A^i) B_d.
    let mut sum: Mat<f64> = c * injection.as_ref();
    for i in 0..steps {
        for r in 0..N_OUT {
            for k in 0..N_OUT {
                response[N_OUT * (N_OUT * i + r) + k] = sum[(r, k)];
            }
        }
        if i + 1 < steps {
            let power = free_map.subrows(N_OUT * i, N_OUT);
            sum += power * injection.as_ref();
        }
    }
    Ok(response)
}

/// The reference poses moved into the lifting's frame (`frame`, when it has one) into
/// `references`, their yaw shifted by a multiple of `2 pi` to be continuous with the current
/// yaw; returns the current pose in that frame.
fn frame_references(
    frame: Option<Pose>,
    measured: Pose,
    reference: &[tracking_core::ReferenceSample],
    references: &mut Vec<Pose>,
) -> Pose {
    let frame = frame.map(PoseFrame::new);
    let into_frame = |pose: Pose| match frame {
        Some(frame) => frame.to_frame(pose),
        None => pose,
    };
    let current_pose = into_frame(measured);
    references.clear();
    references.extend(reference.iter().map(|sample| into_frame(sample.pose)));
    let yaw_shift = unwrap_angle(current_pose.yaw, references[0].yaw) - references[0].yaw;
    for pose in references.iter_mut() {
        pose.yaw += yaw_shift;
    }
    current_pose
}

impl Planner for LiftedMpc {
    fn max_horizon(&self) -> usize {
        self.config.max_horizon
    }

    fn bounds(&self) -> InputBounds {
        self.config.bounds
    }

    fn warm_start(&mut self, elapsed_steps: Option<usize>) {
        self.pending_warm_start = Some(elapsed_steps);
    }

    fn plan(&mut self, request: &PlanRequest<'_>) -> Result<Plan, DynError> {
        self.solve(request)
            .map_err(|error| Box::new(error) as DynError)
    }

    fn plan_into(&mut self, request: &PlanRequest<'_>, plan: &mut Plan) -> Result<(), SharedError> {
        match self.solve_into(request, plan) {
            Ok(()) => Ok(()),
            Err(error) => Err(self.shared_error(error)),
        }
    }

    fn between_solves(&mut self, request: &BetweenSolves<'_>) -> Option<Command> {
        let feedback = self.feedback.as_mut()?;
        feedback.command(
            &*self.model,
            self.transform,
            &self.config.bounds,
            self.drift_response.as_deref(),
            request,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tracking_core::{FrameMap, MatrixModel, Window};

    /// The kinematic car linearised at the frame's origin with its heading as coordinates:
    /// `z = (x, y, yaw, cos, sin)`, `x+ = x + a cos`, `y+ = y + a sin` (`a = v dt`), the rest
    /// held; `C` reads the pose. `with_frame` gives it its frame map.
    const ADVANCE: f64 = 0.5;

    fn heading_model(with_frame: bool) -> MatrixModel {
        let mut a = Mat::<f64>::identity(5, 5);
        a[(0, 3)] = ADVANCE;
        a[(1, 4)] = ADVANCE;
        let mut b = Mat::<f64>::zeros(5, 2);
        b[(0, 0)] = 0.1;
        b[(2, 1)] = 0.1;
        let c = Mat::from_fn(3, 5, |i, j| if i == j { 1.0 } else { 0.0 });
        MatrixModel {
            frame_map: with_frame
                .then(|| FrameMap::unscaled_pose(5, Some((3, 4))).expect("frame map")),
            ..MatrixModel::linear(a, b, c, 0.1, |_window: Window<'_>| {
                Ok(LiftedState {
                    z: vec![0.0, 0.0, 0.0, 1.0, 0.0],
                    frame: None,
                })
            })
        }
    }

    /// A drift of the position per step adds up to `i d` after `i` steps; a yaw drift of `e`
    /// per step turns the heading by `i e` and so, by the kinematics, moves the path sideways
    /// by `a sum_{j < i} j e = a i (i - 1) / 2 e`: the closed forms against `G_i`.
    #[test]
    fn the_lifted_response_turns_a_yaw_drift_into_the_kinematic_sideways_drift() {
        let model = heading_model(true);
        let steps = 6;
        let prediction = Prediction::new(
            model.a(),
            model.b(),
            model.c(),
            model.bilinear(),
            &[0.0, 0.0],
            steps,
        )
        .unwrap();
        let response = lifted_drift_response(&model, prediction.free_response(steps)).unwrap();
        assert_eq!(response.len(), N_OUT * steps * N_OUT);
        for i in 1..=steps {
            let g = |r: usize, k: usize| response[N_OUT * (N_OUT * (i - 1) + r) + k];
            let step = i as f64;
            let expected = [
                [step, 0.0, 0.0],
                [0.0, step, ADVANCE * step * (step - 1.0) / 2.0],
                [0.0, 0.0, step],
            ];
            for (r, row) in expected.iter().enumerate() {
                for (k, value) in row.iter().enumerate() {
                    assert!(
                        (g(r, k) - value).abs() < 1e-12,
                        "G_{i}[{r}][{k}] = {}",
                        g(r, k)
                    );
                }
            }
        }
        // Row r of the disturbance part is row r of G d; the ramp is i d.
        let d = [0.01, -0.02, 0.003];
        let r = N_OUT * 3 + 1;
        let lifted = disturbance_offset(r, d, Some(&response), &[]);
        assert!((lifted - (4.0 * d[1] + ADVANCE * 6.0 * d[2])).abs() < 1e-15);
        assert_eq!(disturbance_offset(r, d, None, &[]), 4.0 * d[1]);
    }

    #[test]
    fn the_lifted_response_needs_a_frame_map() {
        let config = MpcConfig {
            disturbance_response: DisturbanceResponse::Lifted,
            max_horizon: 4,
            ..MpcConfig::default()
        };
        match LiftedMpc::new(Arc::new(heading_model(false)), config.clone()) {
            Err(MpcError::Core(CoreError::InvalidData { what, reason })) => {
                assert!(what.contains("disturbance_response"), "{what}");
                assert!(reason.contains("frame"), "{reason}");
            }
            other => panic!("expected the typed error, got {other:?}"),
        }
        assert!(LiftedMpc::new(Arc::new(heading_model(true)), config).is_ok());
    }
}
