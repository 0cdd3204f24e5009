//! Disturbance estimation accuracy, the paper's "estimation accuracy" of Section 5.2.

use crate::error::{ObserverError, check_finite};
use tracking_core::CoreError;

/// `1 - ||d - d_hat|| / ||d||` over the stacked sequence (Frobenius norms over every step and
/// channel): 1 for a perfect estimate, 0 for the zero estimate, negative when the estimate is
/// worse than none. The caller passes the part to score (the paper's figures settle within
/// about 2 s, so the runner passes the steps after 2 s).
///
/// # Errors
/// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) when the sequences differ in length;
/// [`CoreError::InvalidData`](tracking_core::CoreError::InvalidData) when they are empty or the truth is identically zero;
/// [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for a non-finite value.
pub fn observer_accuracy(truth: &[[f64; 3]], estimate: &[[f64; 3]]) -> Result<f64, ObserverError> {
    if truth.len() != estimate.len() {
        return Err(ObserverError::Core(CoreError::Dimension {
            what: "disturbance estimate sequence",
            expected: truth.len(),
            got: estimate.len(),
        }));
    }
    if truth.is_empty() {
        return Err(ObserverError::Core(CoreError::InvalidData {
            what: "observer accuracy",
            reason: "empty sequences".to_owned(),
        }));
    }
    let mut error_squared = 0.0;
    let mut truth_squared = 0.0;
    for (d, d_hat) in truth.iter().zip(estimate) {
        check_finite("true disturbance", d)?;
        check_finite("disturbance estimate", d_hat)?;
        for j in 0..3 {
            error_squared += (d[j] - d_hat[j]).powi(2);
            truth_squared += d[j] * d[j];
        }
    }
    if truth_squared == 0.0 {
        return Err(ObserverError::Core(CoreError::InvalidData {
            what: "observer accuracy",
            reason: format!(
                "the true disturbance is zero over all {} steps",
                truth.len()
            ),
        }));
    }
    Ok(1.0 - (error_squared / truth_squared).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    #[test]
    fn accuracy_of_known_sequences() {
        let truth = [[3.0, 0.0, 0.0], [0.0, 4.0, 0.0]];
        assert_abs_diff_eq!(
            observer_accuracy(&truth, &truth).unwrap(),
            1.0,
            epsilon = 0.0
        );
        let zero = [[0.0; 3]; 2];
        assert_abs_diff_eq!(
            observer_accuracy(&truth, &zero).unwrap(),
            0.0,
            epsilon = 1e-15
        );
        // Error norm 1 against truth norm 5.
        let off = [[3.0, 0.0, 1.0], [0.0, 4.0, 0.0]];
        assert_abs_diff_eq!(
            observer_accuracy(&truth, &off).unwrap(),
            0.8,
            epsilon = 1e-15
        );
    }

    #[test]
    fn bad_sequences_are_typed_errors() {
        let truth = [[1.0, 0.0, 0.0]];
        assert!(matches!(
            observer_accuracy(&truth, &[]),
            Err(ObserverError::Core(CoreError::Dimension { .. }))
        ));
        assert!(matches!(
            observer_accuracy(&[], &[]),
            Err(ObserverError::Core(CoreError::InvalidData { .. }))
        ));
        assert!(matches!(
            observer_accuracy(&[[0.0; 3]], &[[1.0, 0.0, 0.0]]),
            Err(ObserverError::Core(CoreError::InvalidData { .. }))
        ));
        assert!(matches!(
            observer_accuracy(&truth, &[[f64::NAN, 0.0, 0.0]]),
            Err(ObserverError::Core(CoreError::NonFinite { .. }))
        ));
    }
}
