//! Least squares for the EDMD fit, eqs. (17)-(21): a QR path that holds all snapshot pairs and
//! a streaming normal-equation path (`G`, `V` accumulated in blocks), with ridge and rank
//! diagnostics.

use crate::error::KoopmanError;
use faer::linalg::solvers::Solve;
use faer::{Mat, MatRef, Par, Side};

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

/// Columns of `phi` that do not vary (within `1e-12` of their magnitude).
pub(crate) fn constant_columns(phi: MatRef<'_, f64>) -> Vec<usize> {
    (0..phi.ncols())
        .filter(|&j| {
            let column = phi.col(j);
            let first = column[0];
            let spread = (0..phi.nrows())
                .map(|i| (column[i] - first).abs())
                .fold(0.0, f64::max);
            spread <= 1e-12 * first.abs().max(1e-300)
        })
        .collect()
}

fn checks(phi: MatRef<'_, f64>, y: MatRef<'_, f64>, ridge: f64) -> Result<(), KoopmanError> {
    if phi.nrows() != y.nrows() {
        return Err(KoopmanError::Dimension {
            what: "targets (rows)",
            expected: phi.nrows(),
            got: y.nrows(),
        });
    }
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

/// Solves the regression by one Householder QR of `[Phi | Y]`: `R11 K = R12` without ridge,
/// and the small QR of `[R11; sqrt(N lambda) I]` with it.
///
/// # Errors
/// [`KoopmanError::TooFewSamples`] when `N < n_columns`, [`KoopmanError::RankDeficient`] when
/// `Phi` is rank deficient and `ridge == 0`, [`KoopmanError::Dimension`] for mismatched rows.
pub fn solve_qr(
    phi: MatRef<'_, f64>,
    y: MatRef<'_, f64>,
    ridge: f64,
) -> Result<Regression, KoopmanError> {
    checks(phi, y, ridge)?;
    let (n_rows, p, q) = (phi.nrows(), phi.ncols(), y.ncols());
    let mut joined = Mat::<f64>::zeros(n_rows, p + q);
    joined.as_mut().subcols_mut(0, p).copy_from(phi);
    joined.as_mut().subcols_mut(p, q).copy_from(y);
    let qr = joined.qr();
    let r = qr.thin_R();
    let r11 = r.submatrix(0, 0, p, p);
    let r12 = r.submatrix(0, p, p, q);
    let r22 = r.submatrix(p, p, q.min(n_rows.saturating_sub(p)), q);
    let singular = r11
        .singular_values()
        .map_err(|_| KoopmanError::Numerical { what: "svd of R" })?;
    let s_max = singular.iter().copied().fold(0.0, f64::max);
    let s_min = singular.iter().copied().fold(f64::INFINITY, f64::min);
    let tolerance = s_max * (n_rows.max(p) as f64) * f64::EPSILON;
    let rank = singular.iter().filter(|&&s| s > tolerance).count();
    if rank < p && ridge == 0.0 {
        return Err(rank_error(rank, p, &constant_columns(phi)));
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
    let residual2 = fit.squared_norm_l2() + r22.squared_norm_l2();
    let total = y.squared_norm_l2();
    Ok(Regression {
        residual: relative(residual2, total),
        coefficients,
        rank,
        condition_number: if s_min > 0.0 {
            s_max / s_min
        } else {
            f64::INFINITY
        },
        samples: n_rows,
    })
}

fn relative(residual2: f64, total2: f64) -> f64 {
    if total2 > 0.0 {
        (residual2.max(0.0) / total2).sqrt()
    } else {
        residual2.max(0.0).sqrt()
    }
}

/// Normal equations `G = Phi' Phi`, `V = Phi' Y` accumulated block by block (eq. 19), for data
/// too large to hold: memory is `O(p^2 + p q)` whatever the number of rows.
#[derive(Debug, Clone)]
pub struct NormalEquations {
    g: Mat<f64>,
    v: Mat<f64>,
    targets_squared: f64,
    samples: usize,
    column_min: Vec<f64>,
    column_max: Vec<f64>,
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
        }
    }

    /// Rows accumulated so far.
    pub fn samples(&self) -> usize {
        self.samples
    }

    /// Adds a block of rows (one snapshot pair per row).
    ///
    /// # Errors
    /// [`KoopmanError::Dimension`] when the block's shapes do not match.
    pub fn add(&mut self, phi: MatRef<'_, f64>, y: MatRef<'_, f64>) -> Result<(), KoopmanError> {
        if phi.ncols() != self.g.ncols() || y.ncols() != self.v.ncols() || phi.nrows() != y.nrows()
        {
            return Err(KoopmanError::Dimension {
                what: "normal-equation block (columns)",
                expected: self.g.ncols(),
                got: phi.ncols(),
            });
        }
        faer::linalg::matmul::matmul(
            self.g.as_mut(),
            faer::Accum::Add,
            phi.transpose(),
            phi,
            1.0,
            Par::Seq,
        );
        faer::linalg::matmul::matmul(
            self.v.as_mut(),
            faer::Accum::Add,
            phi.transpose(),
            y,
            1.0,
            Par::Seq,
        );
        self.targets_squared += y.squared_norm_l2();
        self.samples += phi.nrows();
        for j in 0..phi.ncols() {
            for i in 0..phi.nrows() {
                let value = phi[(i, j)];
                self.column_min[j] = self.column_min[j].min(value);
                self.column_max[j] = self.column_max[j].max(value);
            }
        }
        Ok(())
    }

    /// Solves `(G + N lambda I) K = V` by Cholesky (eq. 20 with a ridge). The rank is judged
    /// on the singular values of `Phi` recovered from `G` (precision about `sqrt(eps)`).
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
        let eigenvalues =
            self.g
                .self_adjoint_eigenvalues(Side::Lower)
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
        let mut regularised = self.g.clone();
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
        let coefficients = llt.solve(&self.v);
        let gk = &self.g * &coefficients;
        let mut cross = 0.0;
        let mut quadratic = 0.0;
        for j in 0..coefficients.ncols() {
            for i in 0..p {
                cross += coefficients[(i, j)] * self.v[(i, j)];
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
