//! The step's cheap products against the dense ones, computed here by plain triple loops:
//! the prediction `A_a(u') P A_a(u')' + diag(Q, Q_d)` of a bilinear system with a drift
//! disturbance, and a frame change `T P T'` with a block-structured `T` (rotation blocks,
//! a shifted angle, identity elsewhere, known zero blocks), each to `1e-12`.

use faer::{Mat, MatRef};
use lifted_estimator::{
    DisturbanceModel, FilterSettings, LiftedKalmanFilter, LiftedSystem, MeasurementNoise,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// States, inputs, outputs of the test system.
const N: usize = 7;
const M: usize = 2;
const P: usize = 3;

fn random(rng: &mut ChaCha8Rng, rows: usize, cols: usize, scale: f64) -> Mat<f64> {
    Mat::from_fn(rows, cols, |_, _| scale * (2.0 * rng.random::<f64>() - 1.0))
}

/// `G G' + shift I`: symmetric positive definite.
fn spd(rng: &mut ChaCha8Rng, n: usize, shift: f64) -> Mat<f64> {
    let g = random(rng, n, n, 1.0);
    Mat::from_fn(n, n, |i, j| {
        (0..n).map(|k| g[(i, k)] * g[(j, k)]).sum::<f64>() + if i == j { shift } else { 0.0 }
    })
}

/// `a b`, by the definition.
fn dense_product(a: &Mat<f64>, b: &Mat<f64>) -> Mat<f64> {
    Mat::from_fn(a.nrows(), b.ncols(), |i, j| {
        (0..a.ncols()).map(|k| a[(i, k)] * b[(k, j)]).sum()
    })
}

fn transpose(a: &Mat<f64>) -> Mat<f64> {
    Mat::from_fn(a.ncols(), a.nrows(), |i, j| a[(j, i)])
}

/// A bilinear system (`A`, `B`, `C` selecting the first three states, two `N_i`), the
/// output-drift disturbance, and a filter started at a random `P_0`; also `A_a(u')`'s parts.
struct Setup {
    filter: LiftedKalmanFilter,
    a: Mat<f64>,
    bilinear: Vec<Mat<f64>>,
    b: Mat<f64>,
    b_d: Mat<f64>,
    q: Mat<f64>,
    q_d: Mat<f64>,
    p0: Mat<f64>,
    z0: Vec<f64>,
}

fn setup(seed: u64) -> Setup {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let a = random(&mut rng, N, N, 0.4);
    let b = random(&mut rng, N, M, 1.0);
    let c = Mat::from_fn(P, N, |i, j| if i == j { 1.0 } else { 0.0 });
    let bilinear = vec![random(&mut rng, N, N, 0.1), random(&mut rng, N, N, 0.1)];
    let system = LiftedSystem {
        a: a.clone(),
        b: b.clone(),
        c: c.clone(),
        bilinear: bilinear.clone(),
    };
    let disturbance = DisturbanceModel::output_drift(&c).expect("drift model");
    let b_d = disturbance.b_d.clone();
    let q = spd(&mut rng, N, 0.1) * 1e-2;
    let q_d = spd(&mut rng, P, 0.1) * 1e-3;
    let full_p0 = spd(&mut rng, N + P, 0.5);
    let p0 = full_p0.clone();
    let z0: Vec<f64> = (0..N).map(|_| 2.0 * rng.random::<f64>() - 1.0).collect();
    let settings = FilterSettings {
        process_noise: q.clone(),
        disturbance_noise: q_d.clone(),
        disturbance_adaptation: None,
        measurement_noise: MeasurementNoise::Fixed(Mat::<f64>::identity(P, P) * 1e-2),
        initial_state_covariance: Mat::from_fn(N, N, |i, j| full_p0[(i, j)]),
        initial_disturbance_covariance: Mat::from_fn(P, P, |i, j| full_p0[(N + i, N + j)]),
        wrapped_outputs: vec![2],
    };
    let filter = LiftedKalmanFilter::new(system, disturbance, settings, &z0).expect("filter");
    // The filter starts with blockdiag(P_0, P_d0): the cross block of the random matrix is
    // not given to it.
    let p0 = Mat::from_fn(N + P, N + P, |i, j| {
        if (i < N) == (j < N) { p0[(i, j)] } else { 0.0 }
    });
    Setup {
        filter,
        a,
        bilinear,
        b,
        b_d,
        q,
        q_d,
        p0,
        z0,
    }
}

/// Every entry of `got` within [`assert_close`]'s tolerance of `expected`'s.
fn assert_matrix_close(what: &str, got: MatRef<'_, f64>, expected: &Mat<f64>) {
    assert_eq!(
        (got.nrows(), got.ncols()),
        (expected.nrows(), expected.ncols()),
        "{what}"
    );
    for i in 0..expected.nrows() {
        for j in 0..expected.ncols() {
            assert_close(&format!("{what}[{i}, {j}]"), got[(i, j)], expected[(i, j)]);
        }
    }
}

fn assert_close(what: &str, got: f64, expected: f64) {
    assert!(
        (got - expected).abs() <= 1e-12 * expected.abs().max(1.0),
        "{what}: {got} against {expected}"
    );
}

#[test]
fn the_prediction_equals_the_dense_product_of_the_bilinear_augmented_model() {
    let mut s = setup(11);
    let u = [0.7, -0.3];
    s.filter.predict(&u).expect("predict");
    let nx = N + P;
    // A_a(u') = [A + sum u_i N_i, B_d; 0, I] by its definition.
    let a_u = Mat::from_fn(nx, nx, |i, j| match (i < N, j < N) {
        (true, true) => s.a[(i, j)] + u[0] * s.bilinear[0][(i, j)] + u[1] * s.bilinear[1][(i, j)],
        (true, false) => s.b_d[(i, j - N)],
        (false, false) if i == j => 1.0,
        _ => 0.0,
    });
    let mut expected = dense_product(&dense_product(&a_u, &s.p0), &transpose(&a_u));
    for i in 0..nx {
        for j in 0..nx {
            expected[(i, j)] += match (i < N, j < N) {
                (true, true) => s.q[(i, j)],
                (false, false) => s.q_d[(i - N, j - N)],
                _ => 0.0,
            };
        }
    }
    assert_matrix_close("P-", s.filter.covariance(), &expected);
    for i in 0..N {
        let value: f64 = (0..N).map(|j| a_u[(i, j)] * s.z0[j]).sum::<f64>()
            + (0..M).map(|j| s.b[(i, j)] * u[j]).sum::<f64>();
        assert_close(&format!("x-[{i}]"), s.filter.state()[i], value);
    }
}

#[test]
fn a_block_structured_frame_change_equals_the_dense_congruence() {
    let mut s = setup(23);
    // After a predict and an update, so that P is full (no zero blocks left from P_0).
    s.filter.predict(&[0.2, 0.1]).expect("predict");
    s.filter.update(&[0.3, -0.2, 0.05]).expect("update");
    let before = s.filter.covariance().to_owned();
    let x_before = s.filter.augmented_state().to_vec();
    let nx = N + P;
    let (sin, cos) = 0.37_f64.sin_cos();
    // Rotations of the pairs (0, 1) and (3, 4) and of the drift's (N, N + 1), a scaled
    // coordinate 5, state 2 shifted by state 6 (an angle moved by another coordinate), and
    // row 6 zero (a known zero block: the coordinate is forgotten).
    let mut t = Mat::<f64>::identity(nx, nx);
    for (x, y) in [(0, 1), (3, 4), (N, N + 1)] {
        t[(x, x)] = cos;
        t[(x, y)] = sin;
        t[(y, x)] = -sin;
        t[(y, y)] = cos;
    }
    t[(5, 5)] = 0.5;
    t[(2, 6)] = 1.0;
    t[(6, 6)] = 0.0;
    let offset: Vec<f64> = (0..nx).map(|i| 0.01 * i as f64).collect();
    s.filter.transform(&t, &offset).expect("transform");
    let expected = dense_product(&dense_product(&t, &before), &transpose(&t));
    let covariance = s.filter.covariance();
    assert_matrix_close("T P T'", covariance, &expected);
    for i in 0..nx {
        let value = offset[i] + (0..nx).map(|j| t[(i, j)] * x_before[j]).sum::<f64>();
        assert_close(&format!("x[{i}]"), s.filter.augmented_state()[i], value);
    }
    // The forgotten coordinate's row and column are exactly zero.
    for j in 0..nx {
        assert_eq!(covariance[(6, j)], 0.0);
        assert_eq!(covariance[(j, 6)], 0.0);
    }
}
