//! The constrained least squares by constraint generation
//! (`stability = "constrained_least_squares"`) against closed forms: the KKT conditions of the
//! gain-constrained problem, the constrained optimum of a scalar system (`a` on the bound, `b`
//! refitted; with `constrained_least_squares_keep_inputs`, `b` kept), a stable fit kept,
//! `rho(A) <= 1` of the stored matrices of random unstable fits (and their least-squares `B`
//! kept by the keep-inputs option), and the stability option chosen by held-out prediction.

use faer::Mat;
use koopman_edmd::{
    GainConstraint, KoopmanError, KoopmanModel, ModelSpec, Stability,
    gain_constrained_least_squares, select_stability, spectral_radius,
};
use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tracking_core::Dataset;
use tracking_core::LiftedModel;

use crate::common;
use common::{linear_runs, matrix, output_spec};

fn spec() -> ModelSpec {
    output_spec(Stability::ConstrainedLeastSquares)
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
    let (data, model, report) = common::fit_scalar_unstable(&spec());
    assert!(report.radius_before > 1.04);
    let a = model.a()[(0, 0)];
    assert!(common::refined_scalar_a().contains(&a), "{a}");
    assert_eq!(report.radius_after, a);
    assert_eq!((report.unstable_moved, report.constraints), (1, 1));
    let b = common::scalar_least_squares(&data, |x, u, next| (u, next - a * x));
    assert!(
        (model.b()[(0, 0)] - b).abs() < 1e-9 * b.abs(),
        "{} {b}",
        model.b()[(0, 0)]
    );
    assert!(report.residual_after > report.residual_before);
}

#[test]
fn keeping_the_inputs_puts_a_on_the_bound_and_leaves_b_as_least_squares_gives_it() {
    // x+ = 1.05 x + 0.5 u + noise. With b fixed at the least-squares b0, the objective in a is
    // a parabola with its minimum at sum x (x+ - b0 u) / sum x^2, which is the least-squares
    // a0 > 1 (the normal equation of a), so the constrained a is on the bound and b = b0.
    let data = common::scalar_unstable_runs();
    let free = KoopmanModel::fit(&data, &output_spec(Stability::Unconstrained)).expect("fit");
    let (a0, b0) = (free.a()[(0, 0)], free.b()[(0, 0)]);
    let a_given_b0 = common::scalar_least_squares(&data, |x, u, next| (x, next - b0 * u));
    assert!(
        (a_given_b0 - a0).abs() < 1e-9 && a0 > 1.04,
        "{a0} {a_given_b0}"
    );
    let kept = Stability::ConstrainedLeastSquaresKeepInputs;
    let model = KoopmanModel::fit(&data, &output_spec(kept)).expect("fit");
    let a = model.a()[(0, 0)];
    assert!(common::refined_scalar_a().contains(&a), "{a}");
    assert_eq!(model.b()[(0, 0)], b0);
    let report = model.training().stability.clone().expect("report");
    assert_eq!((report.unstable_moved, report.constraints), (1, 1));
    assert!(report.residual_after > report.residual_before);
}

#[test]
fn the_choice_scores_data_finer_than_the_model_at_the_models_rate() {
    // Runs at 0.05 s for a model of stride 2 (0.1 s): held out at the data's rate, they are
    // scored as their every other sample would be, and were refused before ("test data dt
    // 0.05 differs from the model's sample time 0.1").
    let a = matrix(&[&[1.05, 0.1], &[0.0, 0.6]]);
    let b = matrix(&[&[0.5], &[0.2]]);
    let mut data = linear_runs(&a, &b, 12, 80, 1e-3, 21);
    for run in &mut data.runs {
        run.dt = 0.05;
    }
    let training = Dataset {
        runs: data.runs[..9].to_vec(),
    };
    let validation = Dataset {
        runs: data.runs[9..].to_vec(),
    };
    let strided = ModelSpec {
        stride: 2,
        ..spec()
    };
    let candidates = [Stability::Unconstrained, Stability::ConstrainedLeastSquares];
    let fine = select_stability(&training, &validation, &strided, &candidates, 10)
        .expect("held-out runs at the data's rate");
    let every_other = koopman_edmd::resample_dataset(&validation, 2).expect("resampled");
    assert!((every_other.runs[0].dt - 0.1).abs() < 1e-12);
    let coarse = select_stability(&training, &every_other, &strided, &candidates, 10)
        .expect("held-out runs at the model's rate");
    assert_eq!(fine.spec.stability, coarse.spec.stability);
    for (fine, coarse) in fine.scores.iter().zip(&coarse.scores) {
        assert!(fine.skill.is_finite());
        assert_eq!(
            fine.skill.to_bits(),
            coarse.skill.to_bits(),
            "{fine:?} {coarse:?}"
        );
    }
}

#[test]
fn an_unstable_fit_is_not_chosen_even_where_it_predicts_best() {
    // Data of an unstable system (rho 1.05): the least squares recovers it and predicts the
    // held-out runs best, but only a stable option may be chosen.
    let a = matrix(&[&[1.05, 0.1], &[0.0, 0.6]]);
    let b = matrix(&[&[0.5], &[0.2]]);
    let data = linear_runs(&a, &b, 12, 40, 1e-3, 21);
    let training = Dataset {
        runs: data.runs[..9].to_vec(),
    };
    let validation = Dataset {
        runs: data.runs[9..].to_vec(),
    };
    let candidates = [
        Stability::Unconstrained,
        Stability::ConstrainedLeastSquares,
        Stability::Constrained,
    ];
    let choice =
        select_stability(&training, &validation, &spec(), &candidates, 10).expect("choice");
    let scores = &choice.scores;
    assert_eq!(scores.len(), 3);
    assert!(scores[0].spectral_radius > 1.04);
    assert!(
        scores[0].skill < scores[1].skill.min(scores[2].skill),
        "{scores:?}"
    );
    assert!(scores[1].spectral_radius <= 1.0 && scores[2].spectral_radius <= 1.0);
    let best_stable = if scores[1].skill <= scores[2].skill {
        1
    } else {
        2
    };
    assert_eq!(choice.spec.stability, candidates[best_stable]);
    for (candidates, horizon, validation) in [
        (&[][..], 10, &validation),
        (&candidates[..], 0, &validation),
        (&candidates[..], 10, &Dataset { runs: Vec::new() }),
    ] {
        let refused = select_stability(&training, validation, &spec(), candidates, horizon);
        assert!(matches!(refused, Err(KoopmanError::InvalidSetting { .. })));
    }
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
        let data = common::random_unstable_runs(seed, growth)?;
        let report = common::stored_fit_is_stable(&data, &spec())?;
        prop_assert!(report.residual_after >= report.residual_before);
        let kept = output_spec(Stability::ConstrainedLeastSquaresKeepInputs);
        let model = KoopmanModel::fit(&data, &kept).expect("fit");
        let free = KoopmanModel::fit(&data, &output_spec(Stability::Unconstrained)).expect("fit");
        let stored = KoopmanModel::from_bytes(&model.to_bytes().expect("bytes")).expect("load");
        let rho = spectral_radius(stored.a()).expect("eigenvalues");
        prop_assert!(rho <= 1.0, "rho {rho}");
        prop_assert_eq!(stored.b(), free.b());
    }
}
