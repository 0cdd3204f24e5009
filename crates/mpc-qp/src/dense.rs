//! Small dense kernels on row-major slices for the condensed QP (sizes up to `m N = 60`):
//! dot products, triangular solves, a Cholesky factor, and a cyclic Jacobi eigen-decomposition
//! of the `n_out x n_out` terminal system. They work in place on caller-owned buffers, so a
//! solve allocates nothing.

/// `a . b` over the shorter of the two, in four interleaved partial sums (independent
/// additions the processor can overlap; the sum is as accurate as the sequential one).
#[inline]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut partial = [0.0; 4];
    let (a_blocks, b_blocks) = (a.chunks_exact(4), b.chunks_exact(4));
    let tail: f64 = a_blocks
        .remainder()
        .iter()
        .zip(b_blocks.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in a_blocks.zip(b_blocks) {
        partial[0] += x[0] * y[0];
        partial[1] += x[1] * y[1];
        partial[2] += x[2] * y[2];
        partial[3] += x[3] * y[3];
    }
    (partial[0] + partial[1]) + (partial[2] + partial[3]) + tail
}

/// Euclidean norm.
pub(crate) fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

/// `L y = b` in place, `L` row-major lower `n x n`.
pub(crate) fn forward_solve(l: &[f64], n: usize, values: &mut [f64]) {
    for i in 0..n {
        let sum = dot(&l[i * n..i * n + i], &values[..i]);
        values[i] = (values[i] - sum) / l[i * n + i];
    }
}

/// `U x = y` in place, `U` row-major upper `n x n` (the transpose `L'` of
/// [`forward_solve`]'s factor, stored on its own so that each row's sum reads contiguous
/// memory): `x_i = (y_i - sum_{k > i} U_ik x_k) / U_ii`, the terms subtracted in the order
/// `k = i + 1, ..., n - 1`.
pub(crate) fn backward_solve(u: &[f64], n: usize, values: &mut [f64]) {
    for i in (0..n).rev() {
        let row = &u[i * n..(i + 1) * n];
        let mut sum = values[i];
        for (coefficient, value) in row[i + 1..].iter().zip(&values[i + 1..n]) {
            sum -= coefficient * value;
        }
        values[i] = sum / row[i];
    }
}

/// The row-major transpose of a row-major `n x n` matrix.
pub(crate) fn transposed(a: &[f64], n: usize) -> Vec<f64> {
    (0..n * n).map(|k| a[(k % n) * n + k / n]).collect()
}

/// `out = G x` for the first `out.len()` rows of `G` stored by columns, `stride` entries a
/// column (column `c` starts at `columns[c stride]`; `stride >= out.len()`, and
/// `columns.len()` a multiple of `stride`). Each entry's
/// products are added in column order, the order of a sequential dot product of row `i` with
/// `x`. Eight entries at a time stay in registers while every column is added: eight
/// independent chains of additions overlap instead of one dependent chain per row.
pub(crate) fn columns_times(columns: &[f64], stride: usize, x: &[f64], out: &mut [f64]) {
    const BLOCK: usize = 8;
    let m = out.len();
    if x.is_empty() || m == 0 {
        out.fill(0.0);
        return;
    }
    let mut blocks = out.chunks_exact_mut(BLOCK);
    let mut start = 0;
    for block in &mut blocks {
        let mut sums = [0.0; BLOCK];
        let mut terms = columns.chunks_exact(stride).zip(x);
        if let Some((column, &value)) = terms.next() {
            let g: &[f64; BLOCK] = column[start..start + BLOCK]
                .try_into()
                .expect("BLOCK entries");
            for (sum, g) in sums.iter_mut().zip(g) {
                *sum = g * value;
            }
        }
        for (column, &value) in terms {
            let g: &[f64; BLOCK] = column[start..start + BLOCK]
                .try_into()
                .expect("BLOCK entries");
            for (sum, g) in sums.iter_mut().zip(g) {
                *sum += g * value;
            }
        }
        block.copy_from_slice(&sums);
        start += BLOCK;
    }
    for (offset, entry) in blocks.into_remainder().iter_mut().enumerate() {
        let row = start + offset;
        let mut terms = columns.chunks_exact(stride).zip(x);
        let mut sum = 0.0;
        if let Some((column, &value)) = terms.next() {
            sum = column[row] * value;
        }
        for (column, &value) in terms {
            sum += column[row] * value;
        }
        *entry = sum;
    }
}

/// Eigen-decomposition `A = V diag(values) V'` of a symmetric row-major `n x n` matrix by
/// cyclic Jacobi rotations: `a` is overwritten (its diagonal holds the eigenvalues), `vectors`
/// receives `V` row-major (column `j` the `j`-th eigenvector). For the `n_out x n_out` terminal
/// system (`n_out = 3` here) a handful of sweeps reach rounding level.
pub(crate) fn symmetric_eigen(a: &mut [f64], n: usize, vectors: &mut [f64]) {
    match n {
        2 => return symmetric_eigen_fixed::<2>(a, vectors),
        3 => return symmetric_eigen_fixed::<3>(a, vectors),
        4 => return symmetric_eigen_fixed::<4>(a, vectors),
        _ => {}
    }
    vectors[..n * n].fill(0.0);
    for i in 0..n {
        vectors[i * n + i] = 1.0;
    }
    let mut scale_squared = 0.0;
    for value in &a[..n * n] {
        scale_squared += value * value;
    }
    // Cyclic Jacobi converges quadratically: 30 sweeps is a bound never reached at this size.
    for _ in 0..30 {
        let mut off_squared = 0.0;
        for i in 0..n {
            for j in i + 1..n {
                off_squared += 2.0 * a[i * n + j] * a[i * n + j];
            }
        }
        if off_squared <= 1e-34 * scale_squared || off_squared == 0.0 {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = a[p * n + q];
                if apq == 0.0 {
                    continue;
                }
                // The rotation that zeroes a_pq (Golub and Van Loan, algorithm 8.4.1).
                let theta = (a[q * n + q] - a[p * n + p]) / (2.0 * apq);
                let t = if theta == 0.0 {
                    1.0
                } else {
                    theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt())
                };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..n {
                    let akp = a[k * n + p];
                    let akq = a[k * n + q];
                    a[k * n + p] = c * akp - s * akq;
                    a[k * n + q] = s * akp + c * akq;
                }
                for k in 0..n {
                    let apk = a[p * n + k];
                    let aqk = a[q * n + k];
                    a[p * n + k] = c * apk - s * aqk;
                    a[q * n + k] = s * apk + c * aqk;
                }
                for k in 0..n {
                    let vkp = vectors[k * n + p];
                    let vkq = vectors[k * n + q];
                    vectors[k * n + p] = c * vkp - s * vkq;
                    vectors[k * n + q] = s * vkp + c * vkq;
                }
            }
        }
    }
}

/// [`symmetric_eigen`] for `N` known at compile time, on arrays in registers: the same
/// rotations in the same order (identical results), without the index arithmetic and bounds
/// checks of the general loops.
fn symmetric_eigen_fixed<const N: usize>(matrix: &mut [f64], eigenvectors: &mut [f64]) {
    let mut a = [[0.0; N]; N];
    for (i, row) in a.iter_mut().enumerate() {
        row.copy_from_slice(&matrix[i * N..(i + 1) * N]);
    }
    let mut vectors = [[0.0; N]; N];
    for (i, row) in vectors.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    let mut scale_squared = 0.0;
    for row in &a {
        for value in row {
            scale_squared += value * value;
        }
    }
    for _ in 0..30 {
        let mut off_squared = 0.0;
        for i in 0..N {
            for j in i + 1..N {
                off_squared += 2.0 * a[i][j] * a[i][j];
            }
        }
        if off_squared <= 1e-34 * scale_squared || off_squared == 0.0 {
            break;
        }
        for p in 0..N {
            for q in p + 1..N {
                let apq = a[p][q];
                if apq == 0.0 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * apq);
                let t = if theta == 0.0 {
                    1.0
                } else {
                    theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt())
                };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for row in a.iter_mut() {
                    let (akp, akq) = (row[p], row[q]);
                    row[p] = c * akp - s * akq;
                    row[q] = s * akp + c * akq;
                }
                for k in 0..N {
                    let (apk, aqk) = (a[p][k], a[q][k]);
                    a[p][k] = c * apk - s * aqk;
                    a[q][k] = s * apk + c * aqk;
                }
                for row in vectors.iter_mut() {
                    let (vkp, vkq) = (row[p], row[q]);
                    row[p] = c * vkp - s * vkq;
                    row[q] = s * vkp + c * vkq;
                }
            }
        }
    }
    for i in 0..N {
        matrix[i * N..(i + 1) * N].copy_from_slice(&a[i]);
        eigenvectors[i * N..(i + 1) * N].copy_from_slice(&vectors[i]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn triangular_solves_invert_a_known_factor() {
        // L = [[2, 0], [1, 3]]: L y = [4, 7] gives y = [2, 5/3]; L' x = [2, 3] gives
        // x = [(2 - 1) / 2, 1] = [0.5, 1].
        let l = [2.0, 0.0, 1.0, 3.0];
        let mut y = [4.0, 7.0];
        forward_solve(&l, 2, &mut y);
        assert!((y[0] - 2.0).abs() < 1e-15 && (y[1] - 5.0 / 3.0).abs() < 1e-15);
        let mut x = [2.0, 3.0];
        backward_solve(&transposed(&l, 2), 2, &mut x);
        assert!((x[0] - 0.5).abs() < 1e-15 && (x[1] - 1.0).abs() < 1e-15);
    }

    #[test]
    fn the_upper_backward_solve_matches_the_transposed_lower_one() {
        // A 5 x 5 lower factor with no structure; L' x = y solved by the row-major upper
        // copy and by hand from L (the sequential column sums of the old form).
        let n = 5;
        let l: Vec<f64> = (0..n * n)
            .map(|k| {
                let (i, j) = (k / n, k % n);
                if j > i {
                    0.0
                } else if i == j {
                    1.5 + i as f64 * 0.25
                } else {
                    ((i * 7 + j * 3) % 11) as f64 / 7.0 - 0.6
                }
            })
            .collect();
        let y = [0.3, -1.2, 2.5, 0.7, -0.4];
        let mut by_hand = y;
        for i in (0..n).rev() {
            let mut sum = by_hand[i];
            for k in i + 1..n {
                sum -= l[k * n + i] * by_hand[k];
            }
            by_hand[i] = sum / l[i * n + i];
        }
        let mut x = y;
        backward_solve(&transposed(&l, n), n, &mut x);
        assert_eq!(x, by_hand);
        // And it solves the system: L' x = y.
        for i in 0..n {
            let value: f64 = (0..n).map(|k| l[k * n + i] * x[k]).sum();
            assert!((value - y[i]).abs() < 1e-13, "{value} against {}", y[i]);
        }
    }

    #[test]
    fn columns_times_adds_each_row_in_column_order() {
        // 13 rows (a block of 8 and a remainder of 5), 7 columns: every entry equals the
        // sequential dot product of its row, bit for bit.
        let (m, n) = (13, 7);
        let g = |i: usize, c: usize| ((i * 5 + c * 11) % 17) as f64 / 3.0 - 2.7 + 1e-9 * c as f64;
        let columns: Vec<f64> = (0..n * m).map(|k| g(k % m, k / m)).collect();
        let x: Vec<f64> = (0..n)
            .map(|c| 0.1 + c as f64 * 0.37 - (c % 3) as f64)
            .collect();
        let mut out = vec![f64::NAN; m];
        columns_times(&columns, m, &x, &mut out);
        for (i, value) in out.iter().enumerate() {
            let sequential: f64 = (0..n).map(|c| g(i, c) * x[c]).sum();
            assert_eq!(value.to_bits(), sequential.to_bits(), "row {i}");
        }
        // The first 11 rows only, the columns still 13 apart: the same sums.
        let mut first = vec![f64::NAN; 11];
        columns_times(&columns, m, &x, &mut first);
        assert_eq!(first, out[..11]);
        // A known product: [[1, 2], [3, 4]] [5, 6] = [17, 39].
        let mut small = [0.0; 2];
        columns_times(&[1.0, 3.0, 2.0, 4.0], 2, &[5.0, 6.0], &mut small);
        assert_eq!(small, [17.0, 39.0]);
    }

    #[test]
    fn jacobi_recovers_the_spectrum_of_a_known_matrix() {
        // [[2, 1, 0], [1, 2, 0], [0, 0, 5]] has eigenvalues 1, 3, 5.
        let original = [2.0, 1.0, 0.0, 1.0, 2.0, 0.0, 0.0, 0.0, 5.0];
        let mut a = original;
        let mut v = [0.0; 9];
        symmetric_eigen(&mut a, 3, &mut v);
        let mut values = [a[0], a[4], a[8]];
        values.sort_by(f64::total_cmp);
        for (value, expected) in values.iter().zip([1.0, 3.0, 5.0]) {
            assert!((value - expected).abs() < 1e-14, "{values:?}");
        }
        // A v_j = value_j v_j for every column.
        for j in 0..3 {
            for i in 0..3 {
                let av: f64 = (0..3).map(|k| original[i * 3 + k] * v[k * 3 + j]).sum();
                assert!((av - a[j * 4] * v[i * 3 + j]).abs() < 1e-13);
            }
        }
    }
}
