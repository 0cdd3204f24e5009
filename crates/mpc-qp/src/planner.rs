//! `LiftedMpc`: the condensed MPC of eqs. (32)-(36) on a lifted model, as a
//! [`tracking_core::Planner`].

use crate::config::{CheckedWeights, MpcConfig};
use crate::error::{MpcError, check_finite};
use crate::prediction::Prediction;
use crate::qp::{ActiveSet, CondensedQp, QpInput, QpParameters, QpSolution, TerminalSet};
use faer::{Mat, Side};
use std::sync::Arc;
use std::time::Instant;
use tracking_core::CoreError;
use tracking_core::{
    Command, DynError, InputBounds, InputTransform, LiftedModel, LinearInputConstraint, Plan,
    PlanRequest, PlanStatus, Planner, Pose, unwrap_angle,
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
    terminal: Option<TerminalSet>,
    magnitude: Vec<LinearInputConstraint>,
    rate_bounds: [Option<f64>; N_IN],
    problems: Vec<Option<CondensedQp>>,
    /// Active rows of the last successful solve, by step.
    stored_active: Option<ActiveSet>,
    /// Steps since the stored plan, told by [`Planner::warm_start`] for the next solve.
    pending_warm_start: Option<Option<usize>>,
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
}

impl LiftedMpc {
    /// Builds the planner for `model` with `config`.
    ///
    /// # Errors
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) when the model's output dimension is not 3, its input dimension
    /// not 2, or its matrices are inconsistent; [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for non-finite model
    /// entries; the errors of [`MpcConfig::validate`].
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
        let mut planner = Self {
            model,
            config,
            transform,
            prediction,
            weights,
            terminal,
            magnitude,
            rate_bounds,
            problems,
            stored_active: None,
            pending_warm_start: None,
        };
        for horizon in 1..=planner.config.max_horizon {
            planner.problem(horizon)?;
        }
        Ok(planner)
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
        let slot = &mut self.problems[horizon - 1];
        if slot.is_none() {
            let parameters = QpParameters {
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
            };
            *slot = Some(CondensedQp::new(&parameters)?);
        }
        match slot {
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
        let prepared = self.prepare(request)?;
        let horizon = prepared.horizon;
        let input = QpInput {
            free_response: &prepared.free_response,
            reference_outputs: &prepared.reference_outputs,
            reference_inputs: &prepared.reference_inputs,
            previous_input: &prepared.previous_input,
        };
        let pending = self.pending_warm_start.take();
        let stored = self.stored_active.take();
        let terminal_hard = self.config.terminal_hard;
        let problem = self.problem(horizon)?;
        match (pending, &stored) {
            (Some(Some(elapsed)), Some(active)) => problem.warm_start(&active.shifted(elapsed)),
            // No plan in force (a new run): start from the unconstrained optimum, not from
            // whatever this horizon's problem remembers of an earlier run.
            (Some(None), _) => problem.warm_start(&ActiveSet::default()),
            // Called directly, not by a controller: the problem's own step-to-step warm start.
            _ => {}
        }
        let start = Instant::now();
        let solved = problem.solve(&input);
        let solve_time = start.elapsed();
        let solution = match solved {
            Ok(solution) => solution,
            Err(error) => {
                self.stored_active = stored;
                return Err(error);
            }
        };
        if terminal_hard && solution.status == PlanStatus::SolvedWithSlack {
            // The plan the controller keeps stays the one its stored active set belongs to.
            self.stored_active = stored;
            return Err(MpcError::Infeasible {
                status: format!(
                    "TerminalSetOutOfReach (hard terminal constraint, slack {:.3e})",
                    solution.slack
                ),
            });
        }
        self.stored_active = Some(problem.active_set());
        Ok(self.finish(&prepared, &solution, solve_time))
    }

    fn prepare(&self, request: &PlanRequest<'_>) -> Result<Prepared, MpcError> {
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
        for output in request.window.outputs {
            check_finite("window output", output)?;
        }
        for input in request.window.inputs {
            check_finite("window input", input)?;
        }
        let previous = request.previous_command;
        check_finite("previous command", &[previous.v, previous.delta])?;
        for sample in &request.reference[..=horizon] {
            check_finite(
                "reference sample",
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

        let lifted = self
            .model
            .lift(request.window)
            .map_err(|error| MpcError::Lift(error.to_string()))?;
        let n_lift = self.prediction.free_response(1).ncols();
        if lifted.z.len() != n_lift {
            return Err(MpcError::Core(CoreError::Dimension {
                what: "lifted state",
                expected: n_lift,
                got: lifted.z.len(),
            }));
        }
        check_finite("lifted state", &lifted.z)?;

        let measured = Pose::new(current[0], current[1], current[2]);
        let into_frame = |pose: Pose| match lifted.frame {
            Some(origin) => pose.to_frame(origin),
            None => pose,
        };
        let current_pose = into_frame(measured);
        let mut references: Vec<Pose> = request.reference[..=horizon]
            .iter()
            .map(|sample| into_frame(sample.pose))
            .collect();
        let yaw_shift = unwrap_angle(current_pose.yaw, references[0].yaw) - references[0].yaw;
        for pose in &mut references {
            pose.yaw += yaw_shift;
        }
        let disturbance = match lifted.frame {
            Some(origin) => {
                let (dx, dy) = origin.rotate_into(disturbance[0], disturbance[1]);
                [dx, dy, disturbance[2]]
            }
            None => disturbance,
        };

        let f = self.prediction.free_response(horizon);
        let mut free_response = vec![0.0; N_OUT * horizon];
        for r in 0..N_OUT * horizon {
            let mut sum = 0.0;
            for c in 0..n_lift {
                sum += f[(r, c)] * lifted.z[c];
            }
            let step = (r / N_OUT + 1) as f64;
            free_response[r] = sum + step * disturbance[r % N_OUT];
        }
        let reference_outputs = references[1..]
            .iter()
            .flat_map(|pose| pose.to_array())
            .collect();
        let reference_inputs = request.reference[..horizon]
            .iter()
            .flat_map(|sample| self.transform.forward(sample.command))
            .collect();
        // Rate rows relative to a previous command outside the magnitude bounds could be
        // infeasible; the plant cannot have been given one by this planner anyway.
        let previous_command = self.config.bounds.clamp(previous);
        Ok(Prepared {
            horizon,
            frame: lifted.frame,
            current: current_pose,
            references,
            free_response,
            reference_outputs,
            reference_inputs,
            previous_input: self.transform.forward(previous_command),
            previous_command,
        })
    }

    fn finish(
        &self,
        prepared: &Prepared,
        solution: &QpSolution,
        solve_time: std::time::Duration,
    ) -> Plan {
        let horizon = prepared.horizon;
        let theta = self.prediction.theta(horizon);
        let mut outputs = prepared.free_response.clone();
        for r in 0..N_OUT * horizon {
            let mut sum = 0.0;
            for c in 0..N_IN * horizon {
                sum += theta[(r, c)] * solution.inputs[c];
            }
            outputs[r] += sum;
        }
        let cost = self.cost(prepared, &outputs, &solution.inputs);
        let predicted = outputs
            .chunks_exact(N_OUT)
            .map(|y| {
                let pose = Pose::new(y[0], y[1], y[2]);
                match prepared.frame {
                    Some(origin) => pose.from_frame(origin),
                    None => pose,
                }
            })
            .collect();
        let bounds = &self.config.bounds;
        let mut previous = prepared.previous_command;
        let commands = solution
            .inputs
            .chunks_exact(N_IN)
            .map(|u| {
                let command = bounds.clamp_with_rate(self.transform.inverse(u), previous);
                previous = command;
                command
            })
            .collect();
        Plan {
            commands,
            predicted,
            cost,
            status: solution.status,
            iterations: solution.iterations,
            solve_time,
        }
    }

    /// Eq. (33) evaluated at the plan, plus the rate term when configured: the terminal
    /// slack's penalty is not part of it.
    fn cost(&self, prepared: &Prepared, outputs: &[f64], inputs: &[f64]) -> f64 {
        let horizon = prepared.horizon;
        let quadratic = |weight: &Mat<f64>, e: &[f64]| -> f64 {
            let n = e.len();
            let mut sum = 0.0;
            for i in 0..n {
                for j in 0..n {
                    sum += e[i] * weight[(i, j)] * e[j];
                }
            }
            sum
        };
        let first = prepared.current.to_array();
        let reference = prepared.references[0].to_array();
        let error: Vec<f64> = (0..N_OUT).map(|k| first[k] - reference[k]).collect();
        let mut cost = quadratic(&self.weights.q, &error);
        for i in 0..horizon {
            let weight = if i + 1 == horizon {
                &self.weights.p
            } else {
                &self.weights.q
            };
            let error: Vec<f64> = (0..N_OUT)
                .map(|k| outputs[i * N_OUT + k] - prepared.reference_outputs[i * N_OUT + k])
                .collect();
            cost += quadratic(weight, &error);
            let input_error: Vec<f64> = (0..N_IN)
                .map(|k| inputs[i * N_IN + k] - prepared.reference_inputs[i * N_IN + k])
                .collect();
            cost += quadratic(&self.weights.r, &input_error);
            if let Some(rate) = &self.weights.rate {
                let change: Vec<f64> = (0..N_IN)
                    .map(|k| {
                        let before = if i == 0 {
                            prepared.previous_input[k]
                        } else {
                            inputs[(i - 1) * N_IN + k]
                        };
                        inputs[i * N_IN + k] - before
                    })
                    .collect();
                cost += quadratic(rate, &change);
            }
        }
        cost
    }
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
}
