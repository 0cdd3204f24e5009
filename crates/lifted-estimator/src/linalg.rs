//! Small dense kernels the filter runs every step without allocating: a Cholesky factor of
//! the innovation covariance in place, its triangular solves, and symmetrisation.

use faer::{Mat, MatMut, MatRef};

/// Overwrites the lower triangle of `matrix` (symmetric, `p x p`) with its Cholesky factor
/// `L` (`matrix = L L'`) and zeroes the strict upper triangle. Returns the index of the first
/// non-positive pivot when the matrix is not positive definite.
pub(crate) fn cholesky_in_place(matrix: &mut Mat<f64>) -> Result<(), usize> {
    let p = matrix.nrows();
    for j in 0..p {
        let mut diagonal = matrix[(j, j)];
        for k in 0..j {
            diagonal -= matrix[(j, k)] * matrix[(j, k)];
        }
        // NaN fails `> 0` too.
        if diagonal.is_nan() || diagonal <= 0.0 {
            return Err(j);
        }
        let pivot = diagonal.sqrt();
        matrix[(j, j)] = pivot;
        for i in j + 1..p {
            let mut value = matrix[(i, j)];
            for k in 0..j {
                value -= matrix[(i, k)] * matrix[(j, k)];
            }
            matrix[(i, j)] = value / pivot;
        }
        for i in 0..j {
            matrix[(i, j)] = 0.0;
        }
    }
    Ok(())
}

/// Copies a factor from [`cholesky_in_place`] (`p x p`) into `rows`, row-major, the layout
/// [`solve_lower_flat`] and [`solve_upper_flat`] take.
pub(crate) fn factor_rows_into(factor: &Mat<f64>, rows: &mut [f64]) {
    let p = factor.nrows();
    for (i, row) in rows.chunks_exact_mut(p).enumerate() {
        for (k, value) in row.iter_mut().enumerate() {
            *value = factor[(i, k)];
        }
    }
}

/// Solves `L w = b` in place, `L` lower triangular from [`cholesky_in_place`], row-major in a
/// slice (`p x p`, `p` the length of `values`; [`factor_rows_into`]): plain slices, without
/// `faer`'s checked element access.
pub(crate) fn solve_lower_flat(factor: &[f64], values: &mut [f64]) {
    let p = values.len();
    for i in 0..p {
        let row = &factor[i * p..(i + 1) * p];
        let mut value = values[i];
        for k in 0..i {
            value -= row[k] * values[k];
        }
        values[i] = value / row[i];
    }
}

/// Solves `L' w = b` in place, `L` as for [`solve_lower_flat`].
pub(crate) fn solve_upper_flat(factor: &[f64], values: &mut [f64]) {
    let p = values.len();
    for i in (0..p).rev() {
        let mut value = values[i];
        for k in i + 1..p {
            value -= factor[k * p + i] * values[k];
        }
        values[i] = value / factor[i * p + i];
    }
}

/// Replaces `matrix` by `(matrix + matrix') / 2`, which removes the rounding asymmetry a
/// covariance picks up in products.
pub(crate) fn symmetrise(matrix: &mut Mat<f64>) {
    let n = matrix.nrows();
    for i in 0..n {
        for j in i + 1..n {
            let mean = 0.5 * (matrix[(i, j)] + matrix[(j, i)]);
            matrix[(i, j)] = mean;
            matrix[(j, i)] = mean;
        }
    }
}

/// The inverse of a small symmetric positive definite matrix (allocates: construction only);
/// `None` when it is not positive definite.
pub(crate) fn spd_inverse(matrix: &Mat<f64>) -> Option<Mat<f64>> {
    let p = matrix.nrows();
    let mut factor = matrix.clone();
    cholesky_in_place(&mut factor).ok()?;
    let mut rows = vec![0.0; p * p];
    factor_rows_into(&factor, &mut rows);
    let mut inverse = Mat::zeros(p, p);
    let mut column = vec![0.0; p];
    for j in 0..p {
        column.iter_mut().for_each(|v| *v = 0.0);
        column[j] = 1.0;
        solve_lower_flat(&rows, &mut column);
        solve_upper_flat(&rows, &mut column);
        for i in 0..p {
            inverse[(i, j)] = column[i];
        }
    }
    Some(inverse)
}

/// The largest relative asymmetry `|m_ij - m_ji| / max(|m_ij|, |m_ji|, 1)` and its row.
pub(crate) fn asymmetry(matrix: &Mat<f64>) -> (f64, usize) {
    let n = matrix.nrows();
    let mut worst = (0.0, 0);
    for i in 0..n {
        for j in i + 1..n {
            let (a, b) = (matrix[(i, j)], matrix[(j, i)]);
            let relative = (a - b).abs() / a.abs().max(b.abs()).max(1.0);
            if relative > worst.0 {
                worst = (relative, i);
            }
        }
    }
    worst
}

/// A square matrix in one flat column-major buffer (entry `(i, j)` at `i + j n`): the
/// covariances and the work buffers of a step. A control step reads and writes them entry by
/// entry, and through plain slices that costs a fraction of `faer`'s checked element access
/// in the workspace's dev profile (the profile the closed loops run in); `faer`'s products
/// take them as views ([`Square::as_ref`], [`Square::as_mut`]).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Square {
    n: usize,
    data: Vec<f64>,
}

impl Square {
    /// The `n x n` zero matrix.
    pub(crate) fn zeros(n: usize) -> Self {
        Self {
            n,
            data: vec![0.0; n * n],
        }
    }

    /// A copy of a square `faer` matrix (construction only: allocates).
    pub(crate) fn from_mat(matrix: &Mat<f64>) -> Self {
        let n = matrix.nrows();
        let mut square = Self::zeros(n);
        for j in 0..n {
            square.col_mut(j).copy_from_slice(matrix.col_as_slice(j));
        }
        square
    }

    /// The dimension `n`.
    pub(crate) fn dim(&self) -> usize {
        self.n
    }

    /// Entry `(i, j)`.
    #[inline]
    pub(crate) fn get(&self, i: usize, j: usize) -> f64 {
        self.data[i + j * self.n]
    }

    /// Entry `(i, j)`, writable.
    #[inline]
    pub(crate) fn at_mut(&mut self, i: usize, j: usize) -> &mut f64 {
        &mut self.data[i + j * self.n]
    }

    /// Column `j`.
    #[inline]
    pub(crate) fn col(&self, j: usize) -> &[f64] {
        &self.data[j * self.n..(j + 1) * self.n]
    }

    /// Column `j`, writable.
    #[inline]
    pub(crate) fn col_mut(&mut self, j: usize) -> &mut [f64] {
        &mut self.data[j * self.n..(j + 1) * self.n]
    }

    /// `self <- other` (same dimension).
    pub(crate) fn copy_from(&mut self, other: &Square) {
        self.data.copy_from_slice(&other.data);
    }

    /// Every entry set to `value`.
    pub(crate) fn fill(&mut self, value: f64) {
        self.data.iter_mut().for_each(|v| *v = value);
    }

    /// Whether every entry is finite.
    pub(crate) fn is_all_finite(&self) -> bool {
        self.data.iter().all(|v| v.is_finite())
    }

    /// A `faer` view.
    pub(crate) fn as_ref(&self) -> MatRef<'_, f64> {
        MatRef::from_column_major_slice(&self.data, self.n, self.n)
    }

    /// A writable `faer` view.
    pub(crate) fn as_mut(&mut self) -> MatMut<'_, f64> {
        MatMut::from_column_major_slice_mut(&mut self.data, self.n, self.n)
    }

    /// Replaces the matrix by `(M + M') / 2` ([`symmetrise`], the same arithmetic).
    pub(crate) fn symmetrise(&mut self) {
        let n = self.n;
        for j in 0..n {
            // Column j's entries below the diagonal against row j of the later columns.
            let (head, tail) = self.data.split_at_mut((j + 1) * n);
            let column = &mut head[j * n + j + 1..];
            for (lower, later) in column.iter_mut().zip(tail.chunks_exact_mut(n)) {
                let mean = 0.5 * (*lower + later[j]);
                *lower = mean;
                later[j] = mean;
            }
        }
    }
}

/// A square matrix's non-zero entries by columns (each column's in increasing row order),
/// kept in buffers sized at construction: a frame change's Jacobian has at most two non-zero
/// entries per row, so products with it cost `O(nnz n)` instead of `O(n^3)`.
#[derive(Debug, Clone)]
pub(crate) struct SparseColumns {
    col_start: Vec<usize>,
    rows: Vec<usize>,
    values: Vec<f64>,
}

impl SparseColumns {
    /// Storage for an `n x n` matrix (any number of non-zero entries).
    pub(crate) fn new(n: usize) -> Self {
        Self {
            col_start: vec![0; n + 1],
            rows: Vec::with_capacity(n * n),
            values: Vec::with_capacity(n * n),
        }
    }

    /// The non-zero entries of `matrix` restricted to the rows and columns `indices`
    /// (increasing; `indices.len()` of them, the dimension given to [`SparseColumns::new`]).
    /// Allocates nothing.
    pub(crate) fn gather(&mut self, matrix: &Mat<f64>, indices: &[usize]) {
        self.rows.clear();
        self.values.clear();
        self.col_start[0] = 0;
        let all = indices.len() == matrix.nrows();
        for (c, &col) in indices.iter().enumerate() {
            let column = matrix.col_as_slice(col);
            if all {
                // Every coordinate: no indirection.
                for (r, &value) in column.iter().enumerate() {
                    if value != 0.0 {
                        self.rows.push(r);
                        self.values.push(value);
                    }
                }
            } else {
                for (r, &row) in indices.iter().enumerate() {
                    let value = column[row];
                    if value != 0.0 {
                        self.rows.push(r);
                        self.values.push(value);
                    }
                }
            }
            self.col_start[c + 1] = self.rows.len();
        }
    }

    /// `out = T M T'` through `tm = T M`, `T` this matrix: each entry
    /// summed from `0` over `T`'s non-zero entries in increasing column order, `T`'s entry
    /// times `M`'s (then `tm`'s), so every sum is the one of the dense product with the zero
    /// terms left out.
    pub(crate) fn congruence(&self, m: &Square, tm: &mut Square, out: &mut Square) {
        let n = m.dim();
        let (starts, rows, values) = (&self.col_start, &self.rows, &self.values);
        // tm(i, l) = sum_j T(i, j) M(j, l): for each column l of M, the columns j of T in
        // increasing order scattered into tm's column l.
        for l in 0..n {
            let m_col = m.col(l);
            let tm_col = tm.col_mut(l);
            tm_col.iter_mut().for_each(|v| *v = 0.0);
            for (j, &mjl) in m_col.iter().enumerate() {
                for k in starts[j]..starts[j + 1] {
                    tm_col[rows[k]] += values[k] * mjl;
                }
            }
        }
        // out(l, i) = sum_j T(i, j) tm(l, j): column i of `out` gathers T(i, j) times
        // column j of `tm`, over j increasing.
        out.fill(0.0);
        for j in 0..n {
            let tm_col = tm.col(j);
            for k in starts[j]..starts[j + 1] {
                let t = values[k];
                for (o, &value) in out.col_mut(rows[k]).iter_mut().zip(tm_col) {
                    *o += t * value;
                }
            }
        }
    }
}
