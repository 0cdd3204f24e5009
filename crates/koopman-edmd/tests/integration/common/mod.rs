//! Test fixtures shared by the integration tests: seeded runs, runs of a known system (any
//! step, or a linear one with noise, or the scalar unstable system several tests fit), the
//! spec on the outputs alone with a stability option, a matrix from rows, scalar least
//! squares in closed form, and the check every stable fit of an unstable system must pass.

use faer::Mat;
use koopman_edmd::{
    CONSTRAINED_LS_MARGIN, KoopmanModel, ModelSpec, Observable, Scaling, Stability,
    StabilityReport, spectral_radius,
};
use proptest::test_runner::TestCaseError;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::ops::RangeInclusive;
use tracking_core::{Dataset, Run};

/// `count` runs at sample time `dt`, each run's `(outputs, inputs)` made by `run` from one
/// generator seeded with `seed`, so that the runs draw from it one after the other.
pub fn seeded_runs(
    count: usize,
    dt: f64,
    seed: u64,
    mut run: impl FnMut(&mut ChaCha8Rng) -> (Vec<Vec<f64>>, Vec<Vec<f64>>),
) -> Dataset {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let runs = (0..count)
        .map(|_| {
            let (outputs, inputs) = run(&mut rng);
            Run {
                dt,
                outputs,
                inputs,
            }
        })
        .collect();
    Dataset { runs }
}

/// Runs of `x+ = step(x, u, rng)` from random states under random inputs in [-1, 1], every
/// draw (states, inputs, and what `step` draws) from one seeded generator.
pub fn simulate(
    runs: usize,
    steps: usize,
    n: usize,
    m: usize,
    seed: u64,
    step: impl Fn(&[f64], &[f64], &mut ChaCha8Rng) -> Vec<f64>,
) -> Dataset {
    seeded_runs(runs, 0.1, seed, |rng| {
        let mut outputs = vec![
            (0..n)
                .map(|_| rng.random_range(-1.0..1.0))
                .collect::<Vec<f64>>(),
        ];
        let mut inputs = Vec::new();
        for _ in 0..steps {
            let u: Vec<f64> = (0..m).map(|_| rng.random_range(-1.0..1.0)).collect();
            let next = step(outputs.last().expect("non-empty"), &u, rng);
            outputs.push(next);
            inputs.push(u);
        }
        (outputs, inputs)
    })
}

/// Runs of `x+ = A x + B u + noise` (noise uniform in `+-noise`) from random states under
/// random inputs in [-1, 1].
pub fn linear_runs(
    a: &Mat<f64>,
    b: &Mat<f64>,
    runs: usize,
    steps: usize,
    noise: f64,
    seed: u64,
) -> Dataset {
    let (n, m) = (a.nrows(), b.ncols());
    simulate(runs, steps, n, m, seed, |x, u, rng| {
        (0..n)
            .map(|i| {
                (0..n).map(|j| a[(i, j)] * x[j]).sum::<f64>()
                    + (0..m).map(|j| b[(i, j)] * u[j]).sum::<f64>()
                    + noise * rng.random_range(-1.0..1.0)
            })
            .collect()
    })
}

/// 12 short runs (15 steps, so that the unstable modes stay within floating-point range; noise
/// 1e-3) of a random `3 x 3` `A` scaled to spectral radius `growth` and a random `3 x 2` `B`;
/// the property-test case is rejected (as by `prop_assume!`) when the drawn matrix has
/// a radius too small to scale.
pub fn random_unstable_runs(seed: u64, growth: f64) -> Result<Dataset, TestCaseError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let raw = Mat::from_fn(3, 3, |_, _| rng.random_range(-1.0..1.0));
    let radius = spectral_radius(raw.as_ref()).expect("eigenvalues");
    if radius <= 1e-3 {
        return Err(TestCaseError::reject(
            "the drawn A has a radius too small to scale",
        ));
    }
    let a = Mat::from_fn(3, 3, |i, j| raw[(i, j)] * growth / radius);
    let b = Mat::from_fn(3, 2, |_, _| rng.random_range(-1.0..1.0));
    Ok(linear_runs(&a, &b, 12, 15, 1e-3, seed))
}

pub fn matrix(rows: &[&[f64]]) -> Mat<f64> {
    Mat::from_fn(rows.len(), rows[0].len(), |i, j| rows[i][j])
}

/// The spec on the outputs alone, unscaled, with `stability`.
pub fn output_spec(stability: Stability) -> ModelSpec {
    ModelSpec {
        scaling: Scaling::None,
        stability,
        ..ModelSpec::with_observables(vec![Observable::Output])
    }
}

/// `x+ = 1.05 x + 0.5 u + noise` (noise 0.01): 3 runs of 100 steps, seed 5.
pub fn scalar_unstable_runs() -> Dataset {
    linear_runs(&matrix(&[&[1.05]]), &matrix(&[&[0.5]]), 3, 100, 0.01, 5)
}

/// [`scalar_unstable_runs`] fitted with `spec`: the data, the model and its stability report.
pub fn fit_scalar_unstable(spec: &ModelSpec) -> (Dataset, KoopmanModel, StabilityReport) {
    let data = scalar_unstable_runs();
    let model = KoopmanModel::fit(&data, spec).expect("fit");
    let report = model.training().stability.clone().expect("report");
    (data, model, report)
}

/// Where the constrained least squares leaves the `a` of a scalar unstable system: between
/// the constraint's bound (`1 - margin`) and the stopping radius (`1 - margin / 2`).
pub fn refined_scalar_a() -> RangeInclusive<f64> {
    1.0 - CONSTRAINED_LS_MARGIN..=1.0 - 0.5 * CONSTRAINED_LS_MARGIN
}

/// The least-squares coefficient `sum r t / sum r^2` over every step of scalar runs, where
/// `regression(x, u, x+)` gives the step's regressor `r` and target `t`.
pub fn scalar_least_squares(
    data: &Dataset,
    regression: impl Fn(f64, f64, f64) -> (f64, f64),
) -> f64 {
    let (mut rr, mut rt) = (0.0, 0.0);
    for run in &data.runs {
        for k in 0..run.inputs.len() {
            let (r, t) = regression(run.outputs[k][0], run.inputs[k][0], run.outputs[k + 1][0]);
            rr += r * r;
            rt += r * t;
        }
    }
    rt / rr
}

/// Fits `data` with `spec`, stores the model and loads it back, and checks what every stable
/// option promises of an unstable system: the stored `A` has `rho <= 1`, and its report gives
/// a least-squares radius above 1 and the stored radius. Returns the loaded model's report.
pub fn stored_fit_is_stable(
    data: &Dataset,
    spec: &ModelSpec,
) -> Result<StabilityReport, TestCaseError> {
    use proptest::prop_assert;
    use tracking_core::LiftedModel;
    let model = KoopmanModel::fit(data, spec).expect("fit");
    let stored = KoopmanModel::from_bytes(&model.to_bytes().expect("bytes")).expect("load");
    let rho = spectral_radius(stored.a()).expect("eigenvalues");
    prop_assert!(rho <= 1.0, "rho {rho}");
    let report = stored.training().stability.clone().expect("report");
    prop_assert!(report.radius_before > 1.0);
    prop_assert!(
        report.radius_after == rho,
        "{} against {rho}",
        report.radius_after
    );
    Ok(report)
}
