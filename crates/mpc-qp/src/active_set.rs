//! The exact active-set path of [`crate::CondensedQp`]: the equality-constrained QP on a guessed
//! set of active rows (the terminal cone included exactly), solved through precomputed
//! products with the Cholesky factor of `H`, and accepted only when it satisfies the KKT
//! conditions of the full problem.
//!
//! Notation (module documentation of [`crate::CondensedQp`]): the objective is
//! `f(U, sigma) = U' H U + 2 g' U + linear sigma + quadratic sigma^2`, the polyhedral rows are
//! `a_r' U <= beta_r` with multipliers `nu_r >= 0`, the slack row is `-sigma <= 0` with
//! multiplier `z_s`, and the terminal cone is `(lambda + sigma, r(U)) in SOC`,
//! `r(U) = M U + c` (`M = L' Theta_N`, `c = L'(Y_free,N - Y_r,N)`), with multiplier `(t, w)`.
//!
//! For an active set `A` the stationarity `2 H U + 2 g + A_A' nu + M' psi = 0` with
//! `psi = -w = mu r(U)`, `mu = t / ||r||` gives `U = U0 - 1/2 H^-1 (A_A' nu + M' psi)`,
//! `U0 = -H^-1 g`. With `J = [A_A; M]`, `S = J H^-1 J'` (every entry precomputed once as
//! `Y' Y`, `Y = L_H^-1 J'`) and `rho = 1 / mu`, the active rows `A_A U = beta_A` and
//! `rho psi = r(U)` become the small system
//! `[S_AA/2, S_AM/2; S_MA/2, S_MM/2 + rho I] [nu; psi] = [A_A U0 - beta_A; M U0 + c]`.
//! Eliminating `nu` leaves `(T + rho I) psi = d` with `T = (S_MM - S_MA S_AA^-1 S_AM) / 2`
//! and `d = M U0 + c - S_MA S_AA^-1 (A_A U0 - beta_A)`; `d` is `r(U)` of the equality QP
//! without the cone. So:
//! - `||d|| <= lambda`: the cone is inactive, `psi = 0`, `sigma = 0`, `z_s = linear`;
//! - otherwise `||r|| = rho ||(T + rho I)^-1 d||` increases with `rho` from its value at
//!   `rho -> 0` to `||d||`, and `t = ||psi||` decreases: the cone is active with
//!   `||r|| = lambda`, `sigma = 0`, `z_s = linear - t` when `t <= linear` at that root,
//!   else `sigma = ||r|| - lambda > 0` with `t = linear + 2 quadratic sigma` and `z_s = 0`.
//!
//! Both roots are found by bisection on `log rho` to machine precision (each step is an
//! `n_out x n_out` solve). The point is then stationary and complementary by construction;
//! it is returned only if every multiplier is non-negative and every other row holds, so it
//! is the optimum by convexity (and unique, `H` being positive definite).

use crate::qp::LinearRow;

/// Precomputed data and the active-set guess of one [`crate::CondensedQp`].
#[derive(Debug, Clone)]
pub(crate) struct ActiveSetData {
    /// `m N`.
    n_u: usize,
    /// Polyhedral rows (the slack row excluded).
    n_rows: usize,
    /// Cone directions (`n_out` with a terminal set, else 0).
    n_cone: usize,
    /// `y_j = L_H^-1 a_j` for the polyhedral rows, then `L_H^-1 M_k'` for the cone rows,
    /// `(n_rows + n_cone) x m N`, one contiguous `y_j` per column `j`.
    solves: Vec<f64>,
    /// `S = Y' Y`, `(n_rows + n_cone)^2`, row-major.
    gram: Vec<f64>,
    /// Rows per step of the magnitude and rate blocks, to shift the guess by one step.
    magnitude_per_step: usize,
    rate_per_step: usize,
    magnitude_rows: usize,
    /// The rows the next solve starts from.
    guess: Vec<usize>,
    /// Rows implied by others of the same step (see [`implied_constraints`]): never held as
    /// equalities, so that a vertex where they are also tight keeps unique multipliers; they
    /// hold whenever the rows that imply them do.
    implied: Vec<bool>,
}

/// The problem data of one step, as the active-set path needs them.
pub(crate) struct StepProblem<'a> {
    /// Lower Cholesky factor of `H`, row-major.
    pub cholesky: &'a [f64],
    /// `U0 = -H^-1 g`.
    pub unconstrained: &'a [f64],
    /// Sparse rows `a_r`.
    pub rows: &'a [LinearRow],
    /// `beta_r`.
    pub bounds: &'a [f64],
    /// `(M row-major n_cone x m N, c, lambda)`.
    pub terminal: Option<(&'a [f64], &'a [f64], f64)>,
    /// `(linear, quadratic)` slack penalty.
    pub penalty: (f64, f64),
    /// Primal tolerance on the rows: `a_r' U <= beta_r + tolerance max(1, |beta_r|)`.
    pub tolerance: f64,
}

/// An accepted KKT point.
pub(crate) struct ActiveSetPoint {
    pub inputs: Vec<f64>,
    pub slack: f64,
    /// `nu` per polyhedral row (0 off the active set).
    pub row_duals: Vec<f64>,
    /// `z_s`.
    pub slack_dual: f64,
    /// `(t, w)`.
    pub cone_dual: Vec<f64>,
    /// `r(U)`.
    pub cone_residual: Vec<f64>,
    /// Equality QPs solved.
    pub steps: u32,
    /// The rows held as equalities (the requested ones less those linearly dependent on
    /// earlier ones, which then hold with a zero multiplier or are reported violated).
    active: Vec<usize>,
}

impl ActiveSetData {
    /// Precomputes `Y` and `S` for the rows `rows` and the cone rows `cone_rows` (row-major
    /// `n_cone x m N`, may be empty) with the factor `cholesky` (row-major lower, `m N`).
    pub(crate) fn new(
        cholesky: &[f64],
        n_u: usize,
        rows: &[LinearRow],
        cone_rows: &[f64],
        (magnitude_per_step, rate_per_step, magnitude_rows): (usize, usize, usize),
        implied_magnitude: &[bool],
    ) -> Self {
        let n_rows = rows.len();
        let n_cone = cone_rows.len() / n_u.max(1);
        let n_cols = n_rows + n_cone;
        let mut solves = vec![0.0; n_cols * n_u];
        for (j, column) in solves.chunks_exact_mut(n_u).enumerate() {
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
                    &solves[i * n_u..(i + 1) * n_u],
                    &solves[j * n_u..(j + 1) * n_u],
                );
                gram[i * n_cols + j] = value;
                gram[j * n_cols + i] = value;
            }
        }
        Self {
            n_u,
            n_rows,
            n_cone,
            solves,
            gram,
            magnitude_per_step,
            rate_per_step,
            magnitude_rows,
            guess: Vec::new(),
            implied: (0..n_rows)
                .map(|r| {
                    r < magnitude_rows
                        && implied_magnitude
                            .get(r % magnitude_per_step.max(1))
                            .copied()
                            .unwrap_or(false)
                })
                .collect(),
        }
    }

    /// Records the active rows of a solve, moved one step earlier (row of step `i` to step
    /// `i - 1`, step-0 rows dropped), as the next guess: consecutive closed-loop problems are
    /// the previous one shifted by a step.
    pub(crate) fn remember(&mut self, active: &[usize]) {
        self.guess = self.shifted(active);
    }

    /// Sets the next guess as given (rows beyond the polyhedral ones are ignored).
    pub(crate) fn set_guess(&mut self, rows: &[usize]) {
        self.guess = rows
            .iter()
            .copied()
            .filter(|&r| r < self.n_rows && !self.implied[r])
            .collect();
    }

    fn shifted(&self, active: &[usize]) -> Vec<usize> {
        let mut shifted = Vec::with_capacity(active.len());
        for &r in active {
            let moved = if r < self.magnitude_rows {
                r.checked_sub(self.magnitude_per_step)
            } else {
                r.checked_sub(self.rate_per_step)
                    .filter(|&moved| moved >= self.magnitude_rows)
            };
            if let Some(moved) = moved {
                shifted.push(moved);
            }
        }
        shifted
    }

    /// Runs at most `max_steps` active-set steps from the guess, or from the rows `U0`
    /// violates when there is none: the first step drops every negative multiplier and adds
    /// every violated row, later steps change one row. Returns the first point that satisfies
    /// the KKT conditions of the full problem (rows other than the implied ones checked to
    /// `tolerance`, implied rows then hold to a small multiple of it), or `None`.
    pub(crate) fn solve(
        &mut self,
        problem: &StepProblem<'_>,
        max_steps: u32,
    ) -> Option<ActiveSetPoint> {
        // Violated rows, most violated first.
        let violated_at = |inputs: &[f64], active: &[usize]| -> Vec<usize> {
            let mut violated: Vec<(usize, f64)> = (0..self.n_rows)
                .filter(|&r| !self.implied[r] && active.binary_search(&r).is_err())
                .filter_map(|r| {
                    let value: f64 = problem.rows[r]
                        .entries
                        .iter()
                        .map(|&(c, a)| a * inputs[c])
                        .sum();
                    let bound = problem.bounds[r];
                    let excess = value - bound;
                    (excess > problem.tolerance * bound.abs().max(1.0)).then_some((r, excess))
                })
                .collect();
            violated.sort_by(|a, b| b.1.total_cmp(&a.1));
            violated.into_iter().map(|(r, _)| r).collect()
        };
        let mut active = std::mem::take(&mut self.guess);
        active.retain(|&r| !self.implied[r]);
        if active.is_empty() {
            active = violated_at(problem.unconstrained, &[]);
        }
        active.sort_unstable();
        active.dedup();
        for step in 1..=max_steps {
            let point = self.equality_qp(problem, &active)?;
            active = point.active.clone();
            let largest = point
                .row_duals
                .iter()
                .fold(1.0_f64, |acc, value| acc.max(value.abs()));
            let dual_tolerance = 1e-9 * largest;
            let kept: Vec<usize> = active
                .iter()
                .copied()
                .filter(|&r| point.row_duals[r] >= -dual_tolerance)
                .collect();
            let dropped = kept.len() != active.len();
            let violated = violated_at(&point.inputs, &active);
            if !dropped && violated.is_empty() {
                let mut point = point;
                for value in &mut point.row_duals {
                    *value = value.max(0.0);
                }
                point.steps = step;
                self.remember(&active);
                return Some(point);
            }
            // The first step changes every wrong row at once (a good guess is off by a few);
            // later steps change one (drop the most negative multiplier, else add the most
            // violated row): on the closed-loop benchmarks the all-at-once rule cycled between
            // two sets where a rate-limited ramp ends at a magnitude bound. New rows go
            // first: when one depends on kept rows, a kept row gives way.
            let mut next = if step == 1 {
                violated
            } else if dropped {
                let worst = active
                    .iter()
                    .copied()
                    .min_by(|&a, &b| point.row_duals[a].total_cmp(&point.row_duals[b]));
                let mut next = active.clone();
                next.retain(|&r| Some(r) != worst);
                next
            } else {
                violated.into_iter().take(1).collect()
            };
            if step == 1 || !dropped {
                next.extend(kept);
            }
            let mut sorted = next.clone();
            sorted.sort_unstable();
            if sorted == active {
                return None;
            }
            active = next;
        }
        None
    }

    /// The KKT point of the QP with the rows `active` as equalities and the terminal cone
    /// treated exactly; `None` when `S_AA` is singular (dependent rows).
    fn equality_qp(&self, problem: &StepProblem<'_>, active: &[usize]) -> Option<ActiveSetPoint> {
        let n_u = self.n_u;
        let u0 = problem.unconstrained;
        let p = if problem.terminal.is_some() {
            self.n_cone
        } else {
            0
        };
        let n_cols = self.n_rows + self.n_cone;
        let mut active = self.independent_rows(active);
        active.sort_unstable();
        let active = &active[..];
        let k = active.len();
        // S_AA and its Cholesky factor.
        let mut s_aa = vec![0.0; k * k];
        for (i, &ri) in active.iter().enumerate() {
            for (j, &rj) in active.iter().enumerate() {
                s_aa[i * k + j] = self.gram[ri * n_cols + rj];
            }
        }
        if !cholesky_in_place(&mut s_aa, k) {
            return None;
        }
        let residual_a: Vec<f64> = active
            .iter()
            .map(|&r| {
                problem.rows[r]
                    .entries
                    .iter()
                    .map(|&(c, a)| a * u0[c])
                    .sum::<f64>()
                    - problem.bounds[r]
            })
            .collect();
        // w_a = S_AA^-1 r_A.
        let mut solved_a = residual_a.clone();
        cholesky_solve(&s_aa, k, &mut solved_a);
        let mut psi = vec![0.0; p];
        let mut slack = 0.0;
        let mut cone_scale = 0.0; // t
        let mut x_columns = vec![0.0; p * k]; // X = S_AA^-1 S_AM, column per cone direction
        if let Some((m_rows, offset, radius)) = problem.terminal {
            let mut d = vec![0.0; p];
            let mut t_matrix = vec![0.0; p * p];
            for a in 0..p {
                let column = &mut x_columns[a * k..(a + 1) * k];
                for (i, &r) in active.iter().enumerate() {
                    column[i] = self.gram[r * n_cols + self.n_rows + a];
                }
                cholesky_solve(&s_aa, k, column);
                let m_row = &m_rows[a * n_u..(a + 1) * n_u];
                let r_m = offset[a] + dot(m_row, u0);
                let coupling: f64 = active
                    .iter()
                    .zip(&solved_a)
                    .map(|(&r, w)| self.gram[(self.n_rows + a) * n_cols + r] * w)
                    .sum();
                d[a] = r_m - coupling;
            }
            for a in 0..p {
                for b in 0..p {
                    let s_mm = self.gram[(self.n_rows + a) * n_cols + self.n_rows + b];
                    let coupling: f64 = active
                        .iter()
                        .zip(&x_columns[b * k..(b + 1) * k])
                        .map(|(&r, x)| self.gram[(self.n_rows + a) * n_cols + r] * x)
                        .sum();
                    t_matrix[a * p + b] = 0.5 * (s_mm - coupling);
                }
            }
            let (linear, quadratic) = problem.penalty;
            if norm(&d) > radius {
                let cone = ConeSystem {
                    t: &t_matrix,
                    d: &d,
                    p,
                };
                let trace: f64 = (0..p).map(|a| t_matrix[a * p + a]).sum();
                let scale = trace.abs().max(norm(&d)).max(f64::MIN_POSITIVE);
                // Below `1e-12 scale` the rounding in `T` (positive semidefinite, often
                // singular when the active rows fix some terminal outputs) would dominate.
                let low = scale * 1e-12;
                let high = scale * 1e16 / radius.min(1.0);
                // ||r(rho)|| = lambda, if attainable.
                let on_boundary = if cone.residual_norm(low)? >= radius {
                    None
                } else {
                    Some(bisect(low, high, |rho| {
                        cone.residual_norm(rho).map(|value| value < radius)
                    })?)
                };
                let rho = match on_boundary {
                    Some(rho) if cone.multiplier_norm(rho)? <= linear => rho,
                    _ => {
                        let start = on_boundary.unwrap_or(low);
                        bisect(start, high, |rho| {
                            let excess = cone.residual_norm(rho)? - radius;
                            Some(cone.multiplier_norm(rho)? > linear + 2.0 * quadratic * excess)
                        })?
                    }
                };
                psi = cone.multiplier(rho)?;
                cone_scale = norm(&psi);
                slack = (rho * cone_scale - radius).max(0.0);
                if on_boundary.is_some_and(|boundary| boundary == rho) {
                    slack = 0.0;
                }
            }
        }
        // nu = 2 S_AA^-1 r_A - X psi.
        let mut nu_active = vec![0.0; k];
        for i in 0..k {
            nu_active[i] =
                2.0 * solved_a[i] - (0..p).map(|a| x_columns[a * k + i] * psi[a]).sum::<f64>();
        }
        // U = U0 - 1/2 L^-T (Y_A nu + Y_M psi).
        let mut combination = vec![0.0; n_u];
        let columns = active
            .iter()
            .copied()
            .zip(nu_active.iter().copied())
            .chain((0..p).map(|a| (self.n_rows + a, psi[a])));
        for (column, weight) in columns {
            let y = &self.solves[column * n_u..(column + 1) * n_u];
            for (out, value) in combination.iter_mut().zip(y) {
                *out += weight * value;
            }
        }
        backward_solve(problem.cholesky, n_u, &mut combination);
        let inputs: Vec<f64> = u0
            .iter()
            .zip(&combination)
            .map(|(u, delta)| u - 0.5 * delta)
            .collect();
        if !inputs.iter().all(|v| v.is_finite()) {
            return None;
        }
        let mut row_duals = vec![0.0; self.n_rows];
        for (&r, &nu) in active.iter().zip(&nu_active) {
            row_duals[r] = nu;
        }
        let (cone_dual, cone_residual, slack_dual) = match problem.terminal {
            Some((m_rows, offset, radius)) => {
                let residual: Vec<f64> = (0..p)
                    .map(|a| offset[a] + dot(&m_rows[a * n_u..(a + 1) * n_u], &inputs))
                    .collect();
                let (linear, quadratic) = problem.penalty;
                let residual_norm = norm(&residual);
                let tolerance = 1e-9 * (1.0 + radius + slack);
                if cone_scale == 0.0 {
                    // Cone inactive: r(U) inside the ball.
                    if residual_norm > radius {
                        return None;
                    }
                } else {
                    // Complementarity: r = rho psi on the boundary ||r|| = lambda + sigma.
                    let rho = (radius + slack) / cone_scale;
                    let misfit: f64 = residual
                        .iter()
                        .zip(&psi)
                        .map(|(r, v)| (r - rho * v).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    if misfit > tolerance || (residual_norm - radius - slack).abs() > tolerance {
                        return None;
                    }
                    if slack > 0.0 {
                        slack = residual_norm - radius;
                    }
                }
                let slack_dual = linear + 2.0 * quadratic * slack - cone_scale;
                // z_s >= 0, and z_s = 0 when sigma > 0.
                let dual_tolerance = 1e-9 * (1.0 + linear);
                if slack_dual < -dual_tolerance || (slack > 0.0 && slack_dual > dual_tolerance) {
                    return None;
                }
                let mut dual = Vec::with_capacity(p + 1);
                dual.push(cone_scale);
                dual.extend(psi.iter().map(|v| -v));
                (dual, residual, slack_dual)
            }
            None => (Vec::new(), Vec::new(), 0.0),
        };
        Some(ActiveSetPoint {
            inputs,
            slack,
            row_duals,
            slack_dual: slack_dual.max(0.0),
            cone_dual,
            cone_residual,
            steps: 0,
            active: active.to_vec(),
        })
    }

    /// `rows` less each row whose `y_r = L_H^-1 a_r` lies (to `1e-10` relative in its
    /// squared norm) in the span of the earlier ones: holding it as an equality would make
    /// `S_AA` singular, and it either holds already or is reported as violated.
    fn independent_rows(&self, rows: &[usize]) -> Vec<usize> {
        let n_cols = self.n_rows + self.n_cone;
        let k = rows.len();
        let mut kept: Vec<usize> = Vec::with_capacity(k);
        // Rows of the Cholesky factor of S over `kept`, stride k.
        let mut factor = vec![0.0; k * k];
        for &r in rows {
            let i = kept.len();
            let diagonal = self.gram[r * n_cols + r];
            for (j, &rj) in kept.iter().enumerate() {
                let sum = self.gram[r * n_cols + rj]
                    - dot(&factor[i * k..i * k + j], &factor[j * k..j * k + j]);
                factor[i * k + j] = sum / factor[j * k + j];
            }
            let pivot = diagonal - dot(&factor[i * k..i * k + i], &factor[i * k..i * k + i]);
            if pivot > 1e-10 * diagonal && diagonal > 0.0 {
                factor[i * k + i] = pivot.sqrt();
                kept.push(r);
            } else {
                factor[i * k..i * k + i].fill(0.0);
            }
        }
        kept
    }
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

/// `(T + rho I) psi = d`, `r = rho psi`, for the cone directions.
struct ConeSystem<'a> {
    t: &'a [f64],
    d: &'a [f64],
    p: usize,
}

impl ConeSystem<'_> {
    fn multiplier(&self, rho: f64) -> Option<Vec<f64>> {
        let p = self.p;
        let mut matrix = self.t.to_vec();
        for a in 0..p {
            matrix[a * p + a] += rho;
        }
        if !cholesky_in_place(&mut matrix, p) {
            return None;
        }
        let mut psi = self.d.to_vec();
        cholesky_solve(&matrix, p, &mut psi);
        Some(psi)
    }

    /// `t = ||psi(rho)||`, decreasing in `rho`.
    fn multiplier_norm(&self, rho: f64) -> Option<f64> {
        self.multiplier(rho).map(|psi| norm(&psi))
    }

    /// `||r(rho)|| = rho ||psi(rho)||`, increasing in `rho`.
    fn residual_norm(&self, rho: f64) -> Option<f64> {
        self.multiplier_norm(rho).map(|value| rho * value)
    }
}

/// The point in `[low, high]` where the monotone predicate `below` switches from true to
/// false, by bisection on `log rho` until the bracket is one rounding wide.
fn bisect(low: f64, high: f64, below: impl Fn(f64) -> Option<bool>) -> Option<f64> {
    let (mut low, mut high) = (low, high);
    for _ in 0..200 {
        let middle = (low * high).sqrt();
        if middle <= low || middle >= high {
            break;
        }
        if below(middle)? {
            low = middle;
        } else {
            high = middle;
        }
    }
    Some(high)
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

/// `L y = b` in place, `L` row-major lower `n x n`.
pub(crate) fn forward_solve(l: &[f64], n: usize, values: &mut [f64]) {
    for i in 0..n {
        let sum = dot(&l[i * n..i * n + i], &values[..i]);
        values[i] = (values[i] - sum) / l[i * n + i];
    }
}

/// `L' x = y` in place, `L` row-major lower `n x n`.
pub(crate) fn backward_solve(l: &[f64], n: usize, values: &mut [f64]) {
    for i in (0..n).rev() {
        let mut sum = values[i];
        for k in i + 1..n {
            sum -= l[k * n + i] * values[k];
        }
        values[i] = sum / l[i * n + i];
    }
}

/// Cholesky factor of a symmetric row-major `n x n` matrix in place (lower triangle); false
/// when a pivot is not above `1e-13` times the largest diagonal entry.
fn cholesky_in_place(a: &mut [f64], n: usize) -> bool {
    let largest = (0..n).map(|i| a[i * n + i].abs()).fold(0.0_f64, f64::max);
    let floor = 1e-13 * largest.max(f64::MIN_POSITIVE);
    for j in 0..n {
        let pivot = a[j * n + j] - dot(&a[j * n..j * n + j], &a[j * n..j * n + j]);
        // NaN pivots fail too.
        if pivot.is_nan() || pivot <= floor {
            return false;
        }
        let root = pivot.sqrt();
        a[j * n + j] = root;
        for i in j + 1..n {
            let sum = a[i * n + j] - (0..j).map(|c| a[i * n + c] * a[j * n + c]).sum::<f64>();
            a[i * n + j] = sum / root;
        }
    }
    true
}

/// Solves `A x = b` in place with the factor of [`cholesky_in_place`].
fn cholesky_solve(factor: &[f64], n: usize, values: &mut [f64]) {
    forward_solve(factor, n, values);
    backward_solve(factor, n, values);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_cholesky_solves_a_known_system() {
        // [[4, 2], [2, 3]] x = [2, 1] has x = [0.5, 0].
        let mut a = vec![4.0, 2.0, 2.0, 3.0];
        assert!(cholesky_in_place(&mut a, 2));
        let mut x = vec![2.0, 1.0];
        cholesky_solve(&a, 2, &mut x);
        assert!((x[0] - 0.5).abs() < 1e-15 && x[1].abs() < 1e-15);
        let mut singular = vec![1.0, 1.0, 1.0, 1.0];
        assert!(!cholesky_in_place(&mut singular, 2));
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
    fn bisection_finds_the_switch_of_a_monotone_predicate() {
        let root = bisect(1e-10, 1e10, |rho| Some(rho * rho < 2.0)).expect("finite");
        assert!((root - 2.0_f64.sqrt()).abs() < 1e-14);
    }
}
