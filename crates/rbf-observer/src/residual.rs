//! The one-step residual of eq. (23) for a lifted model: the measured output minus the
//! model's nominal one-step prediction.

use crate::error::{ObserverError, check_finite};
use tracking_core::{
    Command, CoreError, LiftedMatrices, LiftedModel, LiftedState, Pose, Window, unwrap_angle,
};

/// The model's matrices, checked to fit together and to be finite
/// ([`LiftedModel::matrices`]), with the two facts the residual needs beyond that: `B` has two
/// columns (the command `(v, delta)`) and `C` at least three rows (the pose).
pub(crate) fn check_model_shapes(
    model: &dyn LiftedModel,
) -> Result<LiftedMatrices<'_>, ObserverError> {
    let matrices = model.matrices()?;
    if matrices.input_dim() != 2 {
        return Err(ObserverError::ModelShape(format!(
            "B has {} columns but the command (v, delta) has 2",
            matrices.input_dim()
        )));
    }
    if matrices.output_dim() < 3 {
        return Err(ObserverError::ModelShape(format!(
            "C has {} rows but the pose needs 3",
            matrices.output_dim()
        )));
    }
    Ok(matrices)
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
    one_step_prediction_with(model, window, command, &mut ResidualScratch::default())
}

/// The buffers of one residual: the lifted window, the next lifted state, a product and the
/// output. They grow to the model's sizes on the first call and are reused after it, so that
/// the observer's step allocates nothing.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct ResidualScratch {
    lifted: LiftedState,
    next: Vec<f64>,
    product: Vec<f64>,
    output: Vec<f64>,
}

impl ResidualScratch {
    /// The heading of the frame the last prediction was made in (0: the world frame).
    pub(crate) fn frame_heading(&self) -> f64 {
        self.lifted.frame.map_or(0.0, |origin| origin.yaw)
    }

    /// Buffers sized for `model`, so that not even the first residual allocates.
    pub(crate) fn for_model(model: &dyn LiftedModel) -> Self {
        let n_lift = model.a().nrows();
        Self {
            lifted: LiftedState {
                z: vec![0.0; n_lift],
                frame: None,
            },
            next: vec![0.0; n_lift],
            product: vec![0.0; n_lift],
            output: vec![0.0; model.c().nrows()],
        }
    }
}

/// [`one_step_prediction`] with the buffers of `scratch`.
pub(crate) fn one_step_prediction_with(
    model: &dyn LiftedModel,
    window: Window<'_>,
    command: Command,
    scratch: &mut ResidualScratch,
) -> Result<Pose, ObserverError> {
    check_finite("command", &[command.v, command.delta])?;
    let matrices = check_model_shapes(model)?;
    let n = matrices.lifted_dim();
    model
        .lift_into(window, &mut scratch.lifted)
        .map_err(ObserverError::Lift)?;
    let lifted = &scratch.lifted;
    if lifted.z.len() != n {
        return Err(ObserverError::Core(CoreError::Dimension {
            what: "lifted state",
            expected: n,
            got: lifted.z.len(),
        }));
    }
    check_finite("lifted state", &lifted.z)?;
    let model_input = model.input_transform().forward(command);
    scratch.next.resize(n, 0.0);
    scratch.product.resize(n, 0.0);
    scratch.output.resize(matrices.output_dim(), 0.0);
    matrices.step_into(
        &lifted.z,
        &model_input,
        &mut scratch.next,
        &mut scratch.product,
    )?;
    matrices.output_into(&scratch.next, &mut scratch.output)?;
    let output = &scratch.output;
    check_finite("predicted output", output)?;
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
/// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) /
/// [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) when the model's matrices do
/// not fit together or hold NaN/inf, [`ObserverError::ModelShape`] when `B` does not take
/// `(v, delta)` or `C` gives no pose;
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
    one_step_residual_with(
        model,
        window,
        command,
        measured_next,
        &mut ResidualScratch::default(),
    )
}

/// [`one_step_residual`] with the buffers of `scratch`.
pub(crate) fn one_step_residual_with(
    model: &dyn LiftedModel,
    window: Window<'_>,
    command: Command,
    measured_next: Pose,
    scratch: &mut ResidualScratch,
) -> Result<[f64; 3], ObserverError> {
    check_finite("measured pose", &measured_next.to_array())?;
    let predicted = one_step_prediction_with(model, window, command, scratch)?;
    Ok([
        measured_next.x - predicted.x,
        measured_next.y - predicted.y,
        unwrap_angle(predicted.yaw, measured_next.yaw) - predicted.yaw,
    ])
}
