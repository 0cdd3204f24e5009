//! The RBF observer whose residual follows the measured noise (`[observer] residual =
//! "auto"`): the lift's residual where the sensor's noise is small against the model's own
//! error, the Kalman filter's where it is not.
//!
//! Both observers run at every step, each learning from its own residual: the paper's
//! ([`RbfDisturbanceObserver`] on the lift of the measured window) and
//! [`EstimatedResidualObserver`] (on a plain Kalman filter's estimates). The estimate applied
//! is the lift's while [`RbfDisturbanceObserver::measurement_noise_ratio`] is at most 1, that
//! is while the noise the raw residual carries from its two measured poses, `2 s_p^2` per
//! axis, is no larger than the model's one-step position error variance from the model file;
//! above 1 it is the filter's. Why: the lift's residual passes the sensor's noise straight
//! into the network, so its noise band grows with the noise and a disturbance under it is
//! never significant; the filter's residual holds a fraction of that noise but lags a fast
//! drift by the filter's time constant. The ratio is measured, not set: on noise-free runs the
//! measured poses' third differences are the path's jerk and the drift's (tenths of a
//! millimetre against the model's millimetre), so the lift's estimate is applied at every step
//! and the run is the lift's to the bit (a run that diverges, far off its path, can read its
//! jerk as noise). Until the spread's window is full, and for a model file without a residual
//! covariance, the lift's is applied (without the covariance the filter's observer is not
//! built). Neither observer's learning depends on which estimate is applied, so a change of
//! source is no transient.

use crate::error::TrackingError;
use crate::estimated_residual::EstimatedResidualObserver;
use crate::kalman::EstimatorConfig;
use rbf_observer::{RbfDisturbanceObserver, RbfObserverConfig};
use std::sync::Arc;
use tracking_core::{DynError, LiftedModel, ObservedStep, Observer};

/// Which residual's estimate [`AutoResidualObserver`] applied at a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AppliedResidual {
    /// The lift of the measured window (the paper's eq. 23).
    Lift,
    /// The Kalman filter's correction.
    Estimate,
}

/// Both residuals' observers and the rule that picks the estimate applied (see the module
/// documentation). A step allocates nothing after the first.
pub struct AutoResidualObserver {
    lift: RbfDisturbanceObserver,
    /// The filter's observer; `None` for a model file without a residual covariance, whose
    /// ratio is never known, so that the lift's is applied without the filter's cost.
    estimate: Option<EstimatedResidualObserver>,
    /// The filter's observer's estimate of the step, before the choice.
    filtered: Vec<f64>,
    applied: AppliedResidual,
    /// Steps whose applied estimate was the filter's, and all steps, since the last reset.
    estimate_steps: usize,
    steps: usize,
}

impl AutoResidualObserver {
    /// The two observers on `model`: the lift's per `lift`, the filter's per `estimate`
    /// (its filter per `estimator`, horizons up to `max_horizon`).
    ///
    /// # Errors
    /// As [`RbfDisturbanceObserver::new`] and [`EstimatedResidualObserver::new`].
    pub fn new(
        lift: RbfObserverConfig,
        estimate: RbfObserverConfig,
        estimator: &EstimatorConfig,
        max_horizon: usize,
        model: Arc<dyn LiftedModel>,
    ) -> Result<Self, TrackingError> {
        let channels = lift.output_dim;
        let lift = RbfDisturbanceObserver::new(lift, Arc::clone(&model))?;
        let estimate = if model.process_noise().is_some() {
            Some(EstimatedResidualObserver::new(
                estimate,
                estimator,
                max_horizon,
                model,
            )?)
        } else {
            None
        };
        Ok(Self {
            lift,
            estimate,
            filtered: vec![0.0; channels],
            applied: AppliedResidual::Lift,
            estimate_steps: 0,
            steps: 0,
        })
    }

    /// The residual whose estimate the last step applied.
    pub fn applied(&self) -> AppliedResidual {
        self.applied
    }

    /// `(steps that applied the filter's estimate, steps)` since the last reset.
    pub fn estimate_share(&self) -> (usize, usize) {
        (self.estimate_steps, self.steps)
    }

    /// The lift's observer.
    pub fn lift_observer(&self) -> &RbfDisturbanceObserver {
        &self.lift
    }

    /// The filter's observer (`None` for a model without a residual covariance).
    pub fn estimate_observer(&self) -> Option<&EstimatedResidualObserver> {
        self.estimate.as_ref()
    }
}

impl Observer for AutoResidualObserver {
    fn name(&self) -> &str {
        "rbf"
    }

    fn output_dim(&self) -> usize {
        self.filtered.len()
    }

    fn history(&self) -> usize {
        Observer::history(&self.lift)
    }

    fn observe_into(
        &mut self,
        step: &ObservedStep<'_>,
        estimate: &mut [f64],
    ) -> Result<(), DynError> {
        if estimate.len() != self.filtered.len() {
            return Err(Box::new(tracking_core::CoreError::Dimension {
                what: "observer estimate",
                expected: self.filtered.len(),
                got: estimate.len(),
            }));
        }
        // Both learn at every step, whichever estimate is applied.
        let lift = self.lift.observe_into(step, estimate);
        let filtered = self
            .estimate
            .as_mut()
            .map(|observer| observer.observe_into(step, &mut self.filtered));
        lift?;
        self.steps += 1;
        let noisy = self
            .lift
            .measurement_noise_ratio()
            .is_some_and(|ratio| ratio > 1.0);
        if !noisy {
            self.applied = AppliedResidual::Lift;
            return Ok(());
        }
        // Noise-dominated: the filter's estimate, or its error (the caller keeps the last
        // estimate and logs it). A ratio is known only with the model's covariance, so the
        // filter's observer is there.
        if let Some(result) = filtered {
            result?;
        }
        estimate.copy_from_slice(&self.filtered);
        self.applied = AppliedResidual::Estimate;
        self.estimate_steps += 1;
        Ok(())
    }

    fn reset(&mut self) {
        self.lift.reset();
        if let Some(observer) = self.estimate.as_mut() {
            observer.reset();
        }
        self.filtered.fill(0.0);
        self.applied = AppliedResidual::Lift;
        self.estimate_steps = 0;
        self.steps = 0;
    }
}
