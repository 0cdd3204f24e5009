//! Least squares for the EDMD fit, eqs. (17)-(21): a Householder QR blocked by rows (on two
//! threads for large problems), of an assembled `[Phi | Y]` or of rows written block by block
//! into its work matrix by a [`RowSource`], and a streaming normal-equation path (`G`, `V`
//! accumulated in blocks), with ridge and rank diagnostics.

use crate::error::{KoopmanError, check_len};
use crate::stability::Gram;
use faer::linalg::householder;
use faer::linalg::qr::no_pivoting::factor as qr_factor;
use faer::linalg::solvers::Solve;
use faer::reborrow::{Reborrow, ReborrowMut};
use faer::{Mat, MatMut, MatRef, Par, Side};

/// The solution of `min_K (1/N) ||Y - Phi K||_F^2 + lambda ||K||_F^2` and its diagnostics.
#[derive(Debug, Clone)]
pub struct Regression {
    /// `K`, `(n_columns x n_targets)`; `Y ~ Phi K`, so the model matrices are `K'`.
    pub coefficients: Mat<f64>,
    /// Numerical rank of `Phi`.
    pub rank: usize,
    /// Condition number of `Phi` (ratio of extreme singular values).
    pub condition_number: f64,
    /// Relative residual `||Y - Phi K||_F / ||Y||_F`.
    pub residual: f64,
    /// Number of rows `N` of `Phi`.
    pub samples: usize,
}

fn rank_error(rank: usize, columns: usize, constant_columns: &[usize]) -> KoopmanError {
    let detail = if constant_columns.is_empty() {
        String::new()
    } else {
        format!(" (constant regressor columns {constant_columns:?})")
    };
    KoopmanError::RankDeficient {
        rank,
        columns,
        detail,
    }
}

fn checks(phi: MatRef<'_, f64>, y: MatRef<'_, f64>, ridge: f64) -> Result<(), KoopmanError> {
    check_len("targets (rows)", phi.nrows(), y.nrows())?;
    if !(ridge.is_finite() && ridge >= 0.0) {
        return Err(crate::error::invalid(
            "ridge",
            format!("{ridge} must be finite and >= 0"),
        ));
    }
    if phi.nrows() < phi.ncols() {
        return Err(KoopmanError::TooFewSamples {
            samples: phi.nrows(),
            columns: phi.ncols(),
        });
    }
    Ok(())
}

/// Rows of `[Phi | Y]` brought into the triangular factor per step of the blocked QR. With
/// the `p` carried rows of `[R11 R12]` a step factors a `(p + rows) x (p + q)` block, 0.9 MB
/// at `p + q = 102`, which stays in the L2 cache (2 MB per core here) while faer's QR sweeps
/// it, where a QR of all 20,000 rows streams them from memory once per level of its recursion.
const QR_BLOCK_ROWS: usize = 1024;

/// From this many rows on, the blocked QR factors the two halves of the rows separately (on
/// two threads when there are two) and merges their factors by one more QR. The split is
/// fixed by the row count alone, so the result does not depend on the thread count.
const QR_SPLIT_ROWS: usize = 4 * QR_BLOCK_ROWS;

/// Largest stacked block (`rows x regressor columns`) that faer's QR factors with its
/// unblocked kernel, panel by panel (see [`BlockQr::new`]).
const QR_UNBLOCKED_PANEL_ELEMENTS: usize = 128 * 1024;

/// The triangular factor of `[Phi | Y]` after the `p` Householder steps of `Phi`'s columns:
/// `Q' [Phi | Y] = [R11 R12; 0 E]`, kept as `[R11 R12]` (`p x (p + q)`) and `||E||_F^2`
/// (the squared residual of the least-squares fit is `||R12 - R11 K||^2 + ||E||^2`), with
/// `||Y||_F^2` summed over the blocks as they arrive.
struct TriangularFactor {
    r: Mat<f64>,
    residual_squared: f64,
    targets_squared: f64,
}

/// Writes rows `first..first + block.nrows()` of `[Phi | Y]` into `block`
/// (`rows x (p + q)`, every entry written), or fails for rows that cannot be used (a
/// non-finite value). Called once per block of [`QR_BLOCK_ROWS`] rows, from two threads
/// for a large problem, so the whole regressor is never held.
pub(crate) trait RowSource: Sync {
    /// Fills `block` with the rows from `first` on.
    ///
    /// # Errors
    /// Whatever makes those rows unusable; the solve stops with it.
    fn fill(&self, first: usize, block: MatMut<'_, f64>) -> Result<(), KoopmanError>;
}

/// The rows of an assembled `Phi` and `Y`.
struct AssembledRows<'a> {
    phi: MatRef<'a, f64>,
    y: MatRef<'a, f64>,
}

impl RowSource for AssembledRows<'_> {
    fn fill(&self, first: usize, mut block: MatMut<'_, f64>) -> Result<(), KoopmanError> {
        let (rows, p, q) = (block.nrows(), self.phi.ncols(), self.y.ncols());
        block
            .rb_mut()
            .subcols_mut(0, p)
            .copy_from(self.phi.subrows(first, rows));
        block
            .rb_mut()
            .subcols_mut(p, q)
            .copy_from(self.y.subrows(first, rows));
        Ok(())
    }
}

/// Householder QR of `[Phi | Y]` by row blocks (a TSQR): each block of
/// [`QR_BLOCK_ROWS`] rows is stacked under the carried `[R11 R12]` and factored by faer's QR
/// (of the `p` regressor columns, the reflectors then applied to the `q` target columns), and
/// its rows below `p` leave only their squared norm. Every step is an orthogonal transformation
/// of the stacked rows, so the backward stability is that of one Householder QR; the factors
/// of the two halves of a large problem are merged by one QR of the two stacked factors.
fn triangular_factor(
    n_rows: usize,
    p: usize,
    q: usize,
    source: &dyn RowSource,
) -> Result<TriangularFactor, KoopmanError> {
    if n_rows < QR_SPLIT_ROWS {
        return factor_rows(0, n_rows, p, q, source);
    }
    let half = n_rows / 2;
    let (first, second) = if second_thread_available() {
        // The spawned thread inherits this thread's vector state, and fills rows by scalar code.
        clear_upper_simd_state();
        std::thread::scope(|scope| {
            let second = scope.spawn(|| factor_rows(half, n_rows - half, p, q, source));
            let first = factor_rows(0, half, p, q, source);
            let second = second
                .join()
                .unwrap_or_else(|payload| std::panic::resume_unwind(payload));
            (first, second)
        })
    } else {
        (
            factor_rows(0, half, p, q, source),
            factor_rows(half, n_rows - half, p, q, source),
        )
    };
    // The first half's error first, so that the error reported does not depend on timing.
    let (first, second) = (first?, second?);
    let mut stacked = Mat::<f64>::zeros(2 * p, first.r.ncols());
    stacked.as_mut().subrows_mut(0, p).copy_from(&first.r);
    stacked.as_mut().subrows_mut(p, p).copy_from(&second.r);
    let mut merger = BlockQr::new(2 * p, p, q);
    let merged = merger.absorb(stacked.as_mut());
    Ok(TriangularFactor {
        r: stacked.subrows(0, p).to_owned(),
        residual_squared: first.residual_squared + second.residual_squared + merged,
        targets_squared: first.targets_squared + second.targets_squared,
    })
}

/// Clears the upper halves of the vector registers left dirty by faer's matrix products.
///
/// faer's product kernels return without `vzeroupper`, and until something clears the upper
/// halves of the AVX-512 registers every legacy-SSE instruction of scalar code (all of
/// `f64::exp` and the lifting) pays a transition penalty; threads spawned meanwhile inherit
/// the state. Measured here: 880,000 `f64::exp` take 4.3 ms, and 126 ms after one faer product.
/// faer's SIMD reductions return through `vzeroupper`, so one on 64 numbers (the size
/// measured to clear it) does so without unsafe code, in a few nanoseconds.
pub(crate) fn clear_upper_simd_state() {
    let numbers = [0.0f64; 64];
    std::hint::black_box(MatRef::from_column_major_slice(&numbers, 64, 1).squared_norm_l2());
}

/// Whether a second thread can run alongside the caller (the answer, which reads the cgroup
/// quota on Linux, is kept for the process).
pub(crate) fn second_thread_available() -> bool {
    static TWO_THREADS: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *TWO_THREADS.get_or_init(|| std::thread::available_parallelism().is_ok_and(|n| n.get() >= 2))
}

/// [`triangular_factor`] of rows `first..first + n_rows` in sequence, one block of
/// [`QR_BLOCK_ROWS`] at a time, each filled by `source` straight into the QR's work matrix.
fn factor_rows(
    first: usize,
    n_rows: usize,
    p: usize,
    q: usize,
    source: &dyn RowSource,
) -> Result<TriangularFactor, KoopmanError> {
    let block = QR_BLOCK_ROWS.min(n_rows).max(1);
    // Rows 0..p carry [R11 R12] (zero to start with), rows p.. take the next block.
    let mut work = Mat::<f64>::zeros(p + block, p + q);
    let mut qr = BlockQr::new(p + block, p, q);
    let mut residual_squared = 0.0;
    let mut targets_squared = 0.0;
    for start in (0..n_rows).step_by(block) {
        let rows = block.min(n_rows - start);
        let mut stacked = work.as_mut().subrows_mut(0, p + rows);
        // The fill is scalar code, and follows the products of the previous block.
        clear_upper_simd_state();
        source.fill(first + start, stacked.rb_mut().subrows_mut(p, rows))?;
        targets_squared += stacked.rb().submatrix(p, p, rows, q).squared_norm_l2();
        residual_squared += qr.absorb(stacked);
    }
    Ok(TriangularFactor {
        r: work.subrows(0, p).to_owned(),
        residual_squared,
        targets_squared,
    })
}

/// Workspace of one QR step: faer's Householder factor and scratch for a stacked block of up
/// to `max_rows` rows, `p` regressor and `q` target columns.
struct BlockQr {
    householder: Mat<f64>,
    scratch: faer::dyn_stack::MemBuffer,
    params: faer::Spec<qr_factor::QrParams, f64>,
}

impl BlockQr {
    fn new(max_rows: usize, p: usize, q: usize) -> Self {
        let mut params: faer::Spec<qr_factor::QrParams, f64> = Default::default();
        // faer recurses down to single columns once `rows x columns` passes the threshold
        // (48 x 48 by default), each level a thin product over the block; a block of this
        // module's size (about 1,100 x 100, in L2) is faster factored by the unblocked kernel
        // in panels of `block_size` columns (measured: about 20 % less CPU time at 20,000 x 50).
        params.blocking_threshold = QR_UNBLOCKED_PANEL_ELEMENTS;
        let block_size = qr_factor::recommended_block_size::<f64>(max_rows, p);
        let block_size = block_size.clamp(1, p.max(1));
        let scratch = qr_factor::qr_in_place_scratch::<f64>(
            max_rows,
            p,
            block_size,
            Par::Seq,
            params,
        )
        .or(
            householder::apply_block_householder_sequence_transpose_on_the_left_in_place_scratch::<
                f64,
            >(max_rows, block_size, q),
        );
        Self {
            householder: Mat::zeros(block_size, p),
            scratch: faer::dyn_stack::MemBuffer::new(scratch),
            params,
        }
    }

    /// Triangularises `stacked = [R; M]` (`R` the carried `p x (p + q)` factor, zero below
    /// its diagonal) in place: afterwards rows `0..p` hold the new `[R11 R12]`, zero below
    /// the diagonal. Returns the squared norm of the target part of rows `p..`, which no
    /// choice of `K` can fit.
    fn absorb(&mut self, mut stacked: faer::MatMut<'_, f64>) -> f64 {
        let p = self.householder.ncols();
        let rows = stacked.nrows();
        let (mut basis, mut targets) = stacked.rb_mut().split_at_col_mut(p);
        let stack = faer::dyn_stack::MemStack::new(&mut self.scratch);
        qr_factor::qr_in_place(
            basis.rb_mut(),
            self.householder.as_mut(),
            Par::Seq,
            stack,
            self.params,
        );
        householder::apply_block_householder_sequence_transpose_on_the_left_in_place_with_conj(
            basis.rb(),
            self.householder.as_ref(),
            faer::Conj::Yes,
            targets.rb_mut(),
            Par::Seq,
            faer::dyn_stack::MemStack::new(&mut self.scratch),
        );
        let left_over = targets.rb().subrows(p, rows - p).squared_norm_l2();
        // The reflectors below the diagonal of R are not part of the factor.
        for j in 0..p {
            basis
                .rb_mut()
                .col_mut(j)
                .subrows_mut(j + 1, p - j - 1)
                .fill(0.0);
        }
        left_over
    }
}

/// Solves the regression by a Householder QR of `[Phi | Y]` (blocked by rows, see
/// `QR_BLOCK_ROWS`): `R11 K = R12` without ridge, and the small QR of
/// `[R11; sqrt(N lambda) I]` with it.
///
/// # Errors
/// [`KoopmanError::TooFewSamples`] when `N < n_columns`, [`KoopmanError::RankDeficient`] when
/// `Phi` is rank deficient and `ridge == 0`, [`CoreError::Dimension`](tracking_core::CoreError::Dimension) for mismatched rows.
pub fn solve_qr(
    phi: MatRef<'_, f64>,
    y: MatRef<'_, f64>,
    ridge: f64,
) -> Result<Regression, KoopmanError> {
    checks(phi, y, ridge)?;
    solve_qr_rows(
        phi.nrows(),
        phi.ncols(),
        y.ncols(),
        ridge,
        &AssembledRows { phi, y },
    )
}

/// [`solve_qr`] of the `n_rows x (p + q)` rows of `[Phi | Y]` that `source` writes block by
/// block into the QR's work matrix (the same factorisation, so the same result up to the
/// order of the sums of `||Y||^2`).
///
/// # Errors
/// As [`solve_qr`], and the first error of `source` (in row order).
pub(crate) fn solve_qr_rows(
    n_rows: usize,
    p: usize,
    q: usize,
    ridge: f64,
    source: &dyn RowSource,
) -> Result<Regression, KoopmanError> {
    Ok(solve_qr_rows_with_gram(n_rows, p, q, ridge, source, false)?.0)
}

/// [`solve_qr_rows`], and with `want_gram` the quadratic form of the problem from the same
/// triangular factor (for a refit with some coefficients fixed, [`crate::stability`]).
///
/// # Errors
/// As [`solve_qr_rows`].
pub(crate) fn solve_qr_rows_with_gram(
    n_rows: usize,
    p: usize,
    q: usize,
    ridge: f64,
    source: &dyn RowSource,
    want_gram: bool,
) -> Result<(Regression, Option<Gram>), KoopmanError> {
    check_shape(n_rows, p, ridge)?;
    let factor = triangular_factor(n_rows, p, q, source)?;
    let r11 = factor.r.submatrix(0, 0, p, p);
    let r12 = factor.r.submatrix(0, p, p, q);
    let singular = r11
        .singular_values()
        .map_err(|_| KoopmanError::Numerical { what: "svd of R" })?;
    let s_max = singular.iter().copied().fold(0.0, f64::max);
    let s_min = singular.iter().copied().fold(f64::INFINITY, f64::min);
    let tolerance = s_max * (n_rows.max(p) as f64) * f64::EPSILON;
    let rank = singular.iter().filter(|&&s| s > tolerance).count();
    if rank < p && ridge == 0.0 {
        return Err(rank_error(
            rank,
            p,
            &constant_columns_of_rows(n_rows, p, q, source)?,
        ));
    }
    let coefficients = if ridge == 0.0 {
        let mut k = r12.to_owned();
        faer::linalg::triangular_solve::solve_upper_triangular_in_place(r11, k.as_mut(), Par::Seq);
        k
    } else {
        let weight = (n_rows as f64 * ridge).sqrt();
        let mut augmented = Mat::<f64>::zeros(2 * p, p);
        augmented.as_mut().subrows_mut(0, p).copy_from(r11);
        for i in 0..p {
            augmented[(p + i, i)] = weight;
        }
        let mut rhs = Mat::<f64>::zeros(2 * p, q);
        rhs.as_mut().subrows_mut(0, p).copy_from(r12);
        use faer::linalg::solvers::SolveLstsq;
        augmented.qr().solve_lstsq(&rhs)
    };
    let fit = r12 - r11 * &coefficients;
    let residual2 = fit.squared_norm_l2() + factor.residual_squared;
    let gram = want_gram.then(|| Gram::from_triangular(r11, r12, factor.targets_squared, n_rows));
    clear_upper_simd_state();
    Ok((
        Regression {
            residual: relative(residual2, factor.targets_squared),
            coefficients,
            rank,
            condition_number: if s_min > 0.0 {
                s_max / s_min
            } else {
                f64::INFINITY
            },
            samples: n_rows,
        },
        gram,
    ))
}

/// The too-few-rows and ridge checks of [`checks`] for rows not held as a matrix.
fn check_shape(n_rows: usize, p: usize, ridge: f64) -> Result<(), KoopmanError> {
    if !(ridge.is_finite() && ridge >= 0.0) {
        return Err(crate::error::invalid(
            "ridge",
            format!("{ridge} must be finite and >= 0"),
        ));
    }
    if n_rows < p {
        return Err(KoopmanError::TooFewSamples {
            samples: n_rows,
            columns: p,
        });
    }
    Ok(())
}

/// Regressor columns of `source`'s rows that do not vary (within `1e-12` of their magnitude),
/// the rows read again block by block (only on the way to a rank error).
fn constant_columns_of_rows(
    n_rows: usize,
    p: usize,
    q: usize,
    source: &dyn RowSource,
) -> Result<Vec<usize>, KoopmanError> {
    let block = QR_BLOCK_ROWS.min(n_rows).max(1);
    let mut work = Mat::<f64>::zeros(block, p + q);
    let mut first = vec![0.0; p];
    let mut spread = vec![0.0f64; p];
    for start in (0..n_rows).step_by(block) {
        let rows = block.min(n_rows - start);
        source.fill(start, work.as_mut().subrows_mut(0, rows))?;
        for j in 0..p {
            if start == 0 {
                first[j] = work[(0, j)];
            }
            for i in 0..rows {
                spread[j] = spread[j].max((work[(i, j)] - first[j]).abs());
            }
        }
    }
    Ok((0..p)
        .filter(|&j| spread[j] <= 1e-12 * first[j].abs().max(1e-300))
        .collect())
}

fn relative(residual2: f64, total2: f64) -> f64 {
    if total2 > 0.0 {
        (residual2.max(0.0) / total2).sqrt()
    } else {
        residual2.max(0.0).sqrt()
    }
}

/// Rows gathered before one Gram update. Large enough that the update runs at matrix-product
/// speed (a single row would be a rank-one update at vector speed), small enough that the
/// gathered `[Phi | Y]` block stays in the L2 cache for about 100 columns (1024 x 100 x 8 B).
const NORMAL_EQUATION_BLOCK_ROWS: usize = 1024;

/// Normal equations `G = Phi' Phi`, `V = Phi' Y` accumulated block by block (eq. 19), for data
/// too large to hold: memory is `O(p^2 + p q + 1024 (p + q))` whatever the number of rows.
///
/// Rows are gathered into blocks of 1024 (a block passed to
/// [`NormalEquations::add`] that is at least that long is used in place), and each block adds
/// `Phi_b' Phi_b` and `Phi_b' Y_b` by matrix products (the block read from cache by the
/// second), so the cost is `2 N p (p + q)` flops at matrix-product speed however the rows
/// arrive.
#[derive(Debug, Clone)]
pub struct NormalEquations {
    /// `G` over the rows already multiplied.
    g: Mat<f64>,
    /// `V` over the rows already multiplied.
    v: Mat<f64>,
    targets_squared: f64,
    samples: usize,
    column_min: Vec<f64>,
    column_max: Vec<f64>,
    /// Gathered rows of `Phi` not yet in `g` (the first `pending`); empty until needed.
    block_phi: Mat<f64>,
    /// Gathered rows of `Y` not yet in `v`.
    block_y: Mat<f64>,
    pending: usize,
}

/// `G += Phi' Phi`, `V += Phi' Y`, in slices of `NORMAL_EQUATION_BLOCK_ROWS` rows so that
/// the second product reads the slice of `Phi` from cache. (Full products: a lower-triangle
/// product of `G` does half the flops but re-reads `Phi` per sub-block and measured no faster.)
fn accumulate(g: &mut Mat<f64>, v: &mut Mat<f64>, phi: MatRef<'_, f64>, y: MatRef<'_, f64>) {
    let rows = phi.nrows();
    for start in (0..rows).step_by(NORMAL_EQUATION_BLOCK_ROWS) {
        let len = NORMAL_EQUATION_BLOCK_ROWS.min(rows - start);
        let (phi_b, y_b) = (phi.subrows(start, len), y.subrows(start, len));
        faer::linalg::matmul::matmul(
            g.as_mut(),
            faer::Accum::Add,
            phi_b.transpose(),
            phi_b,
            1.0,
            Par::Seq,
        );
        faer::linalg::matmul::matmul(
            v.as_mut(),
            faer::Accum::Add,
            phi_b.transpose(),
            y_b,
            1.0,
            Par::Seq,
        );
    }
    clear_upper_simd_state();
}

impl NormalEquations {
    /// Empty accumulators for `columns` regressor columns and `targets` target columns.
    pub fn new(columns: usize, targets: usize) -> Self {
        Self {
            g: Mat::zeros(columns, columns),
            v: Mat::zeros(columns, targets),
            targets_squared: 0.0,
            samples: 0,
            column_min: vec![f64::INFINITY; columns],
            column_max: vec![f64::NEG_INFINITY; columns],
            block_phi: Mat::zeros(0, columns),
            block_y: Mat::zeros(0, targets),
            pending: 0,
        }
    }

    /// Rows accumulated so far.
    pub fn samples(&self) -> usize {
        self.samples
    }

    /// Adds a block of rows (one snapshot pair per row); any number of rows, one included.
    ///
    /// # Errors
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) when the block's shapes do not match.
    pub fn add(&mut self, phi: MatRef<'_, f64>, y: MatRef<'_, f64>) -> Result<(), KoopmanError> {
        check_len(
            "normal-equation block (regressor columns)",
            self.g.ncols(),
            phi.ncols(),
        )?;
        check_len(
            "normal-equation block (target columns)",
            self.v.ncols(),
            y.ncols(),
        )?;
        check_len(
            "normal-equation block (target rows)",
            phi.nrows(),
            y.nrows(),
        )?;
        let rows = phi.nrows();
        self.targets_squared += y.squared_norm_l2();
        self.samples += rows;
        for j in 0..phi.ncols() {
            let column = phi.col(j);
            let fold = |(lo, hi): (f64, f64), x: f64| (lo.min(x), hi.max(x));
            let start = (self.column_min[j], self.column_max[j]);
            let (low, high) = match column.try_as_col_major() {
                Some(contiguous) => contiguous.as_slice().iter().copied().fold(start, fold),
                None => column.iter().copied().fold(start, fold),
            };
            self.column_min[j] = low;
            self.column_max[j] = high;
        }
        // Top up a partly gathered block first, so rows are multiplied in their order.
        let mut start = 0;
        if self.pending > 0 {
            let take = (NORMAL_EQUATION_BLOCK_ROWS - self.pending).min(rows);
            self.gather(phi.subrows(0, take), y.subrows(0, take));
            start = take;
        }
        let rest = rows - start;
        if rest >= NORMAL_EQUATION_BLOCK_ROWS {
            accumulate(
                &mut self.g,
                &mut self.v,
                phi.subrows(start, rest),
                y.subrows(start, rest),
            );
        } else if rest > 0 {
            self.gather(phi.subrows(start, rest), y.subrows(start, rest));
        }
        Ok(())
    }

    /// Copies rows into the gathered block (at most the space left) and multiplies it when full.
    fn gather(&mut self, phi: MatRef<'_, f64>, y: MatRef<'_, f64>) {
        if self.block_phi.nrows() == 0 {
            self.block_phi = Mat::zeros(NORMAL_EQUATION_BLOCK_ROWS, phi.ncols());
            self.block_y = Mat::zeros(NORMAL_EQUATION_BLOCK_ROWS, y.ncols());
        }
        let rows = phi.nrows();
        self.block_phi
            .as_mut()
            .subrows_mut(self.pending, rows)
            .copy_from(phi);
        self.block_y
            .as_mut()
            .subrows_mut(self.pending, rows)
            .copy_from(y);
        self.pending += rows;
        if self.pending == NORMAL_EQUATION_BLOCK_ROWS {
            accumulate(
                &mut self.g,
                &mut self.v,
                self.block_phi.as_ref(),
                self.block_y.as_ref(),
            );
            self.pending = 0;
        }
    }

    /// The accumulators of `self`'s rows followed by `other`'s (the sums of the two; both of
    /// the same shape, as the callers in this crate guarantee).
    pub(crate) fn merge(&self, other: &NormalEquations) -> NormalEquations {
        let (mut g, mut v) = self.totals();
        let (g_other, v_other) = other.totals();
        g += &g_other;
        v += &v_other;
        let pairs = |a: &[f64], b: &[f64], pick: fn(f64, f64) -> f64| {
            a.iter().zip(b).map(|(&x, &y)| pick(x, y)).collect()
        };
        NormalEquations {
            targets_squared: self.targets_squared + other.targets_squared,
            samples: self.samples + other.samples,
            column_min: pairs(&self.column_min, &other.column_min, f64::min),
            column_max: pairs(&self.column_max, &other.column_max, f64::max),
            block_phi: Mat::zeros(0, g.ncols()),
            block_y: Mat::zeros(0, v.ncols()),
            pending: 0,
            g,
            v,
        }
    }

    /// The quadratic form of the rows added (for a refit with some coefficients fixed).
    pub(crate) fn gram(&self) -> Gram {
        let (g, v) = self.totals();
        Gram {
            g,
            v,
            targets_squared: self.targets_squared,
            samples: self.samples,
        }
    }

    /// `G` and `V` over every row added, gathered rows included.
    fn totals(&self) -> (Mat<f64>, Mat<f64>) {
        let mut g = self.g.clone();
        let mut v = self.v.clone();
        if self.pending > 0 {
            accumulate(
                &mut g,
                &mut v,
                self.block_phi.as_ref().subrows(0, self.pending),
                self.block_y.as_ref().subrows(0, self.pending),
            );
        }
        (g, v)
    }

    /// Solves `(G + N lambda I) K = V` by Cholesky (eq. 20 with a ridge). The rank is judged
    /// on the singular values of `Phi` recovered from `G` (precision about `sqrt(eps)`), and
    /// the condition number reported is that of `Phi`, `sqrt(cond(G))`: the solve itself loses
    /// accuracy as `cond(Phi)^2`, where the QR path loses it as `cond(Phi)`.
    ///
    /// # Errors
    /// [`KoopmanError::TooFewSamples`], or [`KoopmanError::RankDeficient`] when `G` is
    /// singular and `ridge == 0`.
    pub fn solve(&self, ridge: f64) -> Result<Regression, KoopmanError> {
        let p = self.g.ncols();
        if self.samples < p {
            return Err(KoopmanError::TooFewSamples {
                samples: self.samples,
                columns: p,
            });
        }
        if !(ridge.is_finite() && ridge >= 0.0) {
            return Err(crate::error::invalid(
                "ridge",
                format!("{ridge} must be finite and >= 0"),
            ));
        }
        let (g, v) = self.totals();
        let eigenvalues =
            g.self_adjoint_eigenvalues(Side::Lower)
                .map_err(|_| KoopmanError::Numerical {
                    what: "eigenvalues of G",
                })?;
        let e_max = eigenvalues.iter().copied().fold(0.0, f64::max);
        let e_min = eigenvalues
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min)
            .max(0.0);
        let rank = eigenvalues
            .iter()
            .filter(|&&e| e > e_max * 1e-14 * p as f64)
            .count();
        let constant: Vec<usize> = (0..p)
            .filter(|&j| {
                let spread = self.column_max[j] - self.column_min[j];
                spread <= 1e-12 * self.column_max[j].abs().max(1e-300)
            })
            .collect();
        if rank < p && ridge == 0.0 {
            return Err(rank_error(rank, p, &constant));
        }
        let mut regularised = g.clone();
        for i in 0..p {
            regularised[(i, i)] += self.samples as f64 * ridge;
        }
        let llt = regularised.llt(Side::Lower).map_err(|_| {
            if ridge == 0.0 {
                rank_error(rank, p, &constant)
            } else {
                KoopmanError::Numerical {
                    what: "cholesky of G + lambda I",
                }
            }
        })?;
        let coefficients = llt.solve(&v);
        let gk = &g * &coefficients;
        let mut cross = 0.0;
        let mut quadratic = 0.0;
        for j in 0..coefficients.ncols() {
            for i in 0..p {
                cross += coefficients[(i, j)] * v[(i, j)];
                quadratic += coefficients[(i, j)] * gk[(i, j)];
            }
        }
        let residual2 = self.targets_squared - 2.0 * cross + quadratic;
        Ok(Regression {
            residual: relative(residual2, self.targets_squared),
            coefficients,
            rank,
            condition_number: if e_min > 0.0 {
                (e_max / e_min).sqrt()
            } else {
                f64::INFINITY
            },
            samples: self.samples,
        })
    }
}

/// `A` of the coefficients `k` of a regression over `n` state coordinates (`K = [A'; ..]`).
pub(crate) fn state_matrix(k: &Mat<f64>, n: usize) -> Mat<f64> {
    k.subrows(0, n).transpose().to_owned()
}

/// Spectral radius of a square matrix (largest eigenvalue modulus).
///
/// # Errors
/// [`KoopmanError::Numerical`] when the eigenvalue iteration fails.
pub fn spectral_radius(a: MatRef<'_, f64>) -> Result<f64, KoopmanError> {
    if a.nrows() == 0 {
        return Ok(0.0);
    }
    let values = a.eigenvalues().map_err(|_| KoopmanError::Numerical {
        what: "eigenvalues of A",
    })?;
    Ok(values.iter().map(|z| z.re.hypot(z.im)).fold(0.0, f64::max))
}

#[cfg(test)]
mod tests {
    use super::*;
    use tracking_core::CoreError;

    fn problem() -> (Mat<f64>, Mat<f64>, Mat<f64>) {
        // Deterministic, well-conditioned regressor and exact targets Y = Phi K.
        let phi = Mat::from_fn(40, 3, |i, j| {
            ((i * 7 + j * 3) % 11) as f64 - 5.0 + (j as f64) * 0.1
        });
        let k = Mat::from_fn(3, 2, |i, j| (i as f64) - 2.0 * (j as f64) + 0.5);
        let y = &phi * &k;
        (phi, y, k)
    }

    #[test]
    fn qr_and_normal_equations_recover_exact_coefficients() {
        let (phi, y, k) = problem();
        let qr = solve_qr(phi.as_ref(), y.as_ref(), 0.0).expect("full rank");
        assert!((&qr.coefficients - &k).norm_max() < 1e-10);
        assert!(qr.residual < 1e-12);
        assert_eq!(qr.rank, 3);
        let mut normal = NormalEquations::new(3, 2);
        normal
            .add(phi.subrows(0, 15), y.subrows(0, 15))
            .expect("block");
        normal
            .add(phi.subrows(15, 25), y.subrows(15, 25))
            .expect("block");
        let streamed = normal.solve(0.0).expect("full rank");
        assert!((&streamed.coefficients - &k).norm_max() < 1e-8);
    }

    #[test]
    fn ridge_matches_closed_form() {
        let (phi, mut y, _) = problem();
        y[(3, 0)] += 1.0;
        let lambda = 0.3;
        let qr = solve_qr(phi.as_ref(), y.as_ref(), lambda).expect("ridge");
        // Independent closed form: (Phi' Phi + N lambda I)^-1 Phi' Y via Cholesky.
        let mut g = phi.transpose() * &phi;
        for i in 0..3 {
            g[(i, i)] += 40.0 * lambda;
        }
        let expected = g.llt(Side::Lower).expect("spd").solve(phi.transpose() * &y);
        assert!((&qr.coefficients - &expected).norm_max() < 1e-10);
    }

    #[test]
    fn duplicate_column_is_rank_deficient_without_ridge() {
        let phi = Mat::from_fn(20, 3, |i, j| {
            if j == 2 {
                1.0
            } else {
                (i * (j + 2)) as f64 % 7.0
            }
        });
        let mut with_duplicate = Mat::zeros(20, 4);
        with_duplicate.as_mut().subcols_mut(0, 3).copy_from(&phi);
        with_duplicate.as_mut().col_mut(3).fill(2.0);
        let y = Mat::from_fn(20, 1, |i, _| i as f64);
        let error = solve_qr(with_duplicate.as_ref(), y.as_ref(), 0.0).expect_err("deficient");
        match error {
            KoopmanError::RankDeficient {
                rank,
                columns,
                detail,
            } => {
                assert_eq!((rank, columns), (3, 4));
                assert!(detail.contains("[2, 3]"), "{detail}");
            }
            other => panic!("unexpected {other:?}"),
        }
        assert!(solve_qr(with_duplicate.as_ref(), y.as_ref(), 1e-6).is_ok());
    }

    /// Uniform `[-1, 1]` regressor (well conditioned for `rows >> columns`), coefficients,
    /// and targets `Y = Phi K + noise` (noise uniform in `[-noise, noise]`).
    fn random_problem(
        rows: usize,
        columns: usize,
        targets: usize,
        noise: f64,
        seed: u64,
    ) -> (Mat<f64>, Mat<f64>, Mat<f64>) {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let phi = Mat::from_fn(rows, columns, |_, _| rng.random_range(-1.0..1.0));
        let k = Mat::from_fn(columns, targets, |_, _| rng.random_range(-1.0..1.0));
        let mut y = &phi * &k;
        for j in 0..targets {
            for i in 0..rows {
                y[(i, j)] += noise * rng.random_range(-1.0..1.0);
            }
        }
        (phi, y, k)
    }

    fn relative_difference(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> f64 {
        (a - b).norm_max() / b.norm_max()
    }

    fn accumulate_in_blocks(phi: &Mat<f64>, y: &Mat<f64>, blocks: &[usize]) -> NormalEquations {
        let mut normal = NormalEquations::new(phi.ncols(), y.ncols());
        let mut start = 0;
        for &rows in blocks {
            normal
                .add(phi.subrows(start, rows), y.subrows(start, rows))
                .expect("block");
            start += rows;
        }
        assert_eq!(start, phi.nrows(), "blocks cover every row");
        normal
    }

    #[test]
    fn blocked_accumulation_equals_sample_by_sample_sums() {
        let (phi, y, _) = random_problem(2600, 6, 3, 0.1, 11);
        // Independent reference: G and V as plain sums of per-sample outer products.
        let mut g_reference = Mat::<f64>::zeros(6, 6);
        let mut v_reference = Mat::<f64>::zeros(6, 3);
        let mut y_squared = 0.0;
        for s in 0..phi.nrows() {
            for a in 0..6 {
                for b in 0..6 {
                    g_reference[(a, b)] += phi[(s, a)] * phi[(s, b)];
                }
                for b in 0..3 {
                    v_reference[(a, b)] += phi[(s, a)] * y[(s, b)];
                }
            }
            for b in 0..3 {
                y_squared += y[(s, b)] * y[(s, b)];
            }
        }
        let one_by_one = accumulate_in_blocks(&phi, &y, &[1; 2600]);
        // One row, a partial block, a block that tops up, flushes and is used in place for
        // its remaining 1177 rows, then rows left gathered at the end.
        let uneven = accumulate_in_blocks(&phi, &y, &[1, 700, 1500, 3, 396]);
        let whole = accumulate_in_blocks(&phi, &y, &[2600]);
        let reference = one_by_one.solve(0.0).expect("full rank");
        for normal in [&one_by_one, &uneven, &whole] {
            let (g, v) = normal.totals();
            assert!(relative_difference(g.as_ref(), g_reference.as_ref()) < 1e-10);
            assert!(relative_difference(v.as_ref(), v_reference.as_ref()) < 1e-10);
            assert_eq!(normal.samples(), 2600);
            assert!((normal.targets_squared - y_squared).abs() < 1e-10 * y_squared);
            let solved = normal.solve(0.0).expect("full rank");
            assert!(
                relative_difference(
                    solved.coefficients.as_ref(),
                    reference.coefficients.as_ref()
                ) < 1e-10
            );
        }
    }

    #[test]
    fn normal_equations_and_qr_give_the_same_a_and_b() {
        // 8 lifted coordinates and 2 inputs: K = [A'; B'] (10 x 8), targets with noise so the
        // residual is not zero.
        let (n_lift, m) = (8, 2);
        let (phi, y, k_true) = random_problem(1500, n_lift + m, n_lift, 0.05, 12);
        for ridge in [0.0, 1e-2] {
            let qr = solve_qr(phi.as_ref(), y.as_ref(), ridge).expect("qr");
            let mut blocks = vec![37; 1500 / 37];
            blocks.push(1500 % 37);
            let normal = accumulate_in_blocks(&phi, &y, &blocks)
                .solve(ridge)
                .expect("normal equations");
            let a_qr = qr.coefficients.subrows(0, n_lift).transpose().to_owned();
            let a_normal = normal
                .coefficients
                .subrows(0, n_lift)
                .transpose()
                .to_owned();
            let b_qr = qr.coefficients.subrows(n_lift, m).transpose().to_owned();
            let b_normal = normal
                .coefficients
                .subrows(n_lift, m)
                .transpose()
                .to_owned();
            assert!(relative_difference(a_normal.as_ref(), a_qr.as_ref()) < 1e-8);
            assert!(relative_difference(b_normal.as_ref(), b_qr.as_ref()) < 1e-8);
            assert!((normal.residual - qr.residual).abs() < 1e-8);
            assert_eq!((normal.rank, qr.rank), (10, 10));
            assert!((normal.condition_number / qr.condition_number - 1.0).abs() < 1e-6);
            if ridge == 0.0 {
                // Noise 0.05 on 1500 samples: the fit is within a few 1e-3 of the truth.
                assert!((&qr.coefficients - &k_true).norm_max() < 2e-2);
            }
        }
    }

    #[test]
    fn mismatched_block_is_a_dimension_error() {
        let mut normal = NormalEquations::new(3, 2);
        let phi = Mat::<f64>::zeros(4, 3);
        match normal.add(phi.as_ref(), Mat::<f64>::zeros(4, 1).as_ref()) {
            Err(KoopmanError::Core(CoreError::Dimension { expected, got, .. })) => {
                assert_eq!((expected, got), (2, 1))
            }
            other => panic!("unexpected {other:?}"),
        }
        match normal.add(phi.as_ref(), Mat::<f64>::zeros(5, 2).as_ref()) {
            Err(KoopmanError::Core(CoreError::Dimension { expected, got, .. })) => {
                assert_eq!((expected, got), (4, 5))
            }
            other => panic!("unexpected {other:?}"),
        }
        assert_eq!(normal.samples(), 0);
    }

    #[test]
    fn blocked_qr_equals_one_householder_qr_of_the_whole_matrix() {
        use faer::linalg::solvers::SolveLstsq;
        // 9,000 rows: two halves of 4,500 (four full blocks and a partial one each), merged.
        let (phi, y, _) = random_problem(9000, 12, 5, 0.1, 21);
        assert!(phi.nrows() >= QR_SPLIT_ROWS && (phi.nrows() / 2) % QR_BLOCK_ROWS != 0);
        let blocked = solve_qr(phi.as_ref(), y.as_ref(), 0.0).expect("full rank");
        // Independent reference: faer's QR of the whole regressor.
        let reference = phi.qr().solve_lstsq(&y);
        assert!(relative_difference(blocked.coefficients.as_ref(), reference.as_ref()) < 1e-10);
        let residual = (&y - &phi * &reference).norm_l2() / y.norm_l2();
        assert!((blocked.residual / residual - 1.0).abs() < 1e-10);
        let singular = phi.singular_values().expect("svd");
        let condition = singular.iter().copied().fold(0.0, f64::max)
            / singular.iter().copied().fold(f64::INFINITY, f64::min);
        assert!((blocked.condition_number / condition - 1.0).abs() < 1e-10);
        assert_eq!((blocked.rank, blocked.samples), (12, 9000));
        // With a ridge, against the closed form (Phi' Phi + N lambda I)^-1 Phi' Y.
        let lambda = 1e-3;
        let ridge = solve_qr(phi.as_ref(), y.as_ref(), lambda).expect("ridge");
        let mut g = phi.transpose() * &phi;
        for i in 0..12 {
            g[(i, i)] += 9000.0 * lambda;
        }
        let expected = g.llt(Side::Lower).expect("spd").solve(phi.transpose() * &y);
        assert!(relative_difference(ridge.coefficients.as_ref(), expected.as_ref()) < 1e-10);
    }

    #[test]
    fn blocked_qr_reports_a_dependent_column_of_a_long_regressor() {
        let (phi, y, _) = random_problem(5000, 4, 2, 0.1, 22);
        let dependent = Mat::from_fn(5000, 4, |i, j| phi[(i, if j == 3 { 1 } else { j })]);
        match solve_qr(dependent.as_ref(), y.as_ref(), 0.0) {
            Err(KoopmanError::RankDeficient { rank, columns, .. }) => {
                assert_eq!((rank, columns), (3, 4))
            }
            other => panic!("unexpected {other:?}"),
        }
        let ridge = solve_qr(dependent.as_ref(), y.as_ref(), 1e-6).expect("ridge");
        // The ridge splits the weight of the duplicated column evenly.
        let k = &ridge.coefficients;
        assert!((k[(1, 0)] - k[(3, 0)]).abs() < 1e-9 * k[(1, 0)].abs().max(1.0));
    }

    #[test]
    fn spectral_radius_of_rotation_is_one() {
        let (s, c) = 0.3f64.sin_cos();
        let a = Mat::from_fn(2, 2, |i, j| match (i, j) {
            (0, 0) | (1, 1) => 0.9 * c,
            (0, 1) => -0.9 * s,
            _ => 0.9 * s,
        });
        assert!((spectral_radius(a.as_ref()).expect("eig") - 0.9).abs() < 1e-12);
    }
}
