//! The reduced filter (`LiftedKalmanFilter::with_known_coordinates`) against the full one on a
//! constructed model whose known coordinates (an input and its delay) get no coupling from
//! the estimated ones: both must agree to rounding, step by step, in the state, the
//! disturbance, the NIS and the estimated block of the covariance and the gain; and the typed
//! errors of known coordinates that cannot be known.

use faer::Mat;
use lifted_estimator::{
    DisturbanceAdaptation, DisturbanceModel, EstimatorError, FilterSettings, LiftedKalmanFilter,
    LiftedSystem, MeasurementNoise,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A standard normal sample (Box-Muller).
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// Two estimated coordinates (a position-like pair driven by the known ones) and two known
/// ones: `z2+ = u`, `z3+ = z2` (an input and its delay). `A` has no entry from columns 0, 1
/// into rows 2, 3; the output is `(z0, z1)`.
fn decoupled_system() -> LiftedSystem {
    let a = Mat::from_fn(4, 4, |i, j| {
        [
            [0.98, 0.10, 0.05, 0.02],
            [-0.05, 0.95, 0.00, 0.04],
            [0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
        ][i][j]
    });
    let b = Mat::from_fn(4, 1, |i, _| [0.1, 0.0, 1.0, 0.0][i]);
    let c = Mat::from_fn(2, 4, |i, j| f64::from(u8::from(i == j)));
    LiftedSystem {
        a,
        b,
        c,
        bilinear: Vec::new(),
    }
}

/// `Q` and `P_0` zero on the known block (rows and columns 2, 3), an adapted `Q_d`.
fn decoupled_settings() -> FilterSettings {
    let q = Mat::from_fn(4, 4, |i, j| match (i, j) {
        (0, 0) => 2e-3,
        (1, 1) => 1e-3,
        (0, 1) | (1, 0) => 3e-4,
        _ => 0.0,
    });
    let p0 = Mat::from_fn(4, 4, |i, j| match (i, j) {
        (0, 0) | (1, 1) => 0.1,
        _ => 0.0,
    });
    FilterSettings {
        process_noise: q,
        disturbance_noise: Mat::from_fn(2, 2, |i, j| if i == j { 1e-5 } else { 0.0 }),
        disturbance_adaptation: Some(DisturbanceAdaptation { forgetting: 0.95 }),
        measurement_noise: MeasurementNoise::Estimated {
            initial: Mat::from_fn(2, 2, |i, j| if i == j { 4e-3 } else { 0.0 }),
            forgetting: 0.99,
        },
        initial_state_covariance: p0,
        initial_disturbance_covariance: Mat::from_fn(2, 2, |i, j| if i == j { 1e-3 } else { 0.0 }),
        wrapped_outputs: Vec::new(),
    }
}

fn filters() -> (LiftedKalmanFilter, LiftedKalmanFilter) {
    let system = decoupled_system();
    let disturbance = DisturbanceModel::output_drift(&system.c).expect("drift");
    let z0 = [0.5, -0.2, 0.3, 0.1];
    let full = LiftedKalmanFilter::new(
        system.clone(),
        disturbance.clone(),
        decoupled_settings(),
        &z0,
    )
    .expect("full");
    let reduced = LiftedKalmanFilter::with_known_coordinates(
        system,
        disturbance,
        decoupled_settings(),
        &[2, 3],
        &z0,
    )
    .expect("reduced");
    (full, reduced)
}

fn assert_agree(full: &LiftedKalmanFilter, reduced: &LiftedKalmanFilter, step: usize) {
    for (a, b) in full.augmented_state().iter().zip(reduced.augmented_state()) {
        assert!((a - b).abs() < 1e-10, "state at step {step}: {a} vs {b}");
    }
    let estimated = reduced.estimated_coordinates();
    assert_eq!(estimated, &[0, 1, 4, 5]);
    for (i, &row) in estimated.iter().enumerate() {
        for (j, &col) in estimated.iter().enumerate() {
            let (a, b) = (full.covariance()[(row, col)], reduced.covariance()[(i, j)]);
            assert!(
                (a - b).abs() < 1e-12,
                "P({row}, {col}) at step {step}: {a} vs {b}"
            );
        }
        for j in 0..2 {
            let (a, b) = (full.gain()[(row, j)], reduced.gain()[(i, j)]);
            assert!(
                (a - b).abs() < 1e-10,
                "K({row}, {j}) at step {step}: {a} vs {b}"
            );
        }
    }
    // The full filter's known block never gains uncertainty: nothing couples into it.
    for row in [2, 3] {
        for col in 0..6 {
            assert_eq!(full.covariance()[(row, col)], 0.0, "step {step}");
        }
    }
    let (a, b) = (full.last_nis(), reduced.last_nis());
    // NaN for both before the first update.
    assert!(
        (a.is_nan() && b.is_nan()) || (a - b).abs() < 1e-9 * a.abs().max(1.0),
        "NIS {a} vs {b}"
    );
}

#[test]
fn the_reduced_filter_equals_the_full_one_on_a_decoupled_model() {
    let (mut full, mut reduced) = filters();
    let system = decoupled_system();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut truth = vec![0.4, -0.1, 0.3, 0.1];
    let drift = [0.01, -0.02];
    for step in 0..300 {
        let u = [(0.07 * step as f64).sin()];
        let mut next = vec![0.0; 4];
        for (i, value) in next.iter_mut().enumerate() {
            *value =
                (0..4).map(|j| system.a[(i, j)] * truth[j]).sum::<f64>() + system.b[(i, 0)] * u[0];
        }
        next[0] += drift[0] + 0.04 * normal(&mut rng);
        next[1] += drift[1] + 0.03 * normal(&mut rng);
        truth = next;
        let y = [
            truth[0] + 0.06 * normal(&mut rng),
            truth[1] + 0.06 * normal(&mut rng),
        ];
        for filter in [&mut full, &mut reduced] {
            filter.predict(&u).expect("predict");
        }
        assert_agree(&full, &reduced, step);
        for filter in [&mut full, &mut reduced] {
            filter.update(&y).expect("update");
        }
        assert_agree(&full, &reduced, step);
        if step % 50 == 49 {
            // A rotation of the estimated pair and of the drift; the known ones stay.
            let (sin, cos) = (0.3_f64).sin_cos();
            let map = Mat::from_fn(6, 6, |i, j| match (i, j) {
                (0, 0) | (1, 1) | (4, 4) | (5, 5) => cos,
                (0, 1) | (4, 5) => sin,
                (1, 0) | (5, 4) => -sin,
                (2, 2) | (3, 3) => 1.0,
                _ => 0.0,
            });
            let offset = [0.2, -0.1, 0.0, 0.0, 0.0, 0.0];
            full.transform(&map, &offset).expect("full transform");
            reduced.transform(&map, &offset).expect("reduced transform");
            assert_agree(&full, &reduced, step);
        }
    }
    // The drift is learnt by both (the same numbers), within a few of its standard errors.
    assert!((reduced.disturbance()[0] - drift[0]).abs() < 0.02);
    assert!((full.disturbance_noise()[(0, 0)] - reduced.disturbance_noise()[(0, 0)]).abs() < 1e-15);
}

#[test]
fn coordinates_that_cannot_be_known_are_typed_errors() {
    let system = decoupled_system();
    let drift = DisturbanceModel::output_drift(&system.c).expect("drift");
    let build = |known: &[usize], disturbance: DisturbanceModel| {
        LiftedKalmanFilter::with_known_coordinates(
            system.clone(),
            disturbance,
            decoupled_settings(),
            known,
            &[0.0; 4],
        )
    };
    for known in [&[4][..], &[2, 2][..]] {
        assert!(matches!(
            build(known, drift.clone()),
            Err(EstimatorError::KnownCoordinate { .. })
        ));
    }
    // The drift moves coordinate 0: it cannot be known.
    assert!(matches!(
        build(&[0], drift.clone()),
        Err(EstimatorError::KnownCoordinate { index: 0, .. })
    ));
    // A map that moves a known coordinate by an estimated one is refused, the estimate kept.
    let mut reduced = build(&[2, 3], drift).expect("reduced");
    let before = reduced.augmented_state().to_vec();
    let mut map = Mat::<f64>::identity(6, 6);
    map[(2, 0)] = 0.5;
    assert!(matches!(
        reduced.transform(&map, &[0.0; 6]),
        Err(EstimatorError::KnownCoordinate { index: 2, .. })
    ));
    assert_eq!(reduced.augmented_state(), &before[..]);
}

/// The decoupled system with its delay replaced by a constant (`z3+ = z3`, eigenvalue 1,
/// neither measured nor moved by the drift): the augmented pair `[I - A, -B_d; C, C_d]` has a
/// zero row there, so the offset-free model is not detectable as a whole. The constant has no
/// noise and no starting uncertainty and its row reads only itself: the filter knows it
/// exactly, and the test on the other coordinates passes, for the full filter and the reduced
/// one; given process noise it is uncertain and unobservable, and the filter is refused.
#[test]
fn a_constant_the_filter_knows_exactly_is_left_out_of_the_detectability_test() {
    let mut system = decoupled_system();
    system.a[(3, 2)] = 0.0;
    system.a[(3, 3)] = 1.0;
    let drift = DisturbanceModel::output_drift(&system.c).expect("drift");
    assert!(matches!(
        drift.validate(&system),
        Err(EstimatorError::NotDetectable { .. })
    ));
    let z0 = [0.5, -0.2, 0.3, 1.0];
    let build = |settings: FilterSettings, known: &[usize]| {
        LiftedKalmanFilter::with_known_coordinates(
            system.clone(),
            drift.clone(),
            settings,
            known,
            &z0,
        )
    };
    assert!(build(decoupled_settings(), &[]).is_ok());
    assert!(build(decoupled_settings(), &[2, 3]).is_ok());
    let mut noisy = decoupled_settings();
    noisy.process_noise[(3, 3)] = 1e-6;
    assert!(matches!(
        build(noisy, &[]),
        Err(EstimatorError::NotDetectable { .. })
    ));
}

/// `shift_state` is a known input the model does not carry: the decoupled system with its
/// input column `B` removed, the prior shifted by `B u` at every step, follows the filter that
/// has `B` step for step (state, disturbance, covariance and NIS to rounding), on the full
/// filter and the reduced one. An offset on a known coordinate, a non-finite one and one of
/// the wrong length are typed errors that leave the estimate as it was.
#[test]
fn a_shifted_prior_equals_the_same_input_through_b() {
    let z0 = [0.5, -0.2, 0.3, 0.1];
    let with_b = decoupled_system();
    let mut without_b = decoupled_system();
    // Only the estimated coordinates' input entry is shifted in; the known coordinate's input
    // row stays in `B` for both (a shift may not move a known coordinate).
    without_b.b[(0, 0)] = 0.0;
    let build = |system: LiftedSystem, known: &[usize]| {
        let drift = DisturbanceModel::output_drift(&system.c).expect("drift");
        LiftedKalmanFilter::with_known_coordinates(system, drift, decoupled_settings(), known, &z0)
            .expect("filter")
    };
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    for known in [&[][..], &[2, 3][..]] {
        let mut reference = build(with_b.clone(), known);
        let mut shifted = build(without_b.clone(), known);
        let mut truth = z0.to_vec();
        for step in 0..60 {
            let u = (0.07 * step as f64).sin();
            truth = (0..4)
                .map(|i| {
                    (0..4).map(|j| with_b.a[(i, j)] * truth[j]).sum::<f64>() + with_b.b[(i, 0)] * u
                })
                .collect();
            let y = [
                truth[0] + 0.05 * normal(&mut rng),
                truth[1] + 0.05 * normal(&mut rng),
            ];
            reference.predict(&[u]).expect("predict");
            shifted.predict(&[u]).expect("predict");
            shifted
                .shift_state(&[with_b.b[(0, 0)] * u, 0.0, 0.0, 0.0])
                .expect("shift");
            reference.update(&y).expect("update");
            shifted.update(&y).expect("update");
            for (a, b) in reference
                .augmented_state()
                .iter()
                .zip(shifted.augmented_state())
            {
                assert!((a - b).abs() < 1e-12, "state at step {step}: {a} vs {b}");
            }
            let (p, q) = (reference.covariance(), shifted.covariance());
            for i in 0..p.nrows() {
                for j in 0..p.ncols() {
                    assert!((p[(i, j)] - q[(i, j)]).abs() < 1e-14, "P at step {step}");
                }
            }
            assert!((reference.last_nis() - shifted.last_nis()).abs() < 1e-9);
        }
    }
    let mut reduced = build(with_b, &[2, 3]);
    let before = reduced.augmented_state().to_vec();
    assert!(matches!(
        reduced.shift_state(&[0.0, 0.0, 0.1, 0.0]),
        Err(EstimatorError::KnownCoordinate { index: 2, .. })
    ));
    assert!(matches!(
        reduced.shift_state(&[f64::NAN, 0.0, 0.0, 0.0]),
        Err(EstimatorError::Core(
            tracking_core::CoreError::NonFinite { .. }
        ))
    ));
    assert!(matches!(
        reduced.shift_state(&[0.0, 0.0]),
        Err(EstimatorError::Core(
            tracking_core::CoreError::Dimension { .. }
        ))
    ));
    assert_eq!(reduced.augmented_state(), &before[..]);
}
