//! Rate limits on the commands ahead of the model: the model's inputs are the commands as
//! rate-limited actuators can follow them, not the commands as sent.
//!
//! A steering servo that turns at most 0.4 rad/s makes a step of the command into a ramp. A
//! model linear in the command learns, from data full of large steps, an average response that
//! is too slow for small steps and too fast for large ones. Passing the commands through the
//! actuator's rate limit (a number from its data sheet, which whoever sets an MPC's rate bounds
//! needs anyway) removes that nonlinearity from what the model has to learn; the rest of the
//! actuator (its lag) is still learned from the data.

use crate::error::{KoopmanError, invalid};
use serde::{Deserialize, Serialize};

/// The rate limit of one command component: `|u_l(k) - u_l(k-1)| <= rate dt`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputRateLimit {
    /// Index of the physical command component (`1` for the steering of `(v, delta)`).
    pub input: usize,
    /// Largest rate, command units per second (rad/s for a steering angle).
    pub rate: f64,
}

/// Checks each limit on its own: a positive, finite rate, each component at most once.
pub(crate) fn validate(limits: &[InputRateLimit]) -> Result<(), KoopmanError> {
    for (index, limit) in limits.iter().enumerate() {
        if !(limit.rate.is_finite() && limit.rate > 0.0) {
            return Err(invalid(
                format!("input_rate_limits[{index}].rate"),
                format!("{} must be positive and finite", limit.rate),
            ));
        }
        if limits[..index]
            .iter()
            .any(|other| other.input == limit.input)
        {
            return Err(invalid(
                format!("input_rate_limits[{index}].input"),
                format!("input {} is limited twice", limit.input),
            ));
        }
    }
    Ok(())
}

/// Checks the limited components against the command dimension of the data.
pub(crate) fn check_inputs(
    limits: &[InputRateLimit],
    input_dim: usize,
) -> Result<(), KoopmanError> {
    match limits.iter().position(|limit| limit.input >= input_dim) {
        Some(index) => Err(invalid(
            format!("input_rate_limits[{index}].input"),
            format!(
                "{} is not a command component (the data have {input_dim})",
                limits[index].input
            ),
        )),
        None => Ok(()),
    }
}

/// [`limit_commands`] into `out`, reusing its vectors (no allocation once they have grown to
/// the commands' size).
pub(crate) fn limit_commands_into(
    limits: &[InputRateLimit],
    dt: f64,
    commands: &[Vec<f64>],
    out: &mut Vec<Vec<f64>>,
) {
    out.resize_with(commands.len(), Vec::new);
    for (index, command) in commands.iter().enumerate() {
        let (before, rest) = out.split_at_mut(index);
        let next = &mut rest[0];
        next.clear();
        next.extend_from_slice(command);
        if let Some(before) = before.last() {
            limit_step(limits, dt, before, next);
        }
    }
}

/// Rate-limits `commands` sampled every `dt` seconds.
///
/// The limiter starts from `start` (the last limited command before the sequence), or, without
/// one, from the first command itself: an unknown actuator state is taken as settled. Components
/// without a limit pass through unchanged; so does everything when `limits` is empty.
pub(crate) fn limit_commands(
    limits: &[InputRateLimit],
    dt: f64,
    start: Option<&[f64]>,
    commands: &[Vec<f64>],
) -> Vec<Vec<f64>> {
    if limits.is_empty() {
        return commands.to_vec();
    }
    let mut previous: Option<Vec<f64>> = start.map(<[f64]>::to_vec);
    let mut limited = Vec::with_capacity(commands.len());
    for command in commands {
        let mut next = command.clone();
        if let Some(before) = &previous {
            limit_step(limits, dt, before, &mut next);
        }
        previous = Some(next.clone());
        limited.push(next);
    }
    limited
}

/// Moves each limited component of `next` to within `rate dt` of its value in `before`, the
/// command one step earlier (a component either lacks is left as it is).
fn limit_step(limits: &[InputRateLimit], dt: f64, before: &[f64], next: &mut [f64]) {
    for limit in limits {
        let (Some(value), Some(&last)) = (next.get_mut(limit.input), before.get(limit.input))
        else {
            continue;
        };
        let step = limit.rate * dt;
        *value = last + (*value - last).clamp(-step, step);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const STEERING: [InputRateLimit; 1] = [InputRateLimit {
        input: 1,
        rate: 0.4,
    }];

    #[test]
    fn a_step_becomes_a_ramp_of_the_given_rate() {
        // 0.1 rad at 0.4 rad/s and 0.05 s per step: 0.02 rad per step, reached after 5 steps.
        let mut commands = vec![vec![5.0, 0.0]];
        commands.extend(std::iter::repeat_n(vec![5.0, 0.1], 7));
        let limited = limit_commands(&STEERING, 0.05, None, &commands);
        let steering: Vec<f64> = limited.iter().map(|u| u[1]).collect();
        let expected = [0.0, 0.02, 0.04, 0.06, 0.08, 0.1, 0.1, 0.1];
        for (got, want) in steering.iter().zip(expected) {
            assert!((got - want).abs() < 1e-15, "{steering:?}");
        }
        assert!(limited.iter().all(|u| u[0] == 5.0));
    }

    #[test]
    fn the_limiter_continues_from_the_given_start() {
        let limited = limit_commands(&STEERING, 0.1, Some(&[5.0, 0.3]), &[vec![5.0, -0.3]]);
        assert!((limited[0][1] - 0.26).abs() < 1e-15);
        let unlimited = limit_commands(&[], 0.1, Some(&[5.0, 0.3]), &[vec![5.0, -0.3]]);
        assert_eq!(unlimited, vec![vec![5.0, -0.3]]);
    }

    #[test]
    fn bad_limits_are_named() {
        let negative = [InputRateLimit {
            input: 1,
            rate: -1.0,
        }];
        assert!(matches!(
            validate(&negative),
            Err(KoopmanError::InvalidSetting { name, .. }) if name == "input_rate_limits[0].rate"
        ));
        let twice = [STEERING[0], STEERING[0]];
        assert!(validate(&twice).is_err());
        assert!(matches!(
            check_inputs(&STEERING, 1),
            Err(KoopmanError::InvalidSetting { name, .. }) if name == "input_rate_limits[0].input"
        ));
        assert!(check_inputs(&STEERING, 2).is_ok());
    }
}
