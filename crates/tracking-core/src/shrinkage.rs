//! Firm thresholding of an estimate against a floor: what the disturbance estimators apply when
//! an estimate must stand out of the model's own error before it is used.

/// Firm thresholding (Gao and Bruce, 1997) of `value` at `floor`: 0 up to `floor`, the value
/// itself from `2 floor` on, and the line between, `sign(v) 2 (|v| - floor)`.
///
/// Continuous, so an estimate applied through it does not step as it crosses the floor (a
/// hard cut's would), and unbiased beyond `2 floor` (soft thresholding,
/// `sign(v) max(|v| - floor, 0)`, leaves a persistent value short by `floor`). A floor of 0
/// returns every value as it is.
///
/// ```
/// use tracking_core::firm_threshold;
/// assert_eq!(firm_threshold(0.5, 1.0), 0.0);
/// assert_eq!(firm_threshold(-1.5, 1.0), -1.0);
/// assert_eq!(firm_threshold(3.0, 1.0), 3.0);
/// ```
pub fn firm_threshold(value: f64, floor: f64) -> f64 {
    let size = value.abs();
    if size >= 2.0 * floor {
        value
    } else {
        value.signum() * 2.0 * (size - floor).max(0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_then_a_ramp_then_the_identity() {
        for (value, expected) in [
            (0.5, 0.0),
            (-1.0, 0.0),
            (1.25, 0.5),
            (-1.5, -1.0),
            (2.0, 2.0),
            (-3.0, -3.0),
        ] {
            assert_eq!(firm_threshold(value, 1.0), expected, "{value}");
        }
        // No floor: every estimate as it is.
        assert_eq!(firm_threshold(1e-9, 0.0), 1e-9);
        assert_eq!(firm_threshold(-1e-9, 0.0), -1e-9);
    }
}
