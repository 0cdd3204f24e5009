//! Error type of the shared crate, and the boxed error used at trait boundaries.

/// The error returned through the shared traits. Each crate keeps its own typed error enum;
/// at a trait boundary it is boxed so that the traits stay object safe. Callers that need the
/// variant can `downcast_ref` to the implementing crate's error type.
pub type DynError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Errors raised by the helpers of this crate.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CoreError {
    /// A vector had the wrong length.
    #[error("{what}: expected length {expected}, got {got}")]
    Dimension {
        /// What was being checked.
        what: &'static str,
        /// The length required.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// A value was NaN or infinite.
    #[error("{what}: non-finite value {value} at index {index}")]
    NonFinite {
        /// What was being checked.
        what: &'static str,
        /// Position of the offending value.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// A parameter is outside its valid range.
    #[error("invalid parameter {name} = {}: {reason}", ReadableNumber(*.value))]
    InvalidParameter {
        /// Parameter name.
        name: &'static str,
        /// Offending value.
        value: f64,
        /// Why it is invalid.
        reason: &'static str,
    },
    /// A data set or run does not have enough samples.
    #[error("{what}: {reason}")]
    InvalidData {
        /// What was being checked.
        what: &'static str,
        /// Why it is invalid.
        reason: String,
    },
}

/// A number as a message shows it: plainly when it reads so, in scientific notation when it
/// is very large or very small (a given `1e308` would otherwise fill the line with 309 digits).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReadableNumber(pub f64);

impl std::fmt::Display for ReadableNumber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let magnitude = self.0.abs();
        if self.0 == 0.0 || !self.0.is_finite() || (1e-4..1e7).contains(&magnitude) {
            write!(f, "{}", self.0)
        } else {
            write!(f, "{:e}", self.0)
        }
    }
}

/// Checks that a length `got` is the `expected` one.
///
/// # Errors
/// [`CoreError::Dimension`] naming `what`.
#[inline]
pub fn check_len(what: &'static str, expected: usize, got: usize) -> Result<(), CoreError> {
    if expected == got {
        Ok(())
    } else {
        Err(CoreError::Dimension {
            what,
            expected,
            got,
        })
    }
}

/// Checks that every value of `values` is finite.
///
/// # Errors
/// [`CoreError::NonFinite`] naming the first offending value.
// Inlined: the control step checks a few hundred short slices (window poses and inputs,
// reference samples), where a call per slice costs more than the test itself.
#[inline]
pub fn check_finite(what: &'static str, values: &[f64]) -> Result<(), CoreError> {
    // `0 * v` is 0 for a finite `v` and NaN otherwise, so one branch-free pass decides the
    // common case; the position is looked for only when something is not finite.
    let all_finite = values.iter().fold(0.0, |sum, v| sum + 0.0 * v) == 0.0;
    if all_finite {
        return Ok(());
    }
    first_non_finite(what, values)
}

/// The error of [`check_finite`] for the first non-finite value (none: `Ok`).
#[cold]
fn first_non_finite(what: &'static str, values: &[f64]) -> Result<(), CoreError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(CoreError::NonFinite {
            what,
            index,
            value: values[index],
        }),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_finite_names_the_first_non_finite_value() {
        assert!(check_finite("empty", &[]).is_ok());
        // Large, tiny and signed-zero values are finite.
        assert!(check_finite("finite", &[1e308, -1e308, -0.0, 5e-324, 0.25]).is_ok());
        for (values, index) in [
            (vec![0.0, 1.0, f64::NAN, f64::INFINITY], 2),
            (vec![f64::NEG_INFINITY], 0),
            (vec![1.0, 2.0, 3.0, f64::INFINITY], 3),
        ] {
            match check_finite("window", &values) {
                Err(CoreError::NonFinite {
                    what: "window",
                    index: got,
                    ..
                }) => assert_eq!(got, index),
                other => panic!("{values:?}: {other:?}"),
            }
        }
    }

    #[test]
    fn messages_show_huge_and_tiny_numbers_in_scientific_notation() {
        for (value, shown) in [
            (0.5, "0.5"),
            (-3.0, "-3"),
            (0.0, "0"),
            (1e-4, "0.0001"),
            (2.5e6, "2500000"),
            (1e308, "1e308"),
            (-1.5e-300, "-1.5e-300"),
            (f64::NAN, "NaN"),
            (f64::NEG_INFINITY, "-inf"),
        ] {
            assert_eq!(ReadableNumber(value).to_string(), shown);
        }
        let error = CoreError::InvalidParameter {
            name: "dt",
            value: 1e-300,
            reason: "must be positive",
        };
        assert_eq!(
            error.to_string(),
            "invalid parameter dt = 1e-300: must be positive"
        );
    }
}
