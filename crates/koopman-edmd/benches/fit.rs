//! Criterion bench of the least-squares fit (eqs. 17-20) against the number of snapshot pairs
//! and the regressor size: QR of `[Phi | Y]` from 2,000 to 200,000 rows, the blocked normal
//! equations for 20,000 rows however the rows arrive and for 200,000, the bare `Phi' Y` and
//! `Phi' Phi` products (full and lower triangle) that set the machine's rate for this shape,
//! `add` alone and the squared norm of `Y` to see where the rest of the time goes; and the
//! whole `KoopmanModel::fit` from 2,000 to 200,000 snapshot pairs and 20 to 100 lifted
//! coordinates.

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

/// Accumulates `phi`, `y` passed in blocks of `block` rows, then solves.
fn normal_fit(phi: &Mat<f64>, y: &Mat<f64>, block: usize) -> koopman_edmd::Regression {
    let mut normal = NormalEquations::new(phi.ncols(), y.ncols());
    for start in (0..phi.nrows()).step_by(block) {
        let len = block.min(phi.nrows() - start);
        normal
            .add(phi.subrows(start, len), y.subrows(start, len))
            .expect("block");
    }
    normal.solve(0.0).expect("fit")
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
        (200_000, 50),
    ] {
        let (phi, y) = problem(rows, lifted, 1);
        group.bench_with_input(
            BenchmarkId::new("qr", format!("{rows}x{lifted}")),
            &(phi, y),
            |b, (phi, y)| b.iter(|| solve_qr(phi.as_ref(), y.as_ref(), 0.0).expect("fit")),
        );
    }
    // Rows passed one at a time, per 10 s run at 0.02 s (500, as `KoopmanModel::fit` passes a
    // run), and all at once.
    let (phi, y) = problem(20_000, 50, 2);
    for block in [1, 500, 20_000] {
        group.bench_with_input(
            BenchmarkId::new("normal_equations", format!("20000x50/blocks_of_{block}")),
            &(&phi, &y),
            |b, (phi, y)| b.iter(|| normal_fit(phi, y, block)),
        );
    }
    group.bench_with_input(
        BenchmarkId::new("product_phi_t_y", "20000x50"),
        &(&phi, &y),
        |b, (phi, y)| b.iter(|| phi.transpose() * *y),
    );
    group.bench_with_input(
        BenchmarkId::new("product_phi_t_phi", "20000x50"),
        &&phi,
        |b, phi| b.iter(|| phi.transpose() * *phi),
    );
    group.bench_with_input(
        BenchmarkId::new("product_phi_t_phi_lower", "20000x50"),
        &&phi,
        |b, phi| {
            b.iter(|| {
                use faer::linalg::matmul::triangular::{BlockStructure, matmul};
                let mut g = Mat::<f64>::zeros(phi.ncols(), phi.ncols());
                matmul(
                    g.as_mut(),
                    BlockStructure::TriangularLower,
                    faer::Accum::Replace,
                    phi.transpose(),
                    BlockStructure::Rectangular,
                    *phi,
                    BlockStructure::Rectangular,
                    1.0,
                    faer::Par::Seq,
                );
                g
            })
        },
    );
    group.bench_with_input(
        BenchmarkId::new("add_only", "20000x50"),
        &(&phi, &y),
        |b, (phi, y)| {
            b.iter(|| {
                let mut normal = NormalEquations::new(phi.ncols(), y.ncols());
                normal.add(phi.as_ref(), y.as_ref()).expect("add");
                normal
            })
        },
    );
    group.bench_with_input(BenchmarkId::new("norm_only", "20000x50"), &&y, |b, y| {
        b.iter(|| y.squared_norm_l2())
    });
    let (phi, y) = problem(200_000, 50, 3);
    group.bench_with_input(
        BenchmarkId::new("normal_equations", "200000x50/blocks_of_10000"),
        &(&phi, &y),
        |b, (phi, y)| b.iter(|| normal_fit(phi, y, 10_000)),
    );
    group.finish();
}

/// `count` runs of 500 transitions of a nonlinear three-state system with two random inputs.
fn runs(count: usize, seed: u64) -> tracking_core::Dataset {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let runs = (0..count)
        .map(|_| {
            let mut x = [0.0f64; 3];
            let mut outputs = vec![x.to_vec()];
            let mut inputs = Vec::new();
            for _ in 0..500 {
                let u = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
                x = [
                    0.9 * x[0] + 0.1 * x[1].sin() + 0.05 * u[0],
                    0.8 * x[1] + 0.1 * x[0] * x[2] + 0.05 * u[1],
                    0.95 * x[2] + 0.05 * u[0] * u[1],
                ];
                outputs.push(x.to_vec());
                inputs.push(u.to_vec());
            }
            tracking_core::Run {
                dt: 0.02,
                outputs,
                inputs,
            }
        })
        .collect();
    tracking_core::Dataset { runs }
}

/// The whole `KoopmanModel::fit` (lifting, scaling, regression, C, diagnostics) with a lifting
/// of the state, a constant and Gaussian RBFs: 20,000 snapshot pairs (40 runs) and 48 lifted
/// coordinates (a 50-column regressor) with each solver, and with QR 2,000 and 200,000 pairs
/// at 48 coordinates and 20,000 pairs at 20 and 100.
fn whole_fit(c: &mut Criterion) {
    use koopman_edmd::{CentreSelection, KoopmanModel, ModelSpec, Observable, RbfKernel, Solver};
    faer::set_global_parallelism(faer::Par::Seq);
    let spec = |solver, rbfs| {
        let observables = vec![
            Observable::Output,
            Observable::Constant,
            Observable::Rbf {
                kernel: RbfKernel::Gaussian,
                count: rbfs,
                width: 0.5,
                components: vec![0, 1, 2],
                selection: CentreSelection::RandomSamples,
                seed: 1,
                centres: None,
            },
        ];
        ModelSpec {
            solver,
            ridge: 1e-8,
            ..ModelSpec::with_observables(observables)
        }
    };
    let mut group = c.benchmark_group("whole_fit");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(3));
    let cases = [
        ("qr", Solver::Qr, 40, 44),
        ("normal_equations", Solver::NormalEquations, 40, 44),
        ("qr", Solver::Qr, 4, 44),
        ("qr", Solver::Qr, 40, 16),
        ("qr", Solver::Qr, 40, 96),
        ("qr", Solver::Qr, 400, 44),
    ];
    for (name, solver, run_count, rbfs) in cases {
        let data = runs(run_count, 7);
        let spec = spec(solver, rbfs);
        // Pairs x regressor columns (lifted = rbfs + 4, plus two inputs).
        let label = format!("{}x{}", run_count * 500, rbfs + 6);
        group.bench_function(BenchmarkId::new(name, label), |b| {
            b.iter(|| KoopmanModel::fit(&data, &spec).expect("fit"))
        });
    }
    group.finish();
}

criterion_group!(benches, fit, whole_fit);
criterion_main!(benches);
