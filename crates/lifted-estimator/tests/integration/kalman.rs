//! The filter against numbers from outside it: the closed-form scalar Riccati solution, a DARE
//! solved by doubling, exact offset-free recovery of a constant disturbance (an output drift,
//! and an input offset beside a drift), the chi-square
//! mean of the NIS, the innovation-based noise estimates (`R`, and `Q_d` by covariance
//! matching) against the simulated noise, and the typed errors.

use faer::Mat;
use lifted_estimator::{
    DisturbanceAdaptation, DisturbanceModel, EstimatorError, FilterSettings, LiftedKalmanFilter,
    LiftedSystem, MeasurementNoise,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tracking_core::CoreError;

fn mat(rows: usize, cols: usize, values: &[f64]) -> Mat<f64> {
    assert_eq!(values.len(), rows * cols);
    Mat::from_fn(rows, cols, |i, j| values[i * cols + j])
}

fn system(a: Mat<f64>, b: Mat<f64>, c: Mat<f64>) -> LiftedSystem {
    LiftedSystem {
        a,
        b,
        c,
        bilinear: Vec::new(),
    }
}

fn settings(q: Mat<f64>, r: Mat<f64>, n_d: usize) -> FilterSettings {
    let n = q.nrows();
    FilterSettings {
        process_noise: q,
        disturbance_noise: Mat::zeros(n_d, n_d),
        disturbance_adaptation: None,
        measurement_noise: MeasurementNoise::Fixed(r),
        initial_state_covariance: Mat::identity(n, n),
        initial_disturbance_covariance: Mat::identity(n_d, n_d),
        wrapped_outputs: Vec::new(),
    }
}

/// Two states, two outputs and two disturbance channels: `Q = 1e-4 I`, `R = 1e-2 I`, a
/// fixed `Q_d = 1e-6 I`.
fn two_state_drift_settings() -> FilterSettings {
    FilterSettings {
        disturbance_noise: Mat::<f64>::identity(2, 2) * 1e-6,
        disturbance_adaptation: None,
        ..settings(
            Mat::<f64>::identity(2, 2) * 1e-4,
            Mat::<f64>::identity(2, 2) * 1e-2,
            2,
        )
    }
}

/// A standard normal sample (Box-Muller).
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// A sample of N(0, diag(variances)).
fn diagonal_noise(rng: &mut ChaCha8Rng, variances: &[f64]) -> Vec<f64> {
    variances.iter().map(|v| v.sqrt() * normal(rng)).collect()
}

fn inverse_2x2(m: &Mat<f64>) -> Mat<f64> {
    let det = m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(1, 0)];
    mat(
        2,
        2,
        &[
            m[(1, 1)] / det,
            -m[(0, 1)] / det,
            -m[(1, 0)] / det,
            m[(0, 0)] / det,
        ],
    )
}

#[test]
fn scalar_steady_state_matches_the_closed_form_riccati_solution() {
    // x+ = a x + w, y = c x + v: the prior variance solves
    // c^2 P^2 + (r (1 - a^2) - q c^2) P - q r = 0, and K = P c / (c^2 P + r).
    for (a, c, q, r) in [
        (0.95_f64, 2.0, 0.3, 0.5),
        (1.2, 1.0, 0.01, 0.2),
        (0.0, 0.5, 1.0, 4.0),
    ] {
        let linear = r * (1.0 - a * a) - q * c * c;
        let prior = (-linear + (linear * linear + 4.0 * c * c * q * r).sqrt()) / (2.0 * c * c);
        let gain = prior * c / (c * c * prior + r);
        let mut filter = LiftedKalmanFilter::new(
            system(mat(1, 1, &[a]), Mat::zeros(1, 1), mat(1, 1, &[c])),
            DisturbanceModel::none(1, 1),
            settings(mat(1, 1, &[q]), mat(1, 1, &[r]), 0),
            &[0.0],
        )
        .expect("filter");
        for _ in 0..400 {
            filter.predict(&[0.0]).expect("predict");
            filter.update(&[0.0]).expect("update");
        }
        assert!(
            (filter.gain()[(0, 0)] - gain).abs() < 1e-12,
            "a = {a}: gain {} against {gain}",
            filter.gain()[(0, 0)]
        );
        // Posterior (1 - K c) P-, and the innovation variance c^2 P- + r.
        assert!((filter.covariance()[(0, 0)] - (1.0 - gain * c) * prior).abs() < 1e-12);
        assert!((filter.innovation_covariance()[(0, 0)] - (c * c * prior + r)).abs() < 1e-12);
    }
}

/// The filter DARE `P = A P A' - A P C' (C P C' + R)^-1 C P A' + Q` by the structure-preserving
/// doubling algorithm on the dual pair `(A', C')` (2 x 2, one output).
fn dare_by_doubling(a: &Mat<f64>, c: &Mat<f64>, q: &Mat<f64>, r: f64) -> Mat<f64> {
    let identity = Mat::<f64>::identity(2, 2);
    let mut ak = a.transpose().to_owned();
    let mut gk = c.transpose() * c * (1.0 / r);
    let mut hk = q.clone();
    for _ in 0..60 {
        let w = inverse_2x2(&(&identity + &gk * &hk));
        let a_next = &ak * &w * &ak;
        let g_next = &gk + &ak * &w * &gk * ak.transpose();
        let h_next = &hk + ak.transpose() * &hk * &w * &ak;
        ak = a_next;
        gk = g_next;
        hk = h_next;
    }
    hk
}

#[test]
fn two_state_covariance_converges_to_the_dare_solution() {
    // A double integrator with damping: an eigenvalue at 1, observable through position.
    let a = mat(2, 2, &[1.0, 0.1, 0.0, 0.95]);
    let c = mat(1, 2, &[1.0, 0.0]);
    let q = mat(2, 2, &[1e-3, 2e-4, 2e-4, 1e-2]);
    let r = 0.04;
    let dare = dare_by_doubling(&a, &c, &q, r);
    // The doubling answer is a fixed point of the Riccati map (checked independently).
    let s = (&c * &dare * c.transpose())[(0, 0)] + r;
    let apc = &a * &dare * c.transpose();
    let riccati = &a * &dare * a.transpose() - &apc * apc.transpose() * (1.0 / s) + &q;
    for i in 0..2 {
        for j in 0..2 {
            assert!((riccati[(i, j)] - dare[(i, j)]).abs() < 1e-13);
        }
    }
    let mut filter = LiftedKalmanFilter::new(
        system(a, mat(2, 1, &[0.0, 0.1]), c),
        DisturbanceModel::none(2, 1),
        settings(q, mat(1, 1, &[r]), 0),
        &[0.0, 0.0],
    )
    .expect("filter");
    for k in 0..2000 {
        filter.predict(&[(k as f64 * 0.1).sin()]).expect("predict");
        filter.update(&[0.0]).expect("update");
    }
    filter.predict(&[0.0]).expect("predict");
    for i in 0..2 {
        for j in 0..2 {
            let relative = (filter.covariance()[(i, j)] - dare[(i, j)]).abs() / dare[(i, j)].abs();
            assert!(relative < 1e-9, "P[{i},{j}] off by {relative:e}");
        }
    }
}

#[test]
fn a_constant_output_bias_is_recovered_exactly_and_the_state_is_unbiased() {
    // x+ = 0.8 x + u, y = x + 0.3: with B_d = 0, C_d = 1 the steady-state filter error
    // dynamics are stable and the true plant is the augmented model, so d -> 0.3 and
    // x_hat -> x exactly.
    let bias = 0.3;
    let mut filter = LiftedKalmanFilter::new(
        system(mat(1, 1, &[0.8]), mat(1, 1, &[1.0]), mat(1, 1, &[1.0])),
        DisturbanceModel::output_bias(1, 1),
        FilterSettings {
            disturbance_noise: mat(1, 1, &[1e-4]),
            disturbance_adaptation: None,
            ..settings(mat(1, 1, &[1e-3]), mat(1, 1, &[1e-2]), 1)
        },
        &[0.0],
    )
    .expect("filter");
    let mut x = 1.0;
    for k in 0..600 {
        let u = 0.5 * (k as f64 * 0.05).cos();
        x = 0.8 * x + u;
        filter.predict(&[u]).expect("predict");
        filter.update(&[x + bias]).expect("update");
    }
    assert!((filter.disturbance()[0] - bias).abs() < 1e-10);
    assert!((filter.state()[0] - x).abs() < 1e-10);

    // With noise, the time-averaged errors vanish (unbiased) within their sampling spread.
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (mut d_error, mut x_error, steps) = (0.0, 0.0, 20_000);
    for k in 0..steps {
        let u = 0.5 * (k as f64 * 0.05).cos();
        x = 0.8 * x + u + 1e-3_f64.sqrt() * normal(&mut rng);
        filter.predict(&[u]).expect("predict");
        filter
            .update(&[x + bias + 0.1 * normal(&mut rng)])
            .expect("update");
        d_error += filter.disturbance()[0] - bias;
        x_error += filter.state()[0] - x;
    }
    let (d_mean, x_mean) = (d_error / steps as f64, x_error / steps as f64);
    // The single-step standard deviations are about sqrt(P_dd) ~ 0.03 and sqrt(P_xx) ~ 0.04;
    // the bias of a wrong model would be of the order of the 0.3 offset.
    assert!(d_mean.abs() < 0.01, "mean disturbance error {d_mean}");
    assert!(x_mean.abs() < 0.01, "mean state error {x_mean}");
}

#[test]
fn a_drift_through_the_dynamics_is_recovered_on_an_integrator() {
    // Pose-like integrator x+ = x + u + d with y = x: an output bias is not detectable here,
    // a drift through the dynamics (B_d = C') is.
    let c = Mat::<f64>::identity(2, 2);
    let plant = system(Mat::identity(2, 2), Mat::identity(2, 2), c.clone());
    let undetectable = LiftedKalmanFilter::new(
        plant.clone(),
        DisturbanceModel::output_bias(2, 2),
        settings(
            Mat::<f64>::identity(2, 2) * 1e-4,
            Mat::<f64>::identity(2, 2) * 1e-2,
            2,
        ),
        &[0.0, 0.0],
    );
    assert!(matches!(
        undetectable,
        Err(EstimatorError::NotDetectable {
            rank: 2,
            needed: 4,
            ..
        })
    ));
    let drift = [0.02, -0.01];
    let mut filter = LiftedKalmanFilter::new(
        plant,
        DisturbanceModel::output_drift(&c).expect("drift model"),
        two_state_drift_settings(),
        &[0.0, 0.0],
    )
    .expect("filter");
    let mut x = [0.0, 0.0];
    for k in 0..2000 {
        let u = [0.1 * (k as f64 * 0.01).sin(), 0.05];
        for i in 0..2 {
            x[i] += u[i] + drift[i];
        }
        filter.predict(&u).expect("predict");
        filter.update(&x).expect("update");
    }
    for i in 0..2 {
        assert!((filter.disturbance()[i] - drift[i]).abs() < 1e-9);
        assert!((filter.state()[i] - x[i]).abs() < 1e-9);
    }
}

#[test]
fn an_input_offset_and_a_lateral_drift_are_recovered_on_a_path_integrator() {
    // Straight-line lateral dynamics: y+ = y + v dt psi + d_y, psi+ = psi + k (u + d_u),
    // both measured. The steering offset d_u acts through the dynamics (B_d's first column
    // is B), the drift d_y enters the lateral position (the drift column of output 0).
    let (v_dt, k) = (0.5, 0.2);
    let a = mat(2, 2, &[1.0, v_dt, 0.0, 1.0]);
    let b = mat(2, 1, &[0.0, k]);
    let c = Mat::<f64>::identity(2, 2);
    let plant = system(a, b, c);
    let disturbance = DisturbanceModel::input_offset_and_drift(&plant, 0).expect("model");
    assert_eq!(disturbance.channels(), 2);
    assert_eq!(disturbance.b_d[(1, 0)], k);
    assert_eq!(disturbance.b_d[(0, 1)], 1.0);
    assert!(matches!(
        DisturbanceModel::input_offset_and_drift(&plant, 2),
        Err(EstimatorError::Core(CoreError::Dimension { got: 2, .. }))
    ));
    let mut filter =
        LiftedKalmanFilter::new(plant, disturbance, two_state_drift_settings(), &[0.0, 0.0])
            .expect("filter");
    let (offset, drift) = (0.03, -0.004);
    let mut x = [0.0, 0.0];
    for step in 0..3000 {
        // A stabilising law plus a probing term, so the inputs keep the two apart.
        let u = [-0.5 * x[1] - 0.1 * x[0] + 0.05 * (step as f64 * 0.05).sin()];
        x = [x[0] + v_dt * x[1] + drift, x[1] + k * (u[0] + offset)];
        filter.predict(&u).expect("predict");
        filter.update(&x).expect("update");
    }
    let estimate = filter.disturbance();
    assert!((estimate[0] - offset).abs() < 1e-9, "{estimate:?}");
    assert!((estimate[1] - drift).abs() < 1e-9, "{estimate:?}");
    for (estimated, true_state) in filter.state().iter().zip(x) {
        assert!((estimated - true_state).abs() < 1e-9);
    }
}

/// A 3-state system with 2 outputs, with the diagonals of `Q` and `R` the simulation uses.
struct ThreeState {
    a: Mat<f64>,
    b: Mat<f64>,
    c: Mat<f64>,
    q: [f64; 3],
    r: [f64; 2],
}

fn three_state() -> ThreeState {
    let a = mat(3, 3, &[0.9, 0.2, 0.0, -0.1, 0.8, 0.1, 0.0, 0.0, 0.7]);
    let b = mat(3, 1, &[0.0, 0.1, 0.2]);
    let c = mat(2, 3, &[1.0, 0.0, 0.0, 0.0, 0.5, 1.0]);
    ThreeState {
        a,
        b,
        c,
        q: [1e-2, 4e-3, 2e-3],
        r: [5e-2, 1e-2],
    }
}

fn diagonal(values: &[f64]) -> Mat<f64> {
    Mat::from_fn(values.len(), values.len(), |i, j| {
        if i == j { values[i] } else { 0.0 }
    })
}

/// Runs the filter on a simulation of `three_state` and returns the NIS of every update.
fn simulate_nis(filter: &mut LiftedKalmanFilter, steps: usize, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let x0 = diagonal_noise(&mut rng, &[1.0; 3]);
    filter.reset(&[0.0; 3]).expect("reset");
    simulate_three_state(filter, steps, &mut rng, x0, |_| {})
}

/// `steps` steps of `three_state` from `x0` under `u = sin(0.03 k)` with noise from `rng`,
/// the filter predicting and updating at each; `after_update` sees the filter after each
/// update. Returns the NIS of every update.
fn simulate_three_state(
    filter: &mut LiftedKalmanFilter,
    steps: usize,
    rng: &mut ChaCha8Rng,
    x0: Vec<f64>,
    mut after_update: impl FnMut(&LiftedKalmanFilter),
) -> Vec<f64> {
    let ThreeState { a, b, c, q, r } = three_state();
    let mut x = x0;
    let mut nis = Vec::with_capacity(steps);
    for k in 0..steps {
        let u = (k as f64 * 0.03).sin();
        let w = diagonal_noise(rng, &q);
        x = (0..3)
            .map(|i| (0..3).map(|j| a[(i, j)] * x[j]).sum::<f64>() + b[(i, 0)] * u + w[i])
            .collect();
        let v = diagonal_noise(rng, &r);
        let y: Vec<f64> = (0..2)
            .map(|i| (0..3).map(|j| c[(i, j)] * x[j]).sum::<f64>() + v[i])
            .collect();
        filter.predict(&[u]).expect("predict");
        nis.push(filter.update(&y).expect("update").nis);
        after_update(filter);
    }
    nis
}

#[test]
fn the_nis_is_chi_square_with_p_degrees_of_freedom_on_gaussian_noise() {
    let ThreeState { a, b, c, q, r } = three_state();
    let mut filter = LiftedKalmanFilter::new(
        system(a, b, c),
        DisturbanceModel::none(3, 2),
        settings(diagonal(&q), diagonal(&r), 0),
        &[0.0; 3],
    )
    .expect("filter");
    let steps = 40_000;
    let nis = simulate_nis(&mut filter, steps, 5);
    // Chi-square with p = 2: mean 2, variance 4; innovations of the optimal filter are white,
    // so the mean of N samples has standard deviation sqrt(4 / N) = 0.01.
    let mean = nis.iter().sum::<f64>() / steps as f64;
    assert!((mean - 2.0).abs() < 0.05, "NIS mean {mean}");
    let variance = nis.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / steps as f64;
    assert!((variance - 4.0).abs() < 0.4, "NIS variance {variance}");
    // P(chi2_2 > 5.991) = 0.05.
    let above = nis.iter().filter(|&&v| v > 5.991).count() as f64 / steps as f64;
    assert!(
        (above - 0.05).abs() < 0.006,
        "fraction above the 95 % quantile {above}"
    );

    // With R four times too small the NIS mean is far above p: the statistic detects it.
    let ThreeState { a, b, c, .. } = three_state();
    let small_r: Vec<f64> = r.iter().map(|v| v / 4.0).collect();
    let mut wrong = LiftedKalmanFilter::new(
        system(a, b, c),
        DisturbanceModel::none(3, 2),
        settings(diagonal(&q), diagonal(&small_r), 0),
        &[0.0; 3],
    )
    .expect("filter");
    let wrong_mean = simulate_nis(&mut wrong, 5000, 6).iter().sum::<f64>() / 5000.0;
    assert!(wrong_mean > 3.0, "NIS mean with a wrong R {wrong_mean}");
}

#[test]
fn the_estimated_measurement_noise_converges_to_the_simulated_one() {
    let ThreeState { a, b, c, q, r } = three_state();
    let mut filter = LiftedKalmanFilter::new(
        system(a, b, c),
        DisturbanceModel::none(3, 2),
        FilterSettings {
            measurement_noise: MeasurementNoise::Estimated {
                initial: diagonal(&[1.0, 1.0]),
                forgetting: 0.998,
            },
            ..settings(diagonal(&q), diagonal(&r), 0)
        },
        &[0.0; 3],
    )
    .expect("filter");
    let steps = 40_000;
    let mut rng_steps = 0;
    let mut average = [0.0; 3];
    let nis = simulate_nis(&mut filter, steps, 9);
    // Average the estimate over a second run from the converged noise estimate.
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    let nis_second = simulate_three_state(&mut filter, steps, &mut rng, vec![0.0; 3], |filter| {
        let estimate = filter.measurement_noise();
        average[0] += estimate[(0, 0)];
        average[1] += estimate[(1, 1)];
        average[2] += estimate[(0, 1)];
        rng_steps += 1;
    });
    let n = rng_steps as f64;
    let (r0, r1, r01) = (average[0] / n, average[1] / n, average[2] / n);
    assert!(
        (r0 / r[0] - 1.0).abs() < 0.1,
        "R[0,0] {r0} against {}",
        r[0]
    );
    assert!(
        (r1 / r[1] - 1.0).abs() < 0.1,
        "R[1,1] {r1} against {}",
        r[1]
    );
    assert!(r01.abs() < 0.1 * (r[0] * r[1]).sqrt(), "R[0,1] {r01}");
    // With the converged estimate the NIS is chi-square again.
    let mean = nis_second.iter().sum::<f64>() / steps as f64;
    assert!((mean - 2.0).abs() < 0.1, "NIS mean {mean}");
    // The first run started with R 20 to 100 times too large: its NIS was far below p early.
    let early = nis[..200].iter().sum::<f64>() / 200.0;
    assert!(early < 1.5, "early NIS mean {early}");
}

#[test]
fn the_yaw_innovation_is_wrapped() {
    let mut filter = LiftedKalmanFilter::new(
        system(Mat::identity(3, 3), Mat::zeros(3, 2), Mat::identity(3, 3)),
        DisturbanceModel::none(3, 3),
        FilterSettings {
            wrapped_outputs: vec![2],
            ..settings(
                Mat::<f64>::identity(3, 3) * 1e-4,
                Mat::<f64>::identity(3, 3) * 1e-4,
                0,
            )
        },
        &[0.0, 0.0, 3.1],
    )
    .expect("filter");
    filter.predict(&[0.0, 0.0]).expect("predict");
    // -3.1 rad is 2 pi - 3.1 = 3.1832 rad: 0.0832 rad ahead, not 6.2 rad behind.
    let innovation = filter.update(&[0.0, 0.0, -3.1]).expect("update");
    let expected = 2.0 * std::f64::consts::PI - 6.2;
    assert!((innovation.residual[2] - expected).abs() < 1e-12);
    assert!(filter.state()[2] > 3.1 && filter.state()[2] < 3.1 + expected);
}

#[test]
fn a_bilinear_prediction_uses_a_plus_u_n() {
    let n1 = mat(2, 2, &[0.0, 0.5, -0.5, 0.0]);
    let mut filter = LiftedKalmanFilter::new(
        LiftedSystem {
            a: mat(2, 2, &[0.9, 0.0, 0.0, 0.8]),
            b: mat(2, 1, &[1.0, 0.0]),
            c: mat(1, 2, &[1.0, 0.0]),
            bilinear: vec![n1],
        },
        DisturbanceModel::none(2, 1),
        settings(Mat::zeros(2, 2), mat(1, 1, &[1.0]), 0),
        &[1.0, 2.0],
    )
    .expect("filter");
    filter.predict(&[0.4]).expect("predict");
    // (A + 0.4 N) z + B u = [0.9 + 0.4 + 0.4, -0.2 + 1.6] = [1.7, 1.4]; P = A_u I A_u'.
    assert!((filter.state()[0] - 1.7).abs() < 1e-14);
    assert!((filter.state()[1] - 1.4).abs() < 1e-14);
    let au = mat(2, 2, &[0.9, 0.2, -0.2, 0.8]);
    let expected = &au * au.transpose();
    for i in 0..2 {
        for j in 0..2 {
            assert!((filter.covariance()[(i, j)] - expected[(i, j)]).abs() < 1e-14);
        }
    }
}

#[test]
fn the_covariance_stays_symmetric_and_positive_with_a_near_exact_sensor() {
    let ThreeState { a, b, c, q, .. } = three_state();
    let mut filter = LiftedKalmanFilter::new(
        system(a, b, c),
        DisturbanceModel::none(3, 2),
        settings(diagonal(&q), diagonal(&[1e-14, 1e-14]), 0),
        &[0.0; 3],
    )
    .expect("filter");
    let _ = simulate_nis(&mut filter, 2000, 3);
    let p = filter.covariance();
    for i in 0..3 {
        assert!(p[(i, i)] > 0.0);
        for j in 0..3 {
            assert_eq!(p[(i, j)].to_bits(), p[(j, i)].to_bits());
        }
    }
    let eigenvalues = p
        .to_owned()
        .self_adjoint_eigenvalues(faer::Side::Lower)
        .expect("eig");
    assert!(eigenvalues.iter().all(|&e| e > -1e-15), "{eigenvalues:?}");
}

#[test]
fn bad_input_gives_typed_errors_and_leaves_the_estimate() {
    let ThreeState { a, b, c, q, r } = three_state();
    let build = |a: Mat<f64>, settings: FilterSettings, disturbance: DisturbanceModel| {
        LiftedKalmanFilter::new(
            system(a, b.clone(), c.clone()),
            disturbance,
            settings,
            &[0.0; 3],
        )
    };
    let good = || settings(diagonal(&q), diagonal(&r), 0);
    let mut nan_a = a.clone();
    nan_a[(1, 2)] = f64::NAN;
    assert!(matches!(
        build(nan_a, good(), DisturbanceModel::none(3, 2)),
        Err(EstimatorError::Core(CoreError::NonFinite {
            what: "A",
            index: 5,
            ..
        }))
    ));
    assert!(matches!(
        build(
            mat(2, 2, &[1.0, 0.0, 0.0, 1.0]),
            good(),
            DisturbanceModel::none(3, 2)
        ),
        Err(EstimatorError::Shape { what: "B", .. })
    ));
    let not_pd = FilterSettings {
        measurement_noise: MeasurementNoise::Fixed(mat(2, 2, &[1.0, 2.0, 2.0, 1.0])),
        ..good()
    };
    assert!(matches!(
        build(a.clone(), not_pd, DisturbanceModel::none(3, 2)),
        Err(EstimatorError::NotPositiveDefinite {
            requirement: "positive definite",
            ..
        })
    ));
    let forgetting = FilterSettings {
        measurement_noise: MeasurementNoise::Estimated {
            initial: diagonal(&r),
            forgetting: 1.0,
        },
        ..good()
    };
    assert!(matches!(
        build(a.clone(), forgetting, DisturbanceModel::none(3, 2)),
        Err(EstimatorError::Core(CoreError::InvalidParameter {
            name: "forgetting",
            ..
        }))
    ));
    let wrapped = FilterSettings {
        wrapped_outputs: vec![2],
        ..good()
    };
    assert!(matches!(
        build(a.clone(), wrapped, DisturbanceModel::none(3, 2)),
        Err(EstimatorError::WrappedOutput {
            index: 2,
            outputs: 2
        })
    ));
    let three_channels = DisturbanceModel {
        b_d: Mat::zeros(3, 3),
        c_d: Mat::identity(2, 3),
    };
    assert!(matches!(
        build(
            a.clone(),
            settings(diagonal(&q), diagonal(&r), 3),
            three_channels
        ),
        Err(EstimatorError::TooManyDisturbances {
            disturbances: 3,
            outputs: 2
        })
    ));

    let mut filter = build(a, good(), DisturbanceModel::none(3, 2)).expect("filter");
    filter.predict(&[0.1]).expect("predict");
    filter.update(&[0.2, -0.1]).expect("update");
    let state = filter.state().to_vec();
    let covariance = filter.covariance().to_owned();
    assert!(matches!(
        filter.update(&[f64::NAN, 0.0]),
        Err(EstimatorError::Core(CoreError::NonFinite {
            what: "measurement y",
            index: 0,
            ..
        }))
    ));
    assert!(matches!(
        filter.update(&[0.0]),
        Err(EstimatorError::Core(CoreError::Dimension {
            expected: 2,
            got: 1,
            ..
        }))
    ));
    assert!(matches!(
        filter.predict(&[f64::INFINITY]),
        Err(EstimatorError::Core(CoreError::NonFinite {
            what: "model input u'",
            ..
        }))
    ));
    assert!(matches!(
        filter.predict(&[0.0, 1.0]),
        Err(EstimatorError::Core(CoreError::Dimension {
            expected: 1,
            got: 2,
            ..
        }))
    ));
    assert!(matches!(
        filter.reset(&[0.0; 4]),
        Err(EstimatorError::Core(CoreError::Dimension {
            expected: 3,
            got: 4,
            ..
        }))
    ));
    assert_eq!(filter.state(), state.as_slice());
    assert_eq!(filter.covariance(), covariance.as_ref());
    let mut output = [0.0; 3];
    assert!(matches!(
        filter.output_estimate(&mut output),
        Err(EstimatorError::Core(CoreError::Dimension {
            what: "output buffer",
            ..
        }))
    ));
}

#[test]
fn a_change_of_coordinates_equals_running_the_filter_in_the_new_coordinates() {
    // Filter 1 runs on (A, B, C); filter 2 on the similar system (T A T^-1, T B, C T^-1)
    // from T x0 and T P0 T'. After the same measurements, moving filter 1's estimate with
    // `transform(T, 0)` must give filter 2's state and covariance.
    let a = mat(2, 2, &[1.0, 0.1, -0.05, 0.95]);
    let b = mat(2, 1, &[0.0, 0.1]);
    let c = mat(1, 2, &[1.0, 0.0]);
    let t = mat(2, 2, &[2.0, 0.5, -0.3, 1.5]);
    let t_inverse = inverse_2x2(&t);
    let q = mat(2, 2, &[0.01, 0.002, 0.002, 0.02]);
    let r = mat(1, 1, &[0.04]);
    let mut first = LiftedKalmanFilter::new(
        system(a.clone(), b.clone(), c.clone()),
        DisturbanceModel::none(2, 1),
        FilterSettings {
            initial_state_covariance: mat(2, 2, &[0.5, 0.1, 0.1, 0.3]),
            ..settings(q.clone(), r.clone(), 0)
        },
        &[1.0, -0.5],
    )
    .expect("first filter");
    let x0 = [1.0, -0.5];
    let moved_x0: Vec<f64> = (0..2)
        .map(|i| t[(i, 0)] * x0[0] + t[(i, 1)] * x0[1])
        .collect();
    let p0 = mat(2, 2, &[0.5, 0.1, 0.1, 0.3]);
    let mut second = LiftedKalmanFilter::new(
        system(&t * &a * &t_inverse, &t * &b, &c * &t_inverse),
        DisturbanceModel::none(2, 1),
        FilterSettings {
            initial_state_covariance: &t * &p0 * t.transpose(),
            ..settings(&t * &q * t.transpose(), r, 0)
        },
        &moved_x0,
    )
    .expect("second filter");
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for k in 0..30 {
        let u = [(0.2 * k as f64).sin()];
        let y = [0.3 * k as f64 + 0.2 * normal(&mut rng)];
        for filter in [&mut first, &mut second] {
            filter.predict(&u).expect("predict");
            filter.update(&y).expect("update");
        }
    }
    first.transform(&t, &[0.0, 0.0]).expect("transform");
    for i in 0..2 {
        assert!((first.state()[i] - second.state()[i]).abs() < 1e-9);
        for j in 0..2 {
            assert!((first.covariance()[(i, j)] - second.covariance()[(i, j)]).abs() < 1e-9);
        }
    }
    // The offset is added to the state and leaves the covariance alone.
    let before = first.covariance().to_owned();
    let state: Vec<f64> = first.state().to_vec();
    first
        .transform(&Mat::identity(2, 2), &[0.25, -1.0])
        .expect("shift");
    assert!((first.state()[0] - state[0] - 0.25).abs() < 1e-12);
    assert!((first.state()[1] - state[1] + 1.0).abs() < 1e-12);
    assert_eq!(first.covariance().to_owned(), before);
    // A map of the wrong size or with a NaN is a typed error and changes nothing.
    assert!(matches!(
        first.transform(&Mat::identity(3, 3), &[0.0; 3]),
        Err(EstimatorError::Shape { .. })
    ));
    let mut nan = Mat::<f64>::identity(2, 2);
    nan[(0, 1)] = f64::NAN;
    assert!(matches!(
        first.transform(&nan, &[0.0; 2]),
        Err(EstimatorError::Core(CoreError::NonFinite { .. }))
    ));
    assert!((first.state()[0] - state[0] - 0.25).abs() < 1e-12);
}

/// Runs `x+ = 0.8 x + w`, `y = x + d + v` with a random-walk output bias `d+ = d + w_d` of
/// variance `true_q_d`, through a filter whose `Q_d` starts at the floor `1e-6` and is
/// adapted with forgetting 0.995; returns the time-averaged adapted `Q_d` over the second half.
fn adapted_disturbance_noise(true_q_d: f64, seed: u64) -> f64 {
    let (q, r) = (1e-3, 1e-2);
    let mut filter = LiftedKalmanFilter::new(
        system(mat(1, 1, &[0.8]), mat(1, 1, &[0.0]), mat(1, 1, &[1.0])),
        DisturbanceModel::output_bias(1, 1),
        FilterSettings {
            disturbance_noise: mat(1, 1, &[1e-6]),
            disturbance_adaptation: Some(DisturbanceAdaptation { forgetting: 0.995 }),
            ..settings(mat(1, 1, &[q]), mat(1, 1, &[r]), 1)
        },
        &[0.0],
    )
    .expect("filter");
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut x, mut d) = (0.0, 0.0);
    let (steps, mut sum) = (40_000, 0.0);
    for k in 0..steps {
        x = 0.8 * x + q.sqrt() * normal(&mut rng);
        d += true_q_d.sqrt() * normal(&mut rng);
        filter.predict(&[0.0]).expect("predict");
        filter
            .update(&[x + d + r.sqrt() * normal(&mut rng)])
            .expect("update");
        if k >= steps / 2 {
            sum += filter.disturbance_noise()[(0, 0)];
        }
    }
    sum / (steps / 2) as f64
}

#[test]
fn the_adapted_disturbance_noise_converges_to_the_simulated_random_walk() {
    // Covariance matching has the true Q_d as its fixed point (K_d S K_d' = Q_d in steady
    // state): started 1000 x too low, the adapted value must reach the simulated 1e-3.
    let adapted = adapted_disturbance_noise(1e-3, 21);
    assert!(
        (adapted / 1e-3 - 1.0).abs() < 0.2,
        "adapted Q_d {adapted}, simulated 1e-3"
    );
    // A constant bias (true Q_d = 0): the innovations fall short of S and Q_d stays near its
    // floor, at least 50 times below the moving disturbance's 1e-3 (the decay towards the
    // floor slows as the gain shrinks with Q_d).
    let still = adapted_disturbance_noise(0.0, 22);
    assert!(still < 2e-5, "adapted Q_d {still} for a constant bias");
}

#[test]
fn a_replaced_measurement_noise_is_used_and_bad_ones_are_refused() {
    let mut filter = LiftedKalmanFilter::new(
        system(mat(1, 1, &[0.8]), mat(1, 1, &[1.0]), mat(1, 1, &[1.0])),
        DisturbanceModel::none(1, 1),
        settings(mat(1, 1, &[1e-3]), mat(1, 1, &[1e-2]), 0),
        &[0.0],
    )
    .expect("filter");
    filter
        .set_measurement_noise(mat(1, 1, &[0.25]).as_ref())
        .expect("a valid R");
    filter.predict(&[0.0]).expect("predict");
    let prior = filter.covariance()[(0, 0)];
    filter.update(&[1.0]).expect("update");
    // S = P- + R with the new R (closed form for a scalar).
    assert!((filter.innovation_covariance()[(0, 0)] - (prior + 0.25)).abs() < 1e-15);
    for (bad, what) in [
        (mat(1, 1, &[-1.0]), "negative"),
        (mat(1, 1, &[f64::NAN]), "NaN"),
        (mat(2, 2, &[1.0, 0.0, 0.0, 1.0]), "2 x 2"),
    ] {
        assert!(
            filter.set_measurement_noise(bad.as_ref()).is_err(),
            "{what} R accepted"
        );
        assert_eq!(
            filter.measurement_noise()[(0, 0)],
            0.25,
            "{what} R changed R"
        );
    }
}
