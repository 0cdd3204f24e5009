//! QPs captured from a closed-loop run of the reproduction (`tests/fixtures/*.txt`, written by
//! `cargo xtask fixtures`, the format in the file's header), rebuilt as a [`CondensedQp`] and
//! its inputs.

use faer::Mat;
use mpc_qp::{CondensedQp, OwnedQpParameters, QpInput, SlackPenalty, SolverSettings, TerminalSet};
use tracking_core::LinearInputConstraint;

/// The QPs of rbf-apet-mpc with eq. (41) compensation on line_disturbed, which diverges.
pub const EQ41_LINE_DISTURBED: &str = include_str!("../fixtures/eq41_line_disturbed.txt");

/// One captured solve: the planner's warm-start rows and the QP input.
#[derive(Debug, Clone)]
pub struct CapturedSolve {
    pub guess: Vec<usize>,
    pub free_response: Vec<f64>,
    pub reference_outputs: Vec<f64>,
    pub reference_inputs: Vec<f64>,
    pub previous_input: Vec<f64>,
}

impl CapturedSolve {
    pub fn input(&self) -> QpInput<'_> {
        QpInput {
            free_response: &self.free_response,
            reference_outputs: &self.reference_outputs,
            reference_inputs: &self.reference_inputs,
            previous_input: &self.previous_input,
        }
    }
}

/// The problem of one horizon and its captured solves.
#[derive(Debug, Clone)]
pub struct CapturedRun {
    pub horizon: usize,
    /// The QP of the captured horizon (its `settings` the defaults; [`CapturedRun::problem`]
    /// takes others).
    pub parameters: OwnedQpParameters,
    pub solves: Vec<CapturedSolve>,
}

/// `rows x cols` row-major from `values`.
fn matrix(rows: usize, cols: usize, values: &[f64]) -> Mat<f64> {
    Mat::from_fn(rows, cols, |i, j| values[i * cols + j])
}

impl CapturedRun {
    /// Parses a fixture; panics on a malformed one (test data).
    pub fn parse(text: &str) -> Self {
        let mut run = Self {
            horizon: 0,
            parameters: OwnedQpParameters {
                theta: Mat::zeros(0, 0),
                n_out: 0,
                n_in: 0,
                output_weight: Mat::zeros(0, 0),
                terminal_weight: Mat::zeros(0, 0),
                input_weight: Mat::zeros(0, 0),
                rate_weight: None,
                magnitude: Vec::new(),
                rate_bounds: Vec::new(),
                terminal: None,
                slack_penalty: SlackPenalty::default(),
                settings: SolverSettings::default(),
            },
            solves: Vec::new(),
        };
        for line in text
            .lines()
            .filter(|l| !l.starts_with('#') && !l.is_empty())
        {
            let mut fields = line.split_whitespace();
            let tag = fields.next().expect("tag");
            let _horizon = fields.next();
            let values: Vec<f64> = fields.map(|v| v.parse().expect("number")).collect();
            run.take(tag, &values);
        }
        run
    }

    /// One line of the fixture.
    fn take(&mut self, tag: &str, values: &[f64]) {
        let square = |values: &[f64]| matrix(values[0] as usize, values[1] as usize, &values[2..]);
        match tag {
            "dims" => {
                self.parameters.n_out = values[0] as usize;
                self.parameters.n_in = values[1] as usize;
            }
            "markov" => self.theta_from_markov(values),
            "q" => self.parameters.output_weight = square(values),
            "p" => self.parameters.terminal_weight = square(values),
            "r" => self.parameters.input_weight = square(values),
            "s" => self.parameters.rate_weight = (values[0] > 0.0).then(|| square(values)),
            "mag" => {
                let m = self.parameters.n_in;
                self.parameters.magnitude = values[1..]
                    .chunks_exact(m + 1)
                    .map(|c| LinearInputConstraint {
                        coefficients: c[..m].to_vec(),
                        upper: c[m],
                    })
                    .collect();
            }
            "rate" => {
                self.parameters.rate_bounds = values[1..]
                    .iter()
                    .map(|&r| (!r.is_nan()).then_some(r))
                    .collect();
            }
            "term" => {
                let n = self.parameters.n_out;
                self.parameters.terminal = Some(TerminalSet {
                    factor_transpose: matrix(n, n, &values[1..]),
                    radius: values[0],
                });
            }
            "pen" => {
                self.parameters.slack_penalty = SlackPenalty {
                    linear: values[0],
                    quadratic: values[1],
                    tolerance: values[2],
                };
            }
            "guess" => self.solves.push(CapturedSolve {
                guess: values[1..].iter().map(|&r| r as usize).collect(),
                free_response: Vec::new(),
                reference_outputs: Vec::new(),
                reference_inputs: Vec::new(),
                previous_input: Vec::new(),
            }),
            _ => {
                let solve = self.solves.last_mut().expect("guess first");
                let vector = values[1..].to_vec();
                match tag {
                    "free" => solve.free_response = vector,
                    "yref" => solve.reference_outputs = vector,
                    "uref" => solve.reference_inputs = vector,
                    "prev" => solve.previous_input = vector,
                    other => panic!("unknown tag {other}"),
                }
            }
        }
    }

    /// `Theta` from its first block column `C A^i B` (block Toeplitz, lower triangular).
    fn theta_from_markov(&mut self, values: &[f64]) {
        let (n, m) = (values[0] as usize, values[1] as usize);
        let blocks = &values[2..];
        self.horizon = blocks.len() / (n * m);
        self.parameters.theta = Mat::from_fn(n * self.horizon, m * self.horizon, |r, c| {
            let (i, a, j, b) = (r / n, r % n, c / m, c % m);
            if i >= j {
                blocks[((i - j) * n + a) * m + b]
            } else {
                0.0
            }
        });
    }

    /// `guess` with the rows of its last step repeated over the steps after it, to the end of
    /// the horizon: what `ActiveSet::shifted` does to a stored set of the full horizon. The
    /// captured guesses already have that hold (they were captured after it was introduced;
    /// the capture of commit e327569 had not), so this changes only a guess whose stored set
    /// came from a shorter horizon or had no row at its last step.
    pub fn held_guess(&self, guess: &[usize]) -> Vec<usize> {
        let magnitude_per_step = self.parameters.magnitude.len();
        let rate_per_step = 2 * self.parameters.rate_bounds.iter().flatten().count();
        let magnitude_rows = magnitude_per_step * self.horizon;
        let step_of = |r: usize| {
            if r < magnitude_rows {
                (r / magnitude_per_step, magnitude_per_step)
            } else {
                ((r - magnitude_rows) / rate_per_step, rate_per_step)
            }
        };
        let mut held = guess.to_vec();
        let Some(last) = guess.iter().map(|&r| step_of(r).0).max() else {
            return held;
        };
        for &r in guess.iter().filter(|&&r| step_of(r).0 == last) {
            let per_step = step_of(r).1;
            held.extend((1..self.horizon - last).map(|extra| r + extra * per_step));
        }
        held
    }

    /// The QP of the captured horizon with `settings`.
    pub fn problem(&self, settings: SolverSettings) -> CondensedQp {
        let mut parameters = self.parameters.as_parameters();
        parameters.settings = settings;
        CondensedQp::new(&parameters).expect("captured problem")
    }
}
