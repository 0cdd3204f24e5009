//! Disturbance compensation, both ways: the input-side correction `u_d = (C B)^+ d_hat` of
//! eqs. (29), (30), (41), and the estimate carried into the MPC's prediction through
//! `ControlContext::disturbance`; [`DisturbanceCompensator`] applies either or both inside
//! the receding-horizon controller.

use crate::error::{ObserverError, check_finite, check_len};
use crate::residual::check_model_shapes;
use faer::diag::Diag;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::matmul::matmul;
use faer::linalg::svd::{self, ComputeSvdVectors};
use faer::{Accum, ColMut, ColRef, Mat, MatRef, Par};
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use tracking_core::{
    Command, Compensator, CoreError, DynError, InputBounds, LiftedModel, LiftedState, Window,
};

/// Which compensation [`DisturbanceCompensator`] applies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Compensation {
    /// Neither: the inner controller sees no disturbance and its command is applied as is.
    None,
    /// The paper's `u = u_n - (C B)^+ d_hat` (eqs. 29, 30, 41); the prediction stays nominal.
    InputSide,
    /// `d_hat` is passed to the inner controller (`ControlContext::disturbance`), whose
    /// planner predicts `y(k+i) += i d_hat`; the command is applied as is.
    #[default]
    PredictionSide,
    /// Both of the above.
    Both,
}

impl Compensation {
    /// True when the input-side correction is applied.
    pub fn input_side(self) -> bool {
        matches!(self, Self::InputSide | Self::Both)
    }

    /// True when the estimate is passed into the prediction.
    pub fn prediction_side(self) -> bool {
        matches!(self, Self::PredictionSide | Self::Both)
    }
}

/// Configuration of [`DisturbanceCompensator`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CompensationConfig {
    /// Which compensation to apply. Default: [`Compensation::PredictionSide`], the form that
    /// stays bounded when `C B` is nearly singular (lagged actuators).
    pub mode: Compensation,
    /// Tikhonov damping `lambda >= 0` of the pseudo-inverse: each singular value `s` of
    /// `C B` is inverted as `s / (s^2 + lambda^2)`, so no direction is amplified by more than
    /// `1 / (2 lambda)`. `0` gives the Moore-Penrose pseudo-inverse. Default: 0.01, which
    /// changes the inverse of a singular value of 0.1 (a kinematic car at 0.1 s) by 1 % and
    /// caps the gain at 50.
    pub damping: f64,
    /// Singular values below `relative_cutoff * s_max` are treated as zero. Default: 1e-9.
    pub relative_cutoff: f64,
}

impl Default for CompensationConfig {
    fn default() -> Self {
        Self {
            mode: Compensation::default(),
            damping: 0.01,
            relative_cutoff: 1e-9,
        }
    }
}

impl CompensationConfig {
    /// Checks damping and cut-off (finite, non-negative; cut-off below 1).
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) naming the bad value.
    pub fn validate(&self) -> Result<(), ObserverError> {
        if !(self.damping.is_finite() && self.damping >= 0.0) {
            return Err(ObserverError::Core(CoreError::InvalidParameter {
                name: "damping",
                value: self.damping,
                reason: "must be finite and non-negative",
            }));
        }
        if !(self.relative_cutoff.is_finite()
            && self.relative_cutoff >= 0.0
            && self.relative_cutoff < 1.0)
        {
            return Err(ObserverError::Core(CoreError::InvalidParameter {
                name: "relative_cutoff",
                value: self.relative_cutoff,
                reason: "must lie in [0, 1)",
            }));
        }
        Ok(())
    }
}

/// The damped, truncated pseudo-inverse `V diag(f(s_i)) U'` of `matrix = U diag(s) V'`
/// (`rows x cols` in, `cols x rows` out), with `f(s) = s / (s^2 + damping^2)` for
/// `s > relative_cutoff * s_max` and `f(s) = 0` otherwise. With `damping = 0` and full column
/// rank it equals `(M' M)^-1 M'`.
///
/// # Errors
/// [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for a non-finite entry, [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter)
/// for a negative or non-finite damping or cut-off, [`ObserverError::Decomposition`] when the
/// SVD does not converge.
pub fn damped_pseudo_inverse(
    matrix: MatRef<'_, f64>,
    relative_cutoff: f64,
    damping: f64,
) -> Result<Mat<f64>, ObserverError> {
    let mut workspace = PseudoInverseWorkspace::new(matrix.nrows(), matrix.ncols());
    workspace.compute(matrix, relative_cutoff, damping)?;
    Ok(workspace.inverse)
}

/// The storage of [`damped_pseudo_inverse`] for one shape, made once: the thin SVD's factors
/// and scratch, the scaled right factor and the result, so that repeated inversions (one per
/// control step) allocate nothing.
struct PseudoInverseWorkspace {
    u: Mat<f64>,
    v: Mat<f64>,
    singular: Diag<f64>,
    scratch: MemBuffer,
    inverse: Mat<f64>,
}

impl PseudoInverseWorkspace {
    fn new(rows: usize, cols: usize) -> Self {
        let rank_dim = rows.min(cols);
        let scratch = svd::svd_scratch::<f64>(
            rows,
            cols,
            ComputeSvdVectors::Thin,
            ComputeSvdVectors::Thin,
            Par::Seq,
            Default::default(),
        );
        Self {
            u: Mat::zeros(rows, rank_dim),
            v: Mat::zeros(cols, rank_dim),
            singular: Diag::zeros(rank_dim),
            scratch: MemBuffer::new(scratch),
            inverse: Mat::zeros(cols, rows),
        }
    }

    /// Writes the damped pseudo-inverse of `matrix` (of the workspace's shape) into
    /// `self.inverse`.
    fn compute(
        &mut self,
        matrix: MatRef<'_, f64>,
        relative_cutoff: f64,
        damping: f64,
    ) -> Result<(), ObserverError> {
        CompensationConfig {
            mode: Compensation::None,
            damping,
            relative_cutoff,
        }
        .validate()?;
        check_len(
            "rows of the matrix to invert",
            self.u.nrows(),
            matrix.nrows(),
        )?;
        check_len(
            "columns of the matrix to invert",
            self.v.nrows(),
            matrix.ncols(),
        )?;
        check_matrix_finite("matrix to invert", matrix)?;
        if matrix.nrows() == 0 || matrix.ncols() == 0 {
            self.inverse.fill(0.0);
            return Ok(());
        }
        svd::svd(
            matrix,
            self.singular.as_mut(),
            Some(self.u.as_mut()),
            Some(self.v.as_mut()),
            Par::Seq,
            MemStack::new(&mut self.scratch),
            Default::default(),
        )
        .map_err(|e| ObserverError::Decomposition(format!("{e:?}")))?;
        let singular = self.singular.column_vector();
        let s_max = singular.iter().copied().fold(0.0, f64::max);
        // V diag(f(s)) U': the columns of V (no longer needed) are scaled by f(s) in place.
        for (r, &s) in singular.iter().enumerate() {
            let gain = if s_max > 0.0 && s > relative_cutoff * s_max {
                s / (s * s + damping * damping)
            } else {
                0.0
            };
            self.v
                .col_mut(r)
                .iter_mut()
                .for_each(|entry| *entry *= gain);
        }
        matmul(
            self.inverse.as_mut(),
            Accum::Replace,
            self.v.as_ref(),
            self.u.transpose(),
            1.0,
            Par::Seq,
        );
        Ok(())
    }
}

/// [`CoreError::NonFinite`] naming the first non-finite entry of `matrix`, column-major.
fn check_matrix_finite(what: &'static str, matrix: MatRef<'_, f64>) -> Result<(), ObserverError> {
    if matrix.is_all_finite() {
        return Ok(());
    }
    for j in 0..matrix.ncols() {
        for i in 0..matrix.nrows() {
            let value = matrix[(i, j)];
            if !value.is_finite() {
                return Err(ObserverError::Core(CoreError::NonFinite {
                    what,
                    index: i + j * matrix.nrows(),
                    value,
                }));
            }
        }
    }
    Ok(())
}

/// The input-side correction `u'_d = (C B)^+ d_hat` of eq. (30), in model-input space
/// (`u' = transform(u)`), for the window the controller acts on. `d_hat` is in the world
/// frame; when the model predicts in the frame of the current pose it is rotated into that
/// frame first, since `C B` maps model inputs to outputs in the model's frame. For a bilinear
/// model the input matrix at the current lifted state, `B + [N_1 z, N_2 z]`, is used.
///
/// # Errors
/// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) or [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for a bad `d_hat`;
/// [`ObserverError::ModelShape`], [`ObserverError::Lift`] or a shape error of the shared crate
/// from the model; errors of
/// [`damped_pseudo_inverse`].
pub fn input_correction(
    model: &dyn LiftedModel,
    window: Window<'_>,
    disturbance: &[f64],
    config: &CompensationConfig,
) -> Result<[f64; 2], ObserverError> {
    let n = check_model_shapes(model)?.lifted_dim();
    InputCorrectionWorkspace::new(n).correction(model, window, disturbance, config)
}

/// The storage of [`input_correction`] for a model of lifted dimension `n`, made once by
/// [`DisturbanceCompensator::new`]: the lifted state, `B + [N_1 z, N_2 z]`, `C B` and the
/// pseudo-inverse's workspace.
struct InputCorrectionWorkspace {
    lifted: LiftedState,
    effective_b: Mat<f64>,
    cb: Mat<f64>,
    pseudo_inverse: PseudoInverseWorkspace,
}

impl InputCorrectionWorkspace {
    fn new(lifted_dim: usize) -> Self {
        Self {
            lifted: LiftedState {
                z: vec![0.0; lifted_dim],
                frame: None,
            },
            effective_b: Mat::zeros(lifted_dim, 2),
            cb: Mat::zeros(3, 2),
            pseudo_inverse: PseudoInverseWorkspace::new(3, 2),
        }
    }

    /// [`input_correction`] with this storage.
    fn correction(
        &mut self,
        model: &dyn LiftedModel,
        window: Window<'_>,
        disturbance: &[f64],
        config: &CompensationConfig,
    ) -> Result<[f64; 2], ObserverError> {
        check_len("disturbance estimate", 3, disturbance.len())?;
        check_finite("disturbance estimate", disturbance)?;
        let matrices = check_model_shapes(model)?;
        let n = matrices.lifted_dim();
        check_len("lifted dimension of the model", self.effective_b.nrows(), n)?;
        model
            .lift_into(window, &mut self.lifted)
            .map_err(ObserverError::Lift)?;
        check_len("lifted state", n, self.lifted.z.len())?;
        check_finite("lifted state", &self.lifted.z)?;
        // Effective input matrix at z: column i is B e_i + N_i z.
        self.effective_b.copy_from(matrices.b());
        let z = ColRef::from_slice(&self.lifted.z);
        for (input, n_i) in matrices.bilinear().iter().enumerate() {
            matmul(
                self.effective_b.col_mut(input),
                Accum::Add,
                n_i.as_ref(),
                z,
                1.0,
                Par::Seq,
            );
        }
        matmul(
            self.cb.as_mut(),
            Accum::Replace,
            matrices.c().subrows(0, 3),
            self.effective_b.as_ref(),
            1.0,
            Par::Seq,
        );
        self.pseudo_inverse
            .compute(self.cb.as_ref(), config.relative_cutoff, config.damping)?;
        let local = match self.lifted.frame {
            Some(origin) => {
                let (dx, dy) = origin.rotate_into(disturbance[0], disturbance[1]);
                [dx, dy, disturbance[2]]
            }
            None => [disturbance[0], disturbance[1], disturbance[2]],
        };
        let mut correction = [0.0; 2];
        matmul(
            ColMut::from_slice_mut(&mut correction),
            Accum::Replace,
            self.pseudo_inverse.inverse.as_ref(),
            ColRef::from_slice(&local),
            1.0,
            Par::Seq,
        );
        check_finite("input correction", &correction)?;
        Ok(correction)
    }
}

/// `u = u_n - u_d` (eq. 29) for a physical nominal command: the correction is subtracted in
/// model-input space, mapped back through the model's input transform, and saturated into
/// `bounds` (and its rate bounds relative to `previous`), so the applied command is always
/// admissible.
pub fn compensated_command(
    model: &dyn LiftedModel,
    nominal: Command,
    correction: [f64; 2],
    bounds: &InputBounds,
    previous: Command,
) -> Command {
    let transform = model.input_transform();
    let model_input = transform.forward(nominal);
    let corrected = [
        model_input[0] - correction[0],
        model_input[1] - correction[1],
    ];
    bounds.clamp_with_rate(transform.inverse(&corrected), previous)
}

/// The compensation of a disturbance estimate per [`CompensationConfig::mode`], as the
/// receding-horizon controller applies it (`tracking_core::RecedingHorizon::with_compensator`):
/// the estimate reaches the planner's prediction or not, and the controller's command is
/// corrected by `(C B)^+ d_hat` (input side) or not.
pub struct DisturbanceCompensator {
    model: Arc<dyn LiftedModel>,
    config: CompensationConfig,
    last_correction: Option<[f64; 2]>,
    workspace: InputCorrectionWorkspace,
}

impl DisturbanceCompensator {
    /// The compensation of `config` on `model`.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) from [`CompensationConfig::validate`] or from
    /// `bounds`; [`ObserverError::ModelShape`] or a shape error of the shared
    /// crate when the model's matrices do not fit.
    pub fn new(
        model: Arc<dyn LiftedModel>,
        config: CompensationConfig,
    ) -> Result<Self, ObserverError> {
        config.validate()?;
        let lifted_dim = check_model_shapes(model.as_ref())?.lifted_dim();
        Ok(Self {
            model,
            config,
            last_correction: None,
            workspace: InputCorrectionWorkspace::new(lifted_dim),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &CompensationConfig {
        &self.config
    }

    /// The model-input correction `u'_d` subtracted at the last step, if one was applied.
    pub fn last_correction(&self) -> Option<[f64; 2]> {
        self.last_correction
    }
}

impl Compensator for DisturbanceCompensator {
    fn prediction_side(&self) -> bool {
        self.config.mode.prediction_side()
    }

    fn correct(
        &mut self,
        window: Window<'_>,
        disturbance: &[f64],
        command: Command,
        previous: Command,
        bounds: &InputBounds,
    ) -> Result<Option<Command>, DynError> {
        self.last_correction = None;
        if !self.config.mode.input_side() {
            return Ok(None);
        }
        let correction =
            self.workspace
                .correction(self.model.as_ref(), window, disturbance, &self.config)?;
        self.last_correction = Some(correction);
        Ok(Some(compensated_command(
            self.model.as_ref(),
            command,
            correction,
            bounds,
            previous,
        )))
    }

    fn reset(&mut self) {
        self.last_correction = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    #[test]
    fn pseudo_inverse_matches_normal_equations() {
        // Full column rank 3 x 2; (M'M)^-1 M' by the 2 x 2 cofactor inverse.
        let m = [[0.1, 0.02], [0.03, 0.0], [0.0, 0.04]];
        let matrix = Mat::from_fn(3, 2, |i, j| m[i][j]);
        let pinv = damped_pseudo_inverse(matrix.as_ref(), 0.0, 0.0).unwrap();
        let g = |a: usize, b: usize| (0..3).map(|k| m[k][a] * m[k][b]).sum::<f64>();
        let (g00, g01, g11) = (g(0, 0), g(0, 1), g(1, 1));
        let det = g00 * g11 - g01 * g01;
        let inverse = [[g11 / det, -g01 / det], [-g01 / det, g00 / det]];
        for i in 0..2 {
            for j in 0..3 {
                let expected = inverse[i][0] * m[j][0] + inverse[i][1] * m[j][1];
                assert_abs_diff_eq!(pinv[(i, j)], expected, epsilon = 1e-9);
            }
        }
    }

    #[test]
    fn damping_caps_the_gain_of_a_near_singular_matrix() {
        // Singular values 1 and 1e-6: undamped the small one is inverted to 1e6.
        let matrix = Mat::from_fn(3, 2, |i, j| match (i, j) {
            (0, 0) => 1.0,
            (1, 1) => 1e-6,
            _ => 0.0,
        });
        let plain = damped_pseudo_inverse(matrix.as_ref(), 0.0, 0.0).unwrap();
        assert_abs_diff_eq!(plain[(1, 1)], 1e6, epsilon = 1e-3);
        let damped = damped_pseudo_inverse(matrix.as_ref(), 0.0, 0.01).unwrap();
        assert_abs_diff_eq!(damped[(1, 1)], 1e-6 / (1e-12 + 1e-4), epsilon = 1e-9);
        assert_abs_diff_eq!(damped[(0, 0)], 1.0 / (1.0 + 1e-4), epsilon = 1e-12);
        let truncated = damped_pseudo_inverse(matrix.as_ref(), 1e-3, 0.0).unwrap();
        assert_abs_diff_eq!(truncated[(1, 1)], 0.0, epsilon = 0.0);
    }

    #[test]
    fn bad_pseudo_inverse_inputs_are_typed_errors() {
        let matrix = Mat::from_fn(3, 2, |i, j| if i == j { f64::NAN } else { 0.0 });
        assert!(matches!(
            damped_pseudo_inverse(matrix.as_ref(), 0.0, 0.0),
            Err(ObserverError::Core(CoreError::NonFinite { .. }))
        ));
        let matrix = Mat::<f64>::identity(3, 2);
        assert!(matches!(
            damped_pseudo_inverse(matrix.as_ref(), 0.0, -1.0),
            Err(ObserverError::Core(CoreError::InvalidParameter {
                name: "damping",
                ..
            }))
        ));
    }
}
