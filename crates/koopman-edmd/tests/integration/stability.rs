//! The stability-constrained fit (`stability = "constrained"`) against closed forms and known
//! systems: a Jordan block kept, the Schur-vector projection of a diagonalisable `A`, the
//! refitted `B` of a scalar system, and `rho(A) <= 1` of the stored matrices of random
//! unstable fits.

use faer::Mat;
use koopman_edmd::{
    KoopmanModel, ModelSpec, STABILITY_SHIFTS, Stability, spectral_radius, stable_projection,
};
use proptest::prelude::*;
use tracking_core::LiftedModel;

use crate::common;
use common::{linear_runs, matrix};

fn constrained_state_spec() -> ModelSpec {
    common::output_spec(Stability::Constrained)
}

#[test]
fn a_jordan_block_at_one_is_kept_with_its_coupling() {
    // A double integrator (defective eigenvalue 1, coupling 0.2) in skewed coordinates, so
    // that least squares returns it only to round-off and its eigenvalues compute as
    // 1 +- 1e-8: the constrained fit must keep the chain (A within the shift of the truth).
    let s = matrix(&[&[1.0, 0.4], &[-0.3, 1.0]]);
    let jordan = matrix(&[&[1.0, 0.2], &[0.0, 1.0]]);
    let s_inverse = {
        use faer::linalg::solvers::DenseSolveCore;
        s.partial_piv_lu().inverse()
    };
    let a_true = &s * &jordan * &s_inverse;
    let b_true = &s * matrix(&[&[0.0], &[0.1]]);
    let data = linear_runs(&a_true, &b_true, 8, 40, 0.0, 3);
    let model = KoopmanModel::fit(&data, &constrained_state_spec()).expect("fit");
    let report = model
        .training()
        .stability
        .clone()
        .expect("constrained fit reports");
    assert!(STABILITY_SHIFTS.contains(&report.shift) || report.shift == 0.0);
    assert!(report.shift <= 1e-6, "{report:?}");
    assert!((model.a() - &a_true).norm_max() <= 1e-5, "{:?}", model.a());
    assert!((model.b() - &b_true).norm_max() <= 1e-5, "{:?}", model.b());
    // Still an integrator chain: (A - I)^2 ~ 0 while A - I is not.
    let offset = model.a() - Mat::<f64>::identity(2, 2);
    assert!((&offset * &offset).norm_max() <= 1e-5);
    assert!(offset.norm_max() > 0.1);
    assert!(spectral_radius(model.a()).expect("eigenvalues") <= 1.0);
}

#[test]
fn the_projection_of_a_diagonalisable_unstable_a_is_its_schur_vector_update() {
    // A = S diag(1.2, 0.5) S^-1. The unstable eigenvalue is moved in the Schur basis whose
    // first vector is its unit eigenvector q: the closed form is A - (1.2 - (1 - shift)) q q'.
    let s = matrix(&[&[1.0, 0.6], &[0.3, 1.0]]);
    let s_inverse = {
        use faer::linalg::solvers::DenseSolveCore;
        s.partial_piv_lu().inverse()
    };
    let a = &s * matrix(&[&[1.2, 0.0], &[0.0, 0.5]]) * &s_inverse;
    let (projected, shift, moved, partners) = stable_projection(a.as_ref(), 0).expect("projection");
    assert_eq!((moved, partners), (1, 0));
    let norm = (1.0f64 + 0.3 * 0.3).sqrt();
    let q = [1.0 / norm, 0.3 / norm];
    let step = 1.2 - (1.0 - shift);
    let expected = Mat::from_fn(2, 2, |i, j| a[(i, j)] - step * q[i] * q[j]);
    assert!((&projected - &expected).norm_max() < 1e-12);
    let values = projected.eigenvalues().expect("eigenvalues");
    let mut moduli: Vec<f64> = values.iter().map(|z| z.norm()).collect();
    moduli.sort_by(f64::total_cmp);
    assert!((moduli[0] - 0.5).abs() < 1e-12 && (moduli[1] - (1.0 - shift)).abs() < 1e-12);
    // With the stable eigenvalue as the split partner both are set to 1 - shift.
    let (both, shift, _, partners) = stable_projection(a.as_ref(), 1).expect("projection");
    assert_eq!(partners, 1);
    let values = both.eigenvalues().expect("eigenvalues");
    assert!(
        values
            .iter()
            .all(|z| (z.norm() - (1.0 - shift)).abs() < 1e-6)
    );
    // A stable matrix without partners is returned as it is.
    let (same, none, _, _) = stable_projection(expected.as_ref(), 0).expect("stable");
    assert_eq!(none, 0.0);
    assert!((&same - &expected).norm_max() < 1e-14);
}

#[test]
fn the_refitted_b_of_a_scalar_system_is_its_closed_form() {
    // x+ = 1.05 x + 0.5 u + noise: the constrained A is 1 - shift and B the least-squares fit
    // of x+ - A x on u, sum u (x+ - A x) / sum u^2 (no ridge).
    let (data, model, report) = common::fit_scalar_unstable(&constrained_state_spec());
    assert!(report.radius_before > 1.04);
    let a = model.a()[(0, 0)];
    assert_eq!(a, 1.0 - report.shift);
    assert_eq!(report.radius_after, a);
    let b = common::scalar_least_squares(&data, |x, u, next| (u, next - a * x));
    assert!((model.b()[(0, 0)] - b).abs() < 1e-10 * b.abs());
    let (mut residual, mut squares) = (0.0, 0.0);
    for run in &data.runs {
        for k in 0..run.inputs.len() {
            let e = run.outputs[k + 1][0] - a * run.outputs[k][0] - b * run.inputs[k][0];
            residual += e * e;
            squares += run.outputs[k + 1][0].powi(2);
        }
    }
    assert!((report.residual_after / (residual / squares).sqrt() - 1.0).abs() < 1e-6);
    assert!(report.residual_after > report.residual_before);
    assert_eq!(model.training().residual, report.residual_after);
}

#[test]
fn an_unknown_stability_option_is_refused_and_the_report_survives_the_file() {
    let error = ModelSpec::from_json(r#"{"observables": ["state"], "stability": "sometimes"}"#)
        .expect_err("unknown option");
    assert!(error.to_string().contains("sometimes"), "{error}");
    let data = linear_runs(&matrix(&[&[1.05]]), &matrix(&[&[0.5]]), 3, 60, 0.01, 6);
    let model = KoopmanModel::fit(&data, &constrained_state_spec()).expect("fit");
    let loaded = KoopmanModel::from_bytes(&model.to_bytes().expect("bytes")).expect("load");
    assert_eq!(loaded.training().stability, model.training().stability);
    assert_eq!(loaded.spec().stability, Stability::Constrained);
    let unconstrained = KoopmanModel::fit(
        &data,
        &ModelSpec {
            stability: Stability::Unconstrained,
            ..constrained_state_spec()
        },
    )
    .expect("fit");
    assert!(unconstrained.training().stability.is_none());
    assert!(unconstrained.training().spectral_radius > 1.0);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn random_unstable_fits_store_a_stable_a(seed in 0u64..10_000, growth in 1.01f64..1.4) {
        let data = common::random_unstable_runs(seed, growth)?;
        common::stored_fit_is_stable(&data, &constrained_state_spec())?;
    }
}
