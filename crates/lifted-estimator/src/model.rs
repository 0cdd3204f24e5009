//! The plain matrices the filter runs on: the lifted system `(A, B, C, N_i)` and the
//! disturbance model `(B_d, C_d)`, with their shape and detectability checks.

use crate::error::EstimatorError;
use faer::Mat;
use tracking_core::CoreError;
use tracking_core::LiftedModel;

/// The lifted system `z+ = A z + B u' + sum_i u'_i N_i z`, `y = C z` (the paper's eqs. 12,
/// 15, 22), as plain matrices, so the filter does not care where they came from or in which
/// frame the model predicts.
#[derive(Debug, Clone)]
pub struct LiftedSystem {
    /// `A`, `n x n`.
    pub a: Mat<f64>,
    /// `B`, `n x m`.
    pub b: Mat<f64>,
    /// `C`, `p x n`.
    pub c: Mat<f64>,
    /// Bilinear terms `N_i`, one `n x n` matrix per model input; empty for a linear model.
    pub bilinear: Vec<Mat<f64>>,
}

impl LiftedSystem {
    /// Copies the matrices of a lifted model (`A`, `B`, `C`, `N_i`).
    pub fn from_model<M: LiftedModel + ?Sized>(model: &M) -> Self {
        Self {
            a: model.a().to_owned(),
            b: model.b().to_owned(),
            c: model.c().to_owned(),
            bilinear: model.bilinear().to_vec(),
        }
    }

    /// Lifted dimension `n`.
    pub fn state_dim(&self) -> usize {
        self.a.nrows()
    }

    /// Model input dimension `m`.
    pub fn input_dim(&self) -> usize {
        self.b.ncols()
    }

    /// Output dimension `p`.
    pub fn output_dim(&self) -> usize {
        self.c.nrows()
    }

    /// Checks shapes (`A` square, `B` and `C` conforming, one `N_i` per input or none) and
    /// that every entry is finite.
    ///
    /// # Errors
    /// [`EstimatorError::Shape`], [`CoreError::Dimension`](tracking_core::CoreError::Dimension) or
    /// [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) naming the matrix.
    pub fn validate(&self) -> Result<(), EstimatorError> {
        let n = self.a.nrows();
        check_shape("A", &self.a, n, n)?;
        check_shape("B", &self.b, n, self.b.ncols())?;
        check_shape("C", &self.c, self.c.nrows(), n)?;
        if n == 0 || self.c.nrows() == 0 {
            return Err(EstimatorError::Core(CoreError::Dimension {
                what: "lifted state and output",
                expected: 1,
                got: 0,
            }));
        }
        if !(self.bilinear.is_empty() || self.bilinear.len() == self.b.ncols()) {
            return Err(EstimatorError::Core(CoreError::Dimension {
                what: "bilinear terms N_i (one per input, or none)",
                expected: self.b.ncols(),
                got: self.bilinear.len(),
            }));
        }
        check_finite("A", &self.a)?;
        check_finite("B", &self.b)?;
        check_finite("C", &self.c)?;
        for ni in &self.bilinear {
            check_shape("N_i", ni, n, n)?;
            check_finite("N_i", ni)?;
        }
        Ok(())
    }
}

/// The offset-free disturbance model (Pannocchia and Rawlings 2003; Maeder, Borrelli and
/// Morari 2009): `z+ = A z + B u' + B_d d`, `d+ = d`, `y = C z + C_d d`, with `n_d` constant
/// disturbance channels, `n_d <= p`.
#[derive(Debug, Clone)]
pub struct DisturbanceModel {
    /// `B_d`, `n x n_d`: how the disturbance enters the lifted dynamics.
    pub b_d: Mat<f64>,
    /// `C_d`, `p x n_d`: how the disturbance enters the measurement.
    pub c_d: Mat<f64>,
}

impl DisturbanceModel {
    /// No disturbance state (`n_d = 0`): a plain Kalman filter on the lifted model.
    pub fn none(state_dim: usize, output_dim: usize) -> Self {
        Self {
            b_d: Mat::zeros(state_dim, 0),
            c_d: Mat::zeros(output_dim, 0),
        }
    }

    /// A constant output bias, one channel per output: `B_d = 0`, `C_d = I_p`. Detectable only
    /// when `A` has no eigenvalue at 1 (no integrator), so not for a pose model.
    pub fn output_bias(state_dim: usize, output_dim: usize) -> Self {
        Self {
            b_d: Mat::zeros(state_dim, output_dim),
            c_d: Mat::identity(output_dim, output_dim),
        }
    }

    /// A constant per-step drift of the measured outputs through the dynamics:
    /// `B_d = C' (C C')^-1`, `C_d = 0`, so `C B_d = I_p` and the disturbance adds `d` to the
    /// predicted output every step (the drift of eq. 23 as a state). For a `C` that selects
    /// coordinates of `z` this is `C'`.
    ///
    /// # Errors
    /// [`EstimatorError::NotPositiveDefinite`] when `C` has dependent rows.
    pub fn output_drift(c: &Mat<f64>) -> Result<Self, EstimatorError> {
        let gram = c * c.transpose();
        let inverse =
            crate::linalg::spd_inverse(&gram).ok_or(EstimatorError::NotPositiveDefinite {
                what: "C C'",
                requirement: "positive definite",
                index: 0,
            })?;
        Ok(Self {
            b_d: c.transpose() * &inverse,
            c_d: Mat::zeros(c.nrows(), c.nrows()),
        })
    }

    /// A constant offset of each model input, `B_d = B`, plus a drift of output
    /// `drift_output` per step (that column of [`DisturbanceModel::output_drift`]); `C_d = 0`,
    /// `n_d = m + 1`. The input offsets act as the inputs do, through the model's own
    /// dynamics (a speed or steering calibration error, or a force the vehicle answers as it
    /// answers a steering offset); the drift takes what no input explains (a side force).
    ///
    /// # Errors
    /// As [`DisturbanceModel::output_drift`];
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) for a `drift_output`
    /// that is not an output.
    pub fn input_offset_and_drift(
        system: &LiftedSystem,
        drift_output: usize,
    ) -> Result<Self, EstimatorError> {
        if drift_output >= system.output_dim() {
            return Err(tracking_core::CoreError::Dimension {
                what: "drifting output (an index below the output count)",
                expected: system.output_dim(),
                got: drift_output,
            }
            .into());
        }
        let drift = Self::output_drift(&system.c)?.b_d;
        let (n, m) = (system.state_dim(), system.input_dim());
        Ok(Self {
            b_d: Mat::from_fn(n, m + 1, |i, j| {
                if j < m {
                    system.b[(i, j)]
                } else {
                    drift[(i, drift_output)]
                }
            }),
            c_d: Mat::zeros(system.output_dim(), m + 1),
        })
    }

    /// Disturbance channels `n_d`.
    pub fn channels(&self) -> usize {
        self.b_d.ncols()
    }

    /// Checks `B_d` (`n x n_d`) and `C_d` (`p x n_d`) against the system, `n_d <= p`, finite
    /// entries, and the detectability condition `rank [I - A, -B_d; C, C_d] = n + n_d`
    /// (numerical rank: singular values above `max(rows, cols) eps sigma_max`).
    ///
    /// The condition is the one of Pannocchia and Rawlings (2003), Lemma 1: with `(C, A)`
    /// detectable, the augmented pair is detectable if and only if it holds. It is evaluated
    /// at `u' = 0` for a bilinear model (`A` alone).
    ///
    /// # Errors
    /// [`EstimatorError::Shape`], [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite),
    /// [`EstimatorError::TooManyDisturbances`], [`EstimatorError::NotDetectable`],
    /// [`EstimatorError::Numerical`] when the SVD fails.
    pub fn validate(&self, system: &LiftedSystem) -> Result<(), EstimatorError> {
        self.validate_excluding(system, &[])
    }

    /// [`DisturbanceModel::validate`] with the coordinates `deterministic` left out of the
    /// detectability condition: coordinates the filter knows exactly (no uncertainty, their
    /// rows reading only each other and the inputs), which act on the rest as inputs do. A
    /// lifting's constant is such a coordinate: its eigenvalue 1 is neither observable nor
    /// uncertain.
    ///
    /// # Errors
    /// As [`DisturbanceModel::validate`].
    pub(crate) fn validate_excluding(
        &self,
        system: &LiftedSystem,
        deterministic: &[usize],
    ) -> Result<(), EstimatorError> {
        let (n, p) = (system.state_dim(), system.output_dim());
        let n_d = self.b_d.ncols();
        check_shape("B_d", &self.b_d, n, n_d)?;
        check_shape("C_d", &self.c_d, p, n_d)?;
        check_finite("B_d", &self.b_d)?;
        check_finite("C_d", &self.c_d)?;
        if n_d > p {
            return Err(EstimatorError::TooManyDisturbances {
                disturbances: n_d,
                outputs: p,
            });
        }
        let kept: Vec<usize> = (0..n).filter(|i| !deterministic.contains(i)).collect();
        let n = kept.len();
        let test = Mat::from_fn(n + p, n + n_d, |i, j| match (i < n, j < n) {
            (true, true) => f64::from(u8::from(i == j)) - system.a[(kept[i], kept[j])],
            (true, false) => -self.b_d[(kept[i], j - n)],
            (false, true) => system.c[(i - n, kept[j])],
            (false, false) => self.c_d[(i - n, j - n)],
        });
        let singular_values =
            test.singular_values()
                .map_err(|error| EstimatorError::Numerical {
                    reason: format!("svd of the detectability matrix: {error:?}"),
                })?;
        let largest = singular_values.iter().copied().fold(0.0_f64, f64::max);
        let smallest = singular_values
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        let tolerance = largest * (n + p).max(n + n_d) as f64 * f64::EPSILON;
        let rank = singular_values.iter().filter(|&&s| s > tolerance).count();
        if rank < n + n_d {
            return Err(EstimatorError::NotDetectable {
                rank,
                needed: n + n_d,
                smallest_singular_value: smallest,
            });
        }
        Ok(())
    }
}

pub(crate) fn check_shape(
    what: &'static str,
    matrix: &Mat<f64>,
    rows: usize,
    cols: usize,
) -> Result<(), EstimatorError> {
    if (matrix.nrows(), matrix.ncols()) != (rows, cols) {
        return Err(EstimatorError::Shape {
            what,
            expected_rows: rows,
            expected_cols: cols,
            got_rows: matrix.nrows(),
            got_cols: matrix.ncols(),
        });
    }
    Ok(())
}

pub(crate) fn check_finite(what: &'static str, matrix: &Mat<f64>) -> Result<(), EstimatorError> {
    // Column by column first (what a control step pays); the row-major search below only
    // names the first non-finite entry.
    if (0..matrix.ncols()).all(|j| matrix.col_as_slice(j).iter().all(|v| v.is_finite())) {
        return Ok(());
    }
    for i in 0..matrix.nrows() {
        for j in 0..matrix.ncols() {
            let value = matrix[(i, j)];
            if !value.is_finite() {
                return Err(EstimatorError::Core(CoreError::NonFinite {
                    what,
                    index: i * matrix.ncols() + j,
                    value,
                }));
            }
        }
    }
    Ok(())
}

pub(crate) fn check_finite_slice(what: &'static str, values: &[f64]) -> Result<(), EstimatorError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(EstimatorError::Core(CoreError::NonFinite {
            what,
            index,
            value: values[index],
        })),
        None => Ok(()),
    }
}
