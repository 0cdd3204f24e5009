//! The constrained least squares by constraint generation
//! (`stability = "constrained_least_squares"`) against closed forms: the KKT conditions of the
//! gain-constrained problem, the constrained optimum of a scalar system (`a` on the bound, `b`
//! refitted), a stable fit kept, and `rho(A) <= 1` of the stored matrices of random unstable
//! fits.

use faer::Mat;
use koopman_edmd::{
    CONSTRAINED_LS_MARGIN, GainConstraint, KoopmanModel, ModelSpec, Observable, Scaling, Stability,
    gain_constrained_least_squares, spectral_radius,
};
use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tracking_core::LiftedModel;

mod common;
use common::{linear_runs, matrix};

fn spec() -> ModelSpec {
    ModelSpec {
        scaling: Scaling::None,
        stability: Stability::ConstrainedLeastSquares,
        ..ModelSpec::with_observables(vec![Observable::Output])
    }
}

/// `u' A v` with `A = K[0..n]'`.
fn gain(k: &Mat<f64>, constraint: &GainConstraint) -> f64 {
    let n = constraint.left.len();
    let mut total = 0.0;
    for a in 0..n {
        for b in 0..n {
            total += constraint.left[a] * k[(b, a)] * constraint.right[b];
        }
    }
    total
}

#[test]
fn the_gain_constrained_optimum_satisfies_the_kkt_conditions() {
    // H = R'R + I (5 x 5), V random (5 x 3), four random constraints with bounds below the
    // unconstrained gains for some (active) and above for others (inactive).
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (p, n) = (5, 3);
    let r = Mat::from_fn(8, p, |_, _| rng.random_range(-1.0..1.0));
    let h = r.transpose() * &r + Mat::<f64>::identity(p, p);
    let v = Mat::from_fn(p, n, |_, _| rng.random_range(-2.0..2.0));
    let (k0, none) = gain_constrained_least_squares(h.as_ref(), v.as_ref(), &[]).expect("ls");
    assert!(none.is_empty());
    assert!((&h * &k0 - &v).norm_max() < 1e-12);
    let mut constraints = Vec::new();
    for offset in [-0.5, -0.2, 0.3, 1.0] {
        let mut left: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut right: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        for vector in [&mut left, &mut right] {
            let norm = vector.iter().map(|x| x * x).sum::<f64>().sqrt();
            vector.iter_mut().for_each(|x| *x /= norm);
        }
        let mut constraint = GainConstraint {
            left,
            right,
            bound: 0.0,
        };
        constraint.bound = gain(&k0, &constraint) + offset;
        constraints.push(constraint);
    }
    let (k, multipliers) =
        gain_constrained_least_squares(h.as_ref(), v.as_ref(), &constraints).expect("qp");
    // Stationarity of tr(K'HK) - 2 tr(V'K) + 2 sum mu_i (u_i' A v_i - d_i):
    // H K - V + sum mu_i [v_i; 0] u_i' = 0.
    let mut stationarity = &h * &k - &v;
    for (constraint, &mu) in constraints.iter().zip(&multipliers) {
        for a in 0..n {
            for row in 0..n {
                stationarity[(row, a)] += mu * constraint.right[row] * constraint.left[a];
            }
        }
    }
    assert!(stationarity.norm_max() < 1e-7, "{stationarity:?}");
    let mut active = 0;
    for (constraint, &mu) in constraints.iter().zip(&multipliers) {
        let slack = constraint.bound - gain(&k, constraint);
        assert!(mu >= 0.0);
        assert!(slack >= -1e-7, "violated by {slack}");
        assert!((mu * slack).abs() < 1e-7, "complementarity {mu} x {slack}");
        if mu > 1e-6 {
            active += 1;
        }
    }
    assert!(active >= 1, "{multipliers:?}");
    // The inactive constraint with a margin of 1.0 stays inactive.
    assert!(multipliers[3] < 1e-8);
}

#[test]
fn a_scalar_unstable_system_gets_a_on_the_bound_and_b_refitted() {
    // x+ = 1.05 x + 0.5 u + noise. The objective is convex in (a, b) and its unconstrained
    // minimum has a > 1, so the constrained optimum has a on the bound and
    // b = sum u (x+ - a x) / sum u^2; the refinement's a lies between the constraint's bound
    // (1 - margin) and the stopping radius (1 - margin / 2), and along a segment between two
    // such optima b stays the refit of its a (both are linear in the segment's parameter).
    let data = linear_runs(&matrix(&[&[1.05]]), &matrix(&[&[0.5]]), 3, 100, 0.01, 5);
    let model = KoopmanModel::fit(&data, &spec()).expect("fit");
    let report = model.training().stability.clone().expect("report");
    assert!(report.radius_before > 1.04);
    let a = model.a()[(0, 0)];
    assert!(
        (1.0 - CONSTRAINED_LS_MARGIN..=1.0 - 0.5 * CONSTRAINED_LS_MARGIN).contains(&a),
        "{a}"
    );
    assert_eq!(report.radius_after, a);
    assert_eq!((report.unstable_moved, report.constraints), (1, 1));
    let (mut uu, mut ur) = (0.0, 0.0);
    for run in &data.runs {
        for k in 0..run.inputs.len() {
            let u = run.inputs[k][0];
            uu += u * u;
            ur += u * (run.outputs[k + 1][0] - a * run.outputs[k][0]);
        }
    }
    let b = ur / uu;
    assert!(
        (model.b()[(0, 0)] - b).abs() < 1e-9 * b.abs(),
        "{} {b}",
        model.b()[(0, 0)]
    );
    assert!(report.residual_after > report.residual_before);
}

#[test]
fn a_stable_fit_is_kept_as_least_squares_gives_it() {
    let a = matrix(&[&[0.9, 0.2], &[-0.1, 0.7]]);
    let b = matrix(&[&[0.0], &[0.3]]);
    let data = linear_runs(&a, &b, 4, 50, 0.0, 8);
    let model = KoopmanModel::fit(&data, &spec()).expect("fit");
    let report = model.training().stability.clone().expect("report");
    assert_eq!(
        (report.constraints, report.residual_after),
        (0, report.residual_before)
    );
    assert!((model.a() - &a).norm_max() < 1e-9);
    assert!((model.b() - &b).norm_max() < 1e-9);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn random_unstable_fits_store_a_stable_a(seed in 0u64..10_000, growth in 1.01f64..1.4) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let raw = Mat::from_fn(3, 3, |_, _| rng.random_range(-1.0..1.0));
        let radius = spectral_radius(raw.as_ref()).expect("eigenvalues");
        prop_assume!(radius > 1e-3);
        let a = Mat::from_fn(3, 3, |i, j| raw[(i, j)] * growth / radius);
        let b = Mat::from_fn(3, 2, |_, _| rng.random_range(-1.0..1.0));
        let data = linear_runs(&a, &b, 12, 15, 1e-3, seed);
        let model = KoopmanModel::fit(&data, &spec()).expect("fit");
        let stored = KoopmanModel::from_bytes(&model.to_bytes().expect("bytes")).expect("load");
        let rho = spectral_radius(stored.a()).expect("eigenvalues");
        prop_assert!(rho <= 1.0, "rho {rho}");
        let report = stored.training().stability.clone().expect("report");
        prop_assert!(report.radius_before > 1.0);
        prop_assert_eq!(report.radius_after, rho);
        prop_assert!(report.residual_after >= report.residual_before);
    }
}
