//! The one-step residual of eq. (23) for a lifted model: the measured output minus the
//! model's nominal one-step prediction.

use crate::error::{ObserverError, check_finite};
use faer::MatRef;
use tracking_core::CoreError;
use tracking_core::{Command, LiftedModel, Pose, Window, unwrap_angle};

/// Checks that `A` is `n x n`, `B` is `n x m` with `m` = 2, `C` is `p x n` with `p >= 3`, and
/// every bilinear term is `n x n`; returns `n`.
pub(crate) fn check_model_shapes(model: &dyn LiftedModel) -> Result<usize, ObserverError> {
    let (a, b, c) = (model.a(), model.b(), model.c());
    let n = a.nrows();
    if a.ncols() != n || b.nrows() != n || c.ncols() != n {
        return Err(ObserverError::ModelShape(format!(
            "A is {}x{}, B is {}x{}, C is {}x{}",
            a.nrows(),
            a.ncols(),
            b.nrows(),
            b.ncols(),
            c.nrows(),
            c.ncols()
        )));
    }
    if b.ncols() != 2 {
        return Err(ObserverError::ModelShape(format!(
            "B has {} columns but the command (v, delta) has 2",
            b.ncols()
        )));
    }
    if c.nrows() < 3 {
        return Err(ObserverError::ModelShape(format!(
            "C has {} rows but the pose needs 3",
            c.nrows()
        )));
    }
    let bilinear = model.bilinear();
    if !bilinear.is_empty() && bilinear.len() != b.ncols() {
        return Err(ObserverError::ModelShape(format!(
            "{} bilinear terms for {} inputs",
            bilinear.len(),
            b.ncols()
        )));
    }
    if let Some(bad) = bilinear
        .iter()
        .find(|n_i| n_i.nrows() != n || n_i.ncols() != n)
    {
        return Err(ObserverError::ModelShape(format!(
            "a bilinear term is {}x{}, expected {n}x{n}",
            bad.nrows(),
            bad.ncols()
        )));
    }
    Ok(n)
}

fn mat_vec(matrix: MatRef<'_, f64>, vector: &[f64], out: &mut [f64]) {
    for (i, out_i) in out.iter_mut().enumerate() {
        *out_i += (0..matrix.ncols())
            .map(|j| matrix[(i, j)] * vector[j])
            .sum::<f64>();
    }
}

/// The nominal one-step prediction `C (A z + B u' + sum_i u'_i N_i z)` of the pose after
/// `command` is held for one step from `window`, in the world frame (mapped back with
/// [`Pose::from_frame`] when the model predicts in the frame of the current pose).
///
/// # Errors
/// As [`one_step_residual`].
pub fn one_step_prediction(
    model: &dyn LiftedModel,
    window: Window<'_>,
    command: Command,
) -> Result<Pose, ObserverError> {
    check_finite("command", &[command.v, command.delta])?;
    let n = check_model_shapes(model)?;
    let lifted = model.lift(window).map_err(ObserverError::Lift)?;
    if lifted.z.len() != n {
        return Err(ObserverError::Core(CoreError::Dimension {
            what: "lifted state",
            expected: n,
            got: lifted.z.len(),
        }));
    }
    check_finite("lifted state", &lifted.z)?;
    let model_input = model.input_transform().forward(command);
    let mut z_next = vec![0.0; n];
    mat_vec(model.a(), &lifted.z, &mut z_next);
    mat_vec(model.b(), &model_input, &mut z_next);
    for (n_i, u_i) in model.bilinear().iter().zip(model_input) {
        let scaled: Vec<f64> = lifted.z.iter().map(|z| u_i * z).collect();
        mat_vec(n_i.as_ref(), &scaled, &mut z_next);
    }
    let mut output = vec![0.0; model.c().nrows()];
    mat_vec(model.c(), &z_next, &mut output);
    check_finite("predicted output", &output)?;
    let local = Pose::new(output[0], output[1], output[2]);
    Ok(match lifted.frame {
        Some(origin) => local.from_frame(origin),
        None => local,
    })
}

/// The residual of eq. (23), `d(k) = y(k+1) - C (A z(k) + B u'(k))`, in the world frame:
/// `[dx, dy, dyaw]`, with the yaw difference taken as the small difference (the measured yaw
/// unwrapped next to the predicted one, not wrapped). A bilinear model's terms
/// `sum_i u'_i N_i z` are part of its nominal prediction and are included.
///
/// # Errors
/// [`ObserverError::ModelShape`] when the model's matrices do not fit together;
/// [`ObserverError::Lift`] when the model cannot lift `window`;
/// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) for a lifted state of the wrong length;
/// [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for a non-finite command, measured pose, lifted state or
/// prediction.
pub fn one_step_residual(
    model: &dyn LiftedModel,
    window: Window<'_>,
    command: Command,
    measured_next: Pose,
) -> Result<[f64; 3], ObserverError> {
    check_finite("measured pose", &measured_next.to_array())?;
    let predicted = one_step_prediction(model, window, command)?;
    Ok([
        measured_next.x - predicted.x,
        measured_next.y - predicted.y,
        unwrap_angle(predicted.yaw, measured_next.yaw) - predicted.yaw,
    ])
}
