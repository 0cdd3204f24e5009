//! `input_rows = "exact"`: the constant's and the input delays' rows of `[A B]` set from the
//! lifting's definition, checked against the lifting itself (the next window's lift), against
//! the plain least squares (each fitted row is the same ridge regression, so without a
//! stability constraint the fitted rows agree with it), and `rho(A) <= 1` with the constraint
//! on the fitted block of an unstable system.

use faer::Mat;
use koopman_edmd::{InputRows, KoopmanModel, ModelSpec, Observable, Scaling, Stability};
use tracking_core::LiftedModel;

use crate::common;
use common::{linear_runs, matrix};

const DELAYS: usize = 3;

/// `[x, constant, u(k-1), u(k-2), u(k-3)]` of a scalar system with one input.
fn spec(input_rows: InputRows, stability: Stability, scaling: Scaling) -> ModelSpec {
    ModelSpec {
        scaling,
        stability,
        input_rows,
        ridge: 1e-6,
        ..ModelSpec::with_observables(vec![
            Observable::Output,
            Observable::Constant,
            Observable::InputDelays {
                components: vec![0],
                delays: DELAYS,
            },
        ])
    }
}

#[test]
fn the_exact_rows_step_the_lift_of_one_window_to_the_lift_of_the_next() {
    // x+ = 0.9 x + 0.5 u: a stable system, so no constraint is involved; the scaling makes
    // the rows' coefficients the ratios of the coordinates' scales.
    let data = linear_runs(&matrix(&[&[0.9]]), &matrix(&[&[0.5]]), 4, 60, 0.01, 3);
    let model = KoopmanModel::fit(
        &data,
        &spec(InputRows::Exact, Stability::Unconstrained, Scaling::Range),
    )
    .expect("fit");
    assert_eq!(model.training().exact_rows, 1 + DELAYS);
    let (a, b) = (model.a(), model.b());
    let run = &data.runs[1];
    for k in DELAYS..run.inputs.len() - 1 {
        let lift = |k: usize| {
            model
                .lifting()
                .lift(&run.outputs[..=k], &run.inputs[..k], None)
                .expect("lift")
                .0
        };
        let (now, next) = (lift(k), lift(k + 1));
        // The constant and the delays (coordinates 1 to 1 + DELAYS) of A z + B u(k).
        for i in 1..=DELAYS + 1 {
            let predicted: f64 = (0..now.len()).map(|j| a[(i, j)] * now[j]).sum::<f64>()
                + b[(i, 0)] * run.inputs[k][0];
            assert!(
                (predicted - next[i]).abs() <= 1e-12 * next[i].abs().max(1.0),
                "step {k}, coordinate {i}: {predicted} against {}",
                next[i]
            );
        }
    }
}

#[test]
fn without_a_constraint_the_fitted_rows_are_the_plain_least_squares_rows() {
    let data = linear_runs(&matrix(&[&[0.95]]), &matrix(&[&[0.5]]), 4, 80, 0.02, 7);
    let fit = |rows| {
        KoopmanModel::fit(&data, &spec(rows, Stability::Unconstrained, Scaling::None)).expect("fit")
    };
    let (exact, fitted) = (fit(InputRows::Exact), fit(InputRows::Fitted));
    // Row 0 (x) is fitted in both: the same ridge regression on the same regressors.
    for j in 0..exact.a().ncols() {
        assert!(
            (exact.a()[(0, j)] - fitted.a()[(0, j)]).abs() < 1e-10,
            "A[0, {j}]"
        );
    }
    assert!((exact.b()[(0, 0)] - fitted.b()[(0, 0)]).abs() < 1e-10);
    // Rows 1 to 4 are the shift: the constant to itself, u(k) into the first delay, each
    // delay into the next, unscaled.
    let mut shift = Mat::<f64>::zeros(1 + DELAYS + 1, 1 + DELAYS + 1);
    shift[(1, 1)] = 1.0;
    for i in 3..=1 + DELAYS {
        shift[(i, i - 1)] = 1.0;
    }
    for i in 1..=1 + DELAYS {
        for j in 0..=1 + DELAYS {
            assert_eq!(exact.a()[(i, j)], shift[(i, j)], "A[{i}, {j}]");
        }
        let input = if i == 2 { 1.0 } else { 0.0 };
        assert_eq!(exact.b()[(i, 0)], input, "B[{i}, 0]");
    }
    // The exact rows reproduce their targets, so the residual is no larger than the fitted
    // rows' (whose ridge leaves a little on them).
    assert!(exact.training().residual <= fitted.training().residual * (1.0 + 1e-9));
}

#[test]
fn an_unstable_system_gets_a_stable_fitted_block_and_the_exact_rows_kept() {
    // x+ = 1.05 x + 0.5 u: the fitted block is the scalar x, moved onto the disc.
    let data = linear_runs(&matrix(&[&[1.05]]), &matrix(&[&[0.5]]), 3, 100, 0.01, 5);
    let model = KoopmanModel::fit(
        &data,
        &spec(
            InputRows::Exact,
            Stability::ConstrainedLeastSquaresOptimum,
            Scaling::None,
        ),
    )
    .expect("fit");
    let a = model.a();
    assert!(a[(0, 0)] <= 1.0 && a[(0, 0)] > 0.99, "a = {}", a[(0, 0)]);
    // rho(A) is the larger of the blocks' radii: the fitted scalar's |a| < 1 and the
    // constant's 1, exactly (computed from the whole matrix it could round past 1).
    assert_eq!(model.training().spectral_radius, 1.0);
    assert_eq!(a[(1, 1)], 1.0);
    assert_eq!(model.b()[(2, 0)], 1.0);
    let report = model.training().stability.as_ref().expect("constrained");
    assert!(report.radius_before > 1.04, "{report:?}");
    assert!(report.residual_after >= report.residual_before);
}

#[test]
fn a_spec_without_the_key_fits_every_row_and_an_unknown_value_is_refused() {
    let spec = ModelSpec::from_json(r#"{"observables": ["state", "constant"]}"#).expect("spec");
    assert_eq!(spec.input_rows, InputRows::Fitted);
    let exact =
        ModelSpec::from_json(r#"{"observables": ["state"], "input_rows": "exact"}"#).expect("spec");
    assert_eq!(exact.input_rows, InputRows::Exact);
    let error = ModelSpec::from_json(r#"{"observables": ["state"], "input_rows": "guessed"}"#)
        .expect_err("unknown value");
    assert!(error.to_string().contains("guessed"), "{error}");
}
