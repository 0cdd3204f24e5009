//! The third difference of a measured pose sequence: on a path smooth over three steps it is
//! nearly the measurement noise alone, which is how the trigger and the observer estimate the
//! sensor's noise from the poses themselves.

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
}
