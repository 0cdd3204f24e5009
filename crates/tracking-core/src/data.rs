//! Trajectory data: runs of sampled outputs and held inputs, data sets, and history windows.

use crate::error::{CoreError, check_finite};
use serde::{Deserialize, Serialize};

/// One run of a sampled system: `outputs[k]` is measured at `t = k dt`, and `inputs[k]` is held
/// from `outputs[k]` to `outputs[k + 1]`, so there is one input fewer than outputs.
///
/// Vectors are plain `Vec<f64>` so that the same type serves the robot (outputs `(x, y, yaw)`,
/// inputs `(v, delta)`) and any other system a model is fitted to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Run {
    /// Sample time, s.
    pub dt: f64,
    /// `T + 1` output samples, each of the same length.
    pub outputs: Vec<Vec<f64>>,
    /// `T` inputs, each of the same length.
    pub inputs: Vec<Vec<f64>>,
}

impl Run {
    /// Number of transitions `T` (pairs of consecutive outputs).
    pub fn transitions(&self) -> usize {
        self.inputs.len()
    }

    /// Output dimension (0 for an empty run).
    pub fn output_dim(&self) -> usize {
        self.outputs.first().map_or(0, Vec::len)
    }

    /// Input dimension (0 for a run without transitions).
    pub fn input_dim(&self) -> usize {
        self.inputs.first().map_or(0, Vec::len)
    }

    /// Checks the run's shape and values: a positive finite `dt`, one more output than inputs,
    /// equal lengths, and finite values.
    ///
    /// # Errors
    /// [`CoreError`] naming the first problem.
    pub fn validate(&self) -> Result<(), CoreError> {
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return Err(CoreError::InvalidParameter {
                name: "dt",
                value: self.dt,
                reason: "must be positive and finite",
            });
        }
        if self.outputs.len() != self.inputs.len() + 1 {
            return Err(CoreError::Dimension {
                what: "run outputs (one more than inputs)",
                expected: self.inputs.len() + 1,
                got: self.outputs.len(),
            });
        }
        let n = self.output_dim();
        let m = self.input_dim();
        for output in &self.outputs {
            if output.len() != n {
                return Err(CoreError::Dimension {
                    what: "run output",
                    expected: n,
                    got: output.len(),
                });
            }
            check_finite("run output", output)?;
        }
        for input in &self.inputs {
            if input.len() != m {
                return Err(CoreError::Dimension {
                    what: "run input",
                    expected: m,
                    got: input.len(),
                });
            }
            check_finite("run input", input)?;
        }
        Ok(())
    }

    /// The history window ending at output index `current` with `history` past samples, or
    /// `None` when the run does not reach back that far.
    pub fn window(&self, current: usize, history: usize) -> Option<Window<'_>> {
        if current < history || current >= self.outputs.len() {
            return None;
        }
        Some(Window {
            outputs: &self.outputs[current - history..=current],
            inputs: &self.inputs[current - history..current],
        })
    }
}

/// A set of runs sharing dimensions and sample time.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Dataset {
    /// The runs; samples are never paired across runs.
    pub runs: Vec<Run>,
}

impl Dataset {
    /// Total number of transitions over all runs.
    pub fn transitions(&self) -> usize {
        self.runs.iter().map(Run::transitions).sum()
    }

    /// Checks every run and that all runs share dimensions and sample time (to 1e-9 s).
    ///
    /// # Errors
    /// [`CoreError`] naming the first problem; an empty data set is
    /// [`CoreError::InvalidData`].
    pub fn validate(&self) -> Result<(), CoreError> {
        let first = self.runs.first().ok_or_else(|| CoreError::InvalidData {
            what: "data set",
            reason: "no runs".to_owned(),
        })?;
        for (index, run) in self.runs.iter().enumerate() {
            run.validate()?;
            if run.output_dim() != first.output_dim() || run.input_dim() != first.input_dim() {
                return Err(CoreError::InvalidData {
                    what: "data set",
                    reason: format!(
                        "run {index} has dimensions ({}, {}) but run 0 has ({}, {})",
                        run.output_dim(),
                        run.input_dim(),
                        first.output_dim(),
                        first.input_dim()
                    ),
                });
            }
            if (run.dt - first.dt).abs() > 1e-9 {
                return Err(CoreError::InvalidData {
                    what: "data set",
                    reason: format!("run {index} has dt {} but run 0 has {}", run.dt, first.dt),
                });
            }
        }
        Ok(())
    }
}

/// A window of recent history handed to a model: `outputs` runs from the oldest sample to the
/// current one (`history + 1` entries), and `inputs[i]` was held between `outputs[i]` and
/// `outputs[i + 1]` (`history` entries). A model without memory takes `history = 0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window<'a> {
    /// Outputs, oldest first; the last one is the current output.
    pub outputs: &'a [Vec<f64>],
    /// Inputs held between consecutive outputs.
    pub inputs: &'a [Vec<f64>],
}

impl Window<'_> {
    /// The current (last) output.
    pub fn current(&self) -> Option<&[f64]> {
        self.outputs.last().map(Vec::as_slice)
    }

    /// Number of past samples in the window.
    pub fn history(&self) -> usize {
        self.inputs.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(transitions: usize) -> Run {
        Run {
            dt: 0.1,
            outputs: (0..=transitions).map(|k| vec![k as f64, 0.0]).collect(),
            inputs: (0..transitions).map(|k| vec![k as f64]).collect(),
        }
    }

    #[test]
    fn window_slices_history() {
        let run = run(5);
        let window = run.window(3, 2).expect("window inside run");
        assert_eq!(window.outputs.len(), 3);
        assert_eq!(window.inputs, &[vec![1.0], vec![2.0]]);
        assert_eq!(window.current(), Some(&[3.0, 0.0][..]));
        assert!(run.window(1, 2).is_none());
    }

    #[test]
    fn validate_names_the_problem() {
        let mut bad = run(3);
        bad.outputs[2][1] = f64::NAN;
        assert!(matches!(bad.validate(), Err(CoreError::NonFinite { .. })));
        let mut short = run(3);
        short.outputs.pop();
        assert!(matches!(short.validate(), Err(CoreError::Dimension { .. })));
        assert!(matches!(
            Dataset::default().validate(),
            Err(CoreError::InvalidData { .. })
        ));
    }
}
