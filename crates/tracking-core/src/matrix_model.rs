//! [`MatrixModel`]: a lifted model given by its matrices and its lift, for a model identified
//! outside the workspace (a linearisation, a model of one's own) and for the tests that check
//! the controller crates against known linear systems.

use crate::data::Window;
use crate::error::DynError;
use crate::frame_map::FrameMap;
use crate::input::InputTransform;
use crate::lifted::LiftedState;
use crate::traits::{LiftedModel, Model};
use faer::{Mat, MatRef};
use std::fmt;
use std::sync::Arc;

/// How a [`MatrixModel`] lifts a window of measured history.
pub type LiftFn = dyn Fn(Window<'_>) -> Result<LiftedState, DynError> + Send + Sync;

/// A lifted model `z+ = A z + B u' + sum_i u'_i N_i z`, `y = C z`, `u' = transform(u)`, given
/// by its matrices and by the function that lifts a window.
///
/// The fields are plain data: as for any [`LiftedModel`], the matrices are checked to fit
/// together and to be finite where they are used ([`LiftedModel::matrices`]), so a model that
/// does not fit is refused with a typed error by the planner, the observer or the filter
/// that is given it, not here. Its prediction is [`LiftedModel::predict_by_rollout`]; its
/// output and input dimensions are those of `C` and `B`.
#[derive(Clone)]
pub struct MatrixModel {
    /// `A`, `n x n`.
    pub a: Mat<f64>,
    /// `B`, `n x m`.
    pub b: Mat<f64>,
    /// `C`, `p x n`.
    pub c: Mat<f64>,
    /// The bilinear terms `N_i` (`n x n`, one per model input), or none.
    pub bilinear: Vec<Mat<f64>>,
    /// The map from physical commands to model inputs.
    pub input_transform: InputTransform,
    /// Sample time, s.
    pub sample_time: f64,
    /// Past samples the lift reads ([`Model::history`]).
    pub history: usize,
    /// The held-out one-step residual covariance `Q` (`n x n`), when known
    /// ([`LiftedModel::process_noise`]).
    pub process_noise: Option<Mat<f64>>,
    /// How the lifted state moves with its frame, for a lift in the frame of a pose
    /// ([`LiftedModel::frame_map`]).
    pub frame_map: Option<FrameMap>,
    /// The lift of a window.
    pub lift: Arc<LiftFn>,
}

impl MatrixModel {
    /// A linear model: no bilinear terms, the identity input transform, no history, no
    /// process noise and no frame map (set the fields for more).
    pub fn linear(
        a: Mat<f64>,
        b: Mat<f64>,
        c: Mat<f64>,
        sample_time: f64,
        lift: impl Fn(Window<'_>) -> Result<LiftedState, DynError> + Send + Sync + 'static,
    ) -> Self {
        Self {
            a,
            b,
            c,
            bilinear: Vec::new(),
            input_transform: InputTransform::Identity,
            sample_time,
            history: 0,
            process_noise: None,
            frame_map: None,
            lift: Arc::new(lift),
        }
    }
}

impl fmt::Debug for MatrixModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("MatrixModel")
            .field("lifted_dim", &self.a.nrows())
            .field("input_dim", &self.b.ncols())
            .field("output_dim", &self.c.nrows())
            .field("bilinear_terms", &self.bilinear.len())
            .field("input_transform", &self.input_transform)
            .field("sample_time", &self.sample_time)
            .field("history", &self.history)
            .field("process_noise", &self.process_noise.is_some())
            .field("frame_map", &self.frame_map.is_some())
            .finish_non_exhaustive()
    }
}

impl Model for MatrixModel {
    fn sample_time(&self) -> f64 {
        self.sample_time
    }
    fn output_dim(&self) -> usize {
        self.c.nrows()
    }
    fn input_dim(&self) -> usize {
        self.b.ncols()
    }
    fn history(&self) -> usize {
        self.history
    }
    fn predict(
        &self,
        window: Window<'_>,
        future_inputs: &[Vec<f64>],
    ) -> Result<Vec<Vec<f64>>, DynError> {
        self.predict_by_rollout(window, future_inputs)
    }
}

impl LiftedModel for MatrixModel {
    fn a(&self) -> MatRef<'_, f64> {
        self.a.as_ref()
    }
    fn b(&self) -> MatRef<'_, f64> {
        self.b.as_ref()
    }
    fn c(&self) -> MatRef<'_, f64> {
        self.c.as_ref()
    }
    fn bilinear(&self) -> &[Mat<f64>] {
        &self.bilinear
    }
    fn input_transform(&self) -> InputTransform {
        self.input_transform
    }
    fn lift(&self, window: Window<'_>) -> Result<LiftedState, DynError> {
        (self.lift)(window)
    }
    fn frame_map(&self) -> Result<Option<FrameMap>, DynError> {
        Ok(self.frame_map.clone())
    }
    fn process_noise(&self) -> Option<MatRef<'_, f64>> {
        self.process_noise.as_ref().map(Mat::as_ref)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::Pose;

    /// A bilinear model on `z = (x, y, yaw, 1)`: `x+ = x + dt v`, `y+ = y + w yaw`,
    /// `yaw+ = yaw + dt delta z_4` (the steering's term through `N_2` on the constant). Its
    /// rollout against the closed form of two steps.
    #[test]
    fn the_rollout_is_the_closed_form_of_a_bilinear_model() {
        let (dt, w) = (0.1, 0.5);
        let mut a = Mat::<f64>::identity(4, 4);
        a[(1, 2)] = w;
        let b = Mat::from_fn(4, 2, |i, j| if (i, j) == (0, 0) { dt } else { 0.0 });
        let c = Mat::from_fn(3, 4, |i, j| if i == j { 1.0 } else { 0.0 });
        let n_2 = Mat::from_fn(4, 4, |i, j| if (i, j) == (2, 3) { dt } else { 0.0 });
        let model = MatrixModel {
            bilinear: vec![Mat::zeros(4, 4), n_2],
            ..MatrixModel::linear(a, b, c, dt, |window: Window<'_>| {
                let pose = window
                    .current()
                    .and_then(Pose::from_slice)
                    .ok_or("no pose")?;
                Ok(LiftedState {
                    z: vec![pose.x, pose.y, pose.yaw, 1.0],
                    frame: None,
                })
            })
        };
        assert_eq!((model.output_dim(), model.input_dim()), (3, 2));
        let outputs = vec![vec![1.0, 2.0, 0.01]];
        let window = Window {
            outputs: &outputs,
            inputs: &[],
        };
        let predicted = model
            .predict(window, &[vec![5.0, 0.2], vec![4.0, -0.1]])
            .expect("prediction");
        let yaw1 = 0.01 + dt * 0.2;
        let y1 = 2.0 + w * 0.01;
        let expected = [
            [1.0 + dt * 5.0, y1, yaw1],
            [1.0 + dt * 9.0, y1 + w * yaw1, yaw1 - dt * 0.1],
        ];
        for (got, want) in predicted.iter().zip(expected) {
            for (g, w) in got.iter().zip(want) {
                assert!((g - w).abs() < 1e-12, "{got:?} against {want:?}");
            }
        }
        assert!(model.frame_map().expect("frame map").is_none());
        assert!(model.process_noise().is_none());
    }

    /// A model whose matrices do not fit together is refused where it is used, with the
    /// matrix named.
    #[test]
    fn matrices_that_do_not_fit_are_refused_where_they_are_used() {
        let model = MatrixModel::linear(
            Mat::identity(4, 4),
            Mat::zeros(3, 2),
            Mat::zeros(3, 4),
            0.1,
            |_window: Window<'_>| Err("unused".into()),
        );
        let error = model.matrices().expect_err("B has 3 rows, A 4");
        assert!(error.to_string().contains("rows of B"), "{error}");
    }
}
