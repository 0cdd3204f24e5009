//! The dual active-set solver of [`crate::CondensedQp`]: a complete method (DAQP / Goldfarb-Idnani
//! style) that starts at the unconstrained optimum, adds the most violated row, drops rows whose
//! multiplier would turn negative, and stops with the KKT certificate of the full problem, the
//! terminal cone and its penalised slack included exactly.
//!
//! Notation (module documentation of [`crate::CondensedQp`]): the objective is
//! `f(U, sigma) = U' H U + 2 g' U + linear sigma + quadratic sigma^2`, the polyhedral rows are
//! `a_r' U <= beta_r` with multipliers `nu_r >= 0`, the slack row is `-sigma <= 0` with
//! multiplier `z_s`, and the terminal cone is `(lambda + sigma, r(U)) in SOC`,
//! `r(U) = M U + c` (`M = L' Theta_N`, `c = L'(Y_free,N - Y_r,N)`), with multiplier `(t, w)`.
//!
//! # The dual problem
//!
//! With `J = [A; M]`, `y = [nu; psi]` (`psi = -w`), `S = J H^-1 J'` and `U0 = -H^-1 g`, the
//! stationarity `2 H U + 2 g + J' y = 0` gives `U = U0 - 1/2 H^-1 J' y`, and minimising the
//! Lagrangian over `U` and `sigma` leaves the dual problem
//! `min_y  1/4 y' S y - nu' (A U0 - beta) - psi' (M U0 + c) + h(||psi||)`, `nu >= 0`,
//! with `h(s) = lambda s` for `s <= linear`, `+ (s - linear)^2 / (4 quadratic)` above it (and
//! `s <= linear` a hard bound when `quadratic = 0`). Its gradient in `nu_r` is
//! `beta_r - a_r' U`: a negative component is a violated row.
//!
//! The solver is a primal active-set method on this dual (the view of DAQP, Arnstrom, Bemporad
//! and Axehill, IEEE TAC 2022): a free set `F` of multipliers (the others held at 0), each
//! iteration minimising over `(nu_F, psi)`:
//! - `nu_F` is eliminated through `S_FF = R' R`, `R` upper triangular, updated by one column on
//!   an addition and by Givens rotations on a removal (never refactorised). With
//!   `u = R'^-1 (A_F U0 - beta_F)` and `V = R'^-1 S_FM` kept updated the same way, the cone part
//!   is the `n_out`-dimensional problem `min 1/2 psi' T psi - d' psi + h(||psi||)`,
//!   `T = (S_MM - V'V) / 2`, `d = (M U0 + c) - V'u`, solved exactly: `psi = 0` when
//!   `||d|| <= lambda`, else `(T + kappa I) psi = d` for the scalar `kappa` found by Newton steps
//!   on `log kappa` in the eigenbasis of `T` (`||r|| = kappa ||psi||` increases with `kappa`, `||psi||`
//!   decreases), as the complementarity of the cone and the slack require. Then
//!   `nu_F = R^-1 (2 u - V psi)`.
//! - If some `nu_F` is negative, the iterate moves toward the subproblem's minimiser until the
//!   first multiplier reaches 0 (convexity: the dual objective does not increase along the
//!   way) and that row leaves `F`.
//! - Otherwise the minimiser is taken, `U` is formed from the precomputed `H^-1 J'`, and the
//!   most violated row enters `F`. A row linearly dependent on `F` (in `H^-1`) makes the dual
//!   linear along a ray that keeps `U`: the iterate moves along it until a multiplier of `F`
//!   reaches 0 and that row is swapped out; no such multiplier means the rows are infeasible.
//! - No violated row left: the point is optimal; it is returned once the full KKT conditions
//!   are checked (every row feasible, every multiplier non-negative, the cone's complementarity
//!   and the slack's multiplier), stationarity holding by construction.
//!
//! Each iteration costs `O(k^2 + m N (k + n_out))` for `k` free rows; nothing is allocated
//! after [`DualActiveSet::new`].

use crate::dense::{backward_solve, dot, forward_solve, norm, symmetric_eigen};

/// One row `coefficients . U <= upper (+ sign u'_j(k-1))` of the polyhedral constraints.
#[derive(Debug, Clone)]
pub(crate) struct LinearRow {
    /// Sparse coefficients `(column of U, value)`.
    pub(crate) entries: Vec<(usize, f64)>,
    /// The bound without the previous input.
    pub(crate) upper: f64,
    /// `Some((j, sign))`: the bound is `upper + sign u'_j(k-1)` (step-0 rate rows).
    pub(crate) previous: Option<(usize, f64)>,
}

/// Why the dual active-set solver stopped without a certified optimum; the caller then solves
/// with clarabel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActiveSetStop {
    /// [`crate::SolverSettings::active_set_steps`] iterations were not enough.
    IterationLimit,
    /// A violated row depends on the free rows with no multiplier to give way: the rows
    /// cannot all hold.
    Infeasible,
    /// The final point failed the KKT check (rounding on a nearly dependent set).
    Uncertified,
}

/// The problem data of one step, as the solver needs them.
pub(crate) struct StepProblem<'a> {
    /// `U0 = -H^-1 g`.
    pub unconstrained: &'a [f64],
    /// `beta_r`.
    pub bounds: &'a [f64],
    /// `(M row-major n_cone x m N, c, lambda)`.
    pub terminal: Option<(&'a [f64], &'a [f64], f64)>,
    /// `(linear, quadratic)` slack penalty.
    pub penalty: (f64, f64),
    /// Primal tolerance on the rows: `a_r' U <= beta_r + tolerance max(1, |beta_r|)`.
    pub tolerance: f64,
}

/// The scalars of a certified optimum; the vectors stay in the solver (see the accessors).
#[derive(Debug, Clone, Copy)]
pub(crate) struct ActiveSetOutcome {
    /// `sigma`.
    pub slack: f64,
    /// `z_s`.
    pub slack_dual: f64,
    /// `t = ||psi||`.
    pub cone_scale: f64,
    /// Iterations (rows added, dropped or swapped, plus the final check).
    pub iterations: u32,
}

/// Where a polyhedral row stands in the solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum RowState {
    /// Outside `F`: may enter.
    Candidate,
    /// In `F`.
    Free,
    /// Implied by other rows of its step: never enters.
    Implied,
}

/// The cone part of a subproblem's minimiser.
#[derive(Debug, Clone, Copy, Default)]
struct ConeState {
    slack: f64,
    scale: f64,
    /// `kappa` when the cone is active.
    kappa: f64,
}

/// Precomputed data, workspaces and the warm start of one [`crate::CondensedQp`].
#[derive(Debug, Clone)]
pub(crate) struct DualActiveSet {
    /// `m N`.
    n_u: usize,
    /// Polyhedral rows (the slack row excluded).
    n_rows: usize,
    /// Most entries of a row (at least 1).
    row_width: usize,
    /// The rows `a_r`, `row_width` entries each (shorter rows padded with coefficient 0 on
    /// column 0): row `r`'s columns and coefficients are `row_columns[r w..(r + 1) w]` and the
    /// same range of `row_coefficients`, one contiguous array each, so the search for the
    /// entering row runs over fixed-size rows.
    row_columns: Vec<usize>,
    row_coefficients: Vec<f64>,
    /// Cone directions (`n_out` with a terminal set, else 0).
    n_cone: usize,
    /// `H^-1 a_j` for the polyhedral rows, then `H^-1 M_k'`, one contiguous `m N` block each.
    inverse_columns: Vec<f64>,
    /// `S = J H^-1 J'`, `(n_rows + n_cone)^2`, row-major.
    gram: Vec<f64>,
    /// Rows per step of the magnitude and rate blocks, to shift the warm start.
    magnitude_per_step: usize,
    rate_per_step: usize,
    magnitude_rows: usize,
    /// `N`, from the row counts (0 without per-step rows).
    horizon: usize,
    /// Per row: [`RowState::Candidate`], [`RowState::Free`] or [`RowState::Implied`] (implied
    /// by others of the same step: never added, it holds when its generators do, see
    /// [`implied_constraints`]). One array, so the search for the entering row tests one flag.
    row_state: Vec<RowState>,
    /// The rows the next solve starts from.
    guess: Vec<usize>,
    /// The free rows at the end of the last solve (clarabel's active rows after a fallback).
    last_active: Vec<usize>,
    // Workspaces, sized once.
    free: Vec<usize>,
    /// `a_r' U0 - beta_r` per row, formed once per solve.
    unconstrained_excess: Vec<f64>,
    /// `tolerance max(1, |beta_r|)` per row, formed once per solve.
    row_tolerance: Vec<f64>,
    /// [`Self::row_tolerance`] for the rows that may enter, infinite for the others: the
    /// search for the entering row needs no flag.
    entry_tolerance: Vec<f64>,
    /// `a_r' U` per row, for [`Self::most_violated_row`].
    row_values: Vec<f64>,
    /// `(offset of H^-1 J_j' in inverse_columns, weight / 2)` of the nonzero multipliers, for
    /// [`Self::form_inputs`].
    weighted_columns: Vec<(usize, f64)>,
    /// The last boundary and slack roots `kappa` of [`solve_cone`] in this solve (0: none),
    /// where its Newton iterations start.
    cone_hints: [f64; 2],
    /// `(cos, sin)` of the Givens rotations of one [`Self::remove`].
    rotations: Vec<(f64, f64)>,
    /// `R`, column-major with leading dimension `m N`: entry `(i, j)` at `j m N + i`, `i <= j`.
    factor: Vec<f64>,
    /// `u`, per free position.
    residual_solve: Vec<f64>,
    /// `R'^-1 S_F,r` of a dependent row `r` during [`Self::swap_in_dependent`].
    dependent_solve: Vec<f64>,
    /// `V`, `k x n_cone` row-major per free position.
    cone_solve: Vec<f64>,
    duals: Vec<f64>,
    target: Vec<f64>,
    psi: Vec<f64>,
    psi_target: Vec<f64>,
    column: Vec<f64>,
    inputs: Vec<f64>,
    row_duals: Vec<f64>,
    cone_excess: Vec<f64>,
    cone_matrix: Vec<f64>,
    cone_vectors: Vec<f64>,
    cone_rhs: Vec<f64>,
    cone_rotated: Vec<f64>,
    cone_residual: Vec<f64>,
}

impl DualActiveSet {
    /// Precomputes `H^-1 J'` and `S` for the rows `rows` and the cone rows `cone_rows`
    /// (row-major `n_cone x m N`, may be empty) with the factor `(L, L')` of `H = L L'` (each
    /// row-major, `m N`), and sizes every workspace.
    pub(crate) fn new(
        (cholesky, cholesky_upper): (&[f64], &[f64]),
        n_u: usize,
        rows: &[LinearRow],
        cone_rows: &[f64],
        (magnitude_per_step, rate_per_step, magnitude_rows): (usize, usize, usize),
        implied_magnitude: &[bool],
    ) -> Self {
        let n_rows = rows.len();
        let n_cone = cone_rows.len() / n_u.max(1);
        let n_cols = n_rows + n_cone;
        // Y = L^-1 J' first, S = Y'Y, then H^-1 J' = L^-T Y in place.
        let mut inverse_columns = vec![0.0; n_cols * n_u];
        for (j, column) in inverse_columns.chunks_exact_mut(n_u).enumerate() {
            if j < n_rows {
                for &(c, value) in &rows[j].entries {
                    column[c] += value;
                }
            } else {
                column.copy_from_slice(&cone_rows[(j - n_rows) * n_u..(j - n_rows + 1) * n_u]);
            }
            forward_solve(cholesky, n_u, column);
        }
        let mut gram = vec![0.0; n_cols * n_cols];
        for i in 0..n_cols {
            for j in 0..=i {
                let value = dot(
                    &inverse_columns[i * n_u..(i + 1) * n_u],
                    &inverse_columns[j * n_u..(j + 1) * n_u],
                );
                gram[i * n_cols + j] = value;
                gram[j * n_cols + i] = value;
            }
        }
        for column in inverse_columns.chunks_exact_mut(n_u) {
            backward_solve(cholesky_upper, n_u, column);
        }
        let p = n_cone.max(1);
        let row_width = rows
            .iter()
            .map(|row| row.entries.len())
            .max()
            .unwrap_or(0)
            .max(1);
        let padded = rows.iter().flat_map(|row| {
            (0..row_width).map(|i| row.entries.get(i).copied().unwrap_or((0, 0.0)))
        });
        Self {
            n_u,
            n_rows,
            row_width,
            row_columns: padded.clone().map(|(c, _)| c).collect(),
            row_coefficients: padded.map(|(_, a)| a).collect(),
            n_cone,
            inverse_columns,
            gram,
            magnitude_per_step,
            rate_per_step,
            magnitude_rows,
            horizon: magnitude_rows
                .checked_div(magnitude_per_step)
                .unwrap_or_else(|| (n_rows - magnitude_rows) / rate_per_step.max(1)),
            row_state: (0..n_rows)
                .map(|r| {
                    let implied = r < magnitude_rows
                        && implied_magnitude
                            .get(r % magnitude_per_step.max(1))
                            .copied()
                            .unwrap_or(false);
                    if implied {
                        RowState::Implied
                    } else {
                        RowState::Candidate
                    }
                })
                .collect(),
            guess: Vec::with_capacity(n_rows),
            last_active: Vec::with_capacity(n_rows),
            free: Vec::with_capacity(n_u),
            unconstrained_excess: vec![0.0; n_rows],
            row_tolerance: vec![0.0; n_rows],
            entry_tolerance: vec![0.0; n_rows],
            row_values: vec![0.0; n_rows],
            weighted_columns: Vec::with_capacity(n_u + n_cone),
            cone_hints: [0.0; 2],
            rotations: Vec::with_capacity(n_u),
            factor: vec![0.0; n_u * n_u],
            residual_solve: vec![0.0; n_u],
            dependent_solve: vec![0.0; n_u],
            cone_solve: vec![0.0; n_u * p],
            duals: Vec::with_capacity(n_u),
            target: vec![0.0; n_u],
            psi: vec![0.0; p],
            psi_target: vec![0.0; p],
            column: vec![0.0; n_u],
            inputs: vec![0.0; n_u],
            row_duals: vec![0.0; n_rows],
            cone_excess: vec![0.0; p],
            cone_matrix: vec![0.0; p * p],
            cone_vectors: vec![0.0; p * p],
            cone_rhs: vec![0.0; p],
            cone_rotated: vec![0.0; p],
            cone_residual: vec![0.0; p],
        }
    }

    /// Records the active rows of a solve; the next guess is them moved one step earlier
    /// (row of step `i` to step `i - 1`, step-0 rows dropped): consecutive closed-loop problems
    /// are the previous one shifted by a step.
    pub(crate) fn remember(&mut self, active: &[usize]) {
        self.last_active.clear();
        self.last_active.extend_from_slice(active);
        self.shift_guess();
    }

    /// [`Self::remember`] for the rows `r` where `active(r)` holds.
    pub(crate) fn remember_where(&mut self, active: impl Fn(usize) -> bool) {
        self.last_active.clear();
        for r in 0..self.n_rows {
            if active(r) {
                self.last_active.push(r);
            }
        }
        self.shift_guess();
    }

    /// [`Self::remember`] for the free rows of a solve that stopped without its certificate.
    pub(crate) fn remember_free(&mut self) {
        self.last_active.clear();
        self.last_active.extend_from_slice(&self.free);
        self.last_active.sort_unstable();
        self.shift_guess();
    }

    /// The guess from `last_active`, one step earlier, the rows of the last step held there
    /// as well (as [`crate::ActiveSet::shifted`] does).
    fn shift_guess(&mut self) {
        self.guess.clear();
        let last = self.horizon.saturating_sub(1);
        for index in 0..self.last_active.len() {
            let r = self.last_active[index];
            let (moved, step) = if r < self.magnitude_rows {
                (
                    r.checked_sub(self.magnitude_per_step),
                    r / self.magnitude_per_step.max(1),
                )
            } else {
                (
                    r.checked_sub(self.rate_per_step)
                        .filter(|&moved| moved >= self.magnitude_rows),
                    (r - self.magnitude_rows) / self.rate_per_step.max(1),
                )
            };
            if let Some(moved) = moved {
                self.guess.push(moved);
            }
            if step == last {
                self.guess.push(r);
            }
        }
    }

    /// `a_r' x`.
    pub(crate) fn row_value(&self, r: usize, x: &[f64]) -> f64 {
        let range = r * self.row_width..(r + 1) * self.row_width;
        sparse_dot(
            &self.row_columns[range.clone()],
            &self.row_coefficients[range],
            x,
        )
    }

    /// `a_r' (x - reference)`, the products added in entry order.
    pub(crate) fn row_deviation_value(&self, r: usize, x: &[f64], reference: &[f64]) -> f64 {
        let range = r * self.row_width..(r + 1) * self.row_width;
        let mut sum = 0.0;
        for (&c, &a) in self.row_columns[range.clone()]
            .iter()
            .zip(&self.row_coefficients[range])
        {
            sum += a * (x[c] - reference[c]);
        }
        sum
    }

    /// The active rows of the last solve, in row numbering.
    pub(crate) fn last_active(&self) -> &[usize] {
        &self.last_active
    }

    /// Sets the next guess as given (rows beyond the polyhedral ones are ignored).
    pub(crate) fn set_guess(&mut self, rows: &[usize]) {
        self.guess.clear();
        self.guess
            .extend(rows.iter().copied().filter(|&r| r < self.n_rows));
    }

    /// The inputs `U` of the last certified solve.
    pub(crate) fn inputs(&self) -> &[f64] {
        &self.inputs
    }

    /// `a_r' U` per row at the last solve's point (the search for the entering row forms them
    /// at every iterate; the optimum's are the last).
    pub(crate) fn row_values(&self) -> &[f64] {
        &self.row_values
    }

    /// `nu` per polyhedral row of the last certified solve.
    pub(crate) fn row_duals(&self) -> &[f64] {
        &self.row_duals
    }

    /// `psi` of the last certified solve (`n_cone`).
    pub(crate) fn cone_multiplier(&self) -> &[f64] {
        &self.psi[..self.n_cone]
    }

    /// `r(U)` of the last certified solve (`n_cone`).
    pub(crate) fn cone_residual(&self) -> &[f64] {
        &self.cone_residual[..self.n_cone]
    }

    /// Solves the step's QP from the guess (or from the unconstrained optimum when there is
    /// none) in at most `max_iterations` iterations.
    ///
    /// # Errors
    /// The [`ActiveSetStop`] reason when no certified optimum was found.
    pub(crate) fn solve(
        &mut self,
        problem: &StepProblem<'_>,
        max_iterations: u32,
    ) -> Result<ActiveSetOutcome, ActiveSetStop> {
        let n_cols = self.n_rows + self.n_cone;
        for &r in &self.free {
            self.row_state[r] = RowState::Candidate;
        }
        self.free.clear();
        self.duals.clear();
        let (columns, coefficients) = (&self.row_columns[..], &self.row_coefficients[..]);
        let (x, excess) = (problem.unconstrained, &mut self.unconstrained_excess[..]);
        match self.row_width {
            1 => row_values::<1>(columns, coefficients, x, excess),
            2 => row_values::<2>(columns, coefficients, x, excess),
            3 => row_values::<3>(columns, coefficients, x, excess),
            4 => row_values::<4>(columns, coefficients, x, excess),
            width => {
                let rows = columns
                    .chunks_exact(width)
                    .zip(coefficients.chunks_exact(width));
                for (value, (columns, coefficients)) in excess.iter_mut().zip(rows) {
                    *value = sparse_dot(columns, coefficients, x);
                }
            }
        }
        let rows = self
            .unconstrained_excess
            .iter_mut()
            .zip(problem.bounds)
            .zip(
                self.row_tolerance
                    .iter_mut()
                    .zip(self.entry_tolerance.iter_mut().zip(&self.row_state)),
            );
        for ((excess, &bound), (tolerance, (entry, state))) in rows {
            *excess -= bound;
            *tolerance = problem.tolerance * bound.abs().max(1.0);
            *entry = if *state == RowState::Candidate {
                *tolerance
            } else {
                f64::INFINITY
            };
        }
        let p = if problem.terminal.is_some() {
            self.n_cone
        } else {
            0
        };
        if let Some((m_rows, offset, _)) = problem.terminal {
            for a in 0..p {
                self.cone_excess[a] = offset[a]
                    + dot(
                        &m_rows[a * self.n_u..(a + 1) * self.n_u],
                        problem.unconstrained,
                    );
            }
        }
        self.psi[..p].fill(0.0);
        self.cone_hints = [0.0; 2];
        self.enter_guess(n_cols);
        let mut cone;
        let mut iterations = 0;
        loop {
            if iterations >= max_iterations {
                return Err(ActiveSetStop::IterationLimit);
            }
            iterations += 1;
            cone = self
                .subproblem(problem, p, n_cols)
                .ok_or(ActiveSetStop::Uncertified)?;
            let k = self.free.len();
            let largest = self.target[..k]
                .iter()
                .fold(1.0_f64, |acc, v| acc.max(v.abs()));
            let dual_tolerance = 1e-11 * largest;
            if let Some((position, step)) = self.blocking_multiplier(k, dual_tolerance) {
                if step == 0.0 {
                    // The iterate does not move: every row of F at a zero multiplier that the
                    // subproblem wants negative leaves at once (a stale warm start's rows).
                    self.drop_zero_blocking(position, dual_tolerance);
                    continue;
                }
                for i in 0..k {
                    self.duals[i] += step * (self.target[i] - self.duals[i]);
                }
                for a in 0..p {
                    self.psi[a] += step * (self.psi_target[a] - self.psi[a]);
                }
                self.remove(position);
                continue;
            }
            self.duals[..k].copy_from_slice(&self.target[..k]);
            self.psi[..p].copy_from_slice(&self.psi_target[..p]);
            self.form_inputs(problem.unconstrained, p);
            let Some(row) = self.most_violated_row(problem) else {
                break;
            };
            let excess = self.unconstrained_excess[row];
            if self.append(row, excess, 0.0, n_cols) {
                continue;
            }
            self.swap_in_dependent(row, excess, n_cols)?;
        }
        let outcome = self.certify(problem, p, cone, iterations)?;
        // Remembered for the next step: the free rows (multipliers 0 included, they were
        // needed on the way).
        self.last_active.clear();
        self.last_active.extend_from_slice(&self.free);
        self.last_active.sort_unstable();
        self.shift_guess();
        Ok(outcome)
    }

    /// Warm start: the guessed rows enter with zero multipliers (a feasible dual point);
    /// dependent and implied ones are left out.
    fn enter_guess(&mut self, n_cols: usize) {
        for index in 0..self.guess.len() {
            let r = self.guess[index];
            if self.row_state[r] != RowState::Candidate {
                continue;
            }
            // A dependent guess is simply not used.
            let _ = self.append(r, self.unconstrained_excess[r], 0.0, n_cols);
        }
    }

    /// The blocking multiplier: the first of `F` to reach 0 on the way from `duals` to the
    /// subproblem's minimiser `target`, as `(position, step)`.
    fn blocking_multiplier(&self, k: usize, dual_tolerance: f64) -> Option<(usize, f64)> {
        let mut blocking: Option<(usize, f64)> = None;
        for i in 0..k {
            if self.target[i] < -dual_tolerance {
                let step = self.duals[i] / (self.duals[i] - self.target[i]);
                if blocking.is_none_or(|(_, best)| step < best) {
                    blocking = Some((i, step));
                }
            }
        }
        blocking
    }

    /// Removes the blocking row `blocking` and every row of `F` whose multiplier is 0 and
    /// whose subproblem multiplier is below `-dual_tolerance`: a step of length 0 toward the
    /// subproblem's minimiser, so the iterate (zero on those rows) stays where it is and stays
    /// dual feasible.
    fn drop_zero_blocking(&mut self, blocking: usize, dual_tolerance: f64) {
        for position in (0..self.free.len()).rev() {
            if position == blocking
                || (self.duals[position] == 0.0 && self.target[position] < -dual_tolerance)
            {
                self.remove(position);
            }
        }
    }

    /// The most violated row outside `F` at the current inputs, if any.
    fn most_violated_row(&mut self, problem: &StepProblem<'_>) -> Option<usize> {
        let (columns, coefficients) = (&self.row_columns[..], &self.row_coefficients[..]);
        let (bounds, tolerances) = (problem.bounds, &self.entry_tolerance[..]);
        let rows = (bounds, tolerances);
        let (x, values) = (&self.inputs[..], &mut self.row_values[..]);
        match self.row_width {
            1 => most_violated::<1>(columns, coefficients, x, rows, values),
            2 => most_violated::<2>(columns, coefficients, x, rows, values),
            3 => most_violated::<3>(columns, coefficients, x, rows, values),
            4 => most_violated::<4>(columns, coefficients, x, rows, values),
            width => {
                let mut entering = None;
                let mut largest = f64::NEG_INFINITY;
                let rows = columns
                    .chunks_exact(width)
                    .zip(coefficients.chunks_exact(width))
                    .zip(bounds.iter().zip(tolerances))
                    .zip(values.iter_mut());
                for (r, (((columns, coefficients), (&bound, &tolerance)), value)) in
                    rows.enumerate()
                {
                    *value = sparse_dot(columns, coefficients, x);
                    let excess = *value - bound;
                    if excess > tolerance && excess > largest {
                        largest = excess;
                        entering = Some(r);
                    }
                }
                entering
            }
        }
    }

    /// Row `row` depends on `F` (its solve `R'^-1 S_F,row` is in `column`): the ray
    /// `y_row = 1, y_F = -c` with `S_FF c = S_F,row` keeps `U` and lowers the dual objective at
    /// the rate of the violation; it stops when the first multiplier with `c_i > 0` reaches 0,
    /// and that row is swapped for `row`. No such multiplier: the rows are infeasible.
    fn swap_in_dependent(
        &mut self,
        row: usize,
        excess: f64,
        n_cols: usize,
    ) -> Result<(), ActiveSetStop> {
        let k = self.free.len();
        // `w = R'^-1 S_F,row` (left by the failed append) is kept: after the removal it is
        // rotated into the entering column's forward solve instead of being solved anew.
        self.dependent_solve[..k].copy_from_slice(&self.column[..k]);
        self.solve_factor(k);
        let mut blocking: Option<(usize, f64)> = None;
        for i in 0..k {
            let c = self.column[i];
            if c > 1e-12 {
                let step = self.duals[i] / c;
                if blocking.is_none_or(|(_, best)| step < best) {
                    blocking = Some((i, step));
                }
            }
        }
        let Some((position, step)) = blocking else {
            return Err(ActiveSetStop::Infeasible);
        };
        for i in 0..k {
            self.duals[i] -= step * self.column[i];
        }
        self.remove(position);
        // With `R` minus column `position` equal to `Q' [R_new; 0]` (the rotations `Q` of
        // the removal), `S_F',row = R_new' (Q w)[..k - 1]`: the new forward solve is `w`
        // rotated the same way.
        for (c, &(cos, sin)) in (position..).zip(&self.rotations) {
            let (x, y) = (self.dependent_solve[c], self.dependent_solve[c + 1]);
            self.dependent_solve[c] = cos * x + sin * y;
            self.dependent_solve[c + 1] = -sin * x + cos * y;
        }
        self.column[..k - 1].copy_from_slice(&self.dependent_solve[..k - 1]);
        if self.append_solved(row, excess, step, n_cols) {
            Ok(())
        } else {
            Err(ActiveSetStop::Uncertified)
        }
    }

    /// Minimises the dual over `(nu_F, psi)`: fills `target[..k]` and `psi_target[..p]`.
    fn subproblem(
        &mut self,
        problem: &StepProblem<'_>,
        p: usize,
        n_cols: usize,
    ) -> Option<ConeState> {
        let k = self.free.len();
        let mut cone = ConeState::default();
        self.psi_target[..p].fill(0.0);
        if let Some((_, _, radius)) = problem.terminal {
            self.cone_system(k, p, n_cols);
            if norm(&self.cone_rhs[..p]) > radius {
                cone = solve_cone(
                    &mut self.cone_matrix[..p * p],
                    &mut self.cone_vectors[..p * p],
                    &self.cone_rhs[..p],
                    &mut self.cone_rotated[..p],
                    &mut self.psi_target[..p],
                    radius,
                    problem.penalty,
                    &mut self.cone_hints,
                )?;
            }
        }
        // nu_F = R^-1 (2 u - V psi).
        let psi = &self.psi_target[..p];
        for (i, (target, &u)) in self.target[..k]
            .iter_mut()
            .zip(&self.residual_solve[..k])
            .enumerate()
        {
            *target = 2.0 * u - short_dot(&self.cone_solve[i * p..i * p + p], psi);
        }
        upper_solve(&self.factor, self.n_u, &mut self.target[..k]);
        self.target[..k]
            .iter()
            .all(|v| v.is_finite())
            .then_some(cone)
    }

    /// The cone part of the subproblem for `k` free rows: `cone_rhs = d = (M U0 + c) - V'u`
    /// and `cone_matrix = T = (S_MM - V'V) / 2`, in one pass over the rows of `V`.
    fn cone_system(&mut self, k: usize, p: usize, n_cols: usize) {
        let rhs = &mut self.cone_rhs[..p];
        let matrix = &mut self.cone_matrix[..p * p];
        rhs.copy_from_slice(&self.cone_excess[..p]);
        let (solved, residual) = (&self.cone_solve[..k * p], &self.residual_solve[..k]);
        match p {
            1 => cone_sums::<1>(solved, residual, rhs, matrix),
            2 => cone_sums::<2>(solved, residual, rhs, matrix),
            3 => cone_sums::<3>(solved, residual, rhs, matrix),
            4 => cone_sums::<4>(solved, residual, rhs, matrix),
            _ => {
                matrix.fill(0.0);
                for (row, &u) in solved.chunks_exact(p).zip(residual) {
                    for (a, (&va, coupling)) in
                        row.iter().zip(matrix.chunks_exact_mut(p)).enumerate()
                    {
                        rhs[a] -= va * u;
                        for (entry, &vb) in coupling[a..].iter_mut().zip(&row[a..]) {
                            *entry += va * vb;
                        }
                    }
                }
            }
        }
        let gram_start = self.n_rows * n_cols + self.n_rows;
        for a in 0..p {
            let gram = &self.gram[gram_start + a * n_cols..gram_start + a * n_cols + p];
            for b in a..p {
                let value = 0.5 * (gram[b] - matrix[a * p + b]);
                matrix[a * p + b] = value;
                matrix[b * p + a] = value;
            }
        }
    }

    /// `U = U0 - 1/2 (H^-1 A_F' nu_F + H^-1 M' psi)` from the current iterate.
    ///
    /// Sixteen (or eight) entries of `U` at a time stay in registers while every column is
    /// subtracted (each entry sees the same operations in the same order as one column at a
    /// time).
    fn form_inputs(&mut self, unconstrained: &[f64], p: usize) {
        const BLOCK: usize = 8;
        let n = self.n_u;
        self.weighted_columns.clear();
        let columns = self
            .free
            .iter()
            .copied()
            .zip(self.duals.iter().copied())
            .chain((0..p).map(|a| (self.n_rows + a, self.psi[a])));
        for (column, weight) in columns {
            if weight != 0.0 {
                self.weighted_columns.push((column * n, 0.5 * weight));
            }
        }
        let columns = &self.weighted_columns;
        let mut start = 0;
        while start + 2 * BLOCK <= n {
            subtract_columns::<{ 2 * BLOCK }>(
                &unconstrained[start..],
                &self.inverse_columns[start..],
                columns,
                &mut self.inputs[start..],
            );
            start += 2 * BLOCK;
        }
        if start + BLOCK <= n {
            subtract_columns::<BLOCK>(
                &unconstrained[start..],
                &self.inverse_columns[start..],
                columns,
                &mut self.inputs[start..],
            );
            start += BLOCK;
        }
        let blocked = start;
        for i in blocked..n {
            let mut value = unconstrained[i];
            for &(offset, half_weight) in columns {
                value -= half_weight * self.inverse_columns[offset + i];
            }
            self.inputs[i] = value;
        }
    }

    /// Adds row `r` (with `A U0 - beta` entry `excess` and multiplier `dual`) to `F` by one
    /// new column of `R`; false (nothing changed, the new column's solve `R'^-1 S_F,r` left in
    /// `column`) when it depends on `F`.
    fn append(&mut self, r: usize, excess: f64, dual: f64, n_cols: usize) -> bool {
        let k = self.free.len();
        // S_F,r gathered from row r of the symmetric S: one contiguous row, not k strided ones.
        let gram_row = &self.gram[r * n_cols..(r + 1) * n_cols];
        for (entry, &f) in self.column[..k].iter_mut().zip(&self.free) {
            *entry = gram_row[f];
        }
        self.forward_factor(k);
        self.append_solved(r, excess, dual, n_cols)
    }

    /// [`Self::append`] with `column[..k]` already `R'^-1 S_F,r`.
    #[inline]
    fn append_solved(&mut self, r: usize, excess: f64, dual: f64, n_cols: usize) -> bool {
        let k = self.free.len();
        let n = self.n_u;
        if k == n {
            // m N independent rows already: any further one is dependent.
            return false;
        }
        let diagonal = self.gram[r * n_cols + r];
        let pivot_squared = diagonal - dot(&self.column[..k], &self.column[..k]);
        if !(diagonal > 0.0 && pivot_squared > 1e-10 * diagonal) {
            return false;
        }
        let pivot = pivot_squared.sqrt();
        let column_start = k * n;
        self.factor[column_start..column_start + k].copy_from_slice(&self.column[..k]);
        self.factor[column_start + k] = pivot;
        self.residual_solve[k] =
            (excess - dot(&self.column[..k], &self.residual_solve[..k])) / pivot;
        let p = self.n_cone;
        let (solved, new_row) = self.cone_solve.split_at_mut(k * p);
        let new_row = &mut new_row[..p];
        new_row.copy_from_slice(&self.gram[r * n_cols + self.n_rows..r * n_cols + self.n_rows + p]);
        let column = &self.column[..k];
        match p {
            0 => {}
            1 => subtract_rows::<1>(solved, column, new_row),
            2 => subtract_rows::<2>(solved, column, new_row),
            3 => subtract_rows::<3>(solved, column, new_row),
            4 => subtract_rows::<4>(solved, column, new_row),
            _ => {
                for (row, &c) in solved.chunks_exact(p).zip(column) {
                    for (out, &v) in new_row.iter_mut().zip(row) {
                        *out -= c * v;
                    }
                }
            }
        }
        for out in new_row.iter_mut() {
            *out /= pivot;
        }
        self.free.push(r);
        self.row_state[r] = RowState::Free;
        self.entry_tolerance[r] = f64::INFINITY;
        self.duals.push(dual);
        true
    }

    /// `column[..k] <- R'^-1 column[..k]`.
    fn forward_factor(&mut self, k: usize) {
        transpose_solve(&self.factor, self.n_u, &mut self.column[..k]);
    }

    /// `column[..k] <- R^-1 column[..k]`: after [`Self::forward_factor`], `S_FF^-1 S_F,r`.
    fn solve_factor(&mut self, k: usize) {
        upper_solve(&self.factor, self.n_u, &mut self.column[..k]);
    }

    /// Removes the free row at `position`: its column leaves `R`, and Givens rotations on
    /// the rows below restore the triangle (applied to `u` and `V` as well).
    ///
    /// One column at a time: old column `j + 1` moves to slot `j` and passes through the
    /// rotations already found (rows `position..=j`, carried down the column in registers),
    /// and its last two entries give the next rotation. Every entry sees the rotations in the
    /// same order as row pair by row pair over all columns, with contiguous memory.
    fn remove(&mut self, position: usize) {
        let k = self.free.len();
        let n = self.n_u;
        let p = self.n_cone;
        self.rotations.clear();
        for j in position..k - 1 {
            let (head, tail) = self.factor.split_at_mut((j + 1) * n);
            let from = &tail[..j + 2];
            let to = &mut head[j * n..j * n + j + 2];
            to[..position].copy_from_slice(&from[..position]);
            let mut carried = from[position];
            for ((out, &below), &(cos, sin)) in to[position..j]
                .iter_mut()
                .zip(&from[position + 1..=j])
                .zip(&self.rotations)
            {
                *out = cos * carried + sin * below;
                carried = -sin * carried + cos * below;
            }
            let (a, b) = (carried, from[j + 1]);
            // A plain square root, not `hypot` (a tenth of the rotation's cost): the entries
            // of R are the square roots of Gram entries, far from overflow or underflow.
            let radius = (a * a + b * b).sqrt();
            self.rotations.push((a / radius, b / radius));
            to[j] = radius;
            to[j + 1] = 0.0;
        }
        for (c, &(cos, sin)) in (position..).zip(&self.rotations) {
            let (x, y) = (self.residual_solve[c], self.residual_solve[c + 1]);
            self.residual_solve[c] = cos * x + sin * y;
            self.residual_solve[c + 1] = -sin * x + cos * y;
            let (upper, lower) = self.cone_solve[c * p..(c + 2) * p].split_at_mut(p);
            for (x, y) in upper.iter_mut().zip(lower.iter_mut()) {
                let (a, b) = (*x, *y);
                *x = cos * a + sin * b;
                *y = -sin * a + cos * b;
            }
        }
        let row = self.free.remove(position);
        self.row_state[row] = RowState::Candidate;
        self.entry_tolerance[row] = self.row_tolerance[row];
        self.duals.remove(position);
    }

    /// Checks the KKT conditions of the full problem at the final iterate and fills the
    /// per-row multipliers and the cone residual.
    fn certify(
        &mut self,
        problem: &StepProblem<'_>,
        p: usize,
        cone: ConeState,
        iterations: u32,
    ) -> Result<ActiveSetOutcome, ActiveSetStop> {
        if !self.inputs.iter().all(|v| v.is_finite()) {
            return Err(ActiveSetStop::Uncertified);
        }
        self.row_duals.fill(0.0);
        for (&r, &nu) in self.free.iter().zip(&self.duals) {
            // Multipliers within the dual tolerance of 0 are 0.
            self.row_duals[r] = nu.max(0.0);
        }
        // Primal feasibility of the free rows (they hold as equalities by construction).
        for &r in &self.free {
            let bound = problem.bounds[r];
            if self.row_value(r, &self.inputs) - bound > self.row_tolerance[r] {
                return Err(ActiveSetStop::Uncertified);
            }
        }
        let mut slack = cone.slack;
        let mut slack_dual = 0.0;
        if let Some((m_rows, offset, radius)) = problem.terminal {
            let n = self.n_u;
            for a in 0..p {
                self.cone_residual[a] = offset[a] + dot(&m_rows[a * n..(a + 1) * n], &self.inputs);
            }
            let (linear, quadratic) = problem.penalty;
            let residual_norm = norm(&self.cone_residual[..p]);
            let tolerance = 1e-9 * (1.0 + radius + slack);
            if cone.scale == 0.0 {
                if residual_norm > radius + tolerance {
                    return Err(ActiveSetStop::Uncertified);
                }
            } else {
                // Complementarity: r = kappa psi on the boundary ||r|| = lambda + sigma.
                let misfit: f64 = self.cone_residual[..p]
                    .iter()
                    .zip(&self.psi[..p])
                    .map(|(r, v)| (r - cone.kappa * v).powi(2))
                    .sum::<f64>()
                    .sqrt();
                if misfit > tolerance || (residual_norm - radius - slack).abs() > tolerance {
                    return Err(ActiveSetStop::Uncertified);
                }
                if slack > 0.0 {
                    slack = residual_norm - radius;
                }
            }
            slack_dual = linear + 2.0 * quadratic * slack - cone.scale;
            // Relative to the multipliers: with a quadratic penalty t = linear + 2 quadratic
            // sigma can be thousands.
            let dual_tolerance = 1e-9 * (1.0 + linear + cone.scale);
            if slack_dual < -dual_tolerance || (slack > 0.0 && slack_dual > dual_tolerance) {
                return Err(ActiveSetStop::Uncertified);
            }
        }
        Ok(ActiveSetOutcome {
            slack,
            slack_dual: slack_dual.max(0.0),
            cone_scale: cone.scale,
            iterations,
        })
    }
}

/// `out[..B] = start[..B] - sum_c half_weight_c columns[offset_c..offset_c + B]` over the
/// weighted columns in order, the `B` sums in registers.
#[inline]
fn subtract_columns<const B: usize>(
    start: &[f64],
    columns: &[f64],
    weighted: &[(usize, f64)],
    out: &mut [f64],
) {
    let mut block: [f64; B] = start[..B].try_into().expect("B entries");
    for &(offset, half_weight) in weighted {
        let z: &[f64; B] = columns[offset..offset + B].try_into().expect("B entries");
        for (entry, value) in block.iter_mut().zip(z) {
            *entry -= half_weight * value;
        }
    }
    out[..B].copy_from_slice(&block);
}

/// `rhs -= V'u` and `matrix = V'V` (the upper triangle, row-major `P x P`) over the rows of
/// `V` (`solved`, `P` per row) and the entries of `u`, for the cone size `P` known at compile
/// time: the sums stay in registers, added in the same order as the general loop.
fn cone_sums<const P: usize>(solved: &[f64], u: &[f64], rhs: &mut [f64], matrix: &mut [f64]) {
    let mut excess: [f64; P] = rhs[..P].try_into().expect("P entries");
    let mut coupling = [[0.0; P]; P];
    for (row, &weight) in solved.chunks_exact(P).zip(u) {
        for a in 0..P {
            excess[a] -= row[a] * weight;
            for b in a..P {
                coupling[a][b] += row[a] * row[b];
            }
        }
    }
    rhs[..P].copy_from_slice(&excess);
    for a in 0..P {
        for b in a..P {
            matrix[a * P + b] = coupling[a][b];
        }
    }
}

/// `out -= sum_i c_i V_i` over the rows `V_i` of `solved` (`P` per row), in row order, with
/// `out` in registers.
fn subtract_rows<const P: usize>(solved: &[f64], c: &[f64], out: &mut [f64]) {
    let mut sum: [f64; P] = out[..P].try_into().expect("P entries");
    for (row, &weight) in solved.chunks_exact(P).zip(c) {
        for a in 0..P {
            sum[a] -= weight * row[a];
        }
    }
    out[..P].copy_from_slice(&sum);
}

/// `a . b`: in order for fewer than four entries (what [`dot`] does with them, without its
/// setup), else [`dot`].
#[inline]
fn short_dot(a: &[f64], b: &[f64]) -> f64 {
    if a.len() < 4 {
        let mut sum = 0.0;
        for (x, y) in a.iter().zip(b) {
            sum += x * y;
        }
        sum
    } else {
        dot(a, b)
    }
}

/// The first row of the largest excess `a_r' x - bound_r` above `tolerance_r` (rows of `W`
/// entries, `W` known at compile time), if any.
fn most_violated<const W: usize>(
    columns: &[usize],
    coefficients: &[f64],
    x: &[f64],
    (bounds, tolerances): (&[f64], &[f64]),
    values: &mut [f64],
) -> Option<usize> {
    // Two simple passes (the row values, then the comparisons) compile to far fewer
    // instructions than one loop doing both.
    row_values::<W>(columns, coefficients, x, values);
    let mut entering = None;
    let mut largest = f64::NEG_INFINITY;
    for (r, (&value, (&bound, &tolerance))) in
        values.iter().zip(bounds.iter().zip(tolerances)).enumerate()
    {
        let excess = value - bound;
        // `excess > tolerance && excess > largest`, neither being NaN (a plain comparison,
        // not `f64::max` and its NaN handling).
        let threshold = if tolerance > largest {
            tolerance
        } else {
            largest
        };
        if excess > threshold {
            largest = excess;
            entering = Some(r);
        }
    }
    entering
}

/// `values_r = a_r' x` for rows of `W` entries (the products added in entry order, as
/// [`sparse_dot`]), the row width known at compile time.
fn row_values<const W: usize>(
    columns: &[usize],
    coefficients: &[f64],
    x: &[f64],
    values: &mut [f64],
) {
    for ((value, columns), coefficients) in values
        .iter_mut()
        .zip(columns.chunks_exact(W))
        .zip(coefficients.chunks_exact(W))
    {
        let mut sum = 0.0;
        for i in 0..W {
            sum += coefficients[i] * x[columns[i]];
        }
        *value = sum;
    }
}

/// `sum_i coefficients_i x[columns_i]`, in order.
#[inline]
fn sparse_dot(columns: &[usize], coefficients: &[f64], x: &[f64]) -> f64 {
    let mut sum = 0.0;
    for (&c, &a) in columns.iter().zip(coefficients) {
        sum += a * x[c];
    }
    sum
}

/// `x <- R'^-1 x` for the upper triangle `R` stored as in [`upper_solve`] (`k = x.len()`):
/// `x_i = (x_i - R(0..i, i) . x(0..i)) / R(i, i)`, the dot product with column `i`.
///
/// Four rows at a time: rows `i..i + 4` share `x(0..i)`, loaded once for the four dot
/// products ([`dot_quad`]); their `4 x 4` triangle follows.
fn transpose_solve(factor: &[f64], n: usize, x: &mut [f64]) {
    let k = x.len();
    let mut i = 0;
    while i + 3 < k {
        let (solved, rest) = x.split_at_mut(i);
        let column = |j: usize| &factor[(i + j) * n..(i + j) * n + i];
        let sums = dot_quad([column(0), column(1), column(2), column(3)], solved);
        // R(i + a, i + b) for the 4 x 4 triangle.
        let entry = |a: usize, b: usize| factor[(i + b) * n + i + a];
        let x0 = (rest[0] - sums[0]) / entry(0, 0);
        let x1 = (rest[1] - (sums[1] + entry(0, 1) * x0)) / entry(1, 1);
        let x2 = (rest[2] - (sums[2] + entry(0, 2) * x0 + entry(1, 2) * x1)) / entry(2, 2);
        let x3 = (rest[3] - (sums[3] + entry(0, 3) * x0 + entry(1, 3) * x1 + entry(2, 3) * x2))
            / entry(3, 3);
        rest[..4].copy_from_slice(&[x0, x1, x2, x3]);
        i += 4;
    }
    while i < k {
        let sum = dot(&factor[i * n..i * n + i], &x[..i]);
        x[i] = (x[i] - sum) / factor[i * n + i];
        i += 1;
    }
}

/// `columns[r] . x` for four columns of `x`'s length, each in two interleaved partial sums,
/// `x` loaded once for all four.
#[inline]
fn dot_quad(columns: [&[f64]; 4], x: &[f64]) -> [f64; 4] {
    let n = x.len();
    let columns = columns.map(|c| &c[..n]);
    let mut sums = [[0.0; 2]; 4];
    for c in 0..n / 2 {
        let xs: &[f64; 2] = x[2 * c..2 * c + 2].try_into().expect("two entries");
        for (sum, column) in sums.iter_mut().zip(&columns) {
            let a: &[f64; 2] = column[2 * c..2 * c + 2].try_into().expect("two entries");
            sum[0] += a[0] * xs[0];
            sum[1] += a[1] * xs[1];
        }
    }
    let mut out = [0.0; 4];
    for ((out, sum), column) in out.iter_mut().zip(&sums).zip(&columns) {
        *out = sum[0] + sum[1];
        if n % 2 == 1 {
            *out += column[n - 1] * x[n - 1];
        }
    }
    out
}

/// `x <- R^-1 x` for the upper triangle `R` stored column-major with leading dimension `n`
/// (column `j` contiguous from `j n`), `k = x.len()`: column-oriented back substitution, so
/// that the inner loop runs over a contiguous column.
///
/// Four columns at a time: their 4 x 4 triangle first, then the rows above take the four
/// columns in one pass (loaded and stored once instead of four times). Every entry sees the
/// same subtractions in the same order as column by column.
fn upper_solve(factor: &[f64], n: usize, x: &mut [f64]) {
    let mut end = x.len();
    while end >= 4 {
        let start = end - 4;
        let (head, block) = x.split_at_mut(start);
        let block: &mut [f64; 4] = (&mut block[..4]).try_into().expect("four entries");
        // R(start + i, start + j) for the 4 x 4 triangle.
        let entry = |i: usize, j: usize| factor[(start + j) * n + start + i];
        block[3] /= entry(3, 3);
        block[2] -= block[3] * entry(2, 3);
        block[1] -= block[3] * entry(1, 3);
        block[0] -= block[3] * entry(0, 3);
        block[2] /= entry(2, 2);
        block[1] -= block[2] * entry(1, 2);
        block[0] -= block[2] * entry(0, 2);
        block[1] /= entry(1, 1);
        block[0] -= block[1] * entry(0, 1);
        block[0] /= entry(0, 0);
        let values = [block[3], block[2], block[1], block[0]];
        let columns = [
            &factor[(start + 3) * n..(start + 3) * n + start],
            &factor[(start + 2) * n..(start + 2) * n + start],
            &factor[(start + 1) * n..(start + 1) * n + start],
            &factor[start * n..start * n + start],
        ];
        for (i, entry) in head.iter_mut().enumerate() {
            *entry = *entry
                - values[0] * columns[0][i]
                - values[1] * columns[1][i]
                - values[2] * columns[2][i]
                - values[3] * columns[3][i];
        }
        end = start;
    }
    for j in (0..end).rev() {
        let column = &factor[j * n..j * n + j + 1];
        let (head, tail) = x.split_at_mut(j);
        let value = tail[0] / column[j];
        tail[0] = value;
        for (entry, &r) in head.iter_mut().zip(&column[..j]) {
            *entry -= value * r;
        }
    }
}

/// The minimiser of `1/2 psi' T psi - d' psi + h(||psi||)` for `||d|| > lambda` (`T` in
/// `matrix`, overwritten by its eigenvalues; `psi` written to `psi`): `(T + kappa I) psi = d`
/// with `kappa` the root of the complementarity of the cone and the slack, found by
/// [`log_newton`] to rounding level, starting from `hints` (the boundary and slack roots of
/// the previous call, updated here). `None` when no finite root exists.
///
/// In the eigenbasis of `T` (eigenvalues `e_j`, `d` rotated to `r_j`) everything is a sum of
/// `p` terms: `m(kappa) = ||psi|| = sqrt(sum r_j^2 / (e_j + kappa)^2)` decreases,
/// `R(kappa) = kappa m(kappa)` (the norm of the cone residual) increases, and
/// `dm/dkappa = -sum r_j^2 / (e_j + kappa)^3 / m`.
fn solve_cone(
    matrix: &mut [f64],
    vectors: &mut [f64],
    d: &[f64],
    rotated: &mut [f64],
    psi: &mut [f64],
    radius: f64,
    (linear, quadratic): (f64, f64),
    hints: &mut [f64; 2],
) -> Option<ConeState> {
    let p = d.len();
    let trace: f64 = (0..p).map(|a| matrix[a * p + a]).sum();
    symmetric_eigen(matrix, p, vectors);
    for (j, value) in rotated.iter_mut().enumerate() {
        let mut sum = 0.0;
        for i in 0..p {
            sum += vectors[i * p + j] * d[i];
        }
        *value = sum;
    }
    // T is positive semidefinite; rounding may leave tiny negative eigenvalues.
    for j in 0..p {
        matrix[j * p + j] = matrix[j * p + j].max(0.0);
    }
    let eigenvalues = &*matrix;
    let rotated = &*rotated;
    // (m, R, dm/dlog kappa, dR/dlog kappa) at kappa.
    let norms = |kappa: f64| -> (f64, f64, f64, f64) {
        let (mut squared, mut cubed) = (0.0, 0.0);
        for j in 0..p {
            let inverse = 1.0 / (eigenvalues[j * p + j] + kappa);
            let term = rotated[j] * rotated[j] * inverse * inverse;
            squared += term;
            cubed += term * inverse;
        }
        let m = squared.sqrt();
        let dm = if m > 0.0 { -kappa * cubed / m } else { 0.0 };
        (m, kappa * m, dm, kappa * (m + dm))
    };
    let scale = trace.abs().max(norm(d)).max(f64::MIN_POSITIVE);
    // Below `1e-12 scale` the rounding in `T` (often singular when the free rows fix some
    // terminal outputs) would dominate.
    let low = scale * 1e-12;
    let high = scale * 1e16 / radius.min(1.0);
    let on_boundary = if norms(low).1 >= radius {
        None
    } else {
        Some(log_newton(low, high, hints[0], |kappa| {
            let (_, r, _, dr) = norms(kappa);
            (r - radius, dr)
        }))
    };
    if let Some(kappa) = on_boundary {
        hints[0] = kappa;
    }
    let kappa = match on_boundary {
        Some(kappa) if norms(kappa).0 <= linear => kappa,
        _ => {
            let start = on_boundary.unwrap_or(low);
            // The slack's complementarity: ||psi|| = linear + 2 quadratic (R - lambda).
            let kappa = log_newton(start, high, hints[1], |kappa| {
                let (m, r, dm, dr) = norms(kappa);
                (
                    linear + 2.0 * quadratic * (r - radius) - m,
                    2.0 * quadratic * dr - dm,
                )
            });
            hints[1] = kappa;
            kappa
        }
    };
    for (a, out) in psi.iter_mut().enumerate() {
        let mut sum = 0.0;
        for j in 0..p {
            sum += vectors[a * p + j] * rotated[j] / (eigenvalues[j * p + j] + kappa);
        }
        *out = sum;
    }
    let cone_scale = norm(psi);
    let mut slack = (kappa * cone_scale - radius).max(0.0);
    if on_boundary == Some(kappa) {
        slack = 0.0;
    }
    (cone_scale.is_finite() && kappa.is_finite()).then_some(ConeState {
        slack,
        scale: cone_scale,
        kappa,
    })
}

/// Which of the per-step constraints `c_i . u <= upper_i` are implied by two others:
/// `c_i = alpha c_j + beta c_k` with `alpha, beta >= 0` (to `1e-12` relative) and
/// `upper_i >= alpha upper_j + beta upper_k`, the generators `j, k` not implied themselves.
/// With the product transform and `v_min = 0`, `-v <= 0` is the sum of the two steering rows
/// `+-(v tan delta) - tan(delta_max) v <= 0` divided by `2 tan(delta_max)`.
pub(crate) fn implied_constraints(coefficients: &[&[f64]], upper: &[f64]) -> Vec<bool> {
    let n = coefficients.len();
    let mut implied = vec![false; n];
    for i in 0..n {
        let target = coefficients[i];
        let scale = norm(target).max(f64::MIN_POSITIVE);
        'pairs: for j in 0..n {
            for k in j + 1..n {
                if i == j || i == k || implied[j] || implied[k] {
                    continue;
                }
                let (a, b) = (coefficients[j], coefficients[k]);
                let (aa, ab, bb) = (dot(a, a), dot(a, b), dot(b, b));
                let determinant = aa * bb - ab * ab;
                if determinant <= 1e-12 * aa * bb {
                    continue;
                }
                let (at, bt) = (dot(a, target), dot(b, target));
                let alpha = (bb * at - ab * bt) / determinant;
                let beta = (aa * bt - ab * at) / determinant;
                let misfit: f64 = target
                    .iter()
                    .zip(a.iter().zip(b))
                    .map(|(t, (x, y))| (t - alpha * x - beta * y).powi(2))
                    .sum::<f64>()
                    .sqrt();
                if misfit <= 1e-12 * scale
                    && alpha >= 0.0
                    && beta >= 0.0
                    && upper[i] >= alpha * upper[j] + beta * upper[k]
                {
                    implied[i] = true;
                    break 'pairs;
                }
            }
        }
    }
    implied
}

/// The root in `[low, high]` of an increasing `h` with `h(low) < 0 <= h(high)`, given as
/// `kappa -> (h, dh / dlog kappa)`: Newton steps on `log kappa`, kept inside the bracket (a
/// step that leaves it is replaced by the bracket's geometric midpoint), the bracket narrowed
/// by the sign at every point, until the step or the bracket is one rounding wide. The
/// functions of [`solve_cone`] are smooth and monotone in `log kappa`, so a handful of steps
/// replace the sixty halvings a bisection needs over the bracket's 28 decades.
///
/// `start`, when inside the bracket, is the first point instead of the geometric midpoint
/// (the root of the previous iteration's system, usually close).
fn log_newton(low: f64, high: f64, start: f64, h: impl Fn(f64) -> (f64, f64)) -> f64 {
    let (mut low, mut high) = (low, high);
    let mut kappa = if start > low && start < high {
        start
    } else {
        (low * high).sqrt()
    };
    for _ in 0..200 {
        let (value, slope) = h(kappa);
        if value == 0.0 {
            return kappa;
        }
        if value < 0.0 {
            low = kappa;
        } else {
            high = kappa;
        }
        let midpoint = (low * high).sqrt();
        if midpoint <= low || midpoint >= high {
            return high;
        }
        let newton = kappa * (-value / slope).exp();
        let next = if slope > 0.0 && newton > low && newton < high {
            newton
        } else {
            midpoint
        };
        if (next - kappa).abs() <= 4.0 * f64::EPSILON * kappa {
            return next;
        }
        kappa = next;
    }
    high
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A row `a' U <= upper` with the coefficients `entries` and no previous-input term.
    fn row(entries: &[(usize, f64)], upper: f64) -> LinearRow {
        LinearRow {
            entries: entries.to_vec(),
            upper,
            previous: None,
        }
    }

    /// The solver of three rows on two variables with `H = I` (no cone, no rate rows).
    fn identity_solver(rows: &[LinearRow]) -> DualActiveSet {
        let identity = [1.0, 0.0, 0.0, 1.0];
        DualActiveSet::new((&identity, &identity), 2, rows, &[], (3, 0, 3), &[false; 3])
    }

    #[test]
    fn the_speed_row_is_implied_by_the_steering_rows() {
        // -v <= 0 = (r3 + r4) / (2 t) with r3,4 = (-t, +-1) . u <= 0; v <= 10 is not implied.
        let t = 0.5_f64.tan();
        let rows: [&[f64]; 4] = [&[1.0, 0.0], &[-1.0, 0.0], &[-t, 1.0], &[-t, -1.0]];
        let implied = implied_constraints(&rows, &[10.0, 0.0, 0.0, 0.0]);
        assert_eq!(implied, [false, true, false, false]);
        // With v >= 1 the speed row is no longer implied.
        let implied = implied_constraints(&rows, &[10.0, -1.0, 0.0, 0.0]);
        assert_eq!(implied, [false, false, false, false]);
        // Of two equal rows, exactly one is implied.
        let twice: [&[f64]; 2] = [&[1.0, 0.0], &[1.0, 0.0]];
        assert_eq!(implied_constraints(&twice, &[1.0, 1.0]), [false, false]);
    }

    #[test]
    fn log_newton_finds_the_root_of_a_monotone_function() {
        // h = rho^2 - 2, dh/dlog rho = 2 rho^2: the root sqrt(2).
        let root = log_newton(1e-10, 1e10, 0.0, |rho| (rho * rho - 2.0, 2.0 * rho * rho));
        assert!((root - 2.0_f64.sqrt()).abs() < 1e-14);
        // From a start inside the bracket, on either side of the root.
        for start in [1e-3, 1.0, 1.5, 1e6] {
            let root = log_newton(1e-10, 1e10, start, |rho| (rho * rho - 2.0, 2.0 * rho * rho));
            assert!((root - 2.0_f64.sqrt()).abs() < 1e-14);
        }
        // A wrong slope (0) falls back to halving the bracket and still converges.
        let root = log_newton(1e-10, 1e10, 0.0, |rho| (rho * rho - 2.0, 0.0));
        assert!((root - 2.0_f64.sqrt()).abs() < 1e-14);
    }

    /// `H = I` (2 variables), rows `u_0 <= 1`, `u_1 <= 1`, `u_0 + u_1 <= 1.5`, no cone,
    /// `U0 = (2, 2)`: the optimum is the projection onto the polytope, `(0.75, 0.75)` with only
    /// the sum row active, multiplier `2 (2 - 0.75) = 2.5` (stationarity `2 (U - U0) + nu = 0`).
    #[test]
    fn cold_start_reaches_the_projection_with_a_drop() {
        let rows = vec![
            row(&[(0, 1.0)], 1.0),
            row(&[(1, 1.0)], 1.0),
            row(&[(0, 1.0), (1, 1.0)], 1.5),
        ];
        let mut solver = identity_solver(&rows);
        let problem = StepProblem {
            unconstrained: &[2.0, 2.5],
            bounds: &[1.0, 1.0, 1.5],
            terminal: None,
            penalty: (1e3, 0.0),
            tolerance: 1e-12,
        };
        // U0 = (2, 2.5): the projection onto u_0 + u_1 <= 1.5 is (0.5, 1.0), on the u_1 bound;
        // with u_1 <= 1 and the sum row both active, U = (0.5, 1), nu_sum = 2 (2 - 0.5) = 3,
        // nu_1 = 2 (2.5 - 1) - 3 = 0: a degenerate vertex. Any certified point must be U.
        let outcome = solver.solve(&problem, 20).expect("certified");
        assert!(outcome.iterations >= 2);
        let u = solver.inputs();
        assert!(
            (u[0] - 0.5).abs() < 1e-12 && (u[1] - 1.0).abs() < 1e-12,
            "{u:?}"
        );
        let nu = solver.row_duals();
        assert!(nu[0].abs() < 1e-12);
        assert!((nu[2] - 3.0).abs() < 1e-10 && nu[1].abs() < 1e-10, "{nu:?}");
        // U0 = (2, 2): the sum row is the most violated (by 2.5), and the projection onto it
        // satisfies the bound rows: U = (0.75, 0.75), nu_sum = 2.5 and the others 0.
        let problem = StepProblem {
            unconstrained: &[2.0, 2.0],
            ..problem
        };
        solver.set_guess(&[]);
        solver.solve(&problem, 20).expect("certified");
        let u = solver.inputs();
        assert!(
            (u[0] - 0.75).abs() < 1e-12 && (u[1] - 0.75).abs() < 1e-12,
            "{u:?}"
        );
        let nu = solver.row_duals();
        assert!(
            (nu[2] - 2.5).abs() < 1e-10 && nu[0] == 0.0 && nu[1] == 0.0,
            "{nu:?}"
        );
    }

    #[test]
    fn a_wrong_vertex_guess_is_left_by_a_swap() {
        // H = I, U0 = (1.1, 1.6): the projection onto u_0 + 2 u_1 <= 2.5 is U0 - 0.36 (1, 2) =
        // (0.74, 0.88), inside the bounds u_0 <= 1 and u_1 <= 1, so the optimum has the sum
        // row alone, nu_sum = 0.72 (stationarity 2 (U - U0) + nu a = 0). The guess is the
        // vertex of the two bounds (1, 1), multipliers 0.2 and 1.2, where the sum row is
        // violated: it depends on them (S_FF^-1 S_F,sum = (1, 2)) and is swapped in for u_0's
        // bound (ratio 0.2 / 1 < 1.2 / 2) at position 0, the removal's rotation carried to its
        // forward solve ((1, 2) rotated to (2, .)); then u_1's bound leaves by a positive step.
        let rows = vec![
            row(&[(0, 1.0)], 1.0),
            row(&[(1, 1.0)], 1.0),
            row(&[(0, 1.0), (1, 2.0)], 2.5),
        ];
        let mut solver = identity_solver(&rows);
        let problem = StepProblem {
            unconstrained: &[1.1, 1.6],
            bounds: &[1.0, 1.0, 2.5],
            terminal: None,
            penalty: (1e3, 0.0),
            tolerance: 1e-12,
        };
        solver.set_guess(&[0, 1]);
        let outcome = solver.solve(&problem, 20).expect("certified");
        // The guess's subproblem and the swap, the removal, the final check.
        assert_eq!(outcome.iterations, 3);
        let u = solver.inputs();
        assert!(
            (u[0] - 0.74).abs() < 1e-12 && (u[1] - 0.88).abs() < 1e-12,
            "{u:?}"
        );
        let nu = solver.row_duals();
        assert!(
            (nu[2] - 0.72).abs() < 1e-12 && nu[0] == 0.0 && nu[1] == 0.0,
            "{nu:?}"
        );
        assert_eq!(solver.last_active(), &[2]);
    }

    #[test]
    fn contradicting_rows_are_reported_infeasible() {
        // u <= -1 and -u <= -1 (u >= 1) cannot both hold.
        let rows = vec![row(&[(0, 1.0)], -1.0), row(&[(0, -1.0)], -1.0)];
        let mut solver =
            DualActiveSet::new((&[1.0], &[1.0]), 1, &rows, &[], (2, 0, 2), &[false; 2]);
        let problem = StepProblem {
            unconstrained: &[0.0],
            bounds: &[-1.0, -1.0],
            terminal: None,
            penalty: (1e3, 0.0),
            tolerance: 1e-12,
        };
        assert_eq!(
            solver.solve(&problem, 20).err(),
            Some(ActiveSetStop::Infeasible)
        );
        assert_eq!(
            solver.solve(&problem, 1).err(),
            Some(ActiveSetStop::IterationLimit)
        );
    }
}
