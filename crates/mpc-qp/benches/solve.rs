//! Criterion bench of one condensed-QP solve (update of `q` and `b` plus solve) at horizons
//! 10, 20 and 30 with 2 inputs, on the kinematic bicycle linearised along the line `y = 5`.

#[path = "../tests/support/mod.rs"]
mod support;

use criterion::{BenchmarkId, Criterion, criterion_group};
use mpc_qp::{LiftedMpc, MpcConfig, QpInput, SolvePath};
use std::hint::black_box;
use std::sync::Arc;
use std::time::Duration;
use support::captured::{CapturedRun, EQ41_LINE_DISTURBED};
use support::{
    Lifting, MatrixModel, kinematic_linearisation, line_reference, next_world_pose_lift,
};

/// One problem on the line: free response, reference outputs, reference inputs, previous input.
type Step = (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>);

/// The QP input of a step.
fn qp_input(step: &Step) -> QpInput<'_> {
    let (free, outputs, inputs, previous) = step;
    QpInput {
        free_response: free,
        reference_outputs: outputs,
        reference_inputs: inputs,
        previous_input: previous,
    }
}

/// The problem of lifted state `z` at `horizon` after the model input `previous`.
fn step_data(planner: &LiftedMpc, z: &[f64], horizon: usize, previous: &[f64]) -> Step {
    step_data_at(planner, z, horizon, 0.0, previous)
}

/// [`step_data`] with the reference starting at time `t0`.
fn step_data_at(planner: &LiftedMpc, z: &[f64], horizon: usize, t0: f64, previous: &[f64]) -> Step {
    let f = planner.prediction().free_response(horizon);
    let reference = line_reference(t0, horizon + 1, 5.0, 0.1);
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
    (free, outputs, inputs, previous.to_vec())
}

/// The kinematic bicycle linearised along the line `y = 5` at 5 m/s, 0.1 s, world-pose
/// lifting: the model every case here plans with.
fn bench_model() -> Arc<MatrixModel> {
    Arc::new(kinematic_linearisation(5.0, 2.6, 0.1, Lifting::WorldPose))
}

fn solve(c: &mut Criterion) {
    let model = bench_model();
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
            let step = step_data(&planner, &z, horizon, &previous);
            let problem = planner.problem(horizon).expect("qp");
            let input = qp_input(&step);
            let first = problem.solve_with_solver(&input).expect("solved");
            println!(
                "{name} N={horizon}: status {:?}, {} iterations",
                first.status, first.iterations
            );
            group.bench_with_input(BenchmarkId::new(name, horizon), &input, |b, input| {
                b.iter(|| black_box(problem.solve_with_solver(black_box(input)).expect("solved")))
            });
        }
        let step = step_data(&planner, &close, horizon, &previous);
        let problem = planner.problem(horizon).expect("qp");
        let input = qp_input(&step);
        let first = problem.solve(&input).expect("solved");
        println!("fast_path N={horizon}: status {:?}", first.status);
        group.bench_with_input(
            BenchmarkId::new("fast_path", horizon),
            &input,
            |b, input| b.iter(|| black_box(problem.solve(black_box(input)).expect("solved"))),
        );
    }
    group.finish();
    // The active-set path on consecutive problems: one iteration is the whole sequence of
    // constrained problems of a 100-step closed loop from 5 m off, in order.
    let mut group = c.benchmark_group("closed_loop_sequence");
    for horizon in [10, 20, 30] {
        let problems = closed_loop_problems(&mut planner, horizon, [0.0, 0.0, 0.0, 1.0], 100);
        let problem = planner.problem(horizon).expect("qp");
        println!(
            "closed_loop_far N={horizon}: {} constrained problems",
            problems.len()
        );
        group.bench_function(BenchmarkId::new("solve_far", horizon), |b| {
            b.iter(|| {
                for step in &problems {
                    let input = qp_input(step);
                    black_box(problem.solve(black_box(&input)).expect("solved"));
                }
            })
        });
    }
    group.finish();
    // The dual active-set path on its own, per whole sequence (divide by its length for a
    // solve): every constrained problem of the closed loop from 5 m off solved cold, in
    // order warm (periodic MPC), and the APET-like sequence (a solve every 4 to 8 steps at a
    // changing horizon, warm-started from the stored active set shifted by the gap).
    let mut group = c.benchmark_group("dual_active_set");
    for horizon in [10, 20, 30] {
        let problems = closed_loop_problems(&mut planner, horizon, [0.0, 0.0, 0.0, 1.0], 100);
        let problem = planner.problem(horizon).expect("qp");
        group.bench_function(BenchmarkId::new("cold_sequence", horizon), |b| {
            b.iter(|| {
                for step in &problems {
                    problem.set_active_set_guess(&[]);
                    black_box(problem.solve(black_box(&qp_input(step))).expect("solved"));
                }
            })
        });
        group.bench_function(BenchmarkId::new("periodic_sequence", horizon), |b| {
            b.iter(|| {
                for step in &problems {
                    black_box(problem.solve(black_box(&qp_input(step))).expect("solved"));
                }
            })
        });
        let triggered = apet_problems(&mut planner, horizon, [0.0, 0.0, 0.0, 1.0], 100);
        group.bench_function(BenchmarkId::new("apet_sequence", horizon), |b| {
            b.iter(|| {
                let mut stored = mpc_qp::ActiveSet::default();
                for (elapsed, step_horizon, step) in &triggered {
                    let problem = planner.problem(*step_horizon).expect("qp");
                    problem.warm_start(&stored.shifted(*elapsed));
                    black_box(problem.solve(black_box(&qp_input(step))).expect("solved"));
                    stored = problem.active_set();
                }
            })
        });
    }
    group.finish();
}

/// The warm starts of the captured solves: `(label, guess per solve)` for the captured guess
/// (the planner's), the captured guess with its last step held to the end of the horizon
/// (`CapturedRun::held_guess`: different only where the stored set came from a shorter
/// horizon or had no row at its last step), and none.
fn diverging_starts(run: &CapturedRun) -> [(&'static str, Vec<Vec<usize>>); 3] {
    [
        (
            "captured",
            run.solves.iter().map(|s| s.guess.clone()).collect(),
        ),
        (
            "held",
            run.solves
                .iter()
                .map(|s| run.held_guess(&s.guess))
                .collect(),
        ),
        ("cold", run.solves.iter().map(|_| Vec::new()).collect()),
    ]
}

/// The captured QPs of a diverging run (rbf-apet-mpc with eq. (41) compensation on
/// line_disturbed, N = 20: far off the path, inputs saturated, terminal slack 20 to 90), one
/// iteration the whole set, from each start of [`diverging_starts`].
fn diverging(c: &mut Criterion) {
    let run = CapturedRun::parse(EQ41_LINE_DISTURBED);
    let mut problem = run.problem(mpc_qp::SolverSettings::default());
    let mut group = c.benchmark_group("eq41_diverging");
    for (name, guesses) in diverging_starts(&run) {
        group.bench_function(BenchmarkId::new(name, run.horizon), |b| {
            b.iter(|| {
                for (solve, guess) in run.solves.iter().zip(&guesses) {
                    problem.set_active_set_guess(guess);
                    black_box(problem.solve(black_box(&solve.input())).expect("solved"));
                }
            })
        });
    }
    group.finish();
}

/// Per-solve times and iterations of the captured diverging QPs (run with `MPC_QP_TABLE=1`),
/// each from its captured warm start and cold, 200 repeats.
fn diverging_table() {
    let run = CapturedRun::parse(EQ41_LINE_DISTURBED);
    let mut problem = run.problem(mpc_qp::SolverSettings::default());
    println!(
        "| start | solves | median us | p99 us | max us | clarabel | median iterations | most iterations |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|");
    for (label, guesses) in diverging_starts(&run) {
        let mut times = Vec::new();
        let mut steps = Vec::new();
        let mut fallbacks = 0;
        for repeat in 0..200 {
            for (solve, guess) in run.solves.iter().zip(&guesses) {
                let start = std::time::Instant::now();
                problem.set_active_set_guess(guess);
                let solution = black_box(problem.solve(&solve.input()).expect("solved"));
                times.push(start.elapsed().as_secs_f64() * 1e6);
                if repeat == 0 {
                    match solution.path {
                        SolvePath::ActiveSet { steps: s } => steps.push(s as f64),
                        SolvePath::InteriorPoint => fallbacks += 1,
                        SolvePath::Unconstrained => steps.push(0.0),
                    }
                }
            }
        }
        // Per problem, in the fixture's order: which solves set the p99.
        println!("{label} iterations per problem: {steps:?}");
        let (median, p99, max) = quantiles(&mut times);
        let most = steps.iter().copied().fold(0.0, f64::max);
        let (median_steps, _, _) = quantiles(&mut steps);
        println!(
            "| {label} | {} | {median:.1} | {p99:.1} | {max:.1} | {fallbacks} | {median_steps} | {most} |",
            run.solves.len()
        );
    }
}

/// 50 passes over the captured diverging QPs from the start `start` of [`diverging_starts`],
/// for `valgrind --tool=callgrind` (run with `MPC_QP_PROFILE=eq41` for the captured guesses,
/// `eq41_held` or `eq41_cold`; with `MPC_QP_DUMP=<file>` the first pass's inputs and duals are
/// written there, one solve a line, to compare two builds of the solver; with
/// `MPC_QP_ONLY=<index>` only that problem of the fixture is solved, 50 times).
fn profile_diverging(start: &str) {
    let run = CapturedRun::parse(EQ41_LINE_DISTURBED);
    let mut problem = run.problem(mpc_qp::SolverSettings::default());
    let guesses = diverging_starts(&run)
        .into_iter()
        .find(|(label, _)| *label == start)
        .map(|(_, guesses)| guesses)
        .unwrap_or_default();
    let mut steps = 0;
    // The first pass's solutions, written to `MPC_QP_DUMP` when set: a change of the solver's
    // arithmetic is compared on them (same iterates to rounding).
    let mut first_pass = String::new();
    // `MPC_QP_ONLY=<index>`: only that problem of the fixture (its instructions per solve).
    let only: Option<usize> = std::env::var("MPC_QP_ONLY")
        .ok()
        .and_then(|v| v.parse().ok());
    for pass in 0..50 {
        for (index, (solve, guess)) in run.solves.iter().zip(&guesses).enumerate() {
            if only.is_some_and(|only| only != index) {
                continue;
            }
            problem.set_active_set_guess(guess);
            let solution = problem.solve(black_box(&solve.input())).expect("solved");
            match solution.path {
                SolvePath::ActiveSet { steps: s } => steps += s,
                other => println!("path {other:?}"),
            }
            if pass == 0 {
                for value in solution.inputs.iter().chain(&solution.duals) {
                    first_pass.push_str(&format!("{value:e} "));
                }
                first_pass.push('\n');
            }
        }
    }
    if let Some(path) = std::env::var_os("MPC_QP_DUMP") {
        std::fs::write(path, first_pass).expect("the dump is written");
    }
    println!(
        "50 x {} solves, {steps} active-set iterations",
        if only.is_some() { 1 } else { run.solves.len() }
    );
}

/// Median time of repeated clarabel solves at N = 20 for a few settings (run with
/// `MPC_QP_SWEEP=1`).
fn sweep() {
    use mpc_qp::SolverSettings;
    let model = bench_model();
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
        (
            "max step 0.95",
            SolverSettings {
                max_step_fraction: 0.95,
                ..base
            },
        ),
        (
            "max step 0.995",
            SolverSettings {
                max_step_fraction: 0.995,
                ..base
            },
        ),
        (
            "max step 0.999",
            SolverSettings {
                max_step_fraction: 0.999,
                ..base
            },
        ),
        (
            "proportional reg 1e-10",
            SolverSettings {
                static_regularization_proportional: 1e-10,
                ..base
            },
        ),
        (
            "dynamic reg eps 1e-10",
            SolverSettings {
                dynamic_regularization_eps: 1e-10,
                ..base
            },
        ),
        (
            "dynamic reg delta 1e-9",
            SolverSettings {
                dynamic_regularization_delta: 1e-9,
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
            let step = step_data(&planner, z, 20, &previous);
            let problem = planner.problem(20).expect("qp");
            let input = qp_input(&step);
            let first = match problem.solve_with_solver(&input) {
                Ok(first) => first,
                Err(error) => {
                    println!("{label:24} case {k}: {error}");
                    continue;
                }
            };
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
                    let _ = black_box(problem.solve_with_solver(black_box(&input)));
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

/// The consecutive problems of a closed loop at `horizon`: the model itself as the plant,
/// from `z0` on the line `y = 5` at 5 m/s, first command of each plan applied, `steps` steps.
/// Returns the problems whose unconstrained minimiser is infeasible (the others take the fast
/// path), in order.
fn closed_loop_problems(
    planner: &mut LiftedMpc,
    horizon: usize,
    z0: [f64; 4],
    steps: usize,
) -> Vec<Step> {
    let model = kinematic_linearisation(5.0, 2.6, 0.1, Lifting::WorldPose);
    let mut z = z0.to_vec();
    let mut previous = vec![5.0, 0.0];
    let mut problems = Vec::new();
    for k in 0..steps {
        let step = step_data_at(planner, &z, horizon, 0.1 * k as f64, &previous);
        let problem = planner.problem(horizon).expect("qp");
        let input = qp_input(&step);
        let (_, feasible) = problem.solve_unconstrained(&input).expect("input");
        let solution = problem.solve_with_solver(&input).expect("solved");
        let command = [solution.inputs[0], solution.inputs[1]];
        if !feasible {
            problems.push(step);
        }
        z = next_world_pose_lift(&model, &z, command);
        previous = command.to_vec();
    }
    problems
}

/// The solves of an event-triggered run: the closed loop from `z0` at `max_horizon` (the
/// model as the plant, clarabel's plan applied), a solve recorded after gaps of 4 to 8 steps
/// (cycling 4, 6, 8, 5, 7) at horizons cycling `N`, `N - 3`, `N - 6` (at least 3), as APET-MPC
/// shortens its horizon between events. Returns `(gap, horizon, problem)` in order.
fn apet_problems(
    planner: &mut LiftedMpc,
    max_horizon: usize,
    z0: [f64; 4],
    steps: usize,
) -> Vec<(usize, usize, Step)> {
    let model = kinematic_linearisation(5.0, 2.6, 0.1, Lifting::WorldPose);
    let gaps = [4, 6, 8, 5, 7];
    let mut z = z0.to_vec();
    let mut previous = vec![5.0, 0.0];
    let mut recorded = Vec::new();
    let mut next = 0;
    let mut last = 0;
    for k in 0..steps {
        if k == next {
            let horizon = max_horizon.saturating_sub(3 * (recorded.len() % 3)).max(3);
            let step = step_data_at(planner, &z, horizon, 0.1 * k as f64, &previous);
            recorded.push((k - last, horizon, step));
            last = k;
            next = k + gaps[recorded.len() % gaps.len()];
        }
        let step = step_data_at(planner, &z, max_horizon, 0.1 * k as f64, &previous);
        let problem = planner.problem(max_horizon).expect("qp");
        let solution = problem.solve_with_solver(&qp_input(&step)).expect("solved");
        let command = [solution.inputs[0], solution.inputs[1]];
        z = next_world_pose_lift(&model, &z, command);
        previous = command.to_vec();
    }
    recorded
}

/// Median, p99 and max of `times` (microseconds).
fn quantiles(times: &mut [f64]) -> (f64, f64, f64) {
    times.sort_by(f64::total_cmp);
    let at = |q: f64| times[((times.len() - 1) as f64 * q).round() as usize];
    (at(0.5), at(0.99), times[times.len() - 1])
}

/// Per-solve times of `CondensedQp::solve` (run with `MPC_QP_TABLE=1`): every constrained
/// problem of the closed loops from 5 m and 0.5 m off, solved cold, in order warm (periodic
/// MPC), and the APET-like sequence of [`apet_problems`]; each sequence repeated 30 times.
/// Prints median, p99 and max per case, the solves clarabel took, and the most iterations.
fn table() {
    let model = bench_model();
    let config = MpcConfig {
        max_horizon: 30,
        ..MpcConfig::default()
    };
    let mut planner = LiftedMpc::new(model, config).expect("valid planner");
    println!(
        "| N | start | sequence | solves | median us | p99 us | max us | clarabel | most iterations |"
    );
    println!("|---:|---|---|---:|---:|---:|---:|---:|---:|");
    for horizon in [10, 20, 30] {
        for (label, z0) in [
            ("5 m", [0.0, 0.0, 0.0, 1.0]),
            ("0.5 m", [0.0, 4.5, 0.0, 1.0]),
        ] {
            let problems = closed_loop_problems(&mut planner, horizon, z0, 100);
            let triggered = apet_problems(&mut planner, horizon, z0, 100);
            for sequence in ["cold", "periodic", "apet"] {
                let mut times = Vec::new();
                let mut fallbacks = 0;
                let mut most = 0;
                let mut record = |solution: &mpc_qp::QpSolution, seconds: f64, first: bool| {
                    times.push(seconds * 1e6);
                    if first {
                        match solution.path {
                            SolvePath::ActiveSet { steps } => most = most.max(steps),
                            SolvePath::InteriorPoint => fallbacks += 1,
                            SolvePath::Unconstrained => {}
                        }
                    }
                };
                for repeat in 0..30 {
                    let first = repeat == 0;
                    if sequence == "apet" {
                        let mut stored = mpc_qp::ActiveSet::default();
                        for (elapsed, step_horizon, step) in &triggered {
                            let problem = planner.problem(*step_horizon).expect("qp");
                            let start = std::time::Instant::now();
                            problem.warm_start(&stored.shifted(*elapsed));
                            let solution = problem.solve(&qp_input(step)).expect("solved");
                            stored = problem.active_set();
                            record(&black_box(solution), start.elapsed().as_secs_f64(), first);
                        }
                    } else {
                        let problem = planner.problem(horizon).expect("qp");
                        for step in &problems {
                            let start = std::time::Instant::now();
                            if sequence == "cold" {
                                problem.set_active_set_guess(&[]);
                            }
                            let solution = problem.solve(&qp_input(step)).expect("solved");
                            record(&black_box(solution), start.elapsed().as_secs_f64(), first);
                        }
                    }
                }
                let solves = times.len() / 30;
                let (median, p99, max) = quantiles(&mut times);
                println!(
                    "| {horizon} | {label} | {sequence} | {solves} | {median:.1} | {p99:.1} | {max:.1} | {fallbacks} | {most} |"
                );
            }
        }
    }
}

/// Medians over a closed-loop sequence (run with `MPC_QP_SEQUENCE=1`): `solve` (fast path,
/// active set, clarabel) against clarabel alone, each problem timed on its own, the sequence
/// repeated `repeats` times in order.
fn sequence() {
    let model = bench_model();
    let config = MpcConfig {
        max_horizon: 30,
        ..MpcConfig::default()
    };
    let mut planner = LiftedMpc::new(model.clone(), config.clone()).expect("valid planner");
    // A second planner for clarabel alone, so that its solves do not set the guess of the
    // active-set path.
    let mut reference_planner = LiftedMpc::new(model, config).expect("valid planner");
    let median = |mut times: Vec<f64>| {
        times.sort_by(f64::total_cmp);
        times[times.len() / 2]
    };
    let only: Option<usize> = std::env::var("MPC_QP_SEQUENCE")
        .ok()
        .and_then(|v| v.parse().ok());
    for horizon in [10, 20, 30] {
        if only.is_some_and(|n| n != horizon) {
            continue;
        }
        for (label, z0) in [
            ("far", [0.0, 0.0, 0.0, 1.0]),
            ("near", [0.0, 4.5, 0.0, 1.0]),
        ] {
            let problems = closed_loop_problems(&mut planner, horizon, z0, 100);
            let problem = planner.problem(horizon).expect("qp");
            let reference_problem = reference_planner.problem(horizon).expect("qp");
            let mut active_times = Vec::new();
            let mut solver_times = Vec::new();
            let mut active_steps = Vec::new();
            let mut fallbacks = 0;
            // Per problem in order: active-set iterations, or `c` for clarabel.
            let mut pattern = String::new();
            let mut largest_difference = 0.0_f64;
            for repeat in 0..20 {
                for step in &problems {
                    let input = qp_input(step);
                    let start = std::time::Instant::now();
                    let fast = black_box(problem.solve(black_box(&input)).expect("solved"));
                    active_times.push(start.elapsed().as_secs_f64() * 1e6);
                    if repeat == 0 {
                        match fast.path {
                            SolvePath::ActiveSet { steps } => {
                                active_steps.push(steps);
                                pattern.push(char::from_digit(steps.min(9), 10).unwrap_or('+'));
                            }
                            _ => {
                                fallbacks += 1;
                                pattern.push('c');
                            }
                        }
                    }
                    let start = std::time::Instant::now();
                    let slow = black_box(
                        reference_problem
                            .solve_with_solver(black_box(&input))
                            .expect("solved"),
                    );
                    solver_times.push(start.elapsed().as_secs_f64() * 1e6);
                    for (a, b) in fast.inputs.iter().zip(&slow.inputs) {
                        largest_difference = largest_difference.max((a - b).abs());
                    }
                }
            }
            let steps_total: u32 = active_steps.iter().sum();
            println!(
                "N={horizon} {label}: {} constrained problems of 100 steps; solve median {:.1} us \
                 (active set {} with {} iterations in all, clarabel {fallbacks}); clarabel alone \
                 median {:.1} us; max |dU| {largest_difference:.1e}",
                problems.len(),
                median(active_times),
                active_steps.len(),
                steps_total,
                median(solver_times),
            );
            println!("  paths in order: {pattern}");
        }
    }
}

/// 50 clarabel solves of one case at N = 20, for `valgrind --tool=callgrind` (run with
/// `MPC_QP_PROFILE=far` or `MPC_QP_PROFILE=near`).
fn profile(near: bool) {
    let model = bench_model();
    let mut planner = LiftedMpc::new(model, MpcConfig::default()).expect("valid planner");
    let z = if near {
        [0.0, 4.5, 0.0, 1.0]
    } else {
        [0.0, 0.0, 0.0, 1.0]
    };
    let step = step_data(&planner, &z, 20, &[5.0, 0.0]);
    let problem = planner.problem(20).expect("qp");
    let input = qp_input(&step);
    let mut iterations = 0;
    for _ in 0..50 {
        iterations += black_box(
            problem
                .solve_with_solver(black_box(&input))
                .expect("solved"),
        )
        .iterations;
    }
    println!("50 solves, {iterations} iterations");
}

/// 200 cold active-set solves of the far case (5 m off) at N = 20, for
/// `valgrind --tool=callgrind` (run with `MPC_QP_PROFILE=cold`): the first solve of a run.
fn profile_cold() {
    let model = bench_model();
    let mut planner = LiftedMpc::new(model, MpcConfig::default()).expect("valid planner");
    let step = step_data(&planner, &[0.0, 0.0, 0.0, 1.0], 20, &[5.0, 0.0]);
    let problem = planner.problem(20).expect("qp");
    let input = qp_input(&step);
    let mut steps = 0;
    for _ in 0..200 {
        problem.set_active_set_guess(&[]);
        let solution = problem.solve(black_box(&input)).expect("solved");
        if let SolvePath::ActiveSet { steps: s } = solution.path {
            steps += s;
        }
    }
    println!("200 cold solves, {steps} active-set iterations");
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_millis(500))
        .sample_size(20);
    targets = solve, diverging
}
/// criterion's main, or the settings sweep when `MPC_QP_SWEEP` is set.
fn main() {
    if let Some(case) = std::env::var_os("MPC_QP_PROFILE") {
        match case.to_str() {
            Some("cold") => profile_cold(),
            Some("eq41") => profile_diverging("captured"),
            Some("eq41_held") => profile_diverging("held"),
            Some("eq41_cold") => profile_diverging("cold"),
            other => profile(other == Some("near")),
        }
        return;
    }
    if std::env::var_os("MPC_QP_SEQUENCE").is_some() {
        sequence();
        return;
    }
    if std::env::var_os("MPC_QP_TABLE").is_some() {
        diverging_table();
        if std::env::var("MPC_QP_TABLE").as_deref() == Ok("eq41") {
            return;
        }
        table();
        return;
    }
    if std::env::var_os("MPC_QP_SWEEP").is_some() {
        sweep();
        return;
    }
    benches();
    Criterion::default().configure_from_args().final_summary();
}
