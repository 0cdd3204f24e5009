//! Criterion bench of the least-squares fit (eqs. 17-20) against the number of snapshot pairs
//! and the regressor size: QR of `[Phi | Y]` up to 20,000 rows, the streaming normal
//! equations for 200,000.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use faer::Mat;
use koopman_edmd::{NormalEquations, solve_qr};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Duration;

fn problem(rows: usize, lifted: usize, seed: u64) -> (Mat<f64>, Mat<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // Regressor: lifted state plus two inputs; targets: the next lifted state.
    let phi = Mat::from_fn(rows, lifted + 2, |_, _| rng.random_range(-1.0..1.0));
    let y = Mat::from_fn(rows, lifted, |_, _| rng.random_range(-1.0..1.0));
    (phi, y)
}

fn fit(c: &mut Criterion) {
    faer::set_global_parallelism(faer::Par::Seq);
    let mut group = c.benchmark_group("fit");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    for (rows, lifted) in [
        (2_000, 20),
        (2_000, 50),
        (20_000, 20),
        (20_000, 50),
        (20_000, 100),
    ] {
        let (phi, y) = problem(rows, lifted, 1);
        group.bench_with_input(
            BenchmarkId::new("qr", format!("{rows}x{lifted}")),
            &(phi, y),
            |b, (phi, y)| b.iter(|| solve_qr(phi.as_ref(), y.as_ref(), 0.0).expect("fit")),
        );
    }
    for (rows, lifted) in [(20_000, 50), (200_000, 50)] {
        let (phi, y) = problem(rows, lifted, 2);
        group.bench_with_input(
            BenchmarkId::new("normal_equations", format!("{rows}x{lifted}")),
            &(phi, y),
            |b, (phi, y)| {
                b.iter(|| {
                    let mut normal = NormalEquations::new(phi.ncols(), y.ncols());
                    let block = 10_000;
                    for start in (0..phi.nrows()).step_by(block) {
                        let len = block.min(phi.nrows() - start);
                        normal
                            .add(phi.subrows(start, len), y.subrows(start, len))
                            .expect("block");
                    }
                    normal.solve(0.0).expect("fit")
                })
            },
        );
    }
    group.finish();
}

criterion_group!(benches, fit);
criterion_main!(benches);
