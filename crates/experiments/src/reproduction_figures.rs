//! The reproduction's figures: Figures 4 and 5 (a test run's inputs and its open-loop
//! simulation by every model, with h-step predictions as extras)
//! and Figures 6-16 of the closed-loop runs, with the extras, drawn from a [`Reproduction`].

use crate::ExperimentsError;
use crate::reproduce::Reproduction;
use tracking::figures;
use tracking::plot::{self, Figure, Panel, Series, SeriesStyle};
use tracking::runner::RunLog;
use tracking::tracking_core::{Dataset, Model, Run};
use tracking::vehicle_sim::{LocalLinearization, Preset};

/// Predictions of `model` `horizon` steps ahead from every start of `run` of `data`:
/// `(t, predicted output)` at the predicted instant.
fn h_step_track(
    model: &dyn Model,
    data: &Dataset,
    run: usize,
    horizon: usize,
    first: usize,
) -> Result<Vec<(f64, Vec<f64>)>, ExperimentsError> {
    let run = &data.runs[run];
    let mut track = Vec::new();
    for start in first..run.transitions().saturating_sub(horizon) {
        let Some(window) = run.window(start, model.history()) else {
            continue;
        };
        let predicted = model
            .predict(window, &run.inputs[start..start + horizon])
            .map_err(ExperimentsError::Prediction)?;
        if let Some(last) = predicted.last() {
            track.push(((start + horizon) as f64 * run.dt, last.clone()));
        }
    }
    Ok(track)
}

/// Figures 4 and 5 (and the same at 2 s): the inputs of one test run, and the Koopman and
/// local-linearization predictions against the truth.
///
/// # Errors
/// When a model cannot predict.
fn prediction_figures(
    reproduction: &Reproduction,
) -> Result<Vec<(String, String, Figure)>, ExperimentsError> {
    let test = &reproduction.test;
    let model = &reproduction.table1_model;
    let baseline = LocalLinearization::new(Preset::Car.wheelbase(), model.sample_time())?;
    let run_index = 0;
    let run = &test.runs[run_index];
    let times: Vec<f64> = (0..run.outputs.len()).map(|k| k as f64 * run.dt).collect();
    let inputs = test_inputs_figure(run, &times);
    let mut out = vec![
        (
            "fig04_test_inputs.svg".to_owned(),
            "Figure 4: the commands of the first held-out test run (random piecewise-constant speed and steering), the same inputs for the plant and every model of Figure 5.".to_owned(),
            inputs,
        ),
        (
            "fig05_open_loop.svg".to_owned(),
            "Figure 5 (the paper's): x, y and yaw of an open-loop simulation of the first test run from its initial state with its inputs: the plant, the Koopman models rolled out once from the lift of the initial window, and local linearization once at x0.".to_owned(),
            reproduction.open_loop.figure("open-loop simulation of a test run"),
        ),
    ];
    let first = model.history();
    for (horizon, file, caption) in [
        (
            10,
            "extra_predictions_h10.svg",
            "Extra: x, y and yaw of the first test run against 10-step (0.2 s) predictions of the Koopman model and of local linearization, from every start.",
        ),
        (
            100,
            "extra_predictions_h100.svg",
            "Extra: the same at 100 steps (2 s), the controller's horizon.",
        ),
    ] {
        let koopman = h_step_track(model, test, run_index, horizon, first)?;
        let linear = h_step_track(&baseline, test, run_index, horizon, first)?;
        let panels = prediction_panels(run, &times, &koopman, &linear);
        out.push((
            file.to_owned(),
            caption.to_owned(),
            Figure::grid(format!("{horizon}-step predictions"), 3, panels),
        ));
    }
    Ok(out)
}

/// The speed and steering commands of a test run.
fn test_inputs_figure(run: &Run, times: &[f64]) -> Figure {
    let commands = |component: usize| -> Vec<(f64, f64)> {
        run.inputs
            .iter()
            .zip(times)
            .map(|(u, t)| (*t, u[component]))
            .collect()
    };
    Figure::grid(
        "test run inputs",
        2,
        vec![
            Panel::new("speed command", "t, s", "v, m/s").with_series(Series::new(
                "command",
                commands(0),
                SeriesStyle::Step,
            )),
            Panel::new("steering command", "t, s", "delta, rad").with_series(Series::new(
                "command",
                commands(1),
                SeriesStyle::Step,
            )),
        ],
    )
}

/// x, y and yaw of `run` (the plant) against the Koopman model's and local linearization's
/// predictions `(t, output)`.
fn prediction_panels(
    run: &Run,
    times: &[f64],
    koopman: &[(f64, Vec<f64>)],
    linear: &[(f64, Vec<f64>)],
) -> Vec<Panel> {
    ["x, m", "y, m", "yaw, rad"]
        .iter()
        .enumerate()
        .map(|(c, unit)| {
            let name = ["x", "y", "yaw"][c];
            Panel::new(name, "t, s", *unit)
                .with_series(Series::line(
                    "plant",
                    run.outputs
                        .iter()
                        .zip(times)
                        .map(|(y, t)| (*t, y[c]))
                        .collect(),
                ))
                .with_series(Series::new(
                    "Koopman",
                    koopman.iter().map(|(t, y)| (*t, y[c])).collect(),
                    SeriesStyle::Dashed,
                ))
                .with_series(Series::new(
                    "local linearization",
                    linear.iter().map(|(t, y)| (*t, y[c])).collect(),
                    SeriesStyle::Dashed,
                ))
        })
        .collect()
}

/// A figure to write: `(file name, caption, figure)`.
type Drawn = (String, String, Figure);

fn drawn(file: impl Into<String>, caption: impl Into<String>, figure: Figure) -> Drawn {
    (file.into(), caption.into(), figure)
}

/// Renders Figures 4-16 (and the extras) as SVG text: `(file, caption, svg)` triples, for
/// [`crate::outputs::write_reproduction`] to write with the rest of the reproduction.
///
/// # Errors
/// When a figure cannot be drawn.
pub fn render_figures(
    reproduction: &Reproduction,
) -> Result<Vec<(String, String, String)>, ExperimentsError> {
    let mut all = prediction_figures(reproduction)?;
    for (scenario, label, first) in [
        ("line", "straight line", 6),
        ("double_shift", "double shift", 12),
    ] {
        all.extend(closed_loop_figures(reproduction, scenario, label, first));
    }
    let mut rendered = Vec::with_capacity(all.len());
    for (file, caption, figure) in all {
        rendered.push((file, caption, plot::render_svg(&figure)?));
    }
    Ok(rendered)
}

/// The closed-loop figures of `scenario` (`label` in captions, numbered from `first`): the
/// paths, errors, commands and triggers of MPC and APET-MPC, the disturbed paths, the
/// observer's estimate and APET-MPC's triggers with the paper-literal settings.
fn closed_loop_figures(
    reproduction: &Reproduction,
    scenario: &str,
    label: &str,
    first: usize,
) -> Vec<Drawn> {
    let pair: Vec<&RunLog> = ["mpc", "apet-mpc"]
        .iter()
        .filter_map(|c| reproduction.log(scenario, false, c, "default"))
        .collect();
    let triple: Vec<&RunLog> = ["mpc", "apet-mpc", "rbf-apet-mpc"]
        .iter()
        .filter_map(|c| reproduction.log(scenario, true, c, "default"))
        .collect();
    let mut out = vec![drawn(
        format!("fig{first:02}_{scenario}_path.svg"),
        format!("Figure {first}: tracking of the {label}, MPC and APET-MPC, no disturbance."),
        figures::path_figure(&format!("{label}: MPC and APET-MPC"), &pair),
    )];
    if scenario == "line" {
        out.extend(line_figures(&pair, &triple));
    } else {
        out.extend(double_shift_figures(&pair, &triple));
    }
    if let Some(log) = reproduction.log(scenario, true, "rbf-apet-mpc", "default") {
        let (n, file) = if scenario == "line" {
            (11, "fig11_line_disturbance.svg")
        } else {
            (16, "fig16_double_shift_disturbance.svg")
        };
        out.push(drawn(
            file,
            format!(
                "Figure {n}: true disturbance effect per control step and the RBF observer's estimate ({label}, RBF-APET-MPC)."
            ),
            figures::disturbance_figure(&format!("{label}: disturbance and estimate"), log),
        ));
    }
    out.extend(literal_triggers_figure(reproduction, scenario, label));
    out
}

/// Figures 7-10: errors and triggers on the straight line, and the disturbed paths.
fn line_figures(pair: &[&RunLog], triple: &[&RunLog]) -> Vec<Drawn> {
    vec![
        drawn(
            "fig07_line_errors.svg",
            "Figure 7: lateral and heading errors on the straight line.",
            figures::errors_figure("straight line: errors", pair),
        ),
        drawn(
            "fig08_09_line_triggers.svg",
            "Figures 8 and 9: triggering instants with the prediction horizon, and accumulated solves, on the straight line.",
            figures::triggers_figure("straight line: triggers", pair),
        ),
        drawn(
            "fig10_line_disturbed_paths.svg",
            "Figure 10: tracking of the straight line under the disturbance, MPC, APET-MPC and RBF-APET-MPC.",
            figures::path_figure("straight line, disturbed", triple),
        ),
    ]
}

/// Figures 13-15: commands, errors and triggers on the double shift, and the disturbed
/// paths.
fn double_shift_figures(pair: &[&RunLog], triple: &[&RunLog]) -> Vec<Drawn> {
    vec![
        drawn(
            "fig13_double_shift_inputs.svg",
            "Figure 13 (inputs): speed and steering commands on the double shift.",
            figures::inputs_figure("double shift: commands", pair),
        ),
        drawn(
            "fig13_double_shift_errors.svg",
            "Figure 13 (states): lateral and heading errors on the double shift.",
            figures::errors_figure("double shift: errors", pair),
        ),
        drawn(
            "fig14_double_shift_triggers.svg",
            "Figure 14: triggering instants with the prediction horizon, and accumulated solves, on the double shift.",
            figures::triggers_figure("double shift: triggers", pair),
        ),
        drawn(
            "fig15_double_shift_disturbed_paths.svg",
            "Figure 15: tracking of the double shift under the disturbance, MPC, APET-MPC and RBF-APET-MPC.",
            figures::path_figure("double shift, disturbed", triple),
        ),
    ]
}

/// APET-MPC's triggers on `scenario` with the default and the paper-literal settings, when
/// both ran.
fn literal_triggers_figure(
    reproduction: &Reproduction,
    scenario: &str,
    label: &str,
) -> Option<Drawn> {
    let literal: Vec<RunLog> = [("apet-mpc", "default"), ("apet-mpc", "paper_literal")]
        .iter()
        .filter_map(|(c, settings)| {
            reproduction
                .log(scenario, false, c, settings)
                .map(|log| RunLog {
                    controller: format!("{c} ({})", settings.replace('_', " ")),
                    ..log.clone()
                })
        })
        .collect();
    (literal.len() == 2).then(|| {
        drawn(
            format!("extra_{scenario}_literal_triggers.svg"),
            format!(
                "Extra: APET-MPC triggers and horizon on the {label}, this project's default settings against the paper's literal ones (sigma = 4, floor 5, Euclidean deviation)."
            ),
            figures::triggers_figure(
                &format!("{label}: APET-MPC, default and paper-literal settings"),
                &literal.iter().collect::<Vec<_>>(),
            ),
        )
    })
}
