//! Criterion bench of one condensed-QP solve (update of `q` and `b` plus solve) at horizons
//! 10, 20 and 30 with 2 inputs, on the kinematic bicycle linearised along the line `y = 5`.

#[path = "../tests/support/mod.rs"]
mod support;

use criterion::{BenchmarkId, Criterion, criterion_group};
use mpc_qp::{LiftedMpc, MpcConfig, QpInput};
use std::hint::black_box;
use std::sync::Arc;
use std::time::Duration;
use support::{Lifting, MatrixModel, line_reference};

/// Free response, reference outputs and reference inputs for lifted state `z` at `horizon`.
fn step_data(planner: &LiftedMpc, z: &[f64], horizon: usize) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let f = planner.prediction().f(horizon);
    let reference = line_reference(0.0, horizon + 1, 5.0, 0.1);
    let free = (0..3 * horizon)
        .map(|r| (0..z.len()).map(|c| f[(r, c)] * z[c]).sum())
        .collect();
    let outputs = reference[1..]
        .iter()
        .flat_map(|s| s.pose.to_array())
        .collect();
    let inputs = reference[..horizon]
        .iter()
        .flat_map(|s| s.command.to_vec())
        .collect();
    (free, outputs, inputs)
}

fn solve(c: &mut Criterion) {
    let model = Arc::new(MatrixModel::kinematic_linearisation(
        5.0,
        2.6,
        0.1,
        Lifting::WorldPose,
    ));
    let config = MpcConfig {
        max_horizon: 30,
        ..MpcConfig::default()
    };
    let mut planner = LiftedMpc::new(model, config).expect("valid planner");
    let previous = [5.0, 0.0];
    // The paper's start, 5 m off the line: rate bounds active, terminal slack in use.
    let far = [0.0, 0.0, 0.0, 1.0];
    // Half a metre off: rate bounds active for a few steps, terminal set reached.
    let near = [0.0, 4.5, 0.0, 1.0];
    // 3 cm off: the unconstrained minimiser is feasible.
    let close = [0.0, 4.97, 0.005, 1.0];
    let mut group = c.benchmark_group("condensed_qp");
    for horizon in [10, 20, 30] {
        for (name, z) in [("clarabel_far", far), ("clarabel_near", near)] {
            let (free, outputs, inputs) = step_data(&planner, &z, horizon);
            let problem = planner.problem(horizon).expect("qp");
            let input = QpInput {
                free_response: &free,
                reference_outputs: &outputs,
                reference_inputs: &inputs,
                previous_input: &previous,
            };
            let first = problem.solve_with_solver(&input).expect("solved");
            println!(
                "{name} N={horizon}: status {:?}, {} iterations",
                first.status, first.iterations
            );
            group.bench_with_input(BenchmarkId::new(name, horizon), &input, |b, input| {
                b.iter(|| black_box(problem.solve_with_solver(black_box(input)).expect("solved")))
            });
        }
        let (free, outputs, inputs) = step_data(&planner, &close, horizon);
        let problem = planner.problem(horizon).expect("qp");
        let input = QpInput {
            free_response: &free,
            reference_outputs: &outputs,
            reference_inputs: &inputs,
            previous_input: &previous,
        };
        let first = problem.solve(&input).expect("solved");
        println!("fast_path N={horizon}: status {:?}", first.status);
        group.bench_with_input(
            BenchmarkId::new("fast_path", horizon),
            &input,
            |b, input| b.iter(|| black_box(problem.solve(black_box(input)).expect("solved"))),
        );
    }
    group.finish();
}

/// Median time of repeated clarabel solves at N = 20 for a few settings (run with
/// `MPC_QP_SWEEP=1`).
fn sweep() {
    use mpc_qp::SolverSettings;
    let model = Arc::new(MatrixModel::kinematic_linearisation(
        5.0,
        2.6,
        0.1,
        Lifting::WorldPose,
    ));
    let base = SolverSettings::default();
    let variants: Vec<(&str, SolverSettings)> = vec![
        (
            "refinement",
            SolverSettings {
                iterative_refinement: true,
                ..base
            },
        ),
        ("default", base),
        (
            "tol 1e-7",
            SolverSettings {
                tol_gap_abs: 1e-7,
                tol_gap_rel: 1e-7,
                tol_feas: 1e-7,
                ..base
            },
        ),
        (
            "tol 1e-6",
            SolverSettings {
                tol_gap_abs: 1e-6,
                tol_gap_rel: 1e-6,
                tol_feas: 1e-6,
                ..base
            },
        ),
        (
            "regularisation 1e-7",
            SolverSettings {
                static_regularization: 1e-7,
                ..base
            },
        ),
        (
            "no equilibration",
            SolverSettings {
                equilibrate: false,
                ..base
            },
        ),
    ];
    let mut reference: Vec<Vec<f64>> = Vec::new();
    for (label, settings) in variants {
        let config = MpcConfig {
            solver: settings,
            ..MpcConfig::default()
        };
        let mut planner = LiftedMpc::new(model.clone(), config).expect("valid planner");
        let previous = [5.0, 0.0];
        for (k, z) in [[0.0, 0.0, 0.0, 1.0], [0.0, 4.5, 0.0, 1.0]]
            .iter()
            .enumerate()
        {
            let (free, outputs, inputs) = step_data(&planner, z, 20);
            let problem = planner.problem(20).expect("qp");
            let input = QpInput {
                free_response: &free,
                reference_outputs: &outputs,
                reference_inputs: &inputs,
                previous_input: &previous,
            };
            let first = problem.solve_with_solver(&input).expect("solved");
            if reference.len() <= k {
                reference.push(first.inputs.clone());
            }
            let diff = first
                .inputs
                .iter()
                .zip(&reference[k])
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            let mut times: Vec<f64> = (0..200)
                .map(|_| {
                    let start = std::time::Instant::now();
                    black_box(
                        problem
                            .solve_with_solver(black_box(&input))
                            .expect("solved"),
                    );
                    start.elapsed().as_secs_f64() * 1e6
                })
                .collect();
            times.sort_by(f64::total_cmp);
            println!(
                "{label:24} case {k}: median {:8.1} us, {} it, {:?}, max |dU| vs refinement {diff:.1e}",
                times[100], first.iterations, first.status
            );
        }
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_millis(500))
        .sample_size(20);
    targets = solve
}
/// criterion's main, or the settings sweep when `MPC_QP_SWEEP` is set.
fn main() {
    if std::env::var_os("MPC_QP_SWEEP").is_some() {
        sweep();
        return;
    }
    benches();
    Criterion::default().configure_from_args().final_summary();
}
