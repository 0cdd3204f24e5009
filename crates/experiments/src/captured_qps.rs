//! The QPs of one diverging closed loop, captured for the tests and the bench of `mpc-qp`
//! (`crates/mpc-qp/tests/fixtures/eq41_line_disturbed.txt`, read by its
//! `tests/support/captured.rs`): rbf-apet-mpc with the paper's eq. (41) input-side compensation
//! (the reproduction's `paper_eq41` row) on `line_disturbed`, with the reproduction's control
//! model. A [`SolveRecorder`] on the run's planner keeps every solve at [`CAPTURED_HORIZON`];
//! each is solved again from its captured guess to count its active-set iterations, and
//! [`selected_solves`] keeps a few. `cargo xtask fixtures` writes the file.

use crate::ExperimentsError;
use faer::Mat;
use std::fmt::Write as _;
use std::sync::{Arc, Mutex, PoisonError};
use tracking::compose::run_scenario_recording;
use tracking::mpc_qp::{
    CondensedQp, OwnedQpParameters, QpInput, SolvePath, SolveRecord, SolveRecorder,
};
use tracking::rbf_observer::Compensation;
use tracking::tracking_core::{CoreError, LiftedModel};
use tracking::{ControllerKind, Scenario};

/// Path of the captured QPs, relative to the repository root.
pub const EQ41_QPS_PATH: &str = "crates/mpc-qp/tests/fixtures/eq41_line_disturbed.txt";

/// The horizon whose solves are captured (the run's `N0`, where the diverging run spends
/// most of its solves).
pub const CAPTURED_HORIZON: usize = 20;

/// Every this many captured solves one is kept (the first included), for a sample of the run.
pub const KEEP_EVERY: usize = 8;

/// The solves with the most active-set iterations kept besides, for the hard cases.
pub const KEEP_HARDEST: usize = 4;

/// The controller of the captured run.
const CAPTURED_CONTROLLER: &str = "rbf-apet-mpc";

/// The QP of one horizon, owned.
struct CapturedProblem {
    horizon: usize,
    parameters: OwnedQpParameters,
}

impl CapturedProblem {
    fn of(record: &SolveRecord<'_>) -> Self {
        Self {
            horizon: record.horizon,
            parameters: record.parameters.to_owned_parameters(),
        }
    }
}

/// One captured solve: the rows its warm start gave the solver (`None`: the problem's own)
/// and its input.
struct CapturedSolve {
    guess: Option<Vec<usize>>,
    free_response: Vec<f64>,
    reference_outputs: Vec<f64>,
    reference_inputs: Vec<f64>,
    previous_input: Vec<f64>,
    /// The active-set iterations of the solve in the loop (`None`: not the active set).
    loop_iterations: Option<u32>,
    /// The terminal slack of the loop's solution.
    slack: f64,
}

impl CapturedSolve {
    fn input(&self) -> QpInput<'_> {
        QpInput {
            free_response: &self.free_response,
            reference_outputs: &self.reference_outputs,
            reference_inputs: &self.reference_inputs,
            previous_input: &self.previous_input,
        }
    }
}

/// What the recorder keeps: the problem of [`CAPTURED_HORIZON`] and its solves.
#[derive(Default)]
struct Capture {
    problem: Option<CapturedProblem>,
    solves: Vec<CapturedSolve>,
}

/// The recorder set on the run's planner; the generator keeps a second handle.
#[derive(Clone, Default)]
struct SharedCapture(Arc<Mutex<Capture>>);

impl SolveRecorder for SharedCapture {
    fn record(&mut self, solve: &SolveRecord<'_>) {
        if solve.horizon != CAPTURED_HORIZON {
            return;
        }
        let mut capture = self.0.lock().unwrap_or_else(PoisonError::into_inner);
        if capture.problem.is_none() {
            capture.problem = Some(CapturedProblem::of(solve));
        }
        capture.solves.push(CapturedSolve {
            guess: solve.guess.map(<[usize]>::to_vec),
            free_response: solve.input.free_response.to_vec(),
            reference_outputs: solve.input.reference_outputs.to_vec(),
            reference_inputs: solve.input.reference_inputs.to_vec(),
            previous_input: solve.input.previous_input.to_vec(),
            loop_iterations: active_set_steps(solve.solution.path),
            slack: solve.solution.slack,
        });
    }
}

/// The active-set iterations of a solve's path (0 on the fast path, `None` for clarabel).
fn active_set_steps(path: SolvePath) -> Option<u32> {
    match path {
        SolvePath::Unconstrained => Some(0),
        SolvePath::ActiveSet { steps } => Some(steps),
        SolvePath::InteriorPoint => None,
    }
}

/// The solves kept of a run whose solves took `iterations` active-set iterations each (a
/// clarabel fallback, `None`, counts as the most): every `every`-th from the first, and the
/// `hardest` with the most iterations (the earlier of equals), in the run's order.
pub fn selected_solves(iterations: &[Option<u32>], every: usize, hardest: usize) -> Vec<usize> {
    let mut by_difficulty: Vec<usize> = (0..iterations.len()).collect();
    // `None` (clarabel) sorts above every count; the sort is stable, so equals keep their order.
    by_difficulty.sort_by_key(|&i| std::cmp::Reverse(iterations[i].map_or(u64::MAX, u64::from)));
    let mut kept: Vec<usize> = (0..iterations.len())
        .step_by(every.max(1))
        .chain(by_difficulty.into_iter().take(hardest))
        .collect();
    kept.sort_unstable();
    kept.dedup();
    kept
}

/// A number as the fixture writes it: the shortest digits that read back to the same `f64`,
/// the exponent (below `1e-4` and from `1e16`) with its sign and at least two digits, as C's
/// `%g` writes it and as the first capture of the file was written.
pub fn fixture_number(value: f64) -> String {
    let text = format!("{value:?}");
    match text.split_once('e') {
        Some((mantissa, exponent)) => {
            let (sign, digits) = match exponent.strip_prefix('-') {
                Some(digits) => ('-', digits),
                None => ('+', exponent),
            };
            format!("{mantissa}e{sign}{digits:0>2}")
        }
        None => text,
    }
}

/// `tag horizon` and `values` written with [`fixture_number`], one line.
fn line(out: &mut String, tag: &str, horizon: usize, counts: &[usize], values: &[f64]) {
    let _ = write!(out, "{tag} {horizon}");
    for count in counts {
        let _ = write!(out, " {count}");
    }
    for &value in values {
        let _ = write!(out, " {}", fixture_number(value));
    }
    out.push('\n');
}

/// `matrix` row-major.
fn row_major(matrix: &Mat<f64>) -> Vec<f64> {
    (0..matrix.nrows())
        .flat_map(|r| (0..matrix.ncols()).map(move |c| matrix[(r, c)]))
        .collect()
}

/// The file's header: what it holds, how it is made, its format.
fn header(total: usize, kept: usize, slack: (f64, f64)) -> String {
    let (low, high) = slack;
    format!(
        "# QPs of a diverging closed loop: rbf-apet-mpc with the paper's eq. (41) input-side compensation
# (`paper_eq41`) on line_disturbed, as `cargo xtask reproduce` runs it, on its control model.
# Written by `cargo xtask fixtures` (experiments::captured_qps), do not edit: of the run's {total}
# solves at N = {CAPTURED_HORIZON} it keeps {kept}, every {KEEP_EVERY}th from the first and the {KEEP_HARDEST} with the most
# active-set iterations when solved from their guess. The robot is far off the path, the inputs
# are saturated, the terminal slack of the kept solves is {low:.1} to {high:.1}.
# Format, one item a line, `tag horizon count values...`: `dims N n_out m`; `markov N n_out m` the
# blocks C A_eff^i B_eff, i = 0..N-1 (Theta is block Toeplitz); the weights `q`, `p`, `r` as
# `rows cols` row-major, `s N 0 0` for no rate weight; `mag N count` then per constraint m
# coefficients and the bound; `rate N m` per input (NaN: unbounded); `term N radius` then L';
# `pen N linear quadratic tolerance`. Then per instance: `guess` (the rows the planner's warm
# start gave the solver, in its order), `free` (free response), `yref`, `uref`, `prev` (previous
# model input).
"
    )
}

/// The problem's lines, once for its horizon.
fn problem_lines(out: &mut String, captured: &CapturedProblem) {
    let (problem, n) = (&captured.parameters, captured.horizon);
    let (n_out, m) = (problem.n_out, problem.n_in);
    line(out, "dims", n, &[n_out, m], &[]);
    // The first block column of Theta, block by block, each row-major.
    let markov: Vec<f64> = (0..n)
        .flat_map(|i| {
            (0..n_out).flat_map(move |a| (0..m).map(move |b| problem.theta[(i * n_out + a, b)]))
        })
        .collect();
    line(out, "markov", n, &[n_out, m], &markov);
    for (tag, weight) in [
        ("q", &problem.output_weight),
        ("p", &problem.terminal_weight),
        ("r", &problem.input_weight),
    ] {
        line(
            out,
            tag,
            n,
            &[weight.nrows(), weight.ncols()],
            &row_major(weight),
        );
    }
    match &problem.rate_weight {
        Some(s) => line(out, "s", n, &[s.nrows(), s.ncols()], &row_major(s)),
        None => line(out, "s", n, &[0, 0], &[]),
    }
    let magnitude: Vec<f64> = problem
        .magnitude
        .iter()
        .flat_map(|c| c.coefficients.iter().copied().chain([c.upper]))
        .collect();
    line(out, "mag", n, &[problem.magnitude.len()], &magnitude);
    let rate: Vec<f64> = problem
        .rate_bounds
        .iter()
        .map(|r| r.unwrap_or(f64::NAN))
        .collect();
    line(out, "rate", n, &[rate.len()], &rate);
    if let Some(terminal) = &problem.terminal {
        let mut values = vec![terminal.radius];
        values.extend(row_major(&terminal.factor_transpose));
        line(out, "term", n, &[], &values);
    }
    let pen = problem.slack_penalty;
    line(
        out,
        "pen",
        n,
        &[],
        &[pen.linear, pen.quadratic, pen.tolerance],
    );
}

/// The captured QPs' file and a line on what was captured.
///
/// Runs rbf-apet-mpc with `scenario`'s controller settings and eq. (41) compensation on
/// `scenario` (the reproduction's `line_disturbed`) on `model` (the reproduction's control
/// model), captures every solve at [`CAPTURED_HORIZON`], solves each again from its captured
/// guess on the problem rebuilt from the captured parameters, and keeps [`selected_solves`]
/// of those iteration counts.
///
/// # Errors
/// The run's error; [`CoreError::InvalidData`] when the run has no solve at the horizon, a
/// solve did not start from the planner's warm start, or a captured QP cannot be solved again.
pub fn eq41_qps_file(
    scenario: &Scenario,
    model: &Arc<dyn LiftedModel>,
) -> Result<(Vec<u8>, String), ExperimentsError> {
    let kind = ControllerKind::by_name(CAPTURED_CONTROLLER)?;
    let scenario = &*crate::reproduce::row_scenario(scenario, crate::reproduce::PAPER_EQ41);
    let config = scenario.controller.clone();
    debug_assert_eq!(config.compensation.mode, Compensation::InputSide);
    let capture = SharedCapture::default();
    let make_recorder = {
        let capture = capture.clone();
        move || Box::new(capture.clone()) as Box<dyn SolveRecorder>
    };
    let recorded = run_scenario_recording(
        scenario,
        kind,
        &config,
        Arc::clone(model),
        Some(&make_recorder),
    )?;
    let capture = std::mem::take(&mut *capture.0.lock().unwrap_or_else(PoisonError::into_inner));
    let invalid = |reason: String| {
        ExperimentsError::from(CoreError::InvalidData {
            what: "the captured QPs",
            reason,
        })
    };
    // The recorder only reads: the run is the reproduction's, step for step.
    let plain = tracking::run_scenario(scenario, kind, &config, Arc::clone(model))?;
    let trajectory = |log: &tracking::runner::RunLog| -> Vec<(f64, f64, f64, f64, f64, usize)> {
        log.records
            .iter()
            .map(|r| {
                (
                    r.pose.x,
                    r.pose.y,
                    r.pose.yaw,
                    r.command.v,
                    r.command.delta,
                    r.horizon,
                )
            })
            .collect()
    };
    if trajectory(&recorded) != trajectory(&plain) {
        return Err(invalid(
            "the run with the recorder differs from the run without it".to_owned(),
        ));
    }
    let problem = capture
        .problem
        .ok_or_else(|| invalid(format!("the run has no solve at N = {CAPTURED_HORIZON}")))?;
    let mut qp = CondensedQp::new(&problem.parameters.as_parameters())
        .map_err(tracking::TrackingError::from)?;
    let mut iterations = Vec::with_capacity(capture.solves.len());
    let mut differing = 0;
    for (index, solve) in capture.solves.iter().enumerate() {
        let guess = solve
            .guess
            .as_deref()
            .ok_or_else(|| invalid(format!("solve {index} did not start from a warm start")))?;
        qp.set_active_set_guess(guess);
        let solution = qp
            .solve(&solve.input())
            .map_err(|error| invalid(format!("solve {index} again: {error}")))?;
        let steps = active_set_steps(solution.path);
        differing += usize::from(steps != solve.loop_iterations);
        iterations.push(steps);
    }
    let kept = selected_solves(&iterations, KEEP_EVERY, KEEP_HARDEST);
    let slacks: Vec<f64> = kept.iter().map(|&i| capture.solves[i].slack).collect();
    let slack = (
        slacks.iter().copied().fold(f64::INFINITY, f64::min),
        slacks.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    );
    let mut out = header(capture.solves.len(), kept.len(), slack);
    problem_lines(&mut out, &problem);
    let n = problem.horizon;
    for &index in &kept {
        let solve = &capture.solves[index];
        let guess = solve.guess.as_deref().unwrap_or_default();
        // Rows are indices: written as integers.
        let _ = write!(out, "guess {n} {}", guess.len());
        for row in guess {
            let _ = write!(out, " {row}");
        }
        out.push('\n');
        for (tag, values) in [
            ("free", &solve.free_response),
            ("yref", &solve.reference_outputs),
            ("uref", &solve.reference_inputs),
            ("prev", &solve.previous_input),
        ] {
            line(&mut out, tag, n, &[values.len()], values);
        }
    }
    let counts: Vec<String> = kept
        .iter()
        .map(|&i| iterations[i].map_or("clarabel".to_owned(), |s| s.to_string()))
        .collect();
    let note = format!(
        "captured QPs: {} solves at N = {CAPTURED_HORIZON}, kept {} (solves {:?}, active-set iterations from their guess {}); {differing} solved again with other iterations than in the loop",
        capture.solves.len(),
        kept.len(),
        kept,
        counts.join(" "),
    );
    Ok((out.into_bytes(), note))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn selection_keeps_every_eighth_and_the_four_hardest_in_run_order() {
        // 20 solves: the hardest are 5 (clarabel), 13 (30 iterations), then 2, 9 and 17 (12
        // each): of those equals the earlier two make the four, 17 is left out.
        let mut iterations = vec![Some(1); 20];
        iterations[13] = Some(30);
        iterations[5] = None;
        iterations[9] = Some(12);
        iterations[2] = Some(12);
        iterations[17] = Some(12);
        // Every 8th: 0, 8, 16; the four hardest: 5, 13, 2, 9.
        assert_eq!(
            selected_solves(&iterations, 8, 4),
            vec![0, 2, 5, 8, 9, 13, 16]
        );
    }

    #[test]
    fn selection_counts_a_hard_solve_on_the_sample_once() {
        // The hardest is solve 8, already kept as an 8th: the result has no duplicate.
        let iterations: Vec<Option<u32>> = (0..10).map(|i| Some(u32::from(i == 8) * 9)).collect();
        assert_eq!(selected_solves(&iterations, 8, 1), vec![0, 8]);
        assert_eq!(selected_solves(&[], 8, 4), Vec::<usize>::new());
    }

    #[test]
    fn numbers_read_back_exactly_with_two_digit_exponents() {
        for (value, text) in [
            (1e-6, "1e-06"),
            (1.424450802402493e-16, "1.424450802402493e-16"),
            (-0.0, "-0.0"),
            (1000.0, "1000.0"),
            (0.7071067811865475, "0.7071067811865475"),
            (1e16, "1e+16"),
            (1.5e-100, "1.5e-100"),
            (f64::NAN, "NaN"),
        ] {
            assert_eq!(fixture_number(value), text);
            let back: f64 = text.parse().expect("a number");
            assert!(back.to_bits() == value.to_bits() || value.is_nan() && back.is_nan());
        }
    }
}
