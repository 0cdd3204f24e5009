//! The RBF observer whose residual follows the measured noise (`[observer] residual =
//! "auto"`): the lift's residual where the sensor's noise is small against the model's own
//! error, the Kalman filter's where it is not.
//!
//! Two observers, each learning from its own residual: the paper's ([`RbfDisturbanceObserver`]
//! on the lift of the measured window), at every step, and [`EstimatedResidualObserver`] (on a
//! plain Kalman filter's estimates) while it may be needed. The estimate applied is the lift's
//! while [`RbfDisturbanceObserver::measurement_noise_ratio`] is at most 1, that is while the
//! noise the raw residual carries from its two measured poses, `2 s_p^2` per axis, is no larger
//! than the model's one-step position error variance from the model file; above 1 it is the
//! filter's.
//!
//! Why: the lift's residual passes the sensor's noise straight into the network, so its noise
//! band grows with the noise and a disturbance under it is never significant; the filter's
//! residual holds a fraction of that noise but lags a fast drift by the filter's time constant.
//! The ratio is measured, not set: on noise-free runs the measured poses' third differences are
//! the path's jerk and the drift's (tenths of a millimetre against the model's millimetre), so
//! the lift's estimate is applied at every step and the run is the lift's to the bit (a run
//! that diverges, far off its path, can read its jerk as noise). Until the spread's window is
//! full, and for a model file without a residual covariance, the lift's is applied (without the
//! covariance the filter's observer is not built).
//!
//! The filter's observer runs through the first window (until the ratio is known) and while the
//! ratio is above 1; at or below 1 it pauses, so that a noise-free run pays for it only over its
//! first window, and when the ratio rises above 1 again it starts afresh and its estimate is
//! applied once it has run a window of its own (the lift's until then). Neither observer's
//! learning depends on which estimate is applied.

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
    /// The lift's `measurement_noise_ratio` after the last step.
    ratio: Option<f64>,
    /// Whether the filter's observer ran at the last step, and how many steps it has run
    /// since it (re)started.
    filter_running: bool,
    filter_steps: usize,
    /// Steps the filter's observer runs before its estimate is applied: the noise spread's
    /// window, the time the lift's observer takes to trust its ratio.
    warm_up: usize,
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
        let warm_up = lift.noise_band.window;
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
            ratio: None,
            filter_running: false,
            filter_steps: 0,
            warm_up,
            applied: AppliedResidual::Lift,
            estimate_steps: 0,
            steps: 0,
        })
    }

    /// The residual whose estimate the last step applied.
    pub fn applied(&self) -> AppliedResidual {
        self.applied
    }

    /// Whether the filter's observer ran at the last step.
    pub fn filter_running(&self) -> bool {
        self.filter_running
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
        tracking_core::check_len("observer estimate", self.filtered.len(), estimate.len())?;
        // The filter's observer runs while the ratio is unknown (the first window) or above
        // 1; below, it pauses, and it starts afresh when the ratio rises above 1 again.
        let run_filter = self.estimate.is_some() && self.ratio.is_none_or(|ratio| ratio > 1.0);
        if run_filter && !self.filter_running {
            if let Some(observer) = self.estimate.as_mut() {
                observer.reset();
            }
            self.filter_steps = 0;
        }
        self.filter_running = run_filter;
        let lift = self.lift.observe_into(step, estimate);
        let filtered = match self.estimate.as_mut() {
            Some(observer) if run_filter => {
                self.filter_steps += 1;
                Some(observer.observe_into(step, &mut self.filtered))
            }
            _ => None,
        };
        lift?;
        self.steps += 1;
        self.ratio = self.lift.measurement_noise_ratio();
        let noisy = self.ratio.is_some_and(|ratio| ratio > 1.0);
        let Some(filtered) = filtered.filter(|_| noisy && self.filter_steps >= self.warm_up) else {
            self.applied = AppliedResidual::Lift;
            return Ok(());
        };
        // Noise-dominated and the filter warmed up: its estimate, or its error (the caller
        // keeps the last estimate and logs it).
        filtered?;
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
        self.ratio = None;
        self.filter_running = false;
        self.filter_steps = 0;
        self.applied = AppliedResidual::Lift;
        self.estimate_steps = 0;
        self.steps = 0;
    }
}
