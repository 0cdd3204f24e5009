//! The RBF observer learning from the residual of a state estimate (`[observer] residual =
//! "estimate"`): a plain Kalman filter on the controller's lifted model smooths the measured
//! poses, and eq. (23) is formed from its estimates instead of from the lift of the raw window.
//!
//! The residual is the filter's correction at `k + 1`: its posterior pose against the
//! model's prediction from the posterior at `k` under the command applied,
//! `r(k) = y_hat(k+1|k+1) - C (A z_hat(k|k) + B u'(k))`, world frame. The filter has no
//! disturbance state; its prior is moved by the observer's last estimate `d_hat`
//! ([`KalmanEstimator::set_prior_drift`]), so that `r = d_hat + K nu` with `nu` the
//! innovation: the network's error is the filter's correction `K nu`, whose mean vanishes only
//! when `d_hat` is the disturbance. (Without the moved prior, the filter would take part of a
//! disturbance into its state and the correction would fall short of it.) Its noise is the
//! innovation's times the gain, a fraction of the raw residual's, which carries the sensor's
//! noise at `k` and at `k + 1`. The network, its dead-zone and its significance test are
//! those of [`RbfDisturbanceObserver`]; the noise band is measured on this residual
//! ([`NoiseSource::Residual`]), since the measured poses' spread describes the raw residual
//! only.

use crate::error::TrackingError;
use crate::kalman::{DisturbanceKind, EstimatorConfig, KalmanEstimator};
use rbf_observer::{
    NoiseBand, NoiseSource, ObserverError, RbfDisturbanceObserver, RbfObserverConfig, UpdateLaw,
};
use std::sync::Arc;
use tracking_core::{
    ControlContext, DynError, LiftedModel, LiftedState, ObservedStep, Observer, Pose,
    StateEstimator, Window, unwrap_angle,
};

/// The weight update with `residual = "estimate"`: NLMS with `mu = 0.1`, `eps = 1e-3`,
/// leakage 0.05. The filter leaves a fraction of the sensor's noise in the residual, so a
/// smaller step than the lift's 0.5 averages it over about ten steps. Chosen with
/// [`ESTIMATE_NOISE_BAND`] on the robustness suite's tuning cases
/// (docs/notes/rbf-observer-tuning.md, "The residual of the filter's estimate").
pub const ESTIMATE_UPDATE: UpdateLaw = UpdateLaw::Nlms {
    step: 0.1,
    regularisation: 1e-3,
    leakage: 0.05,
};

/// The noise band with `residual = "estimate"`: no dead-zone, the significance test at 2 of
/// the estimate's noise-only spreads, the model-error threshold at 1 and the spread over 50
/// differences of the residual itself. Chosen with [`ESTIMATE_UPDATE`] on the robustness
/// suite's tuning cases.
pub const ESTIMATE_NOISE_BAND: NoiseBand = NoiseBand {
    dead_zone: 0.0,
    significance: 2.0,
    model_error: 1.0,
    window: 50,
    source: NoiseSource::Residual,
};

/// [`RbfDisturbanceObserver`] fed by a plain Kalman filter's corrections (see the module
/// documentation). A step allocates nothing after the first.
pub struct EstimatedResidualObserver {
    estimator: KalmanEstimator,
    observer: RbfDisturbanceObserver,
    model: Arc<dyn LiftedModel>,
    /// The measured window ending at `k + 1` handed to the filter: `history + 1` poses and
    /// `history` commands, refilled in place at every step.
    outputs: Vec<Vec<f64>>,
    inputs: Vec<Vec<f64>>,
    /// The filter's estimate at `k` (its lifted state and frame, and its pose).
    previous: LiftedState,
    previous_pose: Pose,
    has_previous: bool,
    /// The estimate handed out last (world frame, per step), which the filter's next prior
    /// is moved by.
    applied: [f64; 3],
    /// Buffers of the prediction from `previous`.
    next: Vec<f64>,
    product: Vec<f64>,
    output: Vec<f64>,
}

impl EstimatedResidualObserver {
    /// The observer of `config` on `model`, its filter per `estimator` with the disturbance
    /// state left out (a disturbance state would take up the very drift the network is to
    /// learn) and horizons up to `max_horizon`. The noise band is measured on the residual
    /// ([`NoiseSource::Residual`]) whatever `config` says.
    ///
    /// # Errors
    /// As [`KalmanEstimator::new`] and [`RbfDisturbanceObserver::new`];
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) for an
    /// `output_dim` other than 3.
    pub fn new(
        mut config: RbfObserverConfig,
        estimator: &EstimatorConfig,
        max_horizon: usize,
        model: Arc<dyn LiftedModel>,
    ) -> Result<Self, TrackingError> {
        let plain = EstimatorConfig {
            disturbance: DisturbanceKind::None,
            ..estimator.clone()
        };
        let estimator = KalmanEstimator::new(Arc::clone(&model), &plain, max_horizon)?
            .without_deviation_covariance();
        if config.output_dim != 3 {
            return Err(
                ObserverError::Core(tracking_core::CoreError::InvalidParameter {
                    name: "output_dim",
                    value: config.output_dim as f64,
                    reason: "the filter's correction is a pose: 3 channels",
                })
                .into(),
            );
        }
        // The measured poses' spread describes the raw residual, not the filter's correction.
        config.noise_band.source = NoiseSource::Residual;
        let observer = RbfDisturbanceObserver::new(config, Arc::clone(&model))?;
        let history = model.history();
        let n = model.a().nrows();
        let outputs = model.c().nrows();
        Ok(Self {
            estimator,
            observer,
            outputs: vec![vec![0.0; 3]; history + 1],
            inputs: vec![vec![0.0; 2]; history],
            previous: LiftedState {
                z: vec![0.0; n],
                frame: None,
            },
            previous_pose: Pose::default(),
            has_previous: false,
            applied: [0.0; 3],
            next: vec![0.0; n],
            product: vec![0.0; n],
            output: vec![0.0; outputs],
            model,
        })
    }

    /// The network and its noise band.
    pub fn observer(&self) -> &RbfDisturbanceObserver {
        &self.observer
    }

    /// The window ending at `k + 1`: `step`'s window moved on by one sample.
    fn fill_window(&mut self, step: &ObservedStep<'_>) -> Result<(), ObserverError> {
        let (outputs, inputs) = (step.window.outputs, step.window.inputs);
        if outputs.len() != self.outputs.len() || inputs.len() != self.inputs.len() {
            return Err(ObserverError::Core(tracking_core::CoreError::Dimension {
                what: "observer window",
                expected: self.outputs.len(),
                got: outputs.len(),
            }));
        }
        let last = self.outputs.len() - 1;
        for (slot, sample) in self.outputs[..last].iter_mut().zip(&outputs[1..]) {
            copy_into(slot, sample);
        }
        copy_into(&mut self.outputs[last], &step.measured.to_array());
        if let Some(last) = self.inputs.len().checked_sub(1) {
            for (slot, sample) in self.inputs[..last].iter_mut().zip(&inputs[1..]) {
                copy_into(slot, sample);
            }
            copy_into(
                &mut self.inputs[last],
                &[step.command.v, step.command.delta],
            );
        }
        Ok(())
    }

    /// The filter's prediction of the pose at `k + 1` from its estimate at `k` under
    /// `command`, world frame.
    fn predicted_pose(&mut self, command: tracking_core::Command) -> Result<Pose, DynError> {
        let matrices = self.model.matrices()?;
        let input = self.model.input_transform().forward(command);
        matrices.step_into(&self.previous.z, &input, &mut self.next, &mut self.product)?;
        matrices.output_into(&self.next, &mut self.output)?;
        let local = Pose::new(self.output[0], self.output[1], self.output[2]);
        Ok(match self.previous.frame {
            Some(origin) => local.from_frame(origin),
            None => local,
        })
    }
}

/// Copies `sample` into `slot`, resizing only when the lengths differ (never after the first
/// step of a run).
fn copy_into(slot: &mut Vec<f64>, sample: &[f64]) {
    if slot.len() == sample.len() {
        slot.copy_from_slice(sample);
    } else {
        slot.clear();
        slot.extend_from_slice(sample);
    }
}

impl Observer for EstimatedResidualObserver {
    fn name(&self) -> &str {
        "rbf"
    }

    fn output_dim(&self) -> usize {
        self.observer.output_dim()
    }

    fn history(&self) -> usize {
        self.model.history()
    }

    fn observe_into(
        &mut self,
        step: &ObservedStep<'_>,
        estimate: &mut [f64],
    ) -> Result<(), DynError> {
        tracking_core::check_len("observer estimate", self.applied.len(), estimate.len())?;
        self.fill_window(step)?;
        let predicted = if self.has_previous {
            Some(self.predicted_pose(step.command))
        } else {
            None
        };
        let window = Window {
            outputs: &self.outputs,
            inputs: &self.inputs,
        };
        // The filter reads the window and the command; the time and the reference matter to
        // it only through a disturbance state, which this one has not.
        let context = ControlContext {
            step: step.step,
            t: 0.0,
            window,
            reference: std::slice::from_ref(step.reference),
            disturbance: None,
            previous_command: step.command,
        };
        self.estimator.set_prior_drift(Some(self.applied));
        if let Err(error) = self.estimator.update(&context) {
            // The filter restarts from the next lift; nothing is learnt from this step.
            self.has_previous = false;
            return Err(error);
        }
        let Some(current) = self.estimator.estimate() else {
            self.has_previous = false;
            estimate.copy_from_slice(&self.applied);
            return Ok(());
        };
        let posterior = current.pose;
        let frame = current.lifted.frame;
        let had_previous = self.has_previous;
        let (previous_pose, previous_heading) = (
            self.previous_pose,
            self.previous.frame.map_or(0.0, |origin| origin.yaw),
        );
        copy_into(&mut self.previous.z, &current.lifted.z);
        self.previous.frame = frame;
        self.previous_pose = posterior;
        self.has_previous = true;
        let Some(predicted) = predicted.filter(|_| had_previous) else {
            // The first estimate of a run (or after the filter restarted): no correction yet,
            // so the last estimate stands (zero at the start of a run).
            estimate.copy_from_slice(&self.applied);
            return Ok(());
        };
        let predicted = predicted?;
        let residual = [
            posterior.x - predicted.x,
            posterior.y - predicted.y,
            unwrap_angle(predicted.yaw, posterior.yaw) - predicted.yaw,
        ];
        // The network's input from the estimated pose the step started from.
        let estimated_step = ObservedStep {
            pose: previous_pose,
            measured: posterior,
            ..*step
        };
        self.observer
            .learn_into(&estimated_step, &residual, previous_heading, estimate)?;
        for (applied, &value) in self.applied.iter_mut().zip(estimate.iter()) {
            *applied = value;
        }
        Ok(())
    }

    fn reset(&mut self) {
        self.observer.reset();
        self.estimator.reset();
        self.has_previous = false;
        self.applied = [0.0; 3];
    }
}
