//! The RBF network disturbance observer of eqs. (25)-(28) with a projected normalised-gradient
//! weight update (the paper leaves the update law open; see the crate README).

use crate::error::{ObserverError, check_finite, check_len};
use crate::features::FeatureMap;
use crate::noise_band::{NoiseBand, NoiseSource, ResidualSpread, pose_std_devs};
use crate::rbf::{RbfCentres, RbfLayer, RbfWidths, check_layer_size};
use crate::residual::{ResidualScratch, one_step_residual_with};
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use tracking_core::{CoreError, DynError, LiftedModel, ObservedStep, Observer, PoseNoiseSpread};

/// How the weights follow the residual of eq. (23). Both are gradient steps on the
/// instantaneous squared error `1/2 (d_j - w_j' gamma)^2` per output channel `j`, followed by
/// the projection onto `||w_j|| <= M_w` (Assumption 2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum UpdateLaw {
    /// Normalised LMS: `w_j += step e_j gamma / (regularisation + gamma' gamma)
    /// - step leakage w_j^gauss` (the leakage acts on the Gaussian weights only). For `0 < step < 2` the weight error never grows on a realisable
    /// residual, whatever the scale of `gamma`.
    Nlms {
        /// Normalised step `mu`, in `(0, 2)`; the fraction of the current error removed per
        /// update along the excited direction.
        step: f64,
        /// `eps > 0` in the normaliser, so that a vanishing `gamma` does not blow the step up.
        regularisation: f64,
        /// Leakage (sigma-modification) `>= 0` of the Gaussian weights (not the bias), which
        /// pulls weights of regions no longer visited back to zero and leaves a constant
        /// disturbance to the bias.
        leakage: f64,
    },
    /// Plain LMS: `w_j += rate e_j gamma - rate leakage w_j^gauss`; stable for
    /// `rate < 2 / max ||gamma||^2`.
    Gradient {
        /// Learning rate `eta > 0`.
        rate: f64,
        /// Leakage `>= 0` of the Gaussian weights.
        leakage: f64,
    },
}

impl Default for UpdateLaw {
    /// NLMS with `mu = 0.5`, `eps = 1e-3`, leakage 0.05 (2.5 % of each Gaussian weight per
    /// update).
    fn default() -> Self {
        Self::Nlms {
            step: 0.5,
            regularisation: 1e-3,
            leakage: 0.05,
        }
    }
}

/// Configuration of [`RbfObserver`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RbfObserverConfig {
    /// How the network input `xi` is computed; its dimension is the network's input
    /// dimension. Default: [`FeatureMap::default`].
    pub feature_map: FeatureMap,
    /// Gaussian centres. Default: the paper's `[-0.5, 0, 0.5]` along every input dimension.
    pub centres: RbfCentres,
    /// Gaussian widths. Default: the paper's 0.2.
    pub widths: RbfWidths,
    /// Append a constant `1` neuron. Default: `true`, so that a constant disturbance is
    /// represented wherever `xi` is (the Gaussians vanish away from their centres).
    pub bias: bool,
    /// Number of estimated channels, 3 for the pose `(x, y, yaw)`. Default: 3.
    pub output_dim: usize,
    /// Weight update. Default: [`UpdateLaw::default`].
    pub update: UpdateLaw,
    /// `M_w` of Assumption 2: every weight column stays in `||w_j|| <= M_w`. Default: 1.0
    /// (a disturbance of up to 1 m or 1 rad per control step per unit activation).
    pub weight_bound: f64,
    /// The dead-zone and significance test of [`RbfDisturbanceObserver`], sized from the
    /// residual's measured noise spread. Default: [`NoiseBand::default`].
    #[serde(default)]
    pub noise_band: NoiseBand,
}

impl Default for RbfObserverConfig {
    fn default() -> Self {
        Self {
            feature_map: FeatureMap::default(),
            centres: RbfCentres::default(),
            widths: RbfWidths::default(),
            bias: true,
            output_dim: 3,
            update: UpdateLaw::default(),
            weight_bound: 1.0,
            noise_band: NoiseBand::default(),
        }
    }
}

impl RbfObserverConfig {
    /// Most output channels, 12: a channel is one measured output of the robot (the pose's
    /// `x, y, yaw` in this workspace), and no vehicle model of the workspace has more than 12
    /// states (`vehicle_sim::MAX_STATE_DIM`). The weights (channels times neurons) and the
    /// noise band's windows (channels times [`NoiseBand::window`]) are allocated up front.
    pub const MAX_OUTPUT_DIM: usize = 12;

    /// Checks every parameter, the layer's size included (its centres and widths are checked
    /// when it is built).
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) naming the first bad value.
    pub fn validate(&self) -> Result<(), ObserverError> {
        self.feature_map.validate()?;
        self.noise_band.validate()?;
        check_layer_size(self.feature_map.dim(), &self.centres, self.bias)?;
        let invalid = |name, value, reason| {
            Err(ObserverError::Core(CoreError::InvalidParameter {
                name,
                value,
                reason,
            }))
        };
        if self.output_dim == 0 {
            return invalid("output_dim", 0.0, "must be at least 1");
        }
        if self.output_dim > Self::MAX_OUTPUT_DIM {
            return invalid(
                "output_dim",
                self.output_dim as f64,
                "must be at most 12, the most states of any vehicle model of the workspace",
            );
        }
        if !(self.weight_bound.is_finite() && self.weight_bound > 0.0) {
            return invalid(
                "weight_bound",
                self.weight_bound,
                "must be positive and finite",
            );
        }
        match self.update {
            UpdateLaw::Nlms {
                step,
                regularisation,
                leakage,
            } => {
                if !(step > 0.0 && step < 2.0) {
                    return invalid("step", step, "must lie in (0, 2)");
                }
                if !(regularisation.is_finite() && regularisation > 0.0) {
                    return invalid(
                        "regularisation",
                        regularisation,
                        "must be positive and finite",
                    );
                }
                check_leakage(leakage, step)?;
            }
            UpdateLaw::Gradient { rate, leakage } => {
                if !(rate.is_finite() && rate > 0.0) {
                    return invalid("rate", rate, "must be positive and finite");
                }
                check_leakage(leakage, rate)?;
            }
        }
        Ok(())
    }
}

fn check_leakage(leakage: f64, step: f64) -> Result<(), ObserverError> {
    // step * leakage >= 1 would flip the sign of the weights at every update.
    if leakage.is_finite() && leakage >= 0.0 && step * leakage < 1.0 {
        Ok(())
    } else {
        Err(ObserverError::Core(CoreError::InvalidParameter {
            name: "leakage",
            value: leakage,
            reason: "must be finite, non-negative and below 1 / step",
        }))
    }
}

/// RBF network disturbance observer: `d_hat = W_hat' gamma(xi)` (eq. 27), one weight column
/// `w_j` (length [`RbfObserver::neurons`]) per output channel, learnt online from the
/// residual `d(k) = y(k+1) - (C A z(k) + C B u(k))` of eq. (23).
///
/// Invariants: `||w_j|| <= M_w` for every channel after every update, hence
/// `|d_hat_j| <= M_w ||gamma|| <= M_w sqrt(neurons)` ([`RbfObserver::estimate_bound`]).
#[derive(Debug, Clone, PartialEq)]
pub struct RbfObserver {
    config: RbfObserverConfig,
    layer: RbfLayer,
    /// `output_dim` columns of length `neurons`.
    weights: Vec<Vec<f64>>,
}

impl RbfObserver {
    /// Builds the observer with zero weights.
    ///
    /// # Errors
    /// [`ObserverError`] from [`RbfObserverConfig::validate`] or from building the layer.
    pub fn new(config: RbfObserverConfig) -> Result<Self, ObserverError> {
        config.validate()?;
        let layer = RbfLayer::new(
            config.feature_map.dim(),
            &config.centres,
            &config.widths,
            config.bias,
        )?;
        let weights = vec![vec![0.0; layer.neurons()]; config.output_dim];
        Ok(Self {
            config,
            layer,
            weights,
        })
    }

    /// The configuration the observer was built with.
    pub fn config(&self) -> &RbfObserverConfig {
        &self.config
    }

    /// The feature map whose output this observer expects.
    pub fn feature_map(&self) -> &FeatureMap {
        &self.config.feature_map
    }

    /// The Gaussian layer.
    pub fn layer(&self) -> &RbfLayer {
        &self.layer
    }

    /// Number of neurons (Gaussians plus bias).
    pub fn neurons(&self) -> usize {
        self.layer.neurons()
    }

    /// The weight columns `w_j`, one per output channel, each of length
    /// [`RbfObserver::neurons`].
    pub fn weights(&self) -> &[Vec<f64>] {
        &self.weights
    }

    /// `M_w sqrt(neurons)`: no entry of any estimate exceeds it in magnitude.
    pub fn estimate_bound(&self) -> f64 {
        self.config.weight_bound * (self.neurons() as f64).sqrt()
    }

    /// `d_hat = W_hat' gamma(xi)` (eq. 27), length `output_dim`.
    ///
    /// # Errors
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) or [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for a bad input.
    pub fn try_estimate(&self, features: &[f64]) -> Result<Vec<f64>, ObserverError> {
        let gamma = self.layer.activations(features)?;
        Ok(self.combine(&gamma))
    }

    /// One update of every weight column from the residual `d` seen at input `xi`, then the
    /// projection onto `||w_j|| <= M_w`. Returns the updated estimate at the same input.
    ///
    /// # Errors
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) or [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for a bad input or
    /// residual; the weights are left unchanged.
    pub fn try_update(
        &mut self,
        features: &[f64],
        residual: &[f64],
    ) -> Result<Vec<f64>, ObserverError> {
        self.try_update_with_dead_zone(features, residual, &[])
    }

    /// [`RbfObserver::try_update`] with a dead-zone per channel: the a-priori error `e_j`
    /// drives the update only beyond `dead_zone[j]`, as `sign(e_j) max(|e_j| - dead_zone[j],
    /// 0)` (continuous, so that the weights do not jump at the band's edge). An empty
    /// `dead_zone` is none.
    ///
    /// # Errors
    /// As [`RbfObserver::try_update`]; [`CoreError::Dimension`] for a `dead_zone` that is
    /// neither empty nor one entry per channel.
    pub fn try_update_with_dead_zone(
        &mut self,
        features: &[f64],
        residual: &[f64],
        dead_zone: &[f64],
    ) -> Result<Vec<f64>, ObserverError> {
        let mut gamma = Vec::with_capacity(self.neurons());
        let mut estimate = vec![0.0; self.config.output_dim];
        self.update_into(features, residual, dead_zone, &mut gamma, &mut estimate)?;
        Ok(estimate)
    }

    /// [`RbfObserver::try_update_with_dead_zone`] with the activations in `gamma` and the
    /// estimate written into `estimate` (length `output_dim`): no allocation once `gamma` has
    /// the capacity of [`RbfObserver::neurons`].
    pub(crate) fn update_into(
        &mut self,
        features: &[f64],
        residual: &[f64],
        dead_zone: &[f64],
        gamma: &mut Vec<f64>,
        estimate: &mut [f64],
    ) -> Result<(), ObserverError> {
        check_len("residual", self.config.output_dim, residual.len())?;
        check_len("estimate", self.config.output_dim, estimate.len())?;
        if !dead_zone.is_empty() {
            check_len("dead zone", self.config.output_dim, dead_zone.len())?;
            check_finite("dead zone", dead_zone)?;
        }
        check_finite("residual", residual)?;
        self.layer.activations_into(features, gamma)?;
        let gamma = &gamma[..];
        let energy: f64 = gamma.iter().map(|g| g * g).sum();
        let (gain, leak) = match self.config.update {
            UpdateLaw::Nlms {
                step,
                regularisation,
                leakage,
            } => (step / (regularisation + energy), step * leakage),
            UpdateLaw::Gradient { rate, leakage } => (rate, rate * leakage),
        };
        let bound = self.config.weight_bound;
        for (channel, (column, target)) in self.weights.iter_mut().zip(residual).enumerate() {
            let prediction: f64 = column.iter().zip(gamma).map(|(w, g)| w * g).sum();
            let raw = target - prediction;
            let band = dead_zone.get(channel).map_or(0.0, |b| b.abs());
            let error = raw.signum() * (raw.abs() - band).max(0.0);
            let gaussians = self.layer.centres().len();
            for (index, (w, g)) in column.iter_mut().zip(gamma).enumerate() {
                // The bias is exempt from leakage, so a constant disturbance is not biased.
                let decay = if index < gaussians { leak * *w } else { 0.0 };
                *w += gain * error * g - decay;
            }
            // Euclidean projection onto the ball of Assumption 2: non-expansive, so it never
            // moves the weights away from an ideal weight inside the ball.
            let norm = column.iter().map(|w| w * w).sum::<f64>().sqrt();
            if norm > bound {
                let scale = bound / norm;
                column.iter_mut().for_each(|w| *w *= scale);
            }
        }
        self.combine_into(gamma, estimate);
        Ok(())
    }

    fn combine(&self, gamma: &[f64]) -> Vec<f64> {
        let mut estimate = vec![0.0; self.weights.len()];
        self.combine_into(gamma, &mut estimate);
        estimate
    }

    fn combine_into(&self, gamma: &[f64], estimate: &mut [f64]) {
        for (value, column) in estimate.iter_mut().zip(&self.weights) {
            *value = column.iter().zip(gamma).map(|(w, g)| w * g).sum();
        }
    }
}

impl RbfObserver {
    /// Resets the weights to zero.
    pub fn reset(&mut self) {
        self.weights
            .iter_mut()
            .for_each(|column| column.iter_mut().for_each(|w| *w = 0.0));
    }
}

/// The RBF observer as the closed-loop runner drives it (a [`tracking_core::Observer`]): at
/// each step it computes the residual of eq. (23) with the controller's lifted model
/// ([`one_step_residual`](crate::one_step_residual)), the network input with its [`FeatureMap`], learns, and returns
/// the estimate of eq. (27).
pub struct RbfDisturbanceObserver {
    network: RbfObserver,
    model: Arc<dyn LiftedModel>,
    spread: ResidualSpread,
    pose_spread: PoseNoiseSpread,
    dead_zone: Vec<f64>,
    noise: Vec<f64>,
    /// The model's one-step error covariance on the pose, in its prediction frame, as
    /// `[xx, xy, yy, yaw]`: `C Sigma C'` of the held-out residual covariance `Sigma` the model
    /// file carries; `None` without it (the model-error floor of [`NoiseBand`] is then off).
    model_error: Option<[f64; 4]>,
    /// Buffers of one step (the residual's, the features, the activations), so that a step
    /// allocates nothing after the first.
    residual_scratch: ResidualScratch,
    features: Vec<f64>,
    gamma: Vec<f64>,
}

/// Residual differences needed before the observer adapts: its noise band is not known
/// before.
const SPREAD_WARM_UP: usize = 5;

impl RbfDisturbanceObserver {
    /// The observer of `config` learning the residual of `model`.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) from [`RbfObserverConfig::validate`].
    pub fn new(
        config: RbfObserverConfig,
        model: Arc<dyn LiftedModel>,
    ) -> Result<Self, ObserverError> {
        let channels = config.output_dim;
        let window = config.noise_band.window;
        let network = RbfObserver::new(config)?;
        let (features, gamma) = (network.feature_map().dim(), network.neurons());
        let residual_scratch = ResidualScratch::for_model(model.as_ref());
        let model_error = pose_error_covariance(model.as_ref());
        Ok(Self {
            network,
            model,
            model_error,
            spread: ResidualSpread::new(channels, window),
            pose_spread: PoseNoiseSpread::new(window),
            dead_zone: vec![0.0; channels],
            noise: vec![0.0; channels],
            residual_scratch,
            features: Vec::with_capacity(features),
            gamma: Vec::with_capacity(gamma),
        })
    }

    /// The residual's noise spread per channel so far (0 before the first difference).
    pub fn noise_spread(&mut self) -> Vec<f64> {
        (0..self.network.config.output_dim)
            .map(|j| self.spread.spread(j))
            .collect()
    }

    /// How much of the raw residual the sensor's noise accounts for, against the model's own
    /// error: `2 s_p^2 / ((Sigma_xx + Sigma_yy) / 2)`, with `s_p` the measured poses' noise
    /// spread per position axis (the median absolute third difference, scaled) and `Sigma`
    /// the model's one-step position error covariance (`C Sigma C'` of the held-out residual
    /// covariance the model file carries). The residual of eq. (23) compares two measured
    /// poses, so its noise variance per axis is `2 s_p^2`; above 1 the residual is more noise
    /// than model error. `None` until the spread's window ([`NoiseBand::window`] third
    /// differences) is full, since a median of fewer is too uncertain to decide on and the
    /// start of a run (a manoeuvre from rest or back onto the path) puts its jerk into them;
    /// and `None` for a model without a residual covariance.
    pub fn measurement_noise_ratio(&mut self) -> Option<f64> {
        let [xx, _, yy, _] = self.model_error?;
        let model = 0.5 * (xx + yy);
        if self.pose_spread.samples() < self.network.config.noise_band.window || model <= 0.0 {
            return None;
        }
        let (position, _) = pose_std_devs(&mut self.pose_spread);
        Some(2.0 * position * position / model)
    }

    /// The normalised step the estimate's noise spread is computed with: NLMS's `mu`, or the
    /// plain rate times the layer's largest activation energy.
    fn effective_step(&self) -> f64 {
        match self.network.config.update {
            UpdateLaw::Nlms { step, .. } => step,
            UpdateLaw::Gradient { rate, .. } => rate * self.network.neurons() as f64,
        }
    }

    /// The network.
    pub fn network(&self) -> &RbfObserver {
        &self.network
    }

    /// Learns from `residual`, the one-step residual of `step` computed elsewhere (world
    /// frame, `[dx, dy, dyaw]`), and writes the estimate: what
    /// [`Observer::observe_into`] does after forming eq. (23) from the lift of the measured
    /// window. A caller that forms the residual from a state estimate instead (the facade's
    /// `residual = "estimate"`) hands it here; `frame_heading` is the heading of the frame
    /// the residual's prediction was made in (0 for the world frame), by which the model's
    /// own error is turned into the world frame.
    ///
    /// # Errors
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) for an `estimate` of
    /// the wrong length, [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for a
    /// non-finite residual or network input.
    pub fn learn_into(
        &mut self,
        step: &ObservedStep<'_>,
        residual: &[f64; 3],
        frame_heading: f64,
        estimate: &mut [f64],
    ) -> Result<(), ObserverError> {
        check_len("estimate", self.network.config.output_dim, estimate.len())?;
        check_finite("residual", residual)?;
        self.network.config.feature_map.features_into(
            step.pose,
            step.reference,
            step.command,
            &mut self.features,
        );
        self.spread.push(residual);
        self.pose_spread.push(step.measured.to_array());
        let band = self.network.config.noise_band;
        let samples = match band.source {
            NoiseSource::Residual => self.spread.samples(),
            NoiseSource::Measurement => self.pose_spread.samples(),
        };
        if samples < SPREAD_WARM_UP {
            // The noise band is not known yet: learn nothing, apply nothing.
            estimate.fill(0.0);
            return Ok(());
        }
        match band.source {
            NoiseSource::Residual => {
                for j in 0..self.noise.len() {
                    self.noise[j] = self.spread.spread(j);
                }
            }
            NoiseSource::Measurement => {
                let (position, heading) = pose_std_devs(&mut self.pose_spread);
                let travelled =
                    (step.measured.x - step.pose.x).hypot(step.measured.y - step.pose.y);
                let position_band =
                    (2.0 * position * position + (travelled * heading).powi(2)).sqrt();
                for (j, noise) in self.noise.iter_mut().enumerate() {
                    *noise = if j == 2 {
                        std::f64::consts::SQRT_2 * heading
                    } else {
                        position_band
                    };
                }
            }
        }
        let step = self.effective_step();
        for j in 0..self.dead_zone.len() {
            self.dead_zone[j] = band.dead_zone * self.noise[j];
        }
        self.network.update_into(
            &self.features,
            residual,
            &self.dead_zone,
            &mut self.gamma,
            estimate,
        )?;
        if band.significance > 0.0 {
            for (j, value) in estimate.iter_mut().enumerate() {
                let noise = self.noise[j];
                if value.abs() <= band.significance * band.estimate_spread(step, noise) {
                    *value = 0.0;
                }
            }
        }
        if let Some(covariance) = self.model_error.filter(|_| band.model_error > 0.0) {
            // The residual is in the world frame; the model's error is in the frame of the
            // pose its prediction started from, rotated here by that pose's heading.
            let floors = world_frame_deviations(covariance, frame_heading);
            for (value, floor) in estimate.iter_mut().zip(floors) {
                *value = tracking_core::firm_threshold(*value, band.model_error * floor);
            }
        }
        Ok(())
    }
}

impl Observer for RbfDisturbanceObserver {
    fn name(&self) -> &str {
        "rbf"
    }

    fn output_dim(&self) -> usize {
        self.network.config.output_dim
    }

    fn history(&self) -> usize {
        self.model.history()
    }

    fn observe_into(
        &mut self,
        step: &ObservedStep<'_>,
        estimate: &mut [f64],
    ) -> Result<(), DynError> {
        check_len("estimate", self.network.config.output_dim, estimate.len())?;
        let residual = one_step_residual_with(
            self.model.as_ref(),
            step.window,
            step.command,
            step.measured,
            &mut self.residual_scratch,
        )?;
        let heading = self.residual_scratch.frame_heading();
        Ok(self.learn_into(step, &residual, heading, estimate)?)
    }

    fn reset(&mut self) {
        self.network.reset();
        self.spread.reset();
        self.pose_spread.reset();
    }
}

/// `[xx, xy, yy, yaw]` of `C Sigma C'` on the pose rows of `C`, for the model's held-out
/// residual covariance `Sigma`; `None` when the model carries none or its shapes do not fit.
fn pose_error_covariance(model: &dyn LiftedModel) -> Option<[f64; 4]> {
    let sigma = model.process_noise()?;
    let c = model.c();
    if c.nrows() < 3 {
        return None;
    }
    let covariance = tracking_core::output_covariance(c, sigma).ok()?;
    let covariance = [
        covariance[(0, 0)],
        covariance[(0, 1)],
        covariance[(1, 1)],
        covariance[(2, 2)],
    ];
    covariance
        .iter()
        .all(|v| v.is_finite())
        .then_some(covariance)
}

/// The standard deviations of `(x, y, yaw)` in the world frame of an error with covariance
/// `[xx, xy, yy, yaw]` in a frame turned by `heading`.
fn world_frame_deviations([xx, xy, yy, yaw]: [f64; 4], heading: f64) -> [f64; 3] {
    let (sin, cos) = heading.sin_cos();
    let x = cos * cos * xx - 2.0 * cos * sin * xy + sin * sin * yy;
    let y = sin * sin * xx + 2.0 * cos * sin * xy + cos * cos * yy;
    [x.max(0.0).sqrt(), y.max(0.0).sqrt(), yaw.max(0.0).sqrt()]
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    #[test]
    fn the_models_error_is_rotated_into_the_world_frame() {
        // Along-track 3 mm and lateral 1 mm standard deviations, uncorrelated, 2 mrad on yaw.
        let covariance = [9e-6, 0.0, 1e-6, 4e-6];
        let straight = world_frame_deviations(covariance, 0.0);
        assert_abs_diff_eq!(straight[0], 3e-3, epsilon = 1e-15);
        assert_abs_diff_eq!(straight[1], 1e-3, epsilon = 1e-15);
        assert_abs_diff_eq!(straight[2], 2e-3, epsilon = 1e-15);
        // Heading north: the along-track error is on the world's y.
        let north = world_frame_deviations(covariance, std::f64::consts::FRAC_PI_2);
        assert_abs_diff_eq!(north[0], 1e-3, epsilon = 1e-12);
        assert_abs_diff_eq!(north[1], 3e-3, epsilon = 1e-12);
        // At 45 degrees each world axis carries half of each variance; a correlation of the
        // frame's axes moves it to one side: x = (a - l) / sqrt 2 has xx/2 + yy/2 - xy.
        let diagonal = world_frame_deviations([9e-6, 2e-6, 1e-6, 0.0], std::f64::consts::FRAC_PI_4);
        assert_abs_diff_eq!(diagonal[0], (5e-6f64 - 2e-6).sqrt(), epsilon = 1e-12);
        assert_abs_diff_eq!(diagonal[1], (5e-6f64 + 2e-6).sqrt(), epsilon = 1e-12);
    }

    #[test]
    fn nlms_removes_the_step_fraction_of_the_error() {
        let mut observer = RbfObserver::new(RbfObserverConfig::default()).unwrap();
        let xi = [0.0, 0.0];
        let gamma = observer.layer().activations(&xi).unwrap();
        let energy: f64 = gamma.iter().map(|g| g * g).sum();
        let d = [0.04, -0.02, 0.01];
        let estimate = observer.try_update(&xi, &d).unwrap();
        // From zero weights one NLMS step gives mu E / (eps + E) of the residual.
        let fraction = 0.5 * energy / (1e-3 + energy);
        for j in 0..3 {
            assert_abs_diff_eq!(estimate[j], fraction * d[j], epsilon = 1e-15);
        }
    }

    #[test]
    fn projection_caps_the_weight_norm() {
        let config = RbfObserverConfig {
            weight_bound: 0.1,
            ..RbfObserverConfig::default()
        };
        let mut observer = RbfObserver::new(config).unwrap();
        for _ in 0..50 {
            observer
                .try_update(&[0.0, 0.0], &[10.0, -10.0, 5.0])
                .unwrap();
        }
        for column in observer.weights() {
            let norm = column.iter().map(|w| w * w).sum::<f64>().sqrt();
            assert!(norm <= 0.1 + 1e-12, "norm {norm}");
        }
    }

    #[test]
    fn bad_configs_and_inputs_are_typed_errors() {
        let config = RbfObserverConfig {
            update: UpdateLaw::Nlms {
                step: 2.5,
                regularisation: 1e-3,
                leakage: 0.0,
            },
            ..RbfObserverConfig::default()
        };
        assert!(matches!(
            RbfObserver::new(config),
            Err(ObserverError::Core(CoreError::InvalidParameter {
                name: "step",
                ..
            }))
        ));
        let mut observer = RbfObserver::new(RbfObserverConfig::default()).unwrap();
        assert!(matches!(
            observer.try_update(&[0.0, 0.0], &[1.0, 2.0]),
            Err(ObserverError::Core(CoreError::Dimension { .. }))
        ));
        assert!(matches!(
            observer.try_update(&[0.0, 0.0], &[1.0, f64::INFINITY, 0.0]),
            Err(ObserverError::Core(CoreError::NonFinite { .. }))
        ));
        assert!(matches!(
            observer.try_estimate(&[0.0]),
            Err(ObserverError::Core(CoreError::Dimension { .. }))
        ));
        assert!(matches!(
            observer.try_estimate(&[f64::NAN, 0.0]),
            Err(ObserverError::Core(CoreError::NonFinite { .. }))
        ));
    }
}
