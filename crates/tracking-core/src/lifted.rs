//! The mechanics of a lifted (Koopman) model, written once: validated matrices `A`, `B`, `C`,
//! `N_i`, one step `z+ = A z + B u' + sum_i u'_i N_i z` (eqs. 12, 22), the output `y = C z`
//! and a rollout over a sequence of model inputs.
//!
//! The products go through faer's `matmul` with the global parallelism setting, each term
//! formed on its own and then added (`A z`, then `+ B u'`, then `+ u'_i (N_i z)` in input
//! order), which is the order the fit's rollout has always used: callers that switch to this
//! type keep their numbers.

use crate::error::{CoreError, check_finite, check_len};
use faer::linalg::matmul::matmul;
use faer::{Accum, ColMut, ColRef, Mat, MatRef, get_global_parallelism};

/// Borrowed lifted-model matrices whose shapes fit together and whose entries are finite:
/// `A` (`n_lift x n_lift`), `B` (`n_lift x m`), `C` (`n_out x n_lift`) and either no bilinear
/// term or one `N_i` (`n_lift x n_lift`) per model input.
#[derive(Debug, Clone, Copy)]
pub struct LiftedMatrices<'a> {
    a: MatRef<'a, f64>,
    b: MatRef<'a, f64>,
    c: MatRef<'a, f64>,
    bilinear: &'a [Mat<f64>],
}

impl<'a> LiftedMatrices<'a> {
    /// Checks the shapes and the finiteness of the matrices.
    ///
    /// # Errors
    /// [`CoreError::Dimension`] naming the first matrix of the wrong size (or the number of
    /// bilinear terms when it is neither 0 nor `m`); [`CoreError::NonFinite`] naming the first
    /// matrix with a NaN or infinite entry (the index is column-major).
    pub fn new(
        a: MatRef<'a, f64>,
        b: MatRef<'a, f64>,
        c: MatRef<'a, f64>,
        bilinear: &'a [Mat<f64>],
    ) -> Result<Self, CoreError> {
        let n_lift = a.nrows();
        let n_in = b.ncols();
        // The checks in the order their errors are reported, without allocating (the
        // observer and the compensation check the model at every control step).
        let fixed = [
            ("columns of A (A is square)", n_lift, a.ncols()),
            ("rows of B", n_lift, b.nrows()),
            ("columns of C", n_lift, c.ncols()),
        ];
        let count = (!bilinear.is_empty()).then_some((
            "number of bilinear terms N_i",
            n_in,
            bilinear.len(),
        ));
        let terms = bilinear.iter().flat_map(|n_i| {
            [
                ("rows of a bilinear term N_i", n_lift, n_i.nrows()),
                ("columns of a bilinear term N_i", n_lift, n_i.ncols()),
            ]
        });
        for (what, expected, got) in fixed.into_iter().chain(count).chain(terms) {
            if expected != got {
                return Err(CoreError::Dimension {
                    what,
                    expected,
                    got,
                });
            }
        }
        let named = [
            ("entries of A", a),
            ("entries of B", b),
            ("entries of C", c),
        ];
        let terms = bilinear.iter().map(|n_i| ("entries of N_i", n_i.as_ref()));
        for (what, matrix) in named.into_iter().chain(terms) {
            check_matrix_finite(what, matrix)?;
        }
        Ok(Self { a, b, c, bilinear })
    }

    /// `A`.
    pub fn a(&self) -> MatRef<'a, f64> {
        self.a
    }

    /// `B`.
    pub fn b(&self) -> MatRef<'a, f64> {
        self.b
    }

    /// `C`.
    pub fn c(&self) -> MatRef<'a, f64> {
        self.c
    }

    /// The bilinear terms `N_i` (empty for a linear model).
    pub fn bilinear(&self) -> &'a [Mat<f64>] {
        self.bilinear
    }

    /// Lifted dimension `n_lift`.
    pub fn lifted_dim(&self) -> usize {
        self.a.nrows()
    }

    /// Model input dimension `m` (columns of `B`).
    pub fn input_dim(&self) -> usize {
        self.b.ncols()
    }

    /// Output dimension `n_out` (rows of `C`).
    pub fn output_dim(&self) -> usize {
        self.c.nrows()
    }

    /// One step `z+ = A z + B u' + sum_i u'_i N_i z` written into `next`, with `scratch` (length
    /// `n_lift`) holding each product before it is added. No allocation.
    ///
    /// # Errors
    /// [`CoreError::Dimension`] for a `z`, `model_input`, `next` or `scratch` of the wrong
    /// length.
    pub fn step_into(
        &self,
        z: &[f64],
        model_input: &[f64],
        next: &mut [f64],
        scratch: &mut [f64],
    ) -> Result<(), CoreError> {
        let n_lift = self.lifted_dim();
        check_len("lifted state", n_lift, z.len())?;
        check_len("model input", self.input_dim(), model_input.len())?;
        check_len("next lifted state", n_lift, next.len())?;
        check_len("step scratch", n_lift, scratch.len())?;
        let par = get_global_parallelism();
        let z_col = ColRef::from_slice(z);
        matmul(
            ColMut::from_slice_mut(next),
            Accum::Replace,
            self.a,
            z_col,
            1.0,
            par,
        );
        matmul(
            ColMut::from_slice_mut(scratch),
            Accum::Replace,
            self.b,
            ColRef::from_slice(model_input),
            1.0,
            par,
        );
        for (next_k, term) in next.iter_mut().zip(scratch.iter()) {
            *next_k += term;
        }
        for (n_i, &u_i) in self.bilinear.iter().zip(model_input) {
            matmul(
                ColMut::from_slice_mut(scratch),
                Accum::Replace,
                n_i.as_ref(),
                z_col,
                1.0,
                par,
            );
            for (next_k, term) in next.iter_mut().zip(scratch.iter()) {
                *next_k += term * u_i;
            }
        }
        Ok(())
    }

    /// One step `z+ = A z + B u' + sum_i u'_i N_i z`.
    ///
    /// # Errors
    /// As [`LiftedMatrices::step_into`].
    pub fn step(&self, z: &[f64], model_input: &[f64]) -> Result<Vec<f64>, CoreError> {
        let mut next = vec![0.0; self.lifted_dim()];
        let mut scratch = vec![0.0; self.lifted_dim()];
        self.step_into(z, model_input, &mut next, &mut scratch)?;
        Ok(next)
    }

    /// The output `y = C z` written into `output` (length `n_out`). No allocation.
    ///
    /// # Errors
    /// [`CoreError::Dimension`] for a `z` or `output` of the wrong length.
    pub fn output_into(&self, z: &[f64], output: &mut [f64]) -> Result<(), CoreError> {
        check_len("lifted state", self.lifted_dim(), z.len())?;
        check_len("output", self.output_dim(), output.len())?;
        matmul(
            ColMut::from_slice_mut(output),
            Accum::Replace,
            self.c,
            ColRef::from_slice(z),
            1.0,
            get_global_parallelism(),
        );
        Ok(())
    }

    /// The output `y = C z`.
    ///
    /// # Errors
    /// As [`LiftedMatrices::output_into`].
    pub fn output(&self, z: &[f64]) -> Result<Vec<f64>, CoreError> {
        let mut output = vec![0.0; self.output_dim()];
        self.output_into(z, &mut output)?;
        Ok(output)
    }

    /// Rolls the model out from `z0` over `model_inputs` and returns the outputs
    /// `C z(k + i)`, `i = 1..=model_inputs.len()`, in the frame of the lifted state.
    ///
    /// # Errors
    /// [`CoreError::Dimension`] for a `z0` or a model input of the wrong length.
    pub fn rollout(
        &self,
        z0: &[f64],
        model_inputs: &[Vec<f64>],
    ) -> Result<Vec<Vec<f64>>, CoreError> {
        let n_lift = self.lifted_dim();
        check_len("lifted state", n_lift, z0.len())?;
        let mut z = z0.to_vec();
        let mut next = vec![0.0; n_lift];
        let mut scratch = vec![0.0; n_lift];
        let mut outputs = Vec::with_capacity(model_inputs.len());
        for model_input in model_inputs {
            self.step_into(&z, model_input, &mut next, &mut scratch)?;
            std::mem::swap(&mut z, &mut next);
            outputs.push(self.output(&z)?);
        }
        Ok(outputs)
    }
}

/// A lifted state and the frame its outputs are expressed in.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LiftedState {
    /// The lifted state `z = psi(window)`, length `n_lift`.
    pub z: Vec<f64>,
    /// `None` when `y = C z` is in the world frame; `Some(origin)` when the model predicts in
    /// the frame of the pose `origin` (the current pose at lift time), so that a world-frame
    /// pose is `Pose::from_slice(y).from_frame(origin)`.
    pub frame: Option<crate::Pose>,
}

/// `C Q C'`: the covariance of the outputs `y = C z` of a lifted error with covariance `Q`
/// (for a model, its held-out one-step residual covariance, [`crate::LiftedModel::process_noise`]),
/// `n_out x n_out`. Every crate that thresholds against the model's own output error takes it
/// from here, so that they agree to the last bit.
///
/// # Errors
/// [`CoreError::Dimension`] when `Q` is not square with as many rows as `C` has columns.
pub fn output_covariance(c: MatRef<'_, f64>, q: MatRef<'_, f64>) -> Result<Mat<f64>, CoreError> {
    let n = c.ncols();
    check_len("rows of the lifted error covariance", n, q.nrows())?;
    check_len("columns of the lifted error covariance", n, q.ncols())?;
    Ok(Mat::from_fn(c.nrows(), c.nrows(), |i, k| {
        let mut sum = 0.0;
        for j in 0..n {
            for l in 0..n {
                sum += c[(i, j)] * q[(j, l)] * c[(k, l)];
            }
        }
        sum
    }))
}

fn check_matrix_finite(what: &'static str, matrix: MatRef<'_, f64>) -> Result<(), CoreError> {
    if matrix.is_all_finite() {
        return Ok(());
    }
    for j in 0..matrix.ncols() {
        let column: Vec<f64> = (0..matrix.nrows()).map(|i| matrix[(i, j)]).collect();
        check_finite(what, &column).map_err(|error| match error {
            CoreError::NonFinite { index, value, .. } => CoreError::NonFinite {
                what,
                index: j * matrix.nrows() + index,
                value,
            },
            other => other,
        })?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 2-state bilinear system whose step is worked out by hand.
    fn system() -> (Mat<f64>, Mat<f64>, Mat<f64>, Vec<Mat<f64>>) {
        let a = Mat::from_fn(2, 2, |i, j| [[0.5, 1.0], [0.0, 2.0]][i][j]);
        let b = Mat::from_fn(2, 2, |i, j| [[1.0, 0.0], [0.0, 3.0]][i][j]);
        let c = Mat::from_fn(1, 2, |_, j| [1.0, -1.0][j]);
        let n0 = Mat::from_fn(2, 2, |i, j| [[0.0, 1.0], [1.0, 0.0]][i][j]);
        let n1 = Mat::from_fn(2, 2, |i, j| if i == j { 0.25 } else { 0.0 });
        (a, b, c, vec![n0, n1])
    }

    #[test]
    fn step_output_and_rollout_match_the_hand_computed_system() {
        let (a, b, c, n) = system();
        let model = LiftedMatrices::new(a.as_ref(), b.as_ref(), c.as_ref(), &n).unwrap();
        // z = (2, 4), u' = (1, -2):
        // A z = (5, 8); B u' = (1, -6); u'_0 N_0 z = (4, 2); u'_1 N_1 z = (-1, -2).
        let next = model.step(&[2.0, 4.0], &[1.0, -2.0]).unwrap();
        assert_eq!(next, vec![9.0, 2.0]);
        assert_eq!(model.output(&next).unwrap(), vec![7.0]);
        // A second step from (9, 2) with u' = 0: A z = (6.5, 4), y = 2.5.
        let outputs = model
            .rollout(&[2.0, 4.0], &[vec![1.0, -2.0], vec![0.0, 0.0]])
            .unwrap();
        assert_eq!(outputs, vec![vec![7.0], vec![2.5]]);
    }

    #[test]
    fn output_covariance_is_c_q_c_transposed() {
        // C = [[1, 0, 2], [0, 3, 0]], Q = [[4, 1, 0], [1, 2, 0], [0, 0, 0.5]]:
        // C Q = [[4, 1, 1], [3, 6, 0]], C Q C' = [[4 + 2, 3], [3, 18]].
        let c = Mat::from_fn(2, 3, |i, j| [[1.0, 0.0, 2.0], [0.0, 3.0, 0.0]][i][j]);
        let q = Mat::from_fn(3, 3, |i, j| {
            [[4.0, 1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, 0.5]][i][j]
        });
        let covariance = output_covariance(c.as_ref(), q.as_ref()).unwrap();
        assert_eq!(covariance.nrows(), 2);
        assert_eq!(covariance.ncols(), 2);
        for (i, j, expected) in [(0, 0, 6.0), (0, 1, 3.0), (1, 0, 3.0), (1, 1, 18.0)] {
            assert_eq!(covariance[(i, j)], expected, "entry ({i}, {j})");
        }
        let short = Mat::<f64>::zeros(2, 3);
        assert_eq!(
            output_covariance(c.as_ref(), short.as_ref()).unwrap_err(),
            CoreError::Dimension {
                what: "rows of the lifted error covariance",
                expected: 3,
                got: 2
            }
        );
    }

    #[test]
    fn shapes_and_non_finite_entries_are_typed_errors() {
        let (a, b, c, n) = system();
        let wide_c = Mat::<f64>::zeros(1, 3);
        assert_eq!(
            LiftedMatrices::new(a.as_ref(), b.as_ref(), wide_c.as_ref(), &n).unwrap_err(),
            CoreError::Dimension {
                what: "columns of C",
                expected: 2,
                got: 3
            }
        );
        let one_term = &n[..1];
        assert!(matches!(
            LiftedMatrices::new(a.as_ref(), b.as_ref(), c.as_ref(), one_term),
            Err(CoreError::Dimension {
                what: "number of bilinear terms N_i",
                expected: 2,
                got: 1
            })
        ));
        let mut bad_b = b.clone();
        bad_b[(1, 0)] = f64::NAN;
        assert!(matches!(
            LiftedMatrices::new(a.as_ref(), bad_b.as_ref(), c.as_ref(), &n),
            Err(CoreError::NonFinite {
                what: "entries of B",
                index: 1,
                ..
            })
        ));
        let model = LiftedMatrices::new(a.as_ref(), b.as_ref(), c.as_ref(), &n).unwrap();
        assert_eq!(
            model.step(&[1.0], &[0.0, 0.0]).unwrap_err(),
            CoreError::Dimension {
                what: "lifted state",
                expected: 2,
                got: 1
            }
        );
        assert!(model.rollout(&[1.0, 1.0], &[vec![0.0]]).is_err());
    }
}
