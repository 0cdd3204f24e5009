//! The constrained least squares continued past the first stable iterate
//! (`stability = "constrained_least_squares_optimum"`, `constrained_optimum`) against closed
//! forms: the nearest stable matrix of a non-normal 2 x 2 (the smallest singular triple of
//! `A0 - (1 - margin) I`, where constraint generation's first stable iterate is far from it),
//! the scalar system's optimum (`a` on the bound, `b` refitted, or kept with the keep-inputs
//! option), and `rho(A) <= 1` of the stored matrices of random unstable fits, never with a
//! larger one-step residual than constraint generation's (the clusters option
//! `constrained_optimum_clusters`: than the optimum's).

use faer::Mat;
use koopman_edmd::{
    CONSTRAINED_LS_MARGIN, KoopmanModel, Stability, constrained_optimum,
    constrained_optimum_clusters, constraint_generation, spectral_radius,
};
use proptest::prelude::*;
use tracking_core::LiftedModel;

use crate::common;
use common::{matrix, output_spec};

/// The smallest singular value of a complex 2 x 2 `[[a, b], [c, d]]` from its Frobenius norm
/// and determinant: `sigma_min^2 = (F - sqrt(F^2 - 4 |det|^2)) / 2`.
fn smallest_singular_value(entries: [(f64, f64); 4]) -> f64 {
    let [a, b, c, d] = entries;
    let frobenius: f64 = entries.iter().map(|(re, im)| re * re + im * im).sum();
    let det = (
        a.0 * d.0 - a.1 * d.1 - (b.0 * c.0 - b.1 * c.1),
        a.0 * d.1 + a.1 * d.0 - (b.0 * c.1 + b.1 * c.0),
    );
    let det2 = det.0 * det.0 + det.1 * det.1;
    (0.5 * (frobenius - (frobenius * frobenius - 4.0 * det2).max(0.0).sqrt())).sqrt()
}

#[test]
fn a_non_normal_2x2_gets_its_nearest_stable_matrix() {
    // min ||A - A0||_F^2 over rho(A) <= 1 - margin (H = I, no inputs: K = A', V = A0'). Any
    // A = A0 + E with an eigenvalue z has A0 - z I + E singular, so ||E||_F >= sigma_min(A0 -
    // z I); on the circle |z| = 1 - margin that bound is smallest at z = 1 - margin (checked
    // on a grid below), where the real rank-one E = -sigma u v' of the smallest singular triple
    // attains it with the other eigenvalue inside: the optimum in closed form.
    let margin = CONSTRAINED_LS_MARGIN;
    let a0 = matrix(&[&[1.05, 0.6], &[0.0, 0.5]]);
    let bound = 1.0 - margin;
    let m = [
        a0[(0, 0)] - bound,
        a0[(0, 1)],
        a0[(1, 0)],
        a0[(1, 1)] - bound,
    ];
    // M'M = [[s11, s12], [s12, s22]], its smaller eigenvalue sigma^2 and eigenvector v.
    let s11 = m[0] * m[0] + m[2] * m[2];
    let s12 = m[0] * m[1] + m[2] * m[3];
    let s22 = m[1] * m[1] + m[3] * m[3];
    let trace = s11 + s22;
    let det = s11 * s22 - s12 * s12;
    let sigma2 = 0.5 * (trace - (trace * trace - 4.0 * det).sqrt());
    let sigma = sigma2.sqrt();
    let (v0, v1) = (s12, sigma2 - s11);
    let norm = (v0 * v0 + v1 * v1).sqrt();
    let (v0, v1) = (v0 / norm, v1 / norm);
    let (u0, u1) = (
        (m[0] * v0 + m[1] * v1) / sigma,
        (m[2] * v0 + m[3] * v1) / sigma,
    );
    let nearest = Mat::from_fn(2, 2, |i, j| a0[(i, j)] - sigma * [u0, u1][i] * [v0, v1][j]);
    for step in 1..=720 {
        let angle = std::f64::consts::PI * f64::from(step) / 720.0;
        let z = (bound * angle.cos(), bound * angle.sin());
        let shifted = [
            (a0[(0, 0)] - z.0, -z.1),
            (a0[(0, 1)], 0.0),
            (a0[(1, 0)], 0.0),
            (a0[(1, 1)] - z.0, -z.1),
        ];
        assert!(smallest_singular_value(shifted) > sigma, "angle {angle}");
    }
    let eigenvalues = spectral_radius(nearest.as_ref()).expect("eigenvalues");
    assert!((eigenvalues - bound).abs() < 1e-12, "{eigenvalues}");

    let h = Mat::<f64>::identity(2, 2);
    let v = a0.transpose().to_owned();
    for solver in [constrained_optimum, constrained_optimum_clusters] {
        let (k, constraints, steps) = solver(h.as_ref(), v.as_ref(), margin).expect("optimum");
        let a = k.transpose().to_owned();
        assert!(constraints >= 1, "{constraints} {steps}");
        assert!(
            (&a - &nearest).norm_max() < 1e-7,
            "{a:?} against {nearest:?}"
        );
        assert!(spectral_radius(a.as_ref()).expect("eigenvalues") <= 1.0 - 0.5 * margin);
    }
    // Constraint generation alone stops far from it: this case tells the solvers apart.
    let (first, _) = constraint_generation(h.as_ref(), v.as_ref(), margin).expect("cuts");
    let first_distance = (first.transpose() - &a0).norm_l2();
    assert!(first_distance > 1.5 * sigma, "{first_distance} {sigma}");
}

#[test]
fn a_scalar_unstable_system_gets_a_on_the_bound_by_every_optimum_option() {
    // x+ = 1.05 x + 0.5 u + noise. The objective is convex in (a, b) with its minimum at
    // a > 1, so the optimum over a <= 1 - margin has a on the bound and b = sum u (x+ - a x) /
    // sum u^2; with b kept at the least-squares b0, a on the bound and b = b0.
    let data = common::scalar_unstable_runs();
    let free = KoopmanModel::fit(&data, &output_spec(Stability::Unconstrained)).expect("fit");
    for stability in [
        Stability::ConstrainedLeastSquaresOptimum,
        Stability::ConstrainedLeastSquaresOptimumKeepInputs,
        Stability::ConstrainedLeastSquaresOptimumClusters,
    ] {
        let model = KoopmanModel::fit(&data, &output_spec(stability)).expect("fit");
        let a = model.a()[(0, 0)];
        assert!(common::refined_scalar_a().contains(&a), "{stability:?} {a}");
        let b = if stability != Stability::ConstrainedLeastSquaresOptimumKeepInputs {
            common::scalar_least_squares(&data, |x, u, next| (u, next - a * x))
        } else {
            free.b()[(0, 0)]
        };
        assert!(
            (model.b()[(0, 0)] - b).abs() < 1e-9 * b.abs(),
            "{stability:?} {} {b}",
            model.b()[(0, 0)]
        );
        let report = model.training().stability.clone().expect("report");
        assert!(report.radius_before > 1.04 && report.residual_after > report.residual_before);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn random_unstable_fits_store_a_stable_a_no_worse_than_the_option_they_continue(
        seed in 0u64..10_000,
        growth in 1.01f64..1.4,
    ) {
        let data = common::random_unstable_runs(seed, growth)?;
        let free = KoopmanModel::fit(&data, &output_spec(Stability::Unconstrained)).expect("fit");
        // The clusters option is checked against the optimum it continues, which it must
        // never be worse than.
        for (optimum, first_stable) in [
            (Stability::ConstrainedLeastSquaresOptimum, Stability::ConstrainedLeastSquares),
            (
                Stability::ConstrainedLeastSquaresOptimumKeepInputs,
                Stability::ConstrainedLeastSquaresKeepInputs,
            ),
            (
                Stability::ConstrainedLeastSquaresOptimumClusters,
                Stability::ConstrainedLeastSquaresOptimum,
            ),
        ] {
            let model = KoopmanModel::fit(&data, &output_spec(optimum)).expect("fit");
            let stored =
                KoopmanModel::from_bytes(&model.to_bytes().expect("bytes")).expect("load");
            let rho = spectral_radius(stored.a()).expect("eigenvalues");
            prop_assert!(rho <= 1.0, "{optimum:?} rho {rho}");
            let report = stored.training().stability.clone().expect("report");
            prop_assert!(report.radius_before > 1.0);
            prop_assert_eq!(report.radius_after, rho);
            let cuts = KoopmanModel::fit(&data, &output_spec(first_stable)).expect("fit");
            let cut_residual = cuts.training().stability.clone().expect("report").residual_after;
            // To rounding: the clusters descent starts at the optimum and reaches the same
            // point by another sequence of operations (seed 1692, growth 1.0100124574116087:
            // 2.3e-11 relative above it), so the bound is 1e-9 relative, far below any real
            // loss of a stable fit.
            prop_assert!(
                report.residual_after <= cut_residual * (1.0 + 1e-9),
                "{optimum:?} {} > {cut_residual}",
                report.residual_after
            );
            if optimum == Stability::ConstrainedLeastSquaresOptimumKeepInputs {
                prop_assert_eq!(stored.b(), free.b());
            }
        }
    }
}
