//! The covariance of the estimate's deviation from the model's open-loop prediction
//! (`LiftedKalmanFilter::start_deviation`) against numbers from outside it: the telescoped
//! steady-state closed form `sum_{i<T} A^i Q A^i' + A^T P+ A^T' - P+`, and Monte Carlo
//! simulations of an exact linear model (the sample covariance of the deviation, for both
//! sources), and the frame change moving it like the covariance.

use faer::Mat;
use lifted_estimator::{
    DeviationSource, DisturbanceModel, FilterSettings, LiftedKalmanFilter, LiftedSystem,
    MeasurementNoise,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn mat(rows: usize, cols: usize, values: &[f64]) -> Mat<f64> {
    Mat::from_fn(rows, cols, |i, j| values[i * cols + j])
}

fn diagonal(values: &[f64]) -> Mat<f64> {
    Mat::from_fn(values.len(), values.len(), |i, j| {
        if i == j { values[i] } else { 0.0 }
    })
}

/// A standard normal sample (Box-Muller).
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// A 3-state system with 2 outputs, one input, with an integrator (the first state, like a
/// position) so that the deviation grows with the interval.
struct System {
    a: Mat<f64>,
    b: Mat<f64>,
    c: Mat<f64>,
    q: [f64; 3],
    r: [f64; 2],
}

fn system() -> System {
    System {
        a: mat(3, 3, &[1.0, 0.1, 0.0, 0.0, 0.9, 0.1, 0.0, -0.2, 0.7]),
        b: mat(3, 1, &[0.0, 0.05, 0.1]),
        c: mat(2, 3, &[1.0, 0.0, 0.0, 0.0, 0.0, 1.0]),
        q: [1e-4, 4e-4, 1e-3],
        r: [4e-2, 1e-2],
    }
}

fn filter(source: DeviationSource) -> LiftedKalmanFilter {
    let System { a, b, c, q, r } = system();
    let mut filter = LiftedKalmanFilter::new(
        LiftedSystem {
            a,
            b,
            c,
            bilinear: Vec::new(),
        },
        DisturbanceModel::none(3, 2),
        FilterSettings {
            process_noise: diagonal(&q),
            disturbance_noise: Mat::zeros(0, 0),
            disturbance_adaptation: None,
            measurement_noise: MeasurementNoise::Fixed(diagonal(&r)),
            initial_state_covariance: Mat::identity(3, 3),
            initial_disturbance_covariance: Mat::zeros(0, 0),
            wrapped_outputs: Vec::new(),
        },
        &[0.0; 3],
    )
    .expect("filter");
    filter.set_deviation_source(source);
    filter
}

fn matrix_power(a: &Mat<f64>, power: usize) -> Mat<f64> {
    let mut result = Mat::<f64>::identity(a.nrows(), a.ncols());
    for _ in 0..power {
        result = a * &result;
    }
    result
}

#[test]
fn the_steady_state_recursion_equals_the_telescoped_closed_form() {
    let mut filter = filter(DeviationSource::Innovation);
    // The covariance does not depend on the data: any measurements bring it to steady state.
    for k in 0..3000 {
        filter.predict(&[(k as f64 * 0.1).sin()]).expect("predict");
        filter.update(&[0.0, 0.0]).expect("update");
    }
    let posterior = filter.covariance().to_owned();
    filter.start_deviation();
    let System { a, q, .. } = system();
    let q = diagonal(&q);
    for horizon in 1..=12 {
        filter.predict(&[0.3]).expect("predict");
        filter.update(&[0.1, -0.2]).expect("update");
        let mut expected = Mat::<f64>::zeros(3, 3);
        for i in 0..horizon {
            let power = matrix_power(&a, i);
            expected += &power * &q * power.transpose();
        }
        let power = matrix_power(&a, horizon);
        expected += &power * &posterior * power.transpose();
        expected -= &posterior;
        let tracked = filter.deviation_covariance().expect("tracked");
        for i in 0..3 {
            for j in 0..3 {
                assert!(
                    (tracked[(i, j)] - expected[(i, j)]).abs() < 1e-9,
                    "T = {horizon}, ({i}, {j}): {} against {}",
                    tracked[(i, j)],
                    expected[(i, j)]
                );
            }
        }
    }
    // A reset stops the tracking.
    filter.reset(&[0.0; 3]).expect("reset");
    assert!(filter.deviation_covariance().is_none());
}

/// Simulates `plans` plans of `horizon` steps on the exact model (process noise only when
/// `process_noise`), and returns, per interval `i = 1..=horizon`, the mean of
/// `d_y' (C Sigma_i C')^-1 d_y` over the plans, with `d_y` the output estimate's deviation
/// from the open-loop prediction started from the estimate at the plan's first step.
fn normalised_deviation_means(
    source: DeviationSource,
    process_noise: bool,
    plans: usize,
    horizon: usize,
    seed: u64,
) -> Vec<f64> {
    let System { a, b, c, q, r } = system();
    let mut filter = filter(source);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut x = [0.0; 3];
    let mut sums = vec![0.0; horizon];
    let mut step = |filter: &mut LiftedKalmanFilter, x: &mut [f64; 3], u: f64| {
        let mut next = [0.0; 3];
        for i in 0..3 {
            next[i] = (0..3).map(|j| a[(i, j)] * x[j]).sum::<f64>() + b[(i, 0)] * u;
            if process_noise {
                next[i] += q[i].sqrt() * normal(&mut rng);
            }
        }
        *x = next;
        let y: Vec<f64> = (0..2)
            .map(|i| (0..3).map(|j| c[(i, j)] * x[j]).sum::<f64>() + r[i].sqrt() * normal(&mut rng))
            .collect();
        filter.predict(&[u]).expect("predict");
        filter.update(&y).expect("update");
    };
    let mut k = 0usize;
    for _ in 0..200 {
        step(&mut filter, &mut x, 0.0);
        k += 1;
    }
    for _ in 0..plans {
        filter.start_deviation();
        let mut predicted = filter.state().to_vec();
        for interval in 0..horizon {
            let u = (k as f64 * 0.05).sin();
            step(&mut filter, &mut x, u);
            k += 1;
            predicted = (0..3)
                .map(|i| (0..3).map(|j| a[(i, j)] * predicted[j]).sum::<f64>() + b[(i, 0)] * u)
                .collect();
            let estimate = filter.state();
            let d: Vec<f64> = (0..2)
                .map(|i| {
                    (0..3)
                        .map(|j| c[(i, j)] * (estimate[j] - predicted[j]))
                        .sum()
                })
                .collect();
            let mut s = [0.0; 4];
            filter
                .deviation_output_covariance(&mut s)
                .expect("covariance");
            let det = s[0] * s[3] - s[1] * s[2];
            let statistic =
                (s[3] * d[0] * d[0] - 2.0 * s[1] * d[0] * d[1] + s[0] * d[1] * d[1]) / det;
            sums[interval] += statistic;
        }
    }
    sums.iter().map(|s| s / plans as f64).collect()
}

#[test]
fn the_deviation_covariance_is_the_simulated_one_for_either_noise_source() {
    // Chi-square with 2 degrees of freedom: mean 2, standard deviation 2; the plans are
    // independent (the deviation restarts at zero and the innovations are white), so the
    // mean over 3000 plans has a standard deviation of 2 / sqrt(3000) = 0.037: 0.15 is four.
    let plans = 3000;
    for (source, process_noise) in [
        (DeviationSource::Innovation, true),
        (DeviationSource::Measurement, false),
    ] {
        let means = normalised_deviation_means(source, process_noise, plans, 10, 11);
        for (i, mean) in means.iter().enumerate() {
            assert!(
                (mean - 2.0).abs() < 0.15,
                "{source:?}, interval {}: mean {mean}",
                i + 1
            );
        }
    }
    // The measurement-only covariance with the process noise present is too small: the
    // statistic's mean is well above 2 at the longer intervals (3.2 at the tenth: what the
    // trigger is to detect); the innovation covariance without it too large (1.3).
    let too_small = normalised_deviation_means(DeviationSource::Measurement, true, plans, 10, 12);
    assert!(too_small[9] > 2.6, "{too_small:?}");
    let too_large = normalised_deviation_means(DeviationSource::Innovation, false, plans, 10, 13);
    assert!(too_large[9] < 1.5, "{too_large:?}");
}

#[test]
fn a_change_of_coordinates_moves_the_deviation_covariance_by_congruence() {
    for source in [DeviationSource::Innovation, DeviationSource::Measurement] {
        let mut filter = filter(source);
        for k in 0..50 {
            filter.predict(&[(k as f64 * 0.2).cos()]).expect("predict");
            filter.update(&[0.05, 0.01]).expect("update");
        }
        filter.start_deviation();
        for _ in 0..4 {
            filter.predict(&[0.2]).expect("predict");
            filter.update(&[0.05, 0.01]).expect("update");
        }
        let before = filter.deviation_covariance().expect("tracked").to_owned();
        // A rotation of the first two coordinates and a shift.
        let (sin, cos) = 0.4_f64.sin_cos();
        let map = mat(3, 3, &[cos, sin, 0.0, -sin, cos, 0.0, 0.0, 0.0, 1.0]);
        filter
            .transform(&map, &[1.0, -2.0, 0.5])
            .expect("transform");
        let expected = &map * &before * map.transpose();
        let after = filter.deviation_covariance().expect("tracked");
        for i in 0..3 {
            for j in 0..3 {
                assert!((after[(i, j)] - expected[(i, j)]).abs() < 1e-12);
            }
        }
    }
}
