//! The hand-written kernels of `src/dense.rs` against faer's at the condensed QP's sizes: the
//! triangular solve of `U0 = -H^-1 g` (`m N` = 20, 40, 60) and the eigen-decomposition of the
//! `3 x 3` terminal system the dual active-set solver makes at every iteration with an active
//! cone. Run with `cargo bench -p mpc-qp --bench kernels`.

#[allow(dead_code, unused_imports)]
#[path = "../src/dense.rs"]
mod dense;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::evd::{ComputeEigenvectors, self_adjoint_evd, self_adjoint_evd_scratch};
use faer::linalg::triangular_solve::solve_lower_triangular_in_place;
use faer::{Mat, Par};
use std::hint::black_box;
use std::time::Duration;

/// A well-conditioned lower-triangular factor, row-major and as a faer matrix.
fn factor(n: usize) -> (Vec<f64>, Mat<f64>) {
    let entry = |i: usize, j: usize| -> f64 {
        if i == j {
            2.0 + (i % 7) as f64 * 0.1
        } else if j < i {
            ((i * 31 + j * 17) % 11) as f64 * 0.01 - 0.05
        } else {
            0.0
        }
    };
    let rows = (0..n * n).map(|k| entry(k / n, k % n)).collect();
    (rows, Mat::from_fn(n, n, entry))
}

fn triangular(c: &mut Criterion) {
    let mut group = c.benchmark_group("forward_solve");
    for n in [20, 40, 60] {
        let (rows, mat) = factor(n);
        let rhs: Vec<f64> = (0..n).map(|i| (i as f64).sin()).collect();
        let mut values = rhs.clone();
        group.bench_function(BenchmarkId::new("dense", n), |b| {
            b.iter(|| {
                values.copy_from_slice(&rhs);
                dense::forward_solve(black_box(&rows), n, &mut values);
                black_box(values[n - 1])
            })
        });
        let mut column = Mat::<f64>::zeros(n, 1);
        group.bench_function(BenchmarkId::new("faer", n), |b| {
            b.iter(|| {
                for (i, value) in rhs.iter().enumerate() {
                    column[(i, 0)] = *value;
                }
                solve_lower_triangular_in_place(black_box(mat.as_ref()), column.as_mut(), Par::Seq);
                black_box(column[(n - 1, 0)])
            })
        });
    }
    group.finish();
}

fn eigen(c: &mut Criterion) {
    let mut group = c.benchmark_group("symmetric_eigen_3x3");
    let matrix = [2.0, 0.3, -0.1, 0.3, 1.5, 0.2, -0.1, 0.2, 0.7];
    let mut work = matrix;
    let mut vectors = [0.0; 9];
    group.bench_function("dense_jacobi", |b| {
        b.iter(|| {
            work = matrix;
            dense::symmetric_eigen(black_box(&mut work), 3, &mut vectors);
            black_box(work[8])
        })
    });
    let a = Mat::from_fn(3, 3, |i, j| matrix[i * 3 + j]);
    let mut s = Mat::<f64>::zeros(3, 1);
    let mut u = Mat::<f64>::zeros(3, 3);
    let mut buffer = MemBuffer::new(self_adjoint_evd_scratch::<f64>(
        3,
        ComputeEigenvectors::Yes,
        Par::Seq,
        Default::default(),
    ));
    group.bench_function("faer_self_adjoint_evd", |b| {
        b.iter(|| {
            self_adjoint_evd(
                black_box(a.as_ref()),
                s.as_mut().col_mut(0).as_diagonal_mut(),
                Some(u.as_mut()),
                Par::Seq,
                MemStack::new(&mut buffer),
                Default::default(),
            )
            .expect("symmetric");
            black_box(s[(2, 0)])
        })
    });
    group.finish();
}

criterion_group! {
    name = kernels;
    config = Criterion::default()
        .measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(500))
        .sample_size(30);
    targets = triangular, eigen
}
criterion_main!(kernels);
