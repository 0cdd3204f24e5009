//! Robust adaptation (Ioannou and Sun, Robust Adaptive Control, ch. 8): the residual's noise
//! band estimated online, a dead-zone that stops the adaptation while the error lies inside
//! it, and a significance test that applies the estimate only when it stands out of its own
//! noise-only spread.

use crate::error::ObserverError;
use serde::{Deserialize, Serialize};
use tracking_core::{CoreError, PoseNoiseSpread, THIRD_DIFFERENCE_MAD_SCALE, erfc, median_in};

/// `1 / (Phi^-1(3/4) sqrt(2))`: the median of `|v(k+1) - v(k)|` for white Gaussian `v` of
/// unit variance is `Phi^-1(3/4) sqrt(2)`.
const DIFFERENCE_MAD_SCALE: f64 = 1.0 / (0.674_489_750_196_081_7 * std::f64::consts::SQRT_2);

/// The noise band of [`crate::RbfDisturbanceObserver`] (`[observer.noise_band]`).
///
/// Per output channel `j`, `s_j` is the residual's noise spread ([`NoiseSource`]): by
/// default from the measured poses' noise (their median absolute third difference over the
/// last `window` steps, as the event trigger estimates it) mapped onto the residual; or the
/// median absolute difference of consecutive residuals, scaled to a standard deviation for
/// white Gaussian noise.
///
/// - Dead-zone: the a-priori error `e_j` drives the update only beyond `dead_zone * s_j`,
///   continuously: `e_j <- sign(e_j) max(|e_j| - dead_zone s_j, 0)`.
/// - Significance: `d_hat_j` is applied (returned) only when
///   `|d_hat_j| > significance * spread_j`, with `spread_j` the noise-only spread of the
///   estimate ([`NoiseBand::estimate_spread`]); otherwise 0.
///
/// - Model error: `d_hat_j` is firm-thresholded at `f_j = model_error * e_j` as well: 0 while
///   `|d_hat_j| <= f_j`, itself from `2 f_j` on, `sign(d_hat_j) 2 (|d_hat_j| - f_j)` between;
///   `e_j` is the standard deviation of the model's own one-step error on channel `j`
///   (its held-out residual covariance, [`tracking_core::LiftedModel::process_noise`], mapped
///   onto the pose and into the world frame); a model file without that covariance skips
///   the test. A residual the model makes on ordinary data is not evidence of a
///   disturbance: the noise band cannot tell the two apart on a noiseless run, where its
///   spreads are zero.
///
/// Every width is in units of measured spreads (like a quantile), not in metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NoiseBand {
    /// Dead-zone half-width in noise spreads; 0 disables it. Default: 7 (chosen on the
    /// robustness suite's tuning cases: with the measurement's spread, 7 was the smallest
    /// width at which the noisy case tracked exactly as without the observer; see
    /// docs/notes/rbf-observer-tuning.md, "Choosing the noise band on the tuning cases").
    pub dead_zone: f64,
    /// Significance of an applied estimate, in its own noise-only spreads; 0 applies every
    /// estimate. Default: 6 (chosen on the tuning cases with the dead-zone; with a dead-zone
    /// of 2 it had to be raised from 3 to 6, since the network input and the heading channel
    /// carry noise the closed form leaves out).
    pub significance: f64,
    /// Model-error threshold of an applied estimate, in standard deviations of the model's
    /// held-out one-step error on that channel; 0 disables it. Default: 1 (chosen on the
    /// robustness suite's tuning cases, docs/notes/rbf-observer-tuning.md, "The model's own
    /// error").
    pub model_error: f64,
    /// Residual differences the spread is taken over. Default: 50 (5 s at 0.1 s).
    pub window: usize,
    /// What the noise spread is measured on. Default: [`NoiseSource::Measurement`].
    pub source: NoiseSource,
}

/// What [`NoiseBand`]'s noise spread `s_j` is measured on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum NoiseSource {
    /// Differences of consecutive residuals (the sensor's noise and the step-to-step part of
    /// the model error and of the disturbance).
    Residual,
    /// The measured poses' noise, from their third differences (as the event trigger
    /// estimates it), mapped onto the residual: `2 s_p^2 + (ds s_h)^2` per position axis
    /// (the measured pose now and the one the prediction started from, and the heading
    /// noise turning the step `ds`), `2 s_h^2` on the heading. The default: it measures the
    /// sensor alone, so neither the model's error nor a disturbance's fast part widens the
    /// band.
    #[default]
    Measurement,
}

impl Default for NoiseBand {
    fn default() -> Self {
        Self {
            dead_zone: 7.0,
            significance: 6.0,
            model_error: 1.0,
            window: 50,
            source: NoiseSource::default(),
        }
    }
}

impl NoiseBand {
    /// Longest [`NoiseBand::window`], 1,000,000 steps: the most a run takes (the cap the
    /// scenario loader puts on a run, `tracking::scenario::MAX_RUN_STEPS`), so a longer
    /// window never fills. Its differences are allocated up front, per channel.
    pub const MAX_WINDOW: usize = 1_000_000;

    /// No dead-zone, no significance test and no model-error floor: the paper's plain
    /// adaptation.
    pub fn off() -> Self {
        Self {
            dead_zone: 0.0,
            significance: 0.0,
            model_error: 0.0,
            ..Self::default()
        }
    }

    /// Checks the widths (finite, non-negative) and the window (at least 2, at most
    /// [`NoiseBand::MAX_WINDOW`]).
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`] naming the bad value.
    pub fn validate(&self) -> Result<(), ObserverError> {
        for (name, value) in [
            ("noise_band.dead_zone", self.dead_zone),
            ("noise_band.significance", self.significance),
            ("noise_band.model_error", self.model_error),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(CoreError::InvalidParameter {
                    name,
                    value,
                    reason: "must be finite and non-negative",
                }
                .into());
            }
        }
        if self.window < 2 {
            return Err(CoreError::InvalidParameter {
                name: "noise_band.window",
                value: self.window as f64,
                reason: "must be at least 2",
            }
            .into());
        }
        if self.window > Self::MAX_WINDOW {
            return Err(CoreError::InvalidParameter {
                name: "noise_band.window",
                value: self.window as f64,
                reason: "must be at most 1000000, the most steps a run takes (the scenario \
                         loader's cap): a longer window never fills",
            }
            .into());
        }
        Ok(())
    }

    /// The noise-only spread of an NLMS estimate with normalised step `step` whose error
    /// passes this dead-zone, for a residual noise spread `noise`: the misadjustment
    /// `step / (2 - step)` times the variance of the dead-zoned error,
    /// `E[(|e| - a)_+^2] = 2 sigma^2 ((1 + a^2)(1 - Phi(a)) - a phi(a))` for Gaussian `e`
    /// and `a` the dead-zone in spreads (`sigma^2` without a dead-zone).
    pub fn estimate_spread(&self, step: f64, noise: f64) -> f64 {
        let a = self.dead_zone;
        let tail = 0.5 * erfc(a / std::f64::consts::SQRT_2);
        let density = (-0.5 * a * a).exp() / (2.0 * std::f64::consts::PI).sqrt();
        let passed = (2.0 * ((1.0 + a * a) * tail - a * density)).max(0.0);
        let step = step.clamp(0.0, 1.999);
        noise * (step / (2.0 - step) * passed).sqrt()
    }
}

/// `(position per axis, heading)` standard deviations of the measured poses' noise from
/// `spread`: the mean of the `x` and `y` medians of its absolute third differences, and the
/// yaw's, scaled to standard deviations; zeros before the first third difference.
pub fn pose_std_devs(spread: &mut PoseNoiseSpread) -> (f64, f64) {
    let Some([x, y, yaw]) = spread.axis_medians() else {
        return (0.0, 0.0);
    };
    // The scaling of the residual spreads, then the ratio of the two scales: the order the
    // observer's band was chosen with.
    let scale = THIRD_DIFFERENCE_MAD_SCALE / DIFFERENCE_MAD_SCALE;
    let position = 0.5 * (x * DIFFERENCE_MAD_SCALE + y * DIFFERENCE_MAD_SCALE) * scale;
    (position, yaw * DIFFERENCE_MAD_SCALE * scale)
}

/// The running noise spread of a residual sequence, per channel (see [`NoiseBand`]).
#[derive(Debug, Clone, PartialEq)]
pub struct ResidualSpread {
    window: usize,
    /// The last residual (meaningful when `has_previous`): kept in place, so that pushing
    /// allocates nothing.
    previous: Vec<f64>,
    has_previous: bool,
    differences: Vec<Vec<f64>>,
    next: usize,
    filled: usize,
    scratch: Vec<f64>,
}

impl ResidualSpread {
    /// A spread over the last `window` differences of `channels` channels.
    pub fn new(channels: usize, window: usize) -> Self {
        let window = window.max(1);
        Self {
            window,
            previous: vec![0.0; channels],
            has_previous: false,
            differences: vec![vec![0.0; window]; channels],
            next: 0,
            filled: 0,
            scratch: Vec::with_capacity(window),
        }
    }

    /// Adds a residual (finite, one entry per channel; others are ignored).
    pub fn push(&mut self, residual: &[f64]) {
        if residual.len() != self.differences.len() || residual.iter().any(|r| !r.is_finite()) {
            return;
        }
        if self.has_previous {
            for (channel, (now, before)) in residual.iter().zip(&self.previous).enumerate() {
                self.differences[channel][self.next] = (now - before).abs();
            }
            self.next = (self.next + 1) % self.window;
            self.filled = (self.filled + 1).min(self.window);
        }
        self.previous.copy_from_slice(residual);
        self.has_previous = true;
    }

    /// Adds already-formed differences, one per channel (others are ignored).
    pub fn push_differences(&mut self, differences: &[f64]) {
        if differences.len() != self.differences.len() || differences.iter().any(|d| !d.is_finite())
        {
            return;
        }
        for (channel, difference) in differences.iter().enumerate() {
            self.differences[channel][self.next] = difference.abs();
        }
        self.next = (self.next + 1) % self.window;
        self.filled = (self.filled + 1).min(self.window);
    }

    /// Differences seen so far (at most the window).
    pub fn samples(&self) -> usize {
        self.filled
    }

    /// The spread of channel `channel`, 0 before the first difference.
    pub fn spread(&mut self, channel: usize) -> f64 {
        if self.filled == 0 || channel >= self.differences.len() {
            return 0.0;
        }
        let median = median_in(&mut self.scratch, &self.differences[channel][..self.filled]);
        median * DIFFERENCE_MAD_SCALE
    }

    /// Forgets every residual.
    pub fn reset(&mut self) {
        self.has_previous = false;
        self.next = 0;
        self.filled = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    #[test]
    fn the_estimate_spread_matches_the_closed_form() {
        // Without a dead-zone: sqrt(mu / (2 - mu)) sigma, a third of the variance at 0.5.
        let off = NoiseBand::off();
        assert_abs_diff_eq!(
            off.estimate_spread(0.5, 0.03),
            0.03 / 3f64.sqrt(),
            epsilon = 1e-7
        );
        // A dead-zone of 2 spreads passes 2 ((1 + 4) Q(2) - 2 phi(2)) = 0.011 54 of it.
        let passed: f64 = 2.0 * (5.0 * 0.022_750_131_948_179_2 - 2.0 * 0.053_990_966_513_188_06);
        let two = NoiseBand {
            dead_zone: 2.0,
            ..NoiseBand::default()
        };
        assert_abs_diff_eq!(
            two.estimate_spread(0.5, 1.0),
            (passed / 3.0).sqrt(),
            epsilon = 1e-6
        );
    }

    #[test]
    fn the_spread_is_the_noise_and_not_a_slow_disturbance() {
        let mut state = 99u64;
        let mut uniform = || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut spread = ResidualSpread::new(2, 400);
        for k in 0..401 {
            let noise: f64 = (0..12).map(|_| uniform()).sum::<f64>() - 6.0;
            // Channel 0: a 5 cm step at k = 200 plus 1 cm noise; channel 1: a slow sinusoid.
            let step = if k >= 200 { 0.05 } else { 0.0 };
            spread.push(&[step + 0.01 * noise, 0.1 * (0.01 * k as f64).sin()]);
        }
        assert!(
            (spread.spread(0) / 0.01 - 1.0).abs() < 0.1,
            "{}",
            spread.spread(0)
        );
        assert!(spread.spread(1) < 1.1e-3, "{}", spread.spread(1));
        spread.reset();
        assert_eq!(spread.spread(0), 0.0);
    }

    #[test]
    fn the_pose_spread_is_the_mean_of_the_two_axes() {
        // Poses alternating by +-a about a fixed point have the third difference +-8a (closed
        // form: 1 + 3 + 3 + 1), so each axis's median |third difference| is 8a.
        let mut spread = PoseNoiseSpread::new(20);
        assert_eq!(pose_std_devs(&mut spread), (0.0, 0.0));
        for k in 0..30 {
            let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
            spread.push([1.0 + 0.001 * sign, 2.0 + 0.003 * sign, 0.5 + 0.0002 * sign]);
        }
        let (position, heading) = pose_std_devs(&mut spread);
        let third = THIRD_DIFFERENCE_MAD_SCALE;
        assert_abs_diff_eq!(position, 0.5 * (0.008 + 0.024) * third, epsilon = 1e-12);
        assert_abs_diff_eq!(heading, 0.0016 * third, epsilon = 1e-12);
    }

    #[test]
    fn bad_widths_are_refused() {
        let bad = NoiseBand {
            dead_zone: -1.0,
            ..NoiseBand::default()
        };
        assert!(bad.validate().is_err());
        let short = NoiseBand {
            window: 1,
            ..NoiseBand::default()
        };
        assert!(short.validate().is_err());
        assert!(NoiseBand::default().validate().is_ok());
    }
}
