//! The one integration routine of the crate: fixed-step fourth-order Runge-Kutta with the input
//! held over each step, on fixed-capacity state vectors (no allocation per step or sub-step).

use crate::error::VehicleError;
use std::ops::{Deref, DerefMut};

/// Largest state length of any vehicle model; the integrator's scratch vectors have this
/// capacity, so a step never allocates.
pub const MAX_STATE_DIM: usize = 12;

/// A model state: up to [`MAX_STATE_DIM`] entries, in the model's own order
/// (`VehicleModel::state_names`). Dereferences to the slice of its entries.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    values: [f64; MAX_STATE_DIM],
    len: usize,
}

impl State {
    /// `len` zeros.
    ///
    /// # Errors
    /// [`VehicleError::StateTooLong`] when `len` exceeds [`MAX_STATE_DIM`].
    pub fn zeros(len: usize) -> Result<Self, VehicleError> {
        if len > MAX_STATE_DIM {
            return Err(VehicleError::StateTooLong {
                len,
                max: MAX_STATE_DIM,
            });
        }
        Ok(Self {
            values: [0.0; MAX_STATE_DIM],
            len,
        })
    }

    /// A copy of `values`.
    ///
    /// # Errors
    /// [`VehicleError::StateTooLong`] when there are more than [`MAX_STATE_DIM`] values.
    pub fn from_slice(values: &[f64]) -> Result<Self, VehicleError> {
        let mut state = Self::zeros(values.len())?;
        state.copy_from_slice(values);
        Ok(state)
    }
}

impl Deref for State {
    type Target = [f64];
    fn deref(&self) -> &[f64] {
        &self.values[..self.len]
    }
}

impl DerefMut for State {
    fn deref_mut(&mut self) -> &mut [f64] {
        &mut self.values[..self.len]
    }
}

/// One classical RK4 step of `x' = f(t, x)` from `(t, x)` over `h`, in place. `derivative(t, x,
/// rate)` writes `f(t, x)` into `rate` (same length as `x`).
///
/// # Errors
/// [`VehicleError::StateTooLong`] when `x` has more than [`MAX_STATE_DIM`] entries.
pub fn rk4_step(
    derivative: &impl Fn(f64, &[f64], &mut [f64]),
    t: f64,
    x: &mut [f64],
    h: f64,
) -> Result<(), VehicleError> {
    let n = x.len();
    if n > MAX_STATE_DIM {
        return Err(VehicleError::StateTooLong {
            len: n,
            max: MAX_STATE_DIM,
        });
    }
    let mut k1 = [0.0; MAX_STATE_DIM];
    let mut k2 = [0.0; MAX_STATE_DIM];
    let mut k3 = [0.0; MAX_STATE_DIM];
    let mut k4 = [0.0; MAX_STATE_DIM];
    let mut stage = [0.0; MAX_STATE_DIM];
    let (k1, k2, k3, k4, stage) = (
        &mut k1[..n],
        &mut k2[..n],
        &mut k3[..n],
        &mut k4[..n],
        &mut stage[..n],
    );
    let shift = |stage: &mut [f64], k: &[f64], scale: f64| {
        for i in 0..n {
            stage[i] = x[i] + scale * k[i];
        }
    };
    derivative(t, x, k1);
    shift(stage, k1, 0.5 * h);
    derivative(t + 0.5 * h, stage, k2);
    shift(stage, k2, 0.5 * h);
    derivative(t + 0.5 * h, stage, k3);
    shift(stage, k3, h);
    derivative(t + h, stage, k4);
    for i in 0..n {
        x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    Ok(())
}

/// Relative tolerance of the sub-step count: a step within this fraction of a whole number of
/// limits is cut into that number of sub-steps, not one more (`0.7 / 0.1` is
/// `6.999999999999999` in floating point).
pub const SUBSTEP_TOLERANCE: f64 = 1e-9;

/// The number of equal sub-steps of at most `limit` that cover `length`: the ceiling of
/// `length / limit` within [`SUBSTEP_TOLERANCE`], at least 1.
pub fn substep_count(length: f64, limit: f64) -> usize {
    let ratio = length / limit.max(1e-6);
    (ratio - ratio * SUBSTEP_TOLERANCE).ceil().max(1.0) as usize
}

/// Most RK4 sub-steps one held step may take, 10,000,000: at the models' sub-step limits
/// (milliseconds) that is hours of simulated time in one step, beyond any sample time; a
/// longer step (a `dt` of 1e299 s) would otherwise run for ever.
pub const MAX_SUBSTEPS: f64 = 1e7;

/// Integrates `x' = f(t, x)` in place from `t0` over `duration` with equal RK4 sub-steps no
/// longer than `max_step(x)`. The sub-steps are counted once, from the whole step and the limit
/// at its start ([`substep_count`]); only where the limit falls below the current sub-step
/// (stiffer dynamics along the way) is the rest of the step counted again from there.
/// Returns the number of sub-steps taken.
///
/// # Errors
/// [`VehicleError::StateTooLong`] when `x` has more than [`MAX_STATE_DIM`] entries;
/// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) named
/// `"step duration"` when the step needs more than [`MAX_SUBSTEPS`] sub-steps.
pub fn integrate(
    derivative: &impl Fn(f64, &[f64], &mut [f64]),
    max_step: &impl Fn(&[f64]) -> f64,
    t0: f64,
    x: &mut [f64],
    duration: f64,
) -> Result<usize, VehicleError> {
    let first_limit = max_step(x);
    // Before the test for an empty step, which an infinite one passes (`inf <= inf`).
    let ratio = duration / first_limit.max(1e-6);
    if ratio.is_nan() || ratio > MAX_SUBSTEPS {
        return Err(VehicleError::Core(
            tracking_core::CoreError::InvalidParameter {
                name: "step duration",
                value: duration,
                reason: "needs more than 10000000 RK4 sub-steps (MAX_SUBSTEPS): use a shorter dt",
            },
        ));
    }
    if duration <= 1e-12 * duration.max(1.0) {
        return Ok(0);
    }
    let mut substeps = 0;
    // A segment is a run of equal sub-steps; sub-step times are `start + i h`, so they do
    // not depend on the rounding of a running sum.
    let mut start = 0.0;
    let mut pieces = substep_count(duration, first_limit);
    let mut h = duration / pieces as f64;
    let mut done = 0;
    while done < pieces {
        rk4_step(derivative, t0 + start + done as f64 * h, x, h)?;
        done += 1;
        substeps += 1;
        if done < pieces {
            let limit = max_step(x);
            if limit < h * (1.0 - SUBSTEP_TOLERANCE) {
                start += done as f64 * h;
                let remaining = duration - start;
                pieces = substep_count(remaining, limit);
                h = remaining / pieces as f64;
                done = 0;
            }
        }
    }
    Ok(substeps)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_step_of_too_many_sub_steps_is_refused() {
        let f = |_t: f64, _x: &[f64], rate: &mut [f64]| rate[0] = 1.0;
        for duration in [1e299, f64::INFINITY, 0.3 * (MAX_SUBSTEPS + 10.0)] {
            let mut x = [0.0];
            match integrate(&f, &|_| 0.3, 0.0, &mut x, duration) {
                Err(VehicleError::Core(tracking_core::CoreError::InvalidParameter {
                    name: "step duration",
                    ..
                })) => {}
                other => panic!("{duration}: {other:?}"),
            }
        }
        // At the cap it still integrates (x' = 1: x = t exactly).
        let mut x = [0.0];
        let steps = integrate(&f, &|_| 0.3, 0.0, &mut x, 0.3 * 1000.0).unwrap();
        assert_eq!(steps, 1000);
        assert!((x[0] - 300.0).abs() < 1e-9);
    }

    #[test]
    fn rk4_is_exact_for_cubic_in_time() {
        // x' = 3 t^2 has x(t) = t^3; RK4 integrates polynomials of degree <= 3 in t exactly.
        let f = |t: f64, _x: &[f64], rate: &mut [f64]| rate[0] = 3.0 * t * t;
        let mut x = [0.0];
        integrate(&f, &|_| 0.3, 0.0, &mut x, 2.0).unwrap();
        assert!((x[0] - 8.0).abs() < 1e-12);
    }

    #[test]
    fn exponential_decay_matches_closed_form() {
        let f = |_t: f64, x: &[f64], rate: &mut [f64]| rate[0] = -2.0 * x[0];
        let mut x = [1.0];
        integrate(&f, &|_| 0.01, 0.0, &mut x, 1.0).unwrap();
        assert!((x[0] - (-2.0f64).exp()).abs() < 1e-9);
    }

    #[test]
    fn too_long_a_state_is_a_typed_error() {
        let f = |_t: f64, _x: &[f64], _rate: &mut [f64]| {};
        let mut x = [0.0; MAX_STATE_DIM + 1];
        assert_eq!(
            integrate(&f, &|_| 0.01, 0.0, &mut x, 0.1),
            Err(VehicleError::StateTooLong {
                len: MAX_STATE_DIM + 1,
                max: MAX_STATE_DIM
            })
        );
        assert!(matches!(
            State::zeros(MAX_STATE_DIM + 1),
            Err(VehicleError::StateTooLong { .. })
        ));
    }

    #[test]
    fn substeps_are_counted_once_from_the_whole_step() {
        // Constant limits: the count is ceil(duration / limit), not one more from rounding.
        let clock = |_t: f64, _x: &[f64], rate: &mut [f64]| rate[0] = 1.0;
        for (duration, limit, count) in [
            (0.1, 0.01, 10),
            (0.3, 0.1, 3),
            (0.7, 0.1, 7),
            (0.25, 0.1, 3),
            (1.0, 0.3, 4),
            (0.02, 0.01, 2),
            (0.1, 0.2, 1),
        ] {
            let mut x = [0.0];
            let taken = integrate(&clock, &|_| limit, 0.0, &mut x, duration).unwrap();
            assert_eq!(taken, count, "{duration} s at most {limit} s");
            assert!((x[0] - duration).abs() < 1e-12);
            assert_eq!(substep_count(duration, limit), count);
        }
        // A limit that halves once the clock passes 0.25: three sub-steps of 0.1, then the
        // remaining 0.7 in 0.7 / 0.05 = 14.
        let mut x = [0.0];
        let shrinking = |x: &[f64]| if x[0] < 0.25 { 0.1 } else { 0.05 };
        let taken = integrate(&clock, &shrinking, 0.0, &mut x, 1.0).unwrap();
        assert_eq!(taken, 3 + 14);
        assert!((x[0] - 1.0).abs() < 1e-12);
        // Nothing to integrate over a zero step.
        assert_eq!(integrate(&clock, &|_| 0.1, 0.0, &mut x, 0.0).unwrap(), 0);
    }
}
