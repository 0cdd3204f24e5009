//! The adaptive prediction horizon of eqs. (35), (38), (39), with a floor and a rule that
//! grows the horizon back when the tracking error leaves the terminal region.

use crate::error::{TriggerError, positive_finite};
use serde::{Deserialize, Serialize};
use tracking_core::CoreError;
use tracking_core::wrap_angle;

/// Rules for the horizon `N_{k_{j+1}}` of the next solve (eqs. 35, 38, 39).
///
/// Shrinking, at a trigger after `T` steps: `N_hat` is the first step `i >= 1` at which the
/// stored predicted error `y_e*(k_j + i | k_j)` (prediction minus the reference at that step)
/// enters the terminal region `||y_e||_P^2 <= lambda^2`; `L = min(T - 1, N_j - N_hat)`
/// (eq. 38) and `N_{j+1} = max(N_j - L, floor)` (eq. 35 with a floor). Since `L <= T - 1`,
/// the lower half of eq. (39), `k_j + N_j < k_{j+1} + N_{j+1}`, always holds: the new plan
/// reaches at least one step beyond the old one. The upper half, `N_{j+1} <= N_j`, holds
/// whenever the horizon is not grown.
///
/// Growing (a departure from the upper half of eq. 39): when the stored prediction never
/// entered the terminal region (the terminal constraint was softened or the solve failed), or
/// when the measured error at the trigger lies outside the region although the stored
/// prediction for that step lay inside it (a disturbance pushed the error out),
/// `N_{j+1} = min(N_j + growth_step, initial)`. Without it a horizon that shrank to the floor
/// near the path would stay there for good, however far a disturbance pushed the robot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HorizonPolicy {
    /// `N_0 = N_p`, the horizon of the first solve and the ceiling of growth: the planner's
    /// longest horizon.
    pub initial: usize,
    /// Lowest horizon, `N_min` of [`ApetConfig`](crate::ApetConfig). [`validate`](Self::validate)
    /// refuses one above `initial`; [`next`](Self::next) and [`grown`](Self::grown), which do
    /// not validate, read such a floor as `initial`, so that no horizon exceeds `initial`.
    pub floor: usize,
    /// The terminal region of the planner's problem.
    pub terminal: TerminalRegion,
    /// Steps added when the horizon grows back.
    pub growth_step: usize,
}

/// The terminal region `||y_e||_P^2 <= lambda^2` of eq. (36) on the `(x, y, yaw)` error, with
/// a diagonal `P`: the one the planner's problem constrains, so that the horizon policy's
/// `N_hat` refers to the same set.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TerminalRegion {
    /// Diagonal of `P`.
    pub weight: [f64; 3],
    /// `lambda`.
    pub radius: f64,
}

impl TerminalRegion {
    /// Checks positive finite weights and radius.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) naming the bad value.
    pub fn validate(&self) -> Result<(), TriggerError> {
        for weight in self.weight {
            positive_finite("terminal weight P", weight)?;
        }
        positive_finite("terminal radius lambda", self.radius)
    }

    /// `||y_e||_P^2 <= lambda^2`, with the yaw error wrapped; false for a non-finite error.
    pub fn contains(&self, error: [f64; 3]) -> bool {
        let yaw = wrap_angle(error[2]);
        let weighted = self.weight[0] * error[0] * error[0]
            + self.weight[1] * error[1] * error[1]
            + self.weight[2] * yaw * yaw;
        weighted <= self.radius * self.radius
    }
}

/// The result of one horizon update.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct HorizonUpdate {
    /// `N_{k_{j+1}}`.
    pub horizon: usize,
    /// `N_hat_{k_j}`, when the stored prediction entered the terminal region.
    pub n_hat: Option<usize>,
    /// The shrinkage `L` of eq. (38) (0 when growing).
    pub shrink: usize,
    /// True when the growth rule applied (the horizon may already have been at `initial`).
    pub grew: bool,
}

impl HorizonPolicy {
    /// Checks `1 <= floor <= initial`, a positive growth step, and the terminal region.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) naming the bad value.
    pub fn validate(&self) -> Result<(), TriggerError> {
        // Before the floor, which a horizon of 0 would otherwise be blamed on.
        if self.initial == 0 {
            return Err(TriggerError::Core(CoreError::InvalidParameter {
                name: "initial",
                value: 0.0,
                reason: "the planner's longest horizon N_0 must be at least 1",
            }));
        }
        if self.floor == 0 || self.floor > self.initial {
            return Err(TriggerError::Core(CoreError::InvalidParameter {
                name: "floor",
                value: self.floor as f64,
                reason: "must lie in [1, initial]",
            }));
        }
        if self.growth_step == 0 {
            return Err(TriggerError::Core(CoreError::InvalidParameter {
                name: "growth_step",
                value: 0.0,
                reason: "must be at least 1",
            }));
        }
        self.terminal.validate()
    }

    /// `||y_e||_P^2 <= lambda^2`, with the yaw error wrapped; false for a non-finite error.
    pub fn in_terminal_region(&self, error: [f64; 3]) -> bool {
        self.terminal.contains(error)
    }

    /// `N_hat`: the first step `i >= 1` with `predicted_errors[i - 1]` in the terminal region.
    pub fn n_hat(&self, predicted_errors: &[[f64; 3]]) -> Option<usize> {
        predicted_errors
            .iter()
            .position(|e| self.in_terminal_region(*e))
            .map(|index| index + 1)
    }

    /// The horizon after growing back from `current`: `min(current + growth_step, initial)`,
    /// and at least the floor (a floor above `initial` read as `initial`).
    pub fn grown(&self, current: usize) -> usize {
        current
            .saturating_add(self.growth_step)
            .min(self.initial)
            .max(self.effective_floor())
    }

    /// The floor, but never above `initial`: `next` and `grown` take unvalidated policies,
    /// and `usize::clamp` panics on a floor above its ceiling.
    fn effective_floor(&self) -> usize {
        self.floor.min(self.initial)
    }

    /// The horizon for the solve at `k_{j+1} = k_j + interval`, from the plan solved at `k_j`
    /// with horizon `current`: `predicted_errors[i - 1] = y_e*(k_j + i | k_j)` for
    /// `i = 1..=current`, and `measured_error = y_e(k_{j+1})` (measured pose minus reference).
    /// An `interval` of 0 is treated as 1, a floor above `initial` as `initial`.
    pub fn next(
        &self,
        current: usize,
        interval: usize,
        predicted_errors: &[[f64; 3]],
        measured_error: [f64; 3],
    ) -> HorizonUpdate {
        let interval = interval.max(1);
        let n_hat = self.n_hat(predicted_errors);
        let predicted_inside_now = predicted_errors
            .get(interval - 1)
            .is_some_and(|e| self.in_terminal_region(*e));
        let pushed_out = predicted_inside_now && !self.in_terminal_region(measured_error);
        match n_hat {
            Some(n_hat) if !pushed_out => {
                let shrink = (interval - 1).min(current.saturating_sub(n_hat));
                HorizonUpdate {
                    horizon: current
                        .saturating_sub(shrink)
                        .clamp(self.effective_floor(), self.initial),
                    n_hat: Some(n_hat),
                    shrink,
                    grew: false,
                }
            }
            _ => {
                let horizon = self.grown(current);
                HorizonUpdate {
                    horizon,
                    n_hat,
                    shrink: 0,
                    grew: true,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn errors(inside_from: usize, length: usize) -> Vec<[f64; 3]> {
        (1..=length)
            .map(|i| {
                if i >= inside_from {
                    [0.01, 0.0, 0.0]
                } else {
                    [1.0, 0.0, 0.0]
                }
            })
            .collect()
    }

    /// The policy of the shipped scenarios: `N_0 = 20`, floor 15, the paper's P and lambda.
    fn shipped_policy() -> HorizonPolicy {
        HorizonPolicy {
            initial: 20,
            floor: 15,
            terminal: TerminalRegion {
                weight: [0.5; 3],
                radius: 0.05,
            },
            growth_step: 20,
        }
    }

    #[test]
    fn shrinks_by_eq_38_and_stops_at_the_floor() {
        let policy = HorizonPolicy {
            floor: 5,
            ..shipped_policy()
        };
        // Enters the region at step 12 of 20; triggered after 6 steps: L = min(5, 8) = 5.
        let update = policy.next(20, 6, &errors(12, 20), [0.0; 3]);
        assert_eq!(
            update,
            HorizonUpdate {
                horizon: 15,
                n_hat: Some(12),
                shrink: 5,
                grew: false
            }
        );
        // Enters at step 1; triggered after 20 steps: L = min(19, 19) = 19, floored to 5.
        let update = policy.next(20, 20, &errors(1, 20), [0.0; 3]);
        assert_eq!(update.horizon, 5);
        assert_eq!(update.shrink, 19);
        // Enters only at the last step: no shrink.
        let update = policy.next(20, 4, &errors(20, 20), [1.0, 0.0, 0.0]);
        assert_eq!(update.horizon, 20);
    }

    #[test]
    fn grows_back_when_the_error_leaves_the_region() {
        let policy = shipped_policy();
        // The prediction said inside at the trigger step (4), the measurement is outside.
        let update = policy.next(10, 4, &errors(1, 10), [0.5, 0.0, 0.0]);
        assert_eq!(
            update,
            HorizonUpdate {
                horizon: 20,
                n_hat: Some(1),
                shrink: 0,
                grew: true
            }
        );
        // The stored prediction never entered the region.
        let update = policy.next(12, 4, &errors(99, 12), [0.5, 0.0, 0.0]);
        assert!(update.grew);
        assert_eq!(update.n_hat, None);
        let stepwise = HorizonPolicy {
            growth_step: 3,
            floor: 10,
            ..shipped_policy()
        };
        assert_eq!(stepwise.next(10, 4, &errors(99, 10), [0.0; 3]).horizon, 13);
        assert_eq!(stepwise.grown(19), 20);
    }

    #[test]
    fn terminal_region_uses_p_and_lambda() {
        let policy = shipped_policy();
        // 0.5 e^2 <= 0.0025 <=> |e| <= 0.0707.
        assert!(policy.in_terminal_region([0.07, 0.0, 0.0]));
        assert!(!policy.in_terminal_region([0.072, 0.0, 0.0]));
        assert!(policy.in_terminal_region([0.0, 0.0, 2.0 * std::f64::consts::PI]));
        assert!(!policy.in_terminal_region([f64::NAN, 0.0, 0.0]));
    }

    #[test]
    fn a_floor_above_the_initial_horizon_is_read_as_initial_without_panicking() {
        // `next` does not validate; such a floor once panicked in `usize::clamp`.
        let policy = HorizonPolicy {
            floor: 25,
            ..shipped_policy()
        };
        let shrunk = policy.next(20, 20, &errors(1, 20), [0.0; 3]);
        assert_eq!((shrunk.horizon, shrunk.grew), (20, false));
        let grown = policy.next(10, 4, &errors(99, 10), [0.5, 0.0, 0.0]);
        assert_eq!((grown.horizon, grown.grew), (20, true));
        assert_eq!(policy.grown(3), 20);
    }

    #[test]
    fn validate_rejects_a_floor_above_the_initial_horizon() {
        let policy = HorizonPolicy {
            floor: 25,
            ..shipped_policy()
        };
        assert!(matches!(
            policy.validate(),
            Err(TriggerError::Core(CoreError::InvalidParameter {
                name: "floor",
                ..
            }))
        ));
    }
}
