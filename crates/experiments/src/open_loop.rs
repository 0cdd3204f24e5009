//! Figures 4 and 5 as the paper draws them: an open-loop simulation of a test run from its
//! initial state with its recorded inputs, by the plant (the recorded outputs), the Koopman
//! models (one rollout from the lift of the initial window) and local linearization (once at
//! x0, as the paper's section 5.1 does), and the error each reaches by the end of the run.

use crate::ExperimentsError;
use crate::evaluation::padded_with_rest;
use serde::{Deserialize, Serialize};
use tracking::koopman_edmd::KoopmanModel;
use tracking::plot::{Figure, Panel, Series, SeriesStyle};
use tracking::tracking_core::{Command, Model, Pose, Run, Window, wrap_angle};
use tracking::vehicle_sim::{FixedPointLinearization, Preset};

/// One model's open-loop simulation of a run: the predicted `(x, y, yaw)` at every sample
/// after the first, and its end-of-run error.
#[derive(Debug, Clone, PartialEq)]
pub struct OpenLoopTrack {
    /// The model's name in the figure and the report.
    pub model: String,
    /// Predicted outputs at samples `1..=T`.
    pub outputs: Vec<[f64; 3]>,
}

/// The end-of-run error of one model's open-loop simulation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EndError {
    /// Distance of the predicted from the true position at the last sample, m.
    pub position: f64,
    /// Absolute yaw error at the last sample, rad (wrapped).
    pub yaw: f64,
}

/// The open-loop simulations of one run.
#[derive(Debug, Clone, PartialEq)]
pub struct OpenLoop {
    /// Sample time, s.
    pub dt: f64,
    /// The plant's (recorded) outputs at samples `0..=T`.
    pub plant: Vec<[f64; 3]>,
    /// The models' simulations, in the order given to [`simulate`].
    pub tracks: Vec<OpenLoopTrack>,
}

fn to_pose3(y: &[f64]) -> [f64; 3] {
    [
        y.first().copied().unwrap_or(f64::NAN),
        y.get(1).copied().unwrap_or(f64::NAN),
        y.get(2).copied().unwrap_or(f64::NAN),
    ]
}

/// The error of `predicted` against `truth`.
pub fn end_error(predicted: [f64; 3], truth: [f64; 3]) -> EndError {
    EndError {
        position: (predicted[0] - truth[0]).hypot(predicted[1] - truth[1]),
        yaw: wrap_angle(predicted[2] - truth[2]).abs(),
    }
}

impl OpenLoop {
    /// Each model's error at the last sample, in track order.
    pub fn end_errors(&self) -> Vec<(String, EndError)> {
        let Some(truth) = self.plant.last() else {
            return Vec::new();
        };
        self.tracks
            .iter()
            .filter_map(|track| {
                track
                    .outputs
                    .last()
                    .map(|last| (track.model.clone(), end_error(*last, *truth)))
            })
            .collect()
    }

    /// Figure 4 or 5 of the paper: x, y and yaw against time, plant and models.
    pub fn figure(&self, title: &str) -> Figure {
        let panels = ["x, m", "y, m", "yaw, rad"]
            .iter()
            .enumerate()
            .map(|(c, unit)| {
                let name = ["x", "y", "yaw"][c];
                let mut panel = Panel::new(name, "t, s", *unit).with_series(Series::line(
                    "plant",
                    self.plant
                        .iter()
                        .enumerate()
                        .map(|(k, y)| (k as f64 * self.dt, y[c]))
                        .collect(),
                ));
                for track in &self.tracks {
                    panel = panel.with_series(Series::new(
                        &track.model,
                        track
                            .outputs
                            .iter()
                            .enumerate()
                            .map(|(k, y)| ((k + 1) as f64 * self.dt, y[c]))
                            .collect(),
                        SeriesStyle::Dashed,
                    ));
                }
                panel
            })
            .collect();
        Figure::grid(title, 3, panels)
    }
}

/// Simulates `run` open loop from its initial state with its recorded inputs: each Koopman
/// model of `koopman` (name, model) rolled out once from the lift of its initial window (the
/// run starts from rest, so the history before t = 0 is the rest state: the first pose and
/// zero commands), and local linearization once at the run's initial pose and first command.
///
/// # Errors
/// When a model cannot predict or the run has no samples.
pub fn simulate(
    run: &Run,
    koopman: &[(&str, &KoopmanModel)],
    preset: Preset,
) -> Result<OpenLoop, ExperimentsError> {
    let invalid = |reason: &str| {
        ExperimentsError::from(tracking::tracking_core::CoreError::InvalidData {
            what: "open-loop run",
            reason: reason.to_owned(),
        })
    };
    let pose0 = run
        .outputs
        .first()
        .and_then(|y| Pose::from_slice(y))
        .ok_or_else(|| invalid("no initial pose"))?;
    let command0 = run
        .inputs
        .first()
        .map(|u| Command::new(u[0], u[1]))
        .ok_or_else(|| invalid("no inputs"))?;
    let steps = run.inputs.len().min(run.outputs.len().saturating_sub(1));
    let inputs = &run.inputs[..steps];
    let mut tracks = Vec::new();
    for (name, model) in koopman {
        let history = model.history();
        let padded = padded_with_rest(run, history);
        let window = padded
            .window(history, history)
            .ok_or_else(|| invalid("the padded run is shorter than the model's history"))?;
        let predicted = model
            .predict(window, inputs)
            .map_err(ExperimentsError::Prediction)?;
        tracks.push(OpenLoopTrack {
            model: (*name).to_owned(),
            outputs: predicted.iter().map(|y| to_pose3(y)).collect(),
        });
    }
    let dt = run.dt;
    let linear = FixedPointLinearization::new(preset.wheelbase(), pose0, command0, dt)?;
    let first = [run.outputs[0].clone()];
    let predicted = linear
        .predict(
            Window {
                outputs: &first,
                inputs: &[],
            },
            inputs,
        )
        .map_err(ExperimentsError::Prediction)?;
    tracks.push(OpenLoopTrack {
        model: "local linearization at x0".to_owned(),
        outputs: predicted.iter().map(|y| to_pose3(y)).collect(),
    });
    Ok(OpenLoop {
        dt,
        plant: run.outputs[..=steps].iter().map(|y| to_pose3(y)).collect(),
        tracks,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn end_errors_are_distance_and_wrapped_yaw_at_the_last_sample() {
        let open_loop = OpenLoop {
            dt: 0.1,
            plant: vec![[0.0, 0.0, 0.0], [3.0, 4.0, 3.1]],
            tracks: vec![OpenLoopTrack {
                model: "m".to_owned(),
                outputs: vec![[0.0, 0.0, -3.1]],
            }],
        };
        let errors = open_loop.end_errors();
        assert_eq!(errors.len(), 1);
        assert!((errors[0].1.position - 5.0).abs() < 1e-12);
        // 3.1 - (-3.1) = 6.2 rad wraps to 2 pi - 6.2.
        assert!((errors[0].1.yaw - (2.0 * std::f64::consts::PI - 6.2)).abs() < 1e-12);
    }

    #[test]
    fn local_linearization_of_a_straight_run_at_its_own_point_is_exact() {
        // Straight ahead at 2 m/s: the bicycle's linearization at that point is exact.
        let dt = 0.02;
        let run = Run {
            dt,
            outputs: (0..=50)
                .map(|k| vec![2.0 * dt * k as f64, 0.0, 0.0])
                .collect(),
            inputs: vec![vec![2.0, 0.0]; 50],
        };
        let open_loop = simulate(&run, &[], Preset::Car).expect("simulates");
        assert_eq!(open_loop.tracks.len(), 1);
        assert_eq!(open_loop.tracks[0].outputs.len(), 50);
        let (_, error) = &open_loop.end_errors()[0];
        assert!(error.position < 1e-9 && error.yaw < 1e-12, "{error:?}");
        let empty = Run {
            dt,
            outputs: Vec::new(),
            inputs: Vec::new(),
        };
        assert!(simulate(&empty, &[], Preset::Car).is_err());
    }
}
