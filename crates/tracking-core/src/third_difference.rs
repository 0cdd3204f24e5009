//! The third difference of a measured pose sequence: on a path smooth over three steps it is
//! nearly the measurement noise alone, which is how the trigger, the observer and the filter
//! estimate the sensor's noise from the poses themselves ([`PoseNoiseSpread`]).

use crate::pose::unwrap_angle;

/// `1 / (Phi^-1(3/4) sqrt(20))`: the third difference of white noise has variance
/// `20 sigma^2`, so the median of its absolute value times this is `sigma`.
pub const THIRD_DIFFERENCE_MAD_SCALE: f64 = 1.0 / (0.674_489_750_196_081_7 * 4.472_135_954_999_579);

/// The chain of the last three finite poses, yaw unwrapped along it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PoseThirdDifferences {
    recent: [[f64; 3]; 3],
    consecutive: usize,
}

impl PoseThirdDifferences {
    /// Adds a measured pose `[x, y, yaw]` and returns its third differences
    /// `pose - 3 p(k-1) + 3 p(k-2) - p(k-3)` once three poses precede it; a non-finite pose (a
    /// dropped measurement) restarts the chain and returns `None`.
    pub fn push(&mut self, pose: [f64; 3]) -> Option<[f64; 3]> {
        if pose.iter().any(|v| !v.is_finite()) {
            self.consecutive = 0;
            return None;
        }
        let mut pose = pose;
        if self.consecutive > 0 {
            pose[2] = unwrap_angle(self.recent[2][2], pose[2]);
        }
        let third = (self.consecutive >= 3).then(|| {
            let [p3, p2, p1] = self.recent;
            std::array::from_fn(|i| pose[i] - 3.0 * p1[i] + 3.0 * p2[i] - p3[i])
        });
        self.recent = [self.recent[1], self.recent[2], pose];
        self.consecutive = (self.consecutive + 1).min(3);
        third
    }

    /// Forgets the chain.
    pub fn reset(&mut self) {
        self.consecutive = 0;
    }
}

/// The median of `values`, selected in `scratch` (whose capacity is kept): the middle value,
/// or the mean of the two middle ones for an even count; `NaN` for no values.
pub fn median_in(scratch: &mut Vec<f64>, values: &[f64]) -> f64 {
    scratch.clear();
    scratch.extend_from_slice(values);
    median_in_place(scratch)
}

/// [`median_in`] of `values` themselves, which it reorders.
fn median_in_place(values: &mut [f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let middle = values.len() / 2;
    let (_, upper, _) = values.select_nth_unstable_by(middle, f64::total_cmp);
    let upper = *upper;
    if values.len() % 2 == 1 {
        upper
    } else {
        let lower = values[..middle]
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        0.5 * (lower + upper)
    }
}

/// The running noise spread of measured poses: the absolute third differences
/// ([`PoseThirdDifferences`]) of the last `window` steps per axis, whose medians scaled by
/// [`THIRD_DIFFERENCE_MAD_SCALE`] are the noise's standard deviations for white Gaussian
/// noise. The third difference of a smooth trajectory is its jerk times `dt^3` (0.07 mm a step
/// on the S-curve at 5 m/s), so what remains is the noise; the median ignores the few steps a
/// disturbance step or a kink adds. The trigger reads the median over both position axes
/// together ([`Self::pooled_std_devs`]), the observer the median of each
/// ([`Self::axis_medians`]). Buffers are sized at construction: pushing allocates nothing.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseNoiseSpread {
    window: usize,
    chain: PoseThirdDifferences,
    /// `|third difference|` of `x`, `y` and the yaw, a ring of `window` entries each.
    x: Vec<f64>,
    y: Vec<f64>,
    yaw: Vec<f64>,
    next: usize,
    filled: usize,
    scratch: Vec<f64>,
}

impl PoseNoiseSpread {
    /// A spread over the last `window` third differences (at least 1).
    pub fn new(window: usize) -> Self {
        let window = window.max(1);
        Self {
            window,
            chain: PoseThirdDifferences::default(),
            x: vec![0.0; window],
            y: vec![0.0; window],
            yaw: vec![0.0; window],
            next: 0,
            filled: 0,
            scratch: Vec::with_capacity(2 * window),
        }
    }

    /// Adds a measured pose `[x, y, yaw]`; a non-finite pose (a dropped measurement)
    /// restarts the difference chain.
    pub fn push(&mut self, pose: [f64; 3]) {
        let Some(third) = self.chain.push(pose) else {
            return;
        };
        if third.iter().any(|v| !v.is_finite()) {
            return;
        }
        self.x[self.next] = third[0].abs();
        self.y[self.next] = third[1].abs();
        self.yaw[self.next] = third[2].abs();
        self.next = (self.next + 1) % self.window;
        self.filled = (self.filled + 1).min(self.window);
    }

    /// Third differences seen so far (at most the window).
    pub fn samples(&self) -> usize {
        self.filled
    }

    /// `(position per axis, heading)` standard deviations with the position's median taken
    /// over both axes' differences together; `None` before the first third difference.
    pub fn pooled_std_devs(&mut self) -> Option<(f64, f64)> {
        if self.filled == 0 {
            return None;
        }
        // The median of the pooled values does not depend on their order.
        self.scratch.clear();
        self.scratch.extend_from_slice(&self.x[..self.filled]);
        self.scratch.extend_from_slice(&self.y[..self.filled]);
        let position = median_in_place(&mut self.scratch);
        let heading = median_in(&mut self.scratch, &self.yaw[..self.filled]);
        Some((
            position * THIRD_DIFFERENCE_MAD_SCALE,
            heading * THIRD_DIFFERENCE_MAD_SCALE,
        ))
    }

    /// The medians of `|third difference|` of `x`, `y` and the yaw, unscaled; `None` before
    /// the first third difference.
    pub fn axis_medians(&mut self) -> Option<[f64; 3]> {
        if self.filled == 0 {
            return None;
        }
        let filled = self.filled;
        Some([
            median_in(&mut self.scratch, &self.x[..filled]),
            median_in(&mut self.scratch, &self.y[..filled]),
            median_in(&mut self.scratch, &self.yaw[..filled]),
        ])
    }

    /// Forgets every pose.
    pub fn reset(&mut self) {
        self.chain.reset();
        self.next = 0;
        self.filled = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cubic_has_a_constant_third_difference_and_a_gap_restarts_the_chain() {
        // x = k^3: the third difference is 3! = 6 (closed form); y = 2 k^2 + k: 0.
        let pose = |k: f64| [k * k * k, 2.0 * k * k + k, 0.0];
        let mut chain = PoseThirdDifferences::default();
        for k in 0..3 {
            assert_eq!(chain.push(pose(f64::from(k))), None);
        }
        assert_eq!(chain.push(pose(3.0)), Some([6.0, 0.0, 0.0]));
        assert_eq!(chain.push([f64::NAN, 0.0, 0.0]), None);
        for k in 5..8 {
            assert_eq!(chain.push(pose(f64::from(k))), None);
        }
        assert_eq!(chain.push(pose(8.0)), Some([6.0, 0.0, 0.0]));
    }

    #[test]
    fn yaw_is_unwrapped_along_the_chain() {
        // A constant turn across +-pi: its third difference is zero once unwrapped.
        let mut chain = PoseThirdDifferences::default();
        let mut last = None;
        for k in 0..6 {
            let yaw = crate::wrap_angle(3.0 + 0.1 * f64::from(k));
            last = chain.push([0.0, 0.0, yaw]);
        }
        assert!(last.expect("a third difference")[2].abs() < 1e-12);
    }

    /// A circle of radius 20 m at 5 m/s sampled at 0.1 s, with position noise `sx` on `x`,
    /// `sy` on `y` and heading noise `sh` (a sum of 12 uniforms, from a fixed LCG).
    fn noisy_circle(steps: usize, sx: f64, sy: f64, sh: f64) -> Vec<[f64; 3]> {
        let mut state = 12_345u64;
        let mut uniform = || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut gaussian = || (0..12).map(|_| uniform()).sum::<f64>() - 6.0;
        (0..steps)
            .map(|k| {
                let angle = 0.025 * k as f64;
                [
                    20.0 * angle.sin() + sx * gaussian(),
                    20.0 * (1.0 - angle.cos()) + sy * gaussian(),
                    angle + sh * gaussian(),
                ]
            })
            .collect()
    }

    #[test]
    fn the_pose_spread_recovers_the_sensor_noise_on_a_curve() {
        // 2 cm on x, 1 cm on y, 3 mrad of heading: each axis's median of |third difference|
        // is its sigma / THIRD_DIFFERENCE_MAD_SCALE; pooled, the position lies between the two.
        let mut spread = PoseNoiseSpread::new(400);
        assert_eq!(spread.pooled_std_devs(), None);
        assert_eq!(spread.axis_medians(), None);
        for pose in noisy_circle(403, 0.02, 0.01, 0.003) {
            spread.push(pose);
        }
        assert_eq!(spread.samples(), 400);
        let [x, y, yaw] = spread.axis_medians().expect("filled");
        let scaled = |median: f64| median * THIRD_DIFFERENCE_MAD_SCALE;
        assert!((scaled(x) / 0.02 - 1.0).abs() < 0.1, "{}", scaled(x));
        assert!((scaled(y) / 0.01 - 1.0).abs() < 0.1, "{}", scaled(y));
        assert!((scaled(yaw) / 0.003 - 1.0).abs() < 0.12, "{}", scaled(yaw));
        let (position, heading) = spread.pooled_std_devs().expect("filled");
        assert!(position > 0.011 && position < 0.019, "{position}");
        assert_eq!(heading, scaled(yaw));
        // A dropped pose restarts the chain but keeps the window; a reset forgets both.
        spread.push([f64::NAN, 0.0, 0.0]);
        assert_eq!(spread.samples(), 400);
        spread.reset();
        assert_eq!(spread.samples(), 0);
        assert_eq!(spread.pooled_std_devs(), None);
    }

    #[test]
    fn the_median_is_the_middle_value_or_the_mean_of_the_two() {
        let mut scratch = Vec::new();
        assert_eq!(median_in(&mut scratch, &[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median_in(&mut scratch, &[4.0, 1.0, 3.0, 2.0]), 2.5);
        assert!(median_in(&mut scratch, &[]).is_nan());
    }
}
