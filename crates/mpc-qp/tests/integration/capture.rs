//! The capture of a planner's solves and what it captured: a [`SolveRecorder`] sees each solve
//! of a [`LiftedMpc`] as the QP it is (the model's Markov blocks, the start the warm start
//! gave, the input), and the captured QPs of `tests/fixtures/eq41_line_disturbed.txt` (written
//! by `cargo xtask fixtures` through such a recorder) parse into the problems the file's header
//! states, each solving from its captured guess to the optimum of a cold start, inside the
//! file's bounds.

use crate::support;

use faer::Mat;
use mpc_qp::{
    CondensedQp, LiftedMpc, MpcConfig, SolvePath, SolveRecord, SolveRecorder, SolverSettings,
};
use std::sync::{Arc, Mutex};
use support::captured::{CapturedRun, EQ41_LINE_DISTURBED};
use support::{Lifting, MatrixModel, kinematic_linearisation, line_reference};
use tracking_core::{Command, PlanRequest, Planner, ReferenceSample, Window};

/// What the test's recorder keeps of a solve.
#[derive(Debug)]
struct Seen {
    horizon: usize,
    guess: Option<Vec<usize>>,
    theta: Mat<f64>,
    free_response: Vec<f64>,
    path: SolvePath,
    /// The QP rebuilt from the record and solved from the recorded guess: its path and its
    /// largest input difference to the planner's solution.
    again: (SolvePath, f64),
}

#[derive(Clone, Default)]
struct Keep(Arc<Mutex<Vec<Seen>>>);

impl SolveRecorder for Keep {
    fn record(&mut self, solve: &SolveRecord<'_>) {
        let mut qp = CondensedQp::new(&solve.parameters).expect("the recorded QP");
        if let Some(guess) = solve.guess {
            qp.set_active_set_guess(guess);
        }
        let again = qp.solve(&solve.input).expect("solved again");
        let difference = again
            .inputs
            .iter()
            .zip(&solve.solution.inputs)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        self.0.lock().expect("not poisoned").push(Seen {
            horizon: solve.horizon,
            guess: solve.guess.map(<[usize]>::to_vec),
            theta: solve.parameters.theta.to_owned(),
            free_response: solve.input.free_response.to_vec(),
            path: solve.solution.path,
            again: (again.path, difference),
        });
    }
}

fn request<'a>(
    outputs: &'a [Vec<f64>],
    reference: &'a [ReferenceSample],
    horizon: usize,
) -> PlanRequest<'a> {
    PlanRequest {
        window: Window {
            outputs,
            inputs: &[],
        },
        reference,
        horizon,
        previous_command: Command::new(5.0, 0.0),
        disturbance: None,
        estimate: None,
    }
}

/// `C A^k B` of `model` by repeated products (the model's own matrices, not the planner's).
fn markov_block(model: &MatrixModel, k: usize) -> Mat<f64> {
    let mut power = model.c.clone();
    for _ in 0..k {
        power = &power * &model.a;
    }
    &power * &model.b
}

#[test]
fn the_recorder_sees_each_solve_as_its_qp_and_its_start() {
    let model = kinematic_linearisation(5.0, 2.6, 0.1, Lifting::WorldPose);
    let mut planner =
        LiftedMpc::new(Arc::new(model.clone()), MpcConfig::default()).expect("valid planner");
    let keep = Keep::default();
    planner.set_recorder(Box::new(keep.clone()));
    let reference = line_reference(0.0, 41, 5.0, 0.1);
    // 5 m off the line y = 5, heading 0.1 rad towards it: the steering's rate bound is active
    // over the horizon.
    let off = vec![vec![1.0, 0.0, 0.1]];
    // A new run (no plan in force), then one step later, then a direct call.
    planner.warm_start(None);
    planner.plan(&request(&off, &reference, 5)).expect("plan");
    planner.warm_start(Some(1));
    planner.plan(&request(&off, &reference, 8)).expect("plan");
    planner.plan(&request(&off, &reference, 8)).expect("plan");
    let seen = keep.0.lock().expect("not poisoned");
    assert_eq!(seen.len(), 3);
    assert_eq!(
        seen.iter().map(|s| s.horizon).collect::<Vec<_>>(),
        [5, 8, 8]
    );
    // The starts: cold, the stored rows shifted by one step, the problem's own.
    assert_eq!(seen[0].guess.as_deref(), Some(&[][..]));
    assert!(seen[1].guess.as_ref().is_some_and(|g| !g.is_empty()));
    assert_eq!(seen[2].guess, None);
    for s in seen.iter() {
        let n = s.horizon;
        // Theta is the block Toeplitz matrix of the model's Markov blocks.
        assert_eq!((s.theta.nrows(), s.theta.ncols()), (3 * n, 2 * n));
        for i in 0..n {
            for j in 0..n {
                let block = (i >= j).then(|| markov_block(&model, i - j));
                for a in 0..3 {
                    for b in 0..2 {
                        let expected = block.as_ref().map_or(0.0, |m| m[(a, b)]);
                        let entry = s.theta[(3 * i + a, 2 * j + b)];
                        assert!((entry - expected).abs() < 1e-12, "step {i}, {j}");
                    }
                }
            }
        }
        // Without input the linearisation keeps x and the yaw, y drifts by v0 dt yaw a step.
        for i in 0..n {
            let expected = [1.0, 0.05 * (i + 1) as f64, 0.1];
            for (k, e) in expected.iter().enumerate() {
                let free = s.free_response[3 * i + k];
                assert!((free - e).abs() < 1e-12, "step {i}: {free}");
            }
        }
    }
    // Solved again from what was recorded, each QP takes the planner's path to its solution
    // (for the first two: the same start).
    for s in &seen[..2] {
        assert_eq!(s.again.0, s.path);
        assert!(s.again.1 < 1e-12, "{:?}", s.again);
    }
    assert!(seen[2].again.1 < 1e-7, "{:?}", seen[2].again);
}

/// The number the header states after `words` (e.g. `it keeps 17`).
fn stated(words: &str) -> usize {
    let header: String = EQ41_LINE_DISTURBED
        .lines()
        .filter_map(|l| l.strip_prefix('#'))
        .collect::<Vec<_>>()
        .join(" ");
    let (_, after) = header.split_once(words).expect("the header states it");
    after
        .split_whitespace()
        .next()
        .and_then(|n| n.trim_end_matches(',').parse().ok())
        .expect("a count")
}

#[test]
fn the_eq41_fixture_parses_into_the_problems_its_header_states() {
    let run = CapturedRun::parse(EQ41_LINE_DISTURBED);
    assert_eq!(
        (run.horizon, run.parameters.n_out, run.parameters.n_in),
        (20, 3, 2)
    );
    assert_eq!(run.solves.len(), stated("it keeps"));
    assert!(run.solves.len() < stated("of the run's"));
    assert_eq!(
        (run.parameters.theta.nrows(), run.parameters.theta.ncols()),
        (60, 40)
    );
    // The car's bounds: four magnitude rows per step, both inputs rate-bounded.
    assert_eq!(run.parameters.magnitude.len(), 4);
    assert_eq!(run.parameters.rate_bounds.iter().flatten().count(), 2);
    assert!(run.parameters.terminal.is_some());
    let polyhedral_rows = (run.parameters.magnitude.len() + 2 * 2) * run.horizon;
    for (index, solve) in run.solves.iter().enumerate() {
        assert_eq!(solve.free_response.len(), 60, "solve {index}");
        assert_eq!(solve.reference_outputs.len(), 60, "solve {index}");
        assert_eq!(solve.reference_inputs.len(), 40, "solve {index}");
        assert_eq!(solve.previous_input.len(), 2, "solve {index}");
        let mut rows = solve.guess.clone();
        rows.sort_unstable();
        rows.dedup();
        assert_eq!(rows.len(), solve.guess.len(), "solve {index}: a row twice");
        assert!(
            rows.iter().all(|&r| r < polyhedral_rows),
            "solve {index}: a row beyond the {polyhedral_rows} polyhedral rows"
        );
    }
    // The first solve of the run starts cold (no plan in force).
    assert!(run.solves[0].guess.is_empty());
}

#[test]
fn each_captured_qp_reaches_from_its_guess_the_optimum_of_a_cold_start_inside_the_bounds() {
    let run = CapturedRun::parse(EQ41_LINE_DISTURBED);
    let mut problem = run.problem(SolverSettings::default());
    for (index, solve) in run.solves.iter().enumerate() {
        problem.set_active_set_guess(&solve.guess);
        let warm = problem.solve(&solve.input()).expect("solved");
        problem.set_active_set_guess(&[]);
        let cold = problem.solve(&solve.input()).expect("solved");
        assert!(
            !matches!(warm.path, SolvePath::InteriorPoint),
            "solve {index}: handed to clarabel"
        );
        // `H` is positive definite: the optimum is unique, whatever the start.
        for (w, c) in warm.inputs.iter().zip(&cold.inputs) {
            assert!((w - c).abs() <= 1e-7 * (1.0 + c.abs()), "solve {index}");
        }
        // Every magnitude and rate row of the file holds at the optimum.
        let mut previous = solve.previous_input.clone();
        for u in warm.inputs.chunks_exact(run.parameters.n_in) {
            for row in &run.parameters.magnitude {
                let value: f64 = row.coefficients.iter().zip(u).map(|(a, x)| a * x).sum();
                assert!(value <= row.upper + 1e-9, "solve {index}");
            }
            for ((bound, x), before) in run.parameters.rate_bounds.iter().zip(u).zip(&previous) {
                if let Some(bound) = bound {
                    assert!((x - before).abs() <= bound + 1e-9, "solve {index}");
                }
            }
            previous = u.to_vec();
        }
    }
}
