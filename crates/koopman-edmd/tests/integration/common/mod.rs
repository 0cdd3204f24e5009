//! Test fixtures shared by the integration tests: runs of a known system (any step, or a
//! linear one with noise), a matrix from rows, and the check every stable fit of an unstable
//! system must pass.

use faer::Mat;
use koopman_edmd::spectral_radius;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tracking_core::{Dataset, Run};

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
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let runs = (0..runs)
        .map(|_| {
            let mut outputs = vec![
                (0..n)
                    .map(|_| rng.random_range(-1.0..1.0))
                    .collect::<Vec<f64>>(),
            ];
            let mut inputs = Vec::new();
            for _ in 0..steps {
                let u: Vec<f64> = (0..m).map(|_| rng.random_range(-1.0..1.0)).collect();
                let next = step(outputs.last().expect("non-empty"), &u, &mut rng);
                outputs.push(next);
                inputs.push(u);
            }
            Run {
                dt: 0.1,
                outputs,
                inputs,
            }
        })
        .collect();
    Dataset { runs }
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

/// A random `3 x 3` `A` scaled to spectral radius `growth`, a random `3 x 2` `B`, and 12 short
/// runs of them (15 steps, so that the unstable modes stay within floating-point range; noise
/// 1e-3); `None` when the drawn matrix has a radius too small to scale.
pub fn random_unstable_runs(seed: u64, growth: f64) -> Option<(Mat<f64>, Mat<f64>, Dataset)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let raw = Mat::from_fn(3, 3, |_, _| rng.random_range(-1.0..1.0));
    let radius = spectral_radius(raw.as_ref()).expect("eigenvalues");
    if radius <= 1e-3 {
        return None;
    }
    let a = Mat::from_fn(3, 3, |i, j| raw[(i, j)] * growth / radius);
    let b = Mat::from_fn(3, 2, |_, _| rng.random_range(-1.0..1.0));
    let data = linear_runs(&a, &b, 12, 15, 1e-3, seed);
    Some((a, b, data))
}

pub fn matrix(rows: &[&[f64]]) -> Mat<f64> {
    Mat::from_fn(rows.len(), rows[0].len(), |i, j| rows[i][j])
}

/// Fits `data` with `spec`, stores the model and loads it back, and checks what every stable
/// option promises of an unstable system: the stored `A` has `rho <= 1`, and its report gives
/// a least-squares radius above 1 and the stored radius. Returns the loaded model's report.
pub fn stored_fit_is_stable(
    data: &Dataset,
    spec: &koopman_edmd::ModelSpec,
) -> Result<koopman_edmd::StabilityReport, proptest::test_runner::TestCaseError> {
    use koopman_edmd::KoopmanModel;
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
