//! The condensed prediction of eq. (32): `Y = F z + Theta U` over a horizon, from a lifted
//! model's `A`, `B`, `C` (bilinear terms frozen at a nominal input).

use crate::error::{MpcError, check_finite};
use faer::{Mat, MatRef};
use tracking_core::{CoreError, LiftedMatrices};

/// The stacked prediction matrices of eq. (32) for horizon `N`:
/// `Y = [y(k+1); ...; y(k+N)] = F z(k) + Theta U`, `U = [u'(k); ...; u'(k+N-1)]`, with
/// `F = [C A; C A^2; ...; C A^N]` (`n_out N x n_lift`) and `Theta` block lower triangular with
/// block `(i, j) = C A^(i-j) B` for `j <= i` (`n_out N x m N`).
///
/// The lifted state enters only through `F z`, so the QP built on `Theta` has `m N` variables
/// whatever `n_lift` is. Because `Theta` is block Toeplitz and lower triangular, the matrices for
/// a shorter horizon `N' < N` are the leading `n_out N'` rows (and `m N'` columns): one
/// `Prediction` at the longest horizon serves every horizon.
///
/// For a bilinear model `z+ = A z + B u' + sum_i u'_i N_i z` the bilinear terms are frozen at a
/// nominal input, `A_eff = A + sum_i u'_nom,i N_i`; the prediction is then exact only along
/// inputs equal to the nominal one, which is the usual first-order treatment of bilinear Koopman
/// models in MPC (the input-dependent part of the state matrix is not re-linearised per step).
#[derive(Debug, Clone)]
pub struct Prediction {
    horizon: usize,
    n_out: usize,
    n_in: usize,
    f: Mat<f64>,
    theta: Mat<f64>,
}

impl Prediction {
    /// Builds `F` and `Theta` for `horizon` steps from `A` (`n_lift x n_lift`), `B`
    /// (`n_lift x m`), `C` (`n_out x n_lift`) and bilinear matrices `N_i` (none, or one
    /// `n_lift x n_lift` per input) frozen at `nominal_input` (length `m`).
    ///
    /// # Errors
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) for inconsistent shapes, [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for NaN/inf
    /// entries, [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) for a horizon of 0.
    pub fn new(
        a: MatRef<'_, f64>,
        b: MatRef<'_, f64>,
        c: MatRef<'_, f64>,
        bilinear: &[Mat<f64>],
        nominal_input: &[f64],
        horizon: usize,
    ) -> Result<Self, MpcError> {
        if horizon == 0 {
            return Err(MpcError::Core(CoreError::InvalidParameter {
                name: "horizon",
                value: 0.0,
                reason: "must be at least 1",
            }));
        }
        let matrices = LiftedMatrices::new(a, b, c, bilinear)?;
        let n_lift = matrices.lifted_dim();
        let n_in = matrices.input_dim();
        let n_out = matrices.output_dim();
        if nominal_input.len() != n_in {
            return Err(MpcError::Core(CoreError::Dimension {
                what: "nominal model input",
                expected: n_in,
                got: nominal_input.len(),
            }));
        }
        check_finite("nominal model input", nominal_input)?;
        let mut a_eff = a.to_owned();
        for (term, &weight) in bilinear.iter().zip(nominal_input) {
            a_eff += weight * term;
        }

        // powers[k] = C A_eff^k, k = 0..=N.
        let mut powers = Vec::with_capacity(horizon + 1);
        powers.push(c.to_owned());
        for k in 0..horizon {
            let next = &powers[k] * &a_eff;
            powers.push(next);
        }
        let markov: Vec<Mat<f64>> = powers[..horizon].iter().map(|p| p * b).collect();
        let mut f = Mat::zeros(n_out * horizon, n_lift);
        let mut theta = Mat::zeros(n_out * horizon, n_in * horizon);
        for i in 0..horizon {
            f.as_mut()
                .submatrix_mut(i * n_out, 0, n_out, n_lift)
                .copy_from(&powers[i + 1]);
            for j in 0..=i {
                theta
                    .as_mut()
                    .submatrix_mut(i * n_out, j * n_in, n_out, n_in)
                    .copy_from(&markov[i - j]);
            }
        }
        Ok(Self {
            horizon,
            n_out,
            n_in,
            f,
            theta,
        })
    }

    /// The longest horizon this prediction covers.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// Output dimension `n_out`.
    pub fn output_dim(&self) -> usize {
        self.n_out
    }

    /// Model-input dimension `m`.
    pub fn input_dim(&self) -> usize {
        self.n_in
    }

    /// `F`, the map from `z(k)` to the free response (zero input), for horizon `horizon <= self.horizon()`, `n_out horizon x n_lift`.
    pub fn free_response(&self, horizon: usize) -> MatRef<'_, f64> {
        let rows = self.n_out * horizon.min(self.horizon);
        self.f.as_ref().subrows(0, rows)
    }

    /// `Theta` for horizon `horizon <= self.horizon()`, `n_out horizon x m horizon`.
    pub fn theta(&self, horizon: usize) -> MatRef<'_, f64> {
        let horizon = horizon.min(self.horizon);
        self.theta
            .as_ref()
            .submatrix(0, 0, self.n_out * horizon, self.n_in * horizon)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn theta_matches_simulated_impulse_responses() {
        // A double integrator with output = position and velocity; B with two inputs.
        let a = Mat::from_fn(2, 2, |i, j| [[1.0, 0.1], [0.0, 1.0]][i][j]);
        let b = Mat::from_fn(2, 2, |i, j| [[0.005, 0.0], [0.1, 0.02]][i][j]);
        let c = Mat::<f64>::identity(2, 2);
        let horizon = 4;
        let prediction = Prediction::new(
            a.as_ref(),
            b.as_ref(),
            c.as_ref(),
            &[],
            &[0.0, 0.0],
            horizon,
        )
        .expect("valid model");
        // Column (j, input) of Theta is the response to a unit pulse of that input at step j.
        for j in 0..horizon {
            for input in 0..2 {
                let mut state = [0.0, 0.0];
                for i in 0..horizon {
                    let u = if i == j {
                        [(input == 0) as u8 as f64, (input == 1) as u8 as f64]
                    } else {
                        [0.0, 0.0]
                    };
                    state = [
                        state[0] + 0.1 * state[1] + 0.005 * u[0],
                        state[1] + 0.1 * u[0] + 0.02 * u[1],
                    ];
                    for out in 0..2 {
                        let entry = prediction.theta(horizon)[(i * 2 + out, j * 2 + input)];
                        assert!((entry - state[out]).abs() < 1e-14);
                    }
                }
            }
        }
        // Leading block of a longer horizon equals the shorter one.
        assert_eq!(prediction.theta(2).nrows(), 4);
        assert!((prediction.free_response(4)[(6, 1)] - 0.4).abs() < 1e-14);
    }

    #[test]
    fn bilinear_terms_are_frozen_at_the_nominal_input() {
        let a = Mat::<f64>::identity(1, 1);
        let b = Mat::from_fn(1, 1, |_, _| 1.0);
        let c = Mat::<f64>::identity(1, 1);
        let n = [Mat::from_fn(1, 1, |_, _| 0.1)];
        let prediction =
            Prediction::new(a.as_ref(), b.as_ref(), c.as_ref(), &n, &[2.0], 2).expect("valid");
        // A_eff = 1 + 2 * 0.1 = 1.2.
        assert!((prediction.free_response(2)[(1, 0)] - 1.44).abs() < 1e-14);
        let wrong = Prediction::new(a.as_ref(), b.as_ref(), c.as_ref(), &n, &[2.0, 1.0], 2);
        assert!(matches!(
            wrong,
            Err(MpcError::Core(CoreError::Dimension { .. }))
        ));
    }
}
