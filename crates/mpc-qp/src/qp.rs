//! The condensed quadratic program of eqs. (33) and (36) for one horizon: Hessian and its
//! Cholesky factor, the constraint rows, and a clarabel solver kept between steps and updated
//! in place.
//!
//! Math names (`H`, `G`, `Theta`, `L`) follow the module documentation of [`CondensedQp`].

use crate::active_set::{
    ActiveSetStop, DualActiveSet, LinearRow, StepProblem, implied_constraints,
};
use crate::config::{SlackPenalty, SolverSettings};
use crate::dense::{backward_solve, columns_times, forward_solve, transposed};
use crate::error::{MpcError, check_finite};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use faer::{Mat, MatRef, Side};
use std::ops::Range;
use tracking_core::CoreError;
use tracking_core::{LinearInputConstraint, PlanStatus};

/// The terminal set `||L'(y(k+N) - y_r(k+N))|| <= radius` of eq. (36), with `P = L L'`.
#[derive(Debug, Clone)]
pub struct TerminalSet {
    /// `L'`, `n_out x n_out`, the transposed Cholesky factor of the terminal weight `P`.
    pub factor_transpose: Mat<f64>,
    /// `lambda`, in units of `||.||_P`.
    pub radius: f64,
}

/// Everything that fixes a [`CondensedQp`] (all in model-input space `u'`).
#[derive(Debug, Clone, Copy)]
pub struct QpParameters<'a> {
    /// `Theta` of eq. (32) for this horizon, `n_out N x m N`.
    pub theta: MatRef<'a, f64>,
    /// Output dimension `n_out`.
    pub n_out: usize,
    /// Model-input dimension `m`.
    pub n_in: usize,
    /// `Q`, `n_out x n_out`, on `y_e(k+1..k+N-1)`.
    pub output_weight: MatRef<'a, f64>,
    /// `P`, `n_out x n_out`, on `y_e(k+N)`.
    pub terminal_weight: MatRef<'a, f64>,
    /// `R`, `m x m`, on `u'(k+i) - u'_r(k+i)`.
    pub input_weight: MatRef<'a, f64>,
    /// `S`, `m x m`, on `u'(k+i) - u'(k+i-1)`; `None` for no rate term.
    pub rate_weight: Option<MatRef<'a, f64>>,
    /// Linear constraints on each `u'(k+i)`.
    pub magnitude: &'a [LinearInputConstraint],
    /// Bound on `|u'_j(k+i) - u'_j(k+i-1)|` per input `j`, `u'(k-1)` the previous input.
    pub rate_bounds: &'a [Option<f64>],
    /// The terminal set, or `None`.
    pub terminal: Option<&'a TerminalSet>,
    /// Penalty of the terminal slack.
    pub slack_penalty: SlackPenalty,
    /// clarabel's tolerances and iteration limit.
    pub settings: SolverSettings,
}

/// [`QpParameters`] that own their data: a QP kept past the planner that made it (a captured
/// problem, a test's instance), [`OwnedQpParameters::as_parameters`] to build it again.
#[derive(Debug, Clone)]
pub struct OwnedQpParameters {
    /// See [`QpParameters::theta`].
    pub theta: Mat<f64>,
    /// See [`QpParameters::n_out`].
    pub n_out: usize,
    /// See [`QpParameters::n_in`].
    pub n_in: usize,
    /// See [`QpParameters::output_weight`].
    pub output_weight: Mat<f64>,
    /// See [`QpParameters::terminal_weight`].
    pub terminal_weight: Mat<f64>,
    /// See [`QpParameters::input_weight`].
    pub input_weight: Mat<f64>,
    /// See [`QpParameters::rate_weight`].
    pub rate_weight: Option<Mat<f64>>,
    /// See [`QpParameters::magnitude`].
    pub magnitude: Vec<LinearInputConstraint>,
    /// See [`QpParameters::rate_bounds`].
    pub rate_bounds: Vec<Option<f64>>,
    /// See [`QpParameters::terminal`].
    pub terminal: Option<TerminalSet>,
    /// See [`QpParameters::slack_penalty`].
    pub slack_penalty: SlackPenalty,
    /// See [`QpParameters::settings`].
    pub settings: SolverSettings,
}

impl QpParameters<'_> {
    /// A copy that owns its data.
    pub fn to_owned_parameters(&self) -> OwnedQpParameters {
        OwnedQpParameters {
            theta: self.theta.to_owned(),
            n_out: self.n_out,
            n_in: self.n_in,
            output_weight: self.output_weight.to_owned(),
            terminal_weight: self.terminal_weight.to_owned(),
            input_weight: self.input_weight.to_owned(),
            rate_weight: self.rate_weight.map(|s| s.to_owned()),
            magnitude: self.magnitude.to_vec(),
            rate_bounds: self.rate_bounds.to_vec(),
            terminal: self.terminal.cloned(),
            slack_penalty: self.slack_penalty,
            settings: self.settings,
        }
    }
}

impl OwnedQpParameters {
    /// The borrowed form [`CondensedQp::new`] takes.
    pub fn as_parameters(&self) -> QpParameters<'_> {
        QpParameters {
            theta: self.theta.as_ref(),
            n_out: self.n_out,
            n_in: self.n_in,
            output_weight: self.output_weight.as_ref(),
            terminal_weight: self.terminal_weight.as_ref(),
            input_weight: self.input_weight.as_ref(),
            rate_weight: self.rate_weight.as_ref().map(Mat::as_ref),
            magnitude: &self.magnitude,
            rate_bounds: &self.rate_bounds,
            terminal: self.terminal.as_ref(),
            slack_penalty: self.slack_penalty,
            settings: self.settings,
        }
    }
}

/// What changes from one control step to the next.
#[derive(Debug, Clone, Copy)]
pub struct QpInput<'a> {
    /// Free response `F z(k) + D`: the predicted outputs `y(k+1..k+N)` for `U = 0`, with the
    /// disturbance offsets included, `n_out N`.
    pub free_response: &'a [f64],
    /// Reference outputs `y_r(k+1..k+N)`, `n_out N`.
    pub reference_outputs: &'a [f64],
    /// Reference model inputs `u'_r(k..k+N-1)`, `m N`.
    pub reference_inputs: &'a [f64],
    /// The model input applied over the last step, `m`.
    pub previous_input: &'a [f64],
}

/// Row layout of the constraint matrix `A x + s = b`, `s` in `R+^l x SOC`, with
/// `x = [U; sigma]` (`sigma` the terminal slack, present only with a terminal set).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConstraintLayout {
    /// Magnitude rows: `c . u'(k+i) <= upper`, ordered by step, then constraint.
    pub magnitude: Range<usize>,
    /// Rate rows: for each step, for each bounded input, `+(u'_j(k+i) - u'_j(k+i-1)) <= r_j`
    /// then `-(...) <= r_j`.
    pub rate: Range<usize>,
    /// The row `-sigma <= 0`, with a terminal set.
    pub slack: Option<usize>,
    /// The second-order cone rows `(lambda + sigma, L'(y(k+N) - y_r(k+N)))`, with a terminal set.
    pub terminal: Option<Range<usize>>,
}

/// The outcome of one QP solve.
#[derive(Debug, Clone, PartialEq)]
pub struct QpSolution {
    /// The optimal model inputs `U = [u'(k); ...; u'(k+N-1)]`, `m N`.
    pub inputs: Vec<f64>,
    /// The terminal slack `sigma` (0 without a terminal set and on the fast path).
    pub slack: f64,
    /// How it was obtained.
    pub status: PlanStatus,
    /// Interior-point iterations (0 on the fast path and the active-set path).
    pub iterations: u32,
    /// The dual variable `z` in clarabel's convention (one per constraint row, see
    /// [`ConstraintLayout`]): clarabel's, or the multipliers of the active-set path; empty on
    /// the fast path.
    pub duals: Vec<f64>,
    /// The primal slack `s = b - A x`, same rows; empty on the fast path.
    pub primal_slacks: Vec<f64>,
    /// Which of the three paths produced the solution.
    pub path: SolvePath,
    /// Why the dual active-set solver gave way to clarabel (`None` unless
    /// [`SolvePath::InteriorPoint`] followed a failed active-set solve): the caller logs it.
    pub active_set_stop: Option<ActiveSetStop>,
}

impl QpSolution {
    /// An empty solution to pass to [`CondensedQp::solve_into`] (its vectors grow on the
    /// first solve and are reused after).
    pub fn empty() -> Self {
        Self {
            inputs: Vec::new(),
            slack: 0.0,
            status: PlanStatus::FastPath,
            iterations: 0,
            duals: Vec::new(),
            primal_slacks: Vec::new(),
            path: SolvePath::Unconstrained,
            active_set_stop: None,
        }
    }
}

/// How a [`QpSolution`] was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SolvePath {
    /// The unconstrained minimiser `-H^-1 g` satisfied every row (status `FastPath`).
    Unconstrained,
    /// The dual active-set solver (module `active_set`) reached a point that satisfies the KKT
    /// conditions of the full problem: primal feasibility of every row and of the terminal
    /// cone, non-negative multipliers, stationarity and complementarity. It is then the
    /// optimum by convexity.
    ActiveSet {
        /// Iterations (rows added, dropped or swapped, and the final one), at least 1.
        steps: u32,
    },
    /// clarabel's interior-point method.
    InteriorPoint,
}

/// The active constraints of a solve by step, independent of the horizon: what an
/// event-triggered controller stores with its plan to warm-start the next solve (see
/// [`CondensedQp::active_set`] and [`CondensedQp::warm_start`]).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ActiveSet {
    /// The active rows.
    pub constraints: Vec<ActiveConstraint>,
    /// The horizon of the solve the rows come from (0: not known, nothing is held by
    /// [`ActiveSet::shifted`]).
    pub horizon: usize,
}

/// One active row: which step of the horizon, and which of the step's rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ActiveConstraint {
    /// Step `i` of `u'(k+i)`.
    pub step: usize,
    /// The row within the step.
    pub row: StepRow,
}

/// A row within one step, numbered as in [`ConstraintLayout`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepRow {
    /// The `i`-th magnitude constraint.
    Magnitude(usize),
    /// The `i`-th rate row of the step (per bounded input, `+` then `-`).
    Rate(usize),
}

impl ActiveSet {
    /// The set `elapsed` steps later: rows of step `i` move to step `i - elapsed`, earlier
    /// ones are dropped (their inputs have been applied), and the rows of the last step
    /// (`horizon - 1`) are held over the `elapsed` steps the shift uncovers, the way a shifted
    /// plan holds its last input: a plan saturated to its end usually still is.
    pub fn shifted(&self, elapsed: usize) -> Self {
        let mut out = Self::default();
        self.shifted_into(elapsed, &mut out);
        out
    }

    /// [`ActiveSet::shifted`] into `out`, reusing its vector.
    pub fn shifted_into(&self, elapsed: usize, out: &mut Self) {
        out.constraints.clear();
        out.constraints.extend(
            self.constraints
                .iter()
                .filter(|c| c.step >= elapsed)
                .map(|c| ActiveConstraint {
                    step: c.step - elapsed,
                    row: c.row,
                }),
        );
        out.horizon = self.horizon;
        let Some(last) = self.horizon.checked_sub(1) else {
            return;
        };
        // Steps `last - elapsed + 1 ..= last` after the shift (all of them when the whole
        // horizon has elapsed).
        let first_held = (last + 1).saturating_sub(elapsed);
        for held in self.constraints.iter().filter(|c| c.step == last) {
            out.constraints
                .extend((first_held..=last).map(|step| ActiveConstraint { step, ..*held }));
        }
    }
}

/// The condensed QP of one horizon `N`:
///
/// `J(U) = sum_{i=1}^{N-1} ||y_e(k+i)||_Q^2 + ||y_e(k+N)||_P^2 + sum_{i=0}^{N-1} ||u_e(k+i)||_R^2
///  + sum_{i=0}^{N-1} ||u'(k+i) - u'(k+i-1)||_S^2 + c`
/// with `Y = Y_free + Theta U` (eqs. 32 and 33; the `i = 0` output term of eq. (33) does not
/// depend on `U`) is `U' H U + 2 g' U + c`, where
/// `H = Theta' Qbar Theta + Rbar + D' Sbar D` (`m N x m N`, built once),
/// `g = Theta' Qbar (Y_free - Y_r) - Rbar U_r - [S u'(k-1); 0]` (formed each step),
/// `Qbar = blkdiag(Q, ..., Q, P)` and `D` the first-difference operator.
///
/// clarabel solves for the deviation `x = U - U_r` from the reference inputs,
/// `min 1/2 x' (2H) x + 2 (g + H U_r)' x + linear sigma + quadratic sigma^2` under the rows of
/// [`ConstraintLayout`] (shifted by `U_r`): near the reference the objective is then close to 0
/// and clarabel's relative gap tolerance turns into an accurate solution rather than one
/// relative to the large constant `U_r' R U_r`. Duals and primal slacks are those of the
/// unshifted rows. The matrices `P` and `A` of clarabel never change; each step
/// updates `q` and `b` in place (presolve off, structural zeros kept), reusing the symbolic
/// factorisation.
///
/// Fast path: the unconstrained minimiser `U* = -H^-1 g` (Cholesky `H = L_H L_H'`, computed
/// once) is the solution whenever it satisfies every row; then clarabel is not called.
///
/// Active-set path: otherwise a dual active-set solver (module `active_set`, DAQP /
/// Goldfarb-Idnani style, the terminal cone and its slack treated exactly) starts from the
/// unconstrained optimum, or from a warm start (the previous solve's active rows shifted by one
/// step, or those given to [`CondensedQp::warm_start`]), and stops with the KKT certificate of
/// the full problem, using products `J H^-1 J'` precomputed from `L_H` and a factor of the
/// free rows updated by one column or one Givens sweep per iteration. It is complete: only its
/// iteration limit ([`SolverSettings::active_set_steps`]), rows that cannot all hold, or a
/// failed final check hand the problem to clarabel, and [`QpSolution::active_set_stop`] says
/// which. See [`SolvePath::ActiveSet`]. With [`SolverSettings::interior_point_fallback`] off,
/// such a stop is [`MpcError::ActiveSetStopped`] instead, and every solve is bounded by the
/// iteration limit.
///
/// # Example
///
/// The scalar system `y(k+1) = y(k) + u(k)` over two steps, from 0 towards 1 with unit weights:
/// `H = [[3, 1], [1, 2]]`, `g = -[2, 1]`, so `U* = [0.6, 0.2]`.
///
/// ```
/// use faer::Mat;
/// use mpc_qp::{CondensedQp, QpInput, QpParameters, SlackPenalty, SolverSettings};
/// use tracking_core::PlanStatus;
///
/// let theta = Mat::from_fn(2, 2, |i, j| if j <= i { 1.0 } else { 0.0 });
/// let one = Mat::from_fn(1, 1, |_, _| 1.0);
/// let mut qp = CondensedQp::new(&QpParameters {
///     theta: theta.as_ref(),
///     n_out: 1,
///     n_in: 1,
///     output_weight: one.as_ref(),
///     terminal_weight: one.as_ref(),
///     input_weight: one.as_ref(),
///     rate_weight: None,
///     magnitude: &[],
///     rate_bounds: &[None],
///     terminal: None,
///     slack_penalty: SlackPenalty::default(),
///     settings: SolverSettings::default(),
/// })?;
/// let solution = qp.solve(&QpInput {
///     free_response: &[0.0, 0.0],
///     reference_outputs: &[1.0, 1.0],
///     reference_inputs: &[0.0, 0.0],
///     previous_input: &[0.0],
/// })?;
/// assert_eq!(solution.status, PlanStatus::FastPath);
/// assert!((solution.inputs[0] - 0.6).abs() < 1e-12);
/// # Ok::<(), mpc_qp::MpcError>(())
/// ```
pub struct CondensedQp {
    horizon: usize,
    n_out: usize,
    n_in: usize,
    n_slack: usize,
    hessian: Mat<f64>,
    /// `H`, row-major `m N x m N` (clarabel's linear term `q = 2 (g + H U_r)`).
    hessian_rows: Vec<f64>,
    /// Rows of the warm-start guess, sized for every row (no allocation per solve).
    guess_rows: Vec<usize>,
    /// Lower Cholesky factor `L` of `H`, row-major `m N x m N`.
    cholesky: Vec<f64>,
    /// `L'`, row-major: the backward solve reads its rows.
    cholesky_upper: Vec<f64>,
    /// `G = Theta' Qbar` (`m N x n_out N`) by columns: column `r` at `r m N..(r + 1) m N`.
    gradient_map: Vec<f64>,
    input_weight: Vec<f64>,
    rate_weight: Option<Vec<f64>>,
    /// Per polyhedral row, its bound without the previous input (the rows themselves are the
    /// active-set solver's: [`DualActiveSet::row_value`]).
    row_upper: Vec<f64>,
    /// `(row, j, sign)` of the rows bounded by `upper + sign u'_j(k-1)` (step 0's rate rows).
    moving_rows: Vec<(usize, usize, f64)>,
    layout: ConstraintLayout,
    terminal: Option<TerminalData>,
    slack_penalty: SlackPenalty,
    solver: DefaultSolver<f64>,
    q: Vec<f64>,
    b: Vec<f64>,
    gradient: Vec<f64>,
    work: Vec<f64>,
    /// `U0 = -H^-1 g` of the current step.
    unconstrained: Vec<f64>,
    reference_inputs: Vec<f64>,
    /// `beta_r`: the right-hand side of each polyhedral row in `U` for the current step.
    row_bounds: Vec<f64>,
    /// Rows per step of the magnitude and the rate blocks, for [`ActiveSet`].
    magnitude_per_step: usize,
    rate_per_step: usize,
    active_set: DualActiveSet,
    active_set_steps: u32,
    /// [`SolverSettings::interior_point_fallback`].
    interior_point_fallback: bool,
}

#[derive(Debug, Clone)]
struct TerminalData {
    factor_transpose: Vec<f64>,
    /// `L' Theta_N`, the last block row of `Theta` mapped by `L'`, row-major `n_out x m N`.
    rows: Vec<f64>,
    radius: f64,
    /// `L'(Y_free,N - Y_r,N)` of the current step.
    offset: Vec<f64>,
}

impl std::fmt::Debug for CondensedQp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CondensedQp")
            .field("horizon", &self.horizon)
            .field("n_out", &self.n_out)
            .field("n_in", &self.n_in)
            .field("layout", &self.layout)
            .finish_non_exhaustive()
    }
}

impl CondensedQp {
    /// Builds the QP of one horizon: the Hessian and its Cholesky factor, the constraint rows,
    /// and a clarabel solver set up once with placeholder `q` and `b`.
    ///
    /// # Errors
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) for inconsistent shapes, [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for non-finite
    /// entries, [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter)
    /// for a bad terminal radius or rate bound and from [`SlackPenalty::validate`] and
    /// [`SolverSettings::validate`], [`MpcError::NotPositiveDefinite`] when `H` has no
    /// Cholesky factor, [`MpcError::SolverSetup`] when clarabel refuses the problem.
    pub fn new(parameters: &QpParameters<'_>) -> Result<Self, MpcError> {
        let horizon = check_parameters(parameters)?;
        let (n_out, n_in) = (parameters.n_out, parameters.n_in);
        let n_u = n_in * horizon;
        let (hessian, weighted_theta) = condensed_hessian(parameters, horizon)?;
        let cholesky = cholesky_factor(&hessian)?;
        let cholesky_upper = transposed(&cholesky, n_u);
        let n_y = n_out * horizon;
        // G = Theta' Qbar by columns: column r of G is row r of Qbar Theta.
        let mut gradient_map = vec![0.0; n_u * n_y];
        for r in 0..n_y {
            for i in 0..n_u {
                gradient_map[r * n_u + i] = weighted_theta[(r, i)];
            }
        }
        let PolyhedralRows {
            rows,
            magnitude,
            rate,
        } = polyhedral_rows(parameters, horizon)?;
        let terminal = terminal_data(parameters, horizon)?;
        let n_slack = usize::from(terminal.is_some());
        let slack_row = terminal.as_ref().map(|_| rows.len());
        let n_linear = rows.len() + n_slack;
        let terminal_rows = terminal.as_ref().map(|_| n_linear..n_linear + 1 + n_out);
        let layout = ConstraintLayout {
            magnitude,
            rate,
            slack: slack_row,
            terminal: terminal_rows,
        };
        let ClarabelParts { solver, q, b } =
            clarabel_solver(parameters, &hessian, &rows, &layout, terminal.as_ref(), n_u)?;
        let n_rate_per_step = 2 * parameters.rate_bounds.iter().flatten().count();
        let coefficients: Vec<&[f64]> = parameters
            .magnitude
            .iter()
            .map(|c| &c.coefficients[..])
            .collect();
        let uppers: Vec<f64> = parameters.magnitude.iter().map(|c| c.upper).collect();
        let active_set = DualActiveSet::new(
            (&cholesky, &cholesky_upper),
            n_u,
            &rows,
            terminal.as_ref().map_or(&[][..], |data| &data.rows[..]),
            (
                parameters.magnitude.len(),
                n_rate_per_step,
                layout.magnitude.end,
            ),
            &implied_constraints(&coefficients, &uppers),
        );
        let row_upper: Vec<f64> = rows.iter().map(|row| row.upper).collect();
        let to_row_major = |matrix: MatRef<'_, f64>| -> Vec<f64> {
            (0..n_in * n_in)
                .map(|k| matrix[(k / n_in, k % n_in)])
                .collect()
        };
        Ok(Self {
            horizon,
            n_out,
            n_in,
            n_slack,
            hessian_rows: (0..n_u * n_u)
                .map(|k| hessian[(k / n_u, k % n_u)])
                .collect(),
            guess_rows: Vec::with_capacity(rows.len()),
            hessian,
            cholesky,
            cholesky_upper,
            gradient_map,
            input_weight: to_row_major(parameters.input_weight),
            rate_weight: parameters.rate_weight.map(to_row_major),
            layout,
            terminal,
            slack_penalty: parameters.slack_penalty,
            solver,
            q,
            b,
            gradient: vec![0.0; n_u],
            work: vec![0.0; n_y],
            unconstrained: vec![0.0; n_u],
            reference_inputs: vec![0.0; n_u],
            row_bounds: row_upper.clone(),
            magnitude_per_step: parameters.magnitude.len(),
            rate_per_step: n_rate_per_step,
            active_set,
            active_set_steps: parameters.settings.active_set_steps,
            interior_point_fallback: parameters.settings.interior_point_fallback,
            row_upper,
            moving_rows: rows
                .iter()
                .enumerate()
                .filter_map(|(r, row)| row.previous.map(|(j, sign)| (r, j, sign)))
                .collect(),
        })
    }

    /// Horizon `N`.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// Number of decision inputs `m N` (the terminal slack excluded).
    pub fn input_count(&self) -> usize {
        self.n_in * self.horizon
    }

    /// The condensed Hessian `H` (`m N x m N`); the QP's quadratic term is `U' H U`.
    pub fn hessian(&self) -> MatRef<'_, f64> {
        self.hessian.as_ref()
    }

    /// Row layout of the constraints.
    pub fn layout(&self) -> &ConstraintLayout {
        &self.layout
    }

    /// Solves for `input`: the fast path when the unconstrained minimiser is feasible, else
    /// the dual active-set solver (warm-started, at most [`SolverSettings::active_set_steps`]
    /// iterations) when it certifies its point, else clarabel. All three return the same
    /// optimum (to clarabel's tolerance); [`QpSolution::path`] says which one ran and
    /// [`QpSolution::active_set_stop`] why the active-set solver gave way.
    ///
    /// # Errors
    /// See [`CondensedQp::solve_with_solver`]; [`MpcError::ActiveSetStopped`] instead of a
    /// clarabel solve when [`SolverSettings::interior_point_fallback`] is off.
    pub fn solve(&mut self, input: &QpInput<'_>) -> Result<QpSolution, MpcError> {
        let mut out = QpSolution::empty();
        self.solve_into(input, &mut out)?;
        Ok(out)
    }

    /// [`CondensedQp::solve`] into `out`, reusing its vectors: after the first solve at a
    /// horizon, the fast path and the active-set solver allocate nothing.
    ///
    /// # Errors
    /// See [`CondensedQp::solve`].
    pub fn solve_into(
        &mut self,
        input: &QpInput<'_>,
        out: &mut QpSolution,
    ) -> Result<(), MpcError> {
        self.update(input)?;
        self.unconstrained_minimiser();
        if self.unconstrained.iter().all(|v| v.is_finite()) && self.is_feasible(&self.unconstrained)
        {
            self.active_set.remember(&[]);
            out.inputs.clear();
            out.inputs.extend_from_slice(&self.unconstrained);
            out.slack = 0.0;
            out.status = PlanStatus::FastPath;
            out.iterations = 0;
            out.duals.clear();
            out.primal_slacks.clear();
            out.path = SolvePath::Unconstrained;
            out.active_set_stop = None;
            return Ok(());
        }
        match self.active_set_path_into(out) {
            Ok(()) => Ok(()),
            Err(stop) if !self.interior_point_fallback => {
                // The rows it stopped at are what [`CondensedQp::active_set`] reports: the
                // next attempt can go on from them.
                self.active_set.remember_free();
                Err(MpcError::ActiveSetStopped {
                    stop,
                    limit: self.active_set_steps,
                })
            }
            Err(stop) => {
                self.run_solver_into(out)?;
                out.active_set_stop = Some(stop);
                Ok(())
            }
        }
    }

    /// Sets the rows (numbered as in [`ConstraintLayout`]; the slack and cone rows are
    /// ignored, the cone is treated exactly) the next active-set solve starts from. By default
    /// it starts from the previous solve's active rows shifted by one step, or from the
    /// unconstrained optimum.
    pub fn set_active_set_guess(&mut self, rows: &[usize]) {
        self.active_set.set_guess(rows);
    }

    /// The rows active at the end of the last solve (the free rows of the active-set solver,
    /// or the rows where clarabel's multiplier exceeds its slack), by step: stored with a plan,
    /// [`ActiveSet::shifted`] by the steps elapsed and passed to [`CondensedQp::warm_start`] of
    /// the problem at the next solve's horizon.
    pub fn active_set(&self) -> ActiveSet {
        let mut out = ActiveSet::default();
        self.active_set_into(&mut out);
        out
    }

    /// [`CondensedQp::active_set`] into `out`, reusing its vector.
    pub fn active_set_into(&self, out: &mut ActiveSet) {
        out.horizon = self.horizon;
        out.constraints.clear();
        out.constraints
            .extend(self.active_set.last_active().iter().filter_map(|&r| {
                if r < self.layout.magnitude.end {
                    let per_step = self.magnitude_per_step.max(1);
                    Some(ActiveConstraint {
                        step: r / per_step,
                        row: StepRow::Magnitude(r % per_step),
                    })
                } else if r < self.layout.rate.end {
                    let per_step = self.rate_per_step.max(1);
                    let offset = r - self.layout.rate.start;
                    Some(ActiveConstraint {
                        step: offset / per_step,
                        row: StepRow::Rate(offset % per_step),
                    })
                } else {
                    None
                }
            }));
    }

    /// Starts the next active-set solve from `active` (steps at or beyond this horizon and
    /// rows this problem does not have are left out). A dual active-set method needs no
    /// primal point: the stored plan is not used, a wrong guess costs iterations, never the
    /// optimum.
    pub fn warm_start(&mut self, active: &ActiveSet) {
        let mut rows = std::mem::take(&mut self.guess_rows);
        rows.clear();
        self.warm_start_rows(active, &mut rows);
        self.active_set.set_guess(&rows);
        self.guess_rows = rows;
    }

    /// Appends to `rows` the rows (numbered as in [`ConstraintLayout`]) that
    /// [`CondensedQp::warm_start`] gives the solver for `active`, in its order:
    /// [`CondensedQp::set_active_set_guess`] with them starts the same solve.
    pub fn warm_start_rows(&self, active: &ActiveSet, rows: &mut Vec<usize>) {
        rows.extend(
            active
                .constraints
                .iter()
                .filter(|c| c.step < self.horizon)
                .filter_map(|c| match c.row {
                    StepRow::Magnitude(index) if index < self.magnitude_per_step => {
                        Some(c.step * self.magnitude_per_step + index)
                    }
                    StepRow::Rate(index) if index < self.rate_per_step => {
                        Some(self.layout.rate.start + c.step * self.rate_per_step + index)
                    }
                    _ => None,
                }),
        );
    }

    /// The active-set solver alone (no fast path, no clarabel), from the previous solve's
    /// active rows shifted by one step or the guess of [`CondensedQp::set_active_set_guess`]
    /// / [`CondensedQp::warm_start`]. The inner `Err` says why it stopped without a certified
    /// optimum.
    ///
    /// # Errors
    /// See [`CondensedQp::solve_with_solver`].
    pub fn solve_active_set(
        &mut self,
        input: &QpInput<'_>,
    ) -> Result<Result<QpSolution, ActiveSetStop>, MpcError> {
        self.update(input)?;
        self.unconstrained_minimiser();
        Ok(self.active_set_path())
    }

    fn active_set_path(&mut self) -> Result<QpSolution, ActiveSetStop> {
        let mut out = QpSolution::empty();
        self.active_set_path_into(&mut out)?;
        Ok(out)
    }

    fn active_set_path_into(&mut self, out: &mut QpSolution) -> Result<(), ActiveSetStop> {
        if !self.unconstrained.iter().all(|v| v.is_finite()) {
            return Err(ActiveSetStop::Uncertified);
        }
        let terminal = self
            .terminal
            .as_ref()
            .map(|data| (&data.rows[..], &data.offset[..], data.radius));
        let problem = StepProblem {
            unconstrained: &self.unconstrained,
            bounds: &self.row_bounds,
            terminal,
            penalty: (self.slack_penalty.linear, self.slack_penalty.quadratic),
            tolerance: 1e-9,
        };
        let outcome = self.active_set.solve(&problem, self.active_set_steps)?;
        let solver = &self.active_set;
        let inputs = solver.inputs();
        out.inputs.clear();
        out.inputs.extend_from_slice(inputs);
        out.duals.clear();
        out.duals.extend_from_slice(solver.row_duals());
        out.primal_slacks.clear();
        out.primal_slacks.extend(
            self.row_bounds
                .iter()
                .zip(solver.row_values())
                .map(|(bound, value)| bound - value),
        );
        if let Some(data) = &self.terminal {
            out.duals.push(outcome.slack_dual);
            out.duals.push(outcome.cone_scale);
            out.duals
                .extend(solver.cone_multiplier().iter().map(|v| -v));
            out.primal_slacks.push(outcome.slack);
            out.primal_slacks.push(data.radius + outcome.slack);
            out.primal_slacks.extend_from_slice(solver.cone_residual());
        }
        out.status = if outcome.slack > self.slack_penalty.tolerance {
            PlanStatus::SolvedWithSlack
        } else {
            PlanStatus::Solved
        };
        out.slack = outcome.slack;
        out.iterations = 0;
        out.path = SolvePath::ActiveSet {
            steps: outcome.iterations,
        };
        out.active_set_stop = None;
        Ok(())
    }

    /// The unconstrained minimiser `-H^-1 g` for `input`, and whether it satisfies every
    /// constraint (linear rows to `1e-9 max(1, |b|)`, the terminal cone exactly).
    ///
    /// # Errors
    /// See [`CondensedQp::solve_with_solver`].
    pub fn solve_unconstrained(
        &mut self,
        input: &QpInput<'_>,
    ) -> Result<(Vec<f64>, bool), MpcError> {
        self.update(input)?;
        self.unconstrained_minimiser();
        let feasible = self.is_feasible(&self.unconstrained);
        Ok((self.unconstrained.clone(), feasible))
    }

    /// Solves for `input` with clarabel, without trying the fast path.
    ///
    /// # Errors
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) or [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for a bad input;
    /// [`MpcError::SolverSetup`] if clarabel refuses the update; [`MpcError::Infeasible`] when
    /// clarabel reports infeasibility (its point is a certificate); [`MpcError::SolverFailed`]
    /// when it stops without a usable solution.
    pub fn solve_with_solver(&mut self, input: &QpInput<'_>) -> Result<QpSolution, MpcError> {
        self.update(input)?;
        self.run_solver()
    }

    /// Forms `g`, clarabel's `q` and `b`, and the terminal offset for `input`.
    fn update(&mut self, input: &QpInput<'_>) -> Result<(), MpcError> {
        let n_y = self.n_out * self.horizon;
        let n_u = self.n_in * self.horizon;
        let checks = [
            ("free response", input.free_response, n_y),
            ("reference outputs", input.reference_outputs, n_y),
            ("reference inputs", input.reference_inputs, n_u),
            ("previous input", input.previous_input, self.n_in),
        ];
        for (what, values, expected) in checks {
            if values.len() != expected {
                return Err(MpcError::Core(CoreError::Dimension {
                    what,
                    expected,
                    got: values.len(),
                }));
            }
            check_finite(what, values)?;
        }
        for r in 0..n_y {
            self.work[r] = input.free_response[r] - input.reference_outputs[r];
        }
        columns_times(
            &self.gradient_map,
            n_u,
            &self.work[..n_y],
            &mut self.gradient[..n_u],
        );
        let n_in = self.n_in;
        let steps = self.gradient[..n_u]
            .chunks_exact_mut(n_in)
            .zip(input.reference_inputs.chunks_exact(n_in));
        for (gradient, reference) in steps {
            for (entry, weights) in gradient
                .iter_mut()
                .zip(self.input_weight.chunks_exact(n_in))
            {
                let mut sum = 0.0;
                for (weight, value) in weights.iter().zip(reference) {
                    sum += weight * value;
                }
                *entry -= sum;
            }
        }
        if let Some(rate) = &self.rate_weight {
            for a in 0..n_in {
                let mut sum = 0.0;
                for b in 0..n_in {
                    sum += rate[a * n_in + b] * input.previous_input[b];
                }
                self.gradient[a] -= sum;
            }
        }
        self.reference_inputs
            .copy_from_slice(input.reference_inputs);
        let u_r = &self.reference_inputs;
        // Only the step-0 rate rows' bounds move with the input; `b` of the rows is formed
        // where it is read (the feasibility test, clarabel).
        for &(r, j, sign) in &self.moving_rows {
            self.row_bounds[r] = self.row_upper[r] + sign * input.previous_input[j];
        }
        if let (Some(range), Some(data)) = (self.layout.terminal.clone(), self.terminal.as_mut()) {
            let n_out = self.n_out;
            let last = &self.work[n_y - n_out..];
            for k in 0..n_out {
                let value: f64 = (0..n_out)
                    .map(|c| data.factor_transpose[k * n_out + c] * last[c])
                    .sum();
                data.offset[k] = value;
                let row = &data.rows[k * n_u..(k + 1) * n_u];
                let at_reference: f64 = row.iter().zip(u_r).map(|(a, b)| a * b).sum();
                self.b[range.start + 1 + k] = value + at_reference;
            }
        }
        Ok(())
    }

    /// `U0 = -H^-1 g` into `unconstrained`: `L y = -g`, then `L' U0 = y`.
    fn unconstrained_minimiser(&mut self) {
        let n = self.n_in * self.horizon;
        for (out, g) in self.unconstrained.iter_mut().zip(&self.gradient) {
            *out = -g;
        }
        forward_solve(&self.cholesky, n, &mut self.unconstrained);
        backward_solve(&self.cholesky_upper, n, &mut self.unconstrained);
    }

    /// The cone is tested first: in a steady state on the path it is the one constraint the
    /// unconstrained minimiser breaks, and its test is three short dot products.
    fn is_feasible(&self, inputs: &[f64]) -> bool {
        if let Some(data) = &self.terminal {
            let n_u = inputs.len();
            let mut norm_squared = 0.0;
            for k in 0..self.n_out {
                let row = &data.rows[k * n_u..(k + 1) * n_u];
                let value: f64 =
                    data.offset[k] + row.iter().zip(inputs).map(|(a, b)| a * b).sum::<f64>();
                norm_squared += value * value;
            }
            if norm_squared > data.radius * data.radius {
                return false;
            }
        }
        let rows = &self.active_set;
        for (r, &bound) in self.row_bounds.iter().enumerate() {
            let value = rows.row_deviation_value(r, inputs, &self.reference_inputs);
            let offset = bound - rows.row_value(r, &self.reference_inputs);
            if value > offset + 1e-9 * offset.abs().max(1.0) {
                return false;
            }
        }
        true
    }

    /// clarabel's right-hand side of the polyhedral rows in the deviation `U - U_r`:
    /// `b_r = beta_r - a_r' U_r`.
    fn fill_row_offsets(&mut self) {
        for (r, &bound) in self.row_bounds.iter().enumerate() {
            self.b[r] = bound - self.active_set.row_value(r, &self.reference_inputs);
        }
    }

    fn run_solver(&mut self) -> Result<QpSolution, MpcError> {
        let mut out = QpSolution::empty();
        self.run_solver_into(&mut out)?;
        Ok(out)
    }

    fn run_solver_into(&mut self, out: &mut QpSolution) -> Result<(), MpcError> {
        let setup =
            |error: clarabel::solver::DataUpdateError| MpcError::SolverSetup(error.to_string());
        // clarabel's linear term in the deviation `U - U_r`, formed only when clarabel runs.
        let n_u = self.n_in * self.horizon;
        for i in 0..n_u {
            let row = &self.hessian_rows[i * n_u..(i + 1) * n_u];
            let curvature: f64 = row
                .iter()
                .zip(&self.reference_inputs)
                .map(|(h, u)| h * u)
                .sum();
            self.q[i] = 2.0 * (self.gradient[i] + curvature);
        }
        self.solver.update_q(&self.q).map_err(setup)?;
        self.fill_row_offsets();
        self.solver.update_b(&self.b).map_err(setup)?;
        self.solver.solve();
        let solution = &self.solver.solution;
        let status = solution.status;
        let iterations = solution.iterations;
        let slack = if self.n_slack == 1 {
            solution.x[n_u].max(0.0)
        } else {
            0.0
        };
        let with_slack = slack > self.slack_penalty.tolerance;
        let plan_status = match status {
            SolverStatus::Solved if with_slack => PlanStatus::SolvedWithSlack,
            SolverStatus::Solved => PlanStatus::Solved,
            SolverStatus::AlmostSolved => PlanStatus::Inaccurate,
            SolverStatus::PrimalInfeasible
            | SolverStatus::DualInfeasible
            | SolverStatus::AlmostPrimalInfeasible
            | SolverStatus::AlmostDualInfeasible => {
                return Err(MpcError::Infeasible {
                    status: format!("{status:?}"),
                });
            }
            _ => {
                return Err(MpcError::SolverFailed {
                    status: format!("{status:?}"),
                    iterations,
                });
            }
        };
        if let Some(index) = solution.x[..n_u].iter().position(|v| !v.is_finite()) {
            return Err(MpcError::Core(CoreError::NonFinite {
                what: "solver primal solution",
                index,
                value: solution.x[index],
            }));
        }
        out.inputs.clear();
        out.inputs.extend(
            solution.x[..n_u]
                .iter()
                .zip(&self.reference_inputs)
                .map(|(deviation, reference)| deviation + reference),
        );
        // Rows whose multiplier exceeds their slack are taken as active: the next solve's
        // active-set solver starts from them.
        self.active_set
            .remember_where(|r| solution.z[r] > solution.s[r]);
        out.duals.clear();
        out.duals.extend_from_slice(&solution.z);
        out.primal_slacks.clear();
        out.primal_slacks.extend_from_slice(&solution.s);
        out.slack = slack;
        out.status = plan_status;
        out.iterations = iterations;
        out.path = SolvePath::InteriorPoint;
        out.active_set_stop = None;
        Ok(())
    }
}

/// Checks the shapes and values of `parameters`; returns the horizon `N`.
fn check_parameters(parameters: &QpParameters<'_>) -> Result<usize, MpcError> {
    let n_out = parameters.n_out;
    let n_in = parameters.n_in;
    let theta = parameters.theta;
    if n_out == 0 || n_in == 0 || theta.nrows() % n_out != 0 || theta.nrows() == 0 {
        return Err(MpcError::Core(CoreError::Dimension {
            what: "theta rows (multiple of n_out)",
            expected: n_out.max(1),
            got: theta.nrows(),
        }));
    }
    let horizon = theta.nrows() / n_out;
    let n_u = n_in * horizon;
    if theta.ncols() != n_u {
        return Err(MpcError::Core(CoreError::Dimension {
            what: "theta columns (m N)",
            expected: n_u,
            got: theta.ncols(),
        }));
    }
    let square = [
        ("output weight Q", parameters.output_weight, n_out),
        ("terminal weight P", parameters.terminal_weight, n_out),
        ("input weight R", parameters.input_weight, n_in),
    ];
    for (what, matrix, dim) in square {
        if matrix.nrows() != dim || matrix.ncols() != dim {
            return Err(MpcError::Core(CoreError::Dimension {
                what,
                expected: dim,
                got: matrix.nrows(),
            }));
        }
    }
    if let Some(rate) = parameters.rate_weight {
        if rate.nrows() != n_in || rate.ncols() != n_in {
            return Err(MpcError::Core(CoreError::Dimension {
                what: "rate weight S",
                expected: n_in,
                got: rate.nrows(),
            }));
        }
    }
    if parameters.rate_bounds.len() != n_in {
        return Err(MpcError::Core(CoreError::Dimension {
            what: "rate bounds",
            expected: n_in,
            got: parameters.rate_bounds.len(),
        }));
    }
    for constraint in parameters.magnitude {
        if constraint.coefficients.len() != n_in {
            return Err(MpcError::Core(CoreError::Dimension {
                what: "input constraint coefficients",
                expected: n_in,
                got: constraint.coefficients.len(),
            }));
        }
        check_finite("input constraint coefficients", &constraint.coefficients)?;
        check_finite("input constraint bound", &[constraint.upper])?;
    }
    // The same checks as MpcConfig::validate: unchecked, a negative penalty came back as
    // DualInfeasible and a NaN one or a NaN tolerance as a solve.
    parameters.slack_penalty.validate()?;
    parameters.settings.validate()?;
    Ok(horizon)
}

/// `H = Theta' Qbar Theta + Rbar + D' Sbar D` (symmetrised) and `Qbar Theta`.
fn condensed_hessian(
    parameters: &QpParameters<'_>,
    horizon: usize,
) -> Result<(Mat<f64>, Mat<f64>), MpcError> {
    let (n_out, n_in) = (parameters.n_out, parameters.n_in);
    let n_u = n_in * horizon;
    let theta = parameters.theta;
    let weight_of = |i: usize| {
        if i + 1 == horizon {
            parameters.terminal_weight
        } else {
            parameters.output_weight
        }
    };
    // Qbar Theta, block row by block row.
    let mut weighted_theta = Mat::<f64>::zeros(n_out * horizon, n_u);
    for i in 0..horizon {
        let block = theta.subrows(i * n_out, n_out);
        let product = weight_of(i) * block;
        weighted_theta
            .as_mut()
            .subrows_mut(i * n_out, n_out)
            .copy_from(&product);
    }
    let mut hessian = theta.transpose() * &weighted_theta;
    for i in 0..horizon {
        for a in 0..n_in {
            for b in 0..n_in {
                hessian[(i * n_in + a, i * n_in + b)] += parameters.input_weight[(a, b)];
            }
        }
    }
    if let Some(rate) = parameters.rate_weight {
        for i in 0..horizon {
            let diagonal_scale = if i + 1 == horizon { 1.0 } else { 2.0 };
            for a in 0..n_in {
                for b in 0..n_in {
                    hessian[(i * n_in + a, i * n_in + b)] += diagonal_scale * rate[(a, b)];
                    if i + 1 < horizon {
                        hessian[(i * n_in + a, (i + 1) * n_in + b)] -= rate[(a, b)];
                        hessian[((i + 1) * n_in + a, i * n_in + b)] -= rate[(a, b)];
                    }
                }
            }
        }
    }
    // Symmetrise against rounding in the products.
    for i in 0..n_u {
        for j in 0..i {
            let mean = 0.5 * (hessian[(i, j)] + hessian[(j, i)]);
            hessian[(i, j)] = mean;
            hessian[(j, i)] = mean;
        }
    }
    for j in 0..n_u {
        for i in 0..n_u {
            if !hessian[(i, j)].is_finite() {
                return Err(MpcError::Core(CoreError::NonFinite {
                    what: "condensed hessian",
                    index: i + j * n_u,
                    value: hessian[(i, j)],
                }));
            }
        }
    }
    Ok((hessian, weighted_theta))
}

/// The lower Cholesky factor `L_H` of `H`, row-major.
fn cholesky_factor(hessian: &Mat<f64>) -> Result<Vec<f64>, MpcError> {
    let n_u = hessian.nrows();
    let llt = hessian
        .llt(Side::Lower)
        .map_err(|_| MpcError::NotPositiveDefinite {
            what: "condensed hessian H",
            required: "definite",
            min_eigenvalue: hessian
                .self_adjoint_eigenvalues(Side::Lower)
                .ok()
                .and_then(|values| values.first().copied())
                .unwrap_or(f64::NAN),
        })?;
    let factor = llt.L();
    let mut cholesky = vec![0.0; n_u * n_u];
    for i in 0..n_u {
        for j in 0..=i {
            cholesky[i * n_u + j] = factor[(i, j)];
        }
    }
    Ok(cholesky)
}

/// The rows of [`polyhedral_rows`] and the ranges of their two blocks.
struct PolyhedralRows {
    rows: Vec<LinearRow>,
    magnitude: Range<usize>,
    rate: Range<usize>,
}

/// clarabel's solver and the `q` and `b` it was set up with.
struct ClarabelParts {
    solver: DefaultSolver<f64>,
    q: Vec<f64>,
    b: Vec<f64>,
}

/// The magnitude rows (by step, then constraint) and the rate rows (by step, bounded input,
/// `+` then `-`), with their ranges.
fn polyhedral_rows(
    parameters: &QpParameters<'_>,
    horizon: usize,
) -> Result<PolyhedralRows, MpcError> {
    let n_in = parameters.n_in;
    let mut rows = Vec::new();
    for i in 0..horizon {
        for constraint in parameters.magnitude {
            rows.push(LinearRow {
                entries: (0..n_in)
                    .map(|j| (i * n_in + j, constraint.coefficients[j]))
                    .collect(),
                upper: constraint.upper,
                previous: None,
            });
        }
    }
    let magnitude = 0..rows.len();
    for i in 0..horizon {
        for (j, bound) in parameters.rate_bounds.iter().enumerate() {
            let Some(bound) = *bound else { continue };
            if !(bound.is_finite() && bound > 0.0) {
                return Err(MpcError::Core(CoreError::InvalidParameter {
                    name: "rate bound",
                    value: bound,
                    reason: "must be positive and finite",
                }));
            }
            for sign in [1.0, -1.0] {
                let mut entries = vec![(i * n_in + j, sign)];
                let previous = if i == 0 {
                    Some((j, sign))
                } else {
                    entries.push(((i - 1) * n_in + j, -sign));
                    None
                };
                rows.push(LinearRow {
                    entries,
                    upper: bound,
                    previous,
                });
            }
        }
    }
    let rate = magnitude.end..rows.len();
    Ok(PolyhedralRows {
        rows,
        magnitude,
        rate,
    })
}

/// `L'` and `M = L' Theta_N` of the terminal set, checked.
fn terminal_data(
    parameters: &QpParameters<'_>,
    horizon: usize,
) -> Result<Option<TerminalData>, MpcError> {
    let Some(set) = parameters.terminal else {
        return Ok(None);
    };
    let n_out = parameters.n_out;
    let n_u = parameters.n_in * horizon;
    if set.factor_transpose.nrows() != n_out || set.factor_transpose.ncols() != n_out {
        return Err(MpcError::Core(CoreError::Dimension {
            what: "terminal factor L'",
            expected: n_out,
            got: set.factor_transpose.nrows(),
        }));
    }
    if !(set.radius.is_finite() && set.radius > 0.0) {
        return Err(MpcError::Core(CoreError::InvalidParameter {
            name: "terminal radius",
            value: set.radius,
            reason: "must be positive and finite",
        }));
    }
    let last = parameters.theta.subrows((horizon - 1) * n_out, n_out);
    let mapped = &set.factor_transpose * last;
    Ok(Some(TerminalData {
        factor_transpose: (0..n_out * n_out)
            .map(|k| set.factor_transpose[(k / n_out, k % n_out)])
            .collect(),
        rows: (0..n_out * n_u)
            .map(|k| mapped[(k / n_u, k % n_u)])
            .collect(),
        radius: set.radius,
        offset: vec![0.0; n_out],
    }))
}

/// clarabel's solver for the QP in the deviation `x = U - U_r` (with placeholder `q` and `b`,
/// returned for the in-place updates): `P` the upper triangle of `2H` with every entry kept
/// and `2 quadratic` on the slack, `A` the rows of `layout`.
fn clarabel_solver(
    parameters: &QpParameters<'_>,
    hessian: &Mat<f64>,
    rows: &[LinearRow],
    layout: &ConstraintLayout,
    terminal: Option<&TerminalData>,
    n_u: usize,
) -> Result<ClarabelParts, MpcError> {
    let n_out = parameters.n_out;
    let n_slack = usize::from(terminal.is_some());
    let n_var = n_u + n_slack;
    let n_linear = rows.len() + n_slack;
    let n_rows = layout.terminal.as_ref().map_or(n_linear, |range| range.end);
    let mut p_rows = Vec::new();
    let mut p_cols = Vec::new();
    let mut p_values = Vec::new();
    for j in 0..n_u {
        for i in 0..=j {
            p_rows.push(i);
            p_cols.push(j);
            p_values.push(2.0 * hessian[(i, j)]);
        }
    }
    if n_slack == 1 {
        p_rows.push(n_u);
        p_cols.push(n_u);
        p_values.push(2.0 * parameters.slack_penalty.quadratic);
    }
    let p_matrix = CscMatrix::new_from_triplets(n_var, n_var, p_rows, p_cols, p_values);

    let mut a_rows = Vec::new();
    let mut a_cols = Vec::new();
    let mut a_values = Vec::new();
    for (r, row) in rows.iter().enumerate() {
        for &(c, value) in &row.entries {
            a_rows.push(r);
            a_cols.push(c);
            a_values.push(value);
        }
    }
    if let (Some(slack), Some(range), Some(data)) =
        (layout.slack, layout.terminal.clone(), terminal)
    {
        a_rows.push(slack);
        a_cols.push(n_u);
        a_values.push(-1.0);
        a_rows.push(range.start);
        a_cols.push(n_u);
        a_values.push(-1.0);
        for k in 0..n_out {
            for c in 0..n_u {
                a_rows.push(range.start + 1 + k);
                a_cols.push(c);
                a_values.push(-data.rows[k * n_u + c]);
            }
        }
    }
    let a_matrix = CscMatrix::new_from_triplets(n_rows, n_var, a_rows, a_cols, a_values);
    let mut cones = vec![SupportedConeT::NonnegativeConeT(n_linear)];
    if terminal.is_some() {
        cones.push(SupportedConeT::SecondOrderConeT(1 + n_out));
    }
    let mut q = vec![0.0; n_var];
    if n_slack == 1 {
        q[n_u] = parameters.slack_penalty.linear;
    }
    let mut b: Vec<f64> = rows.iter().map(|row| row.upper).collect();
    b.resize(n_rows, 0.0);
    if let (Some(range), Some(data)) = (layout.terminal.clone(), terminal) {
        b[range.start] = data.radius;
    }
    let solver = DefaultSolver::new(
        &p_matrix,
        &q,
        &a_matrix,
        &b,
        &cones,
        clarabel_settings(&parameters.settings),
    )
    .map_err(|error| MpcError::SolverSetup(error.to_string()))?;
    if !solver.is_data_update_allowed() {
        return Err(MpcError::SolverSetup(
            "clarabel does not allow data updates (presolve or dropped zeros)".to_owned(),
        ));
    }
    Ok(ClarabelParts { solver, q, b })
}

/// clarabel settings for in-place updates: presolve off, structural zeros kept, quiet.
fn clarabel_settings(settings: &SolverSettings) -> DefaultSettings<f64> {
    DefaultSettings {
        max_iter: settings.max_iter,
        tol_gap_abs: settings.tol_gap_abs,
        tol_gap_rel: settings.tol_gap_rel,
        tol_feas: settings.tol_feas,
        iterative_refinement_enable: settings.iterative_refinement,
        equilibrate_enable: settings.equilibrate,
        static_regularization_constant: settings.static_regularization,
        static_regularization_proportional: settings.static_regularization_proportional,
        dynamic_regularization_eps: settings.dynamic_regularization_eps,
        dynamic_regularization_delta: settings.dynamic_regularization_delta,
        max_step_fraction: settings.max_step_fraction,
        verbose: false,
        presolve_enable: false,
        input_sparse_dropzeros: false,
        ..DefaultSettings::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Scalar system `y(k+1) = y(k) + u(k)`, N = 2, `Q = P = R = 1`, from `y = 0` towards
    /// `y_r = 1`: `H = [[3, 1], [1, 2]]`, `g = -[2, 1]`, `U* = H^-1 [2, 1] = [0.6, 0.2]`.
    fn scalar_qp(terminal: Option<&TerminalSet>) -> CondensedQp {
        let theta = Mat::from_fn(2, 2, |i, j| if j <= i { 1.0 } else { 0.0 });
        let one = Mat::from_fn(1, 1, |_, _| 1.0);
        CondensedQp::new(&QpParameters {
            theta: theta.as_ref(),
            n_out: 1,
            n_in: 1,
            output_weight: one.as_ref(),
            terminal_weight: one.as_ref(),
            input_weight: one.as_ref(),
            rate_weight: None,
            magnitude: &[],
            rate_bounds: &[None],
            terminal,
            slack_penalty: SlackPenalty::default(),
            settings: SolverSettings::default(),
        })
        .expect("valid qp")
    }

    const INPUT: QpInput<'static> = QpInput {
        free_response: &[0.0, 0.0],
        reference_outputs: &[1.0, 1.0],
        reference_inputs: &[0.0, 0.0],
        previous_input: &[0.0],
    };

    #[test]
    fn unconstrained_scalar_problem_matches_closed_form() {
        let mut qp = scalar_qp(None);
        let expected_hessian = [[3.0, 1.0], [1.0, 2.0]];
        for i in 0..2 {
            for j in 0..2 {
                assert!((qp.hessian()[(i, j)] - expected_hessian[i][j]).abs() < 1e-15);
            }
        }
        let fast = qp.solve(&INPUT).expect("solved");
        assert_eq!(fast.status, PlanStatus::FastPath);
        assert!((fast.inputs[0] - 0.6).abs() < 1e-14 && (fast.inputs[1] - 0.2).abs() < 1e-14);
        let solver = qp.solve_with_solver(&INPUT).expect("solved");
        assert_eq!(solver.status, PlanStatus::Solved);
        assert!((solver.inputs[0] - 0.6).abs() < 1e-6 && (solver.inputs[1] - 0.2).abs() < 1e-6);
    }

    #[test]
    fn active_terminal_set_matches_closed_form() {
        // |y(2) - 1| <= 0.1 cuts off y(2) = 0.8: on the boundary U0 + U1 = 0.9, the cost
        // (U0 - 1)^2 + 0.01 + U0^2 + (0.9 - U0)^2 is least at U0 = 3.8 / 6.
        let terminal = TerminalSet {
            factor_transpose: Mat::from_fn(1, 1, |_, _| 1.0),
            radius: 0.1,
        };
        let mut qp = scalar_qp(Some(&terminal));
        let (unconstrained, feasible) = qp.solve_unconstrained(&INPUT).expect("input");
        assert!(!feasible);
        assert!((unconstrained[0] + unconstrained[1] - 0.8).abs() < 1e-14);
        let solution = qp.solve(&INPUT).expect("solved");
        assert_eq!(solution.status, PlanStatus::Solved);
        assert!((solution.inputs[0] - 3.8 / 6.0).abs() < 1e-6);
        assert!((solution.inputs[1] - (0.9 - 3.8 / 6.0)).abs() < 1e-6);
        assert!(solution.slack < 1e-6);
        let layout = qp.layout();
        assert_eq!(layout.slack, Some(0));
        assert_eq!(layout.terminal, Some(1..3));
    }

    #[test]
    fn a_shift_holds_the_rows_of_the_last_step() {
        let row = |step, row| ActiveConstraint { step, row };
        // Horizon 5: a rate row on steps 1..=4, a magnitude row on steps 2 and 4.
        let stored = ActiveSet {
            constraints: vec![
                row(1, StepRow::Rate(2)),
                row(2, StepRow::Rate(2)),
                row(2, StepRow::Magnitude(0)),
                row(3, StepRow::Rate(2)),
                row(4, StepRow::Rate(2)),
                row(4, StepRow::Magnitude(0)),
            ],
            horizon: 5,
        };
        // Two steps later: steps 1..=4 become -1..=2 (step 1 dropped), and step 4's rows are
        // held on the two uncovered steps 3 and 4.
        let mut shifted = stored.shifted(2).constraints;
        shifted.sort_by_key(|c| (c.step, c.row == StepRow::Magnitude(0)));
        let expected = vec![
            row(0, StepRow::Rate(2)),
            row(0, StepRow::Magnitude(0)),
            row(1, StepRow::Rate(2)),
            row(2, StepRow::Rate(2)),
            row(2, StepRow::Magnitude(0)),
            row(3, StepRow::Rate(2)),
            row(3, StepRow::Magnitude(0)),
            row(4, StepRow::Rate(2)),
            row(4, StepRow::Magnitude(0)),
        ];
        assert_eq!(shifted, expected);
        // The whole horizon elapsed: only the held rows, on every step.
        assert_eq!(stored.shifted(7).constraints.len(), 2 * 5);
        // No shift changes nothing; an unknown horizon holds nothing.
        assert_eq!(stored.shifted(0), stored);
        let unknown = ActiveSet {
            horizon: 0,
            ..stored.clone()
        };
        assert_eq!(unknown.shifted(2).constraints.len(), 5);
    }

    #[test]
    fn solve_into_matches_solve_and_reuses_the_vectors() {
        let terminal = TerminalSet {
            factor_transpose: Mat::from_fn(1, 1, |_, _| 1.0),
            radius: 0.1,
        };
        let mut qp = scalar_qp(Some(&terminal));
        let expected = qp.solve(&INPUT).expect("solved");
        let mut out = QpSolution::empty();
        qp.solve_into(&INPUT, &mut out).expect("solved");
        let pointers = (
            out.inputs.as_ptr(),
            out.duals.as_ptr(),
            out.primal_slacks.as_ptr(),
        );
        qp.solve_into(&INPUT, &mut out).expect("solved");
        // The closed form of `active_terminal_set_matches_closed_form`, as `solve` gives it.
        assert!((out.inputs[0] - 3.8 / 6.0).abs() < 1e-9);
        for (a, b) in out.inputs.iter().zip(&expected.inputs) {
            assert!((a - b).abs() < 1e-12);
        }
        assert_eq!(out.duals.len(), expected.duals.len());
        assert!(matches!(out.path, SolvePath::ActiveSet { .. }));
        let again = (
            out.inputs.as_ptr(),
            out.duals.as_ptr(),
            out.primal_slacks.as_ptr(),
        );
        assert_eq!(pointers, again);
    }

    #[test]
    fn wrong_input_lengths_are_typed_errors() {
        let mut qp = scalar_qp(None);
        let short = QpInput {
            free_response: &[0.0],
            ..INPUT
        };
        assert!(matches!(
            qp.solve(&short),
            Err(MpcError::Core(CoreError::Dimension {
                what: "free response",
                expected: 2,
                got: 1
            }))
        ));
        let nan = QpInput {
            previous_input: &[f64::NAN],
            ..INPUT
        };
        assert!(matches!(
            qp.solve(&nan),
            Err(MpcError::Core(CoreError::NonFinite { .. }))
        ));
    }
}
