//! Test fixtures shared by the stability tests: runs of a known linear system and a matrix
//! from rows.

use faer::Mat;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tracking_core::{Dataset, Run};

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
                let x = outputs.last().expect("non-empty");
                let next = (0..n)
                    .map(|i| {
                        (0..n).map(|j| a[(i, j)] * x[j]).sum::<f64>()
                            + (0..m).map(|j| b[(i, j)] * u[j]).sum::<f64>()
                            + noise * rng.random_range(-1.0..1.0)
                    })
                    .collect();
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

pub fn matrix(rows: &[&[f64]]) -> Mat<f64> {
    Mat::from_fn(rows.len(), rows[0].len(), |i, j| rows[i][j])
}
