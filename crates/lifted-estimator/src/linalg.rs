//! Small dense kernels the filter runs every step without allocating: a Cholesky factor of
//! the innovation covariance in place, its triangular solves, and symmetrisation.

use faer::Mat;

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

/// Solves `L w = b` in place (`L` lower triangular from [`cholesky_in_place`]).
pub(crate) fn solve_lower_in_place(factor: &Mat<f64>, values: &mut [f64]) {
    for i in 0..values.len() {
        let mut value = values[i];
        for k in 0..i {
            value -= factor[(i, k)] * values[k];
        }
        values[i] = value / factor[(i, i)];
    }
}

/// Solves `L' w = b` in place.
pub(crate) fn solve_upper_in_place(factor: &Mat<f64>, values: &mut [f64]) {
    for i in (0..values.len()).rev() {
        let mut value = values[i];
        for k in i + 1..values.len() {
            value -= factor[(k, i)] * values[k];
        }
        values[i] = value / factor[(i, i)];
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
    let mut inverse = Mat::zeros(p, p);
    let mut column = vec![0.0; p];
    for j in 0..p {
        column.iter_mut().for_each(|v| *v = 0.0);
        column[j] = 1.0;
        solve_lower_in_place(&factor, &mut column);
        solve_upper_in_place(&factor, &mut column);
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
