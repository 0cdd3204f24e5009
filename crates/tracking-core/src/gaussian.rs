//! The Gaussian tail the noise statistics need: the complementary error function, shared by the
//! trigger's chi-square survival and the RBF observer's dead-zone spread.

/// The complementary error function, `erfc(x) = 2/sqrt(pi) int_x^inf e^(-t^2) dt`, by the
/// Chebyshev fit of W. J. Cody's form (fractional error below 1.2e-7 everywhere).
///
/// ```
/// use tracking_core::erfc;
/// assert!((erfc(0.0) - 1.0).abs() < 1e-7);
/// ```
pub fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let polynomial = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let value = t * polynomial.exp();
    if x >= 0.0 { value } else { 2.0 - value }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erfc_matches_published_values_and_its_reflection() {
        // Abramowitz and Stegun, Table 7.1: erfc(1) = 0.157299207050285, erfc(0.5) =
        // 0.479500122186953, erfc(2) = 0.004677734981047; erfc(-x) = 2 - erfc(x).
        for (x, table) in [
            (0.0, 1.0),
            (0.5, 0.479_500_122_186_953),
            (1.0, 0.157_299_207_050_285_1),
            (2.0, 0.004_677_734_981_047_266),
        ] {
            assert!((erfc(x) - table).abs() <= 1.2e-7 * table, "erfc({x})");
            assert!(
                (erfc(-x) - (2.0 - table)).abs() <= 1.2e-7 * table,
                "erfc(-{x})"
            );
        }
    }
}
