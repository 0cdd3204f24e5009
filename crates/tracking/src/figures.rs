//! Figures of closed-loop runs: path, errors, inputs, triggers with the horizon, and the
//! disturbance with its estimate (the content of the paper's Figures 6-16).

use crate::plot::{Figure, Panel, Series, SeriesStyle};
use crate::runner::RunLog;

fn series_of(
    log: &RunLog,
    label: &str,
    style: SeriesStyle,
    value: impl Fn(&crate::runner::StepRecord) -> f64,
) -> Series {
    Series::new(
        label,
        log.records.iter().map(|r| (r.t, value(r))).collect(),
        style,
    )
}

/// The path of each run with the reference (equal aspect), as in Figures 6, 10, 12 and 15.
pub fn path_figure(title: &str, logs: &[&RunLog]) -> Figure {
    let mut panel = Panel::new("path", "x, m", "y, m");
    panel.equal_aspect = false;
    if let Some(first) = logs.first() {
        panel.series.push(Series::new(
            "reference",
            first
                .records
                .iter()
                .map(|r| (r.reference.x, r.reference.y))
                .collect(),
            SeriesStyle::Dashed,
        ));
    }
    for log in logs {
        panel.series.push(Series::line(
            log.controller.clone(),
            log.records.iter().map(|r| (r.pose.x, r.pose.y)).collect(),
        ));
    }
    Figure::grid(title, 1, vec![panel])
}

/// Lateral and heading errors over time, as in Figure 7.
pub fn errors_figure(title: &str, logs: &[&RunLog]) -> Figure {
    let mut lateral = Panel::new("lateral error", "t, s", "e_lat, m");
    let mut heading = Panel::new("heading error", "t, s", "e_yaw, rad");
    for log in logs {
        lateral
            .series
            .push(series_of(log, &log.controller, SeriesStyle::Line, |r| {
                r.lateral_error
            }));
        heading
            .series
            .push(series_of(log, &log.controller, SeriesStyle::Line, |r| {
                r.heading_error
            }));
    }
    Figure::grid(title, 2, vec![lateral, heading])
}

/// Speed and steering commands over time, with the reference command, as in Figure 13.
pub fn inputs_figure(title: &str, logs: &[&RunLog]) -> Figure {
    let mut speed = Panel::new("speed command", "t, s", "v, m/s");
    let mut steering = Panel::new("steering command", "t, s", "delta, rad");
    if let Some(first) = logs.first() {
        speed
            .series
            .push(series_of(first, "reference", SeriesStyle::Dashed, |r| {
                r.reference_command.v
            }));
        steering
            .series
            .push(series_of(first, "reference", SeriesStyle::Dashed, |r| {
                r.reference_command.delta
            }));
    }
    for log in logs {
        speed
            .series
            .push(series_of(log, &log.controller, SeriesStyle::Line, |r| {
                r.command.v
            }));
        steering
            .series
            .push(series_of(log, &log.controller, SeriesStyle::Line, |r| {
                r.command.delta
            }));
    }
    Figure::grid(title, 2, vec![speed, steering])
}

/// Trigger instants with the prediction horizon, and the accumulated number of solves, as in
/// Figures 8, 9 and 14.
pub fn triggers_figure(title: &str, logs: &[&RunLog]) -> Figure {
    let mut horizon = Panel::new("triggers and horizon", "t, s", "N");
    let mut accumulated = Panel::new("accumulated solves", "t, s", "solves");
    for log in logs {
        horizon.series.push(series_of(
            log,
            &format!("{} horizon", log.controller),
            SeriesStyle::Step,
            |r| r.horizon as f64,
        ));
        horizon.series.push(Series::new(
            format!("{} trigger", log.controller),
            log.records
                .iter()
                .filter(|r| r.solved)
                .map(|r| (r.t, r.horizon as f64))
                .collect(),
            SeriesStyle::Markers,
        ));
        let mut count = 0usize;
        accumulated.series.push(Series::new(
            log.controller.clone(),
            log.records
                .iter()
                .map(|r| {
                    count += usize::from(r.solved);
                    (r.t, count as f64)
                })
                .collect(),
            SeriesStyle::Step,
        ));
    }
    Figure::grid(title, 2, vec![horizon, accumulated])
}

/// The true disturbance effect per control step and the observer's estimate, per channel, as
/// in Figures 11 and 16.
pub fn disturbance_figure(title: &str, log: &RunLog) -> Figure {
    let channels = [("x", "d_x, m"), ("y", "d_y, m"), ("yaw", "d_yaw, rad")];
    let panels = channels
        .iter()
        .enumerate()
        .map(|(channel, (name, unit))| {
            let mut panel = Panel::new(format!("disturbance {name}"), "t, s", *unit);
            panel
                .series
                .push(series_of(log, "true", SeriesStyle::Line, |r| {
                    r.d_true[channel]
                }));
            panel.series.push(Series::new(
                "estimate",
                log.records
                    .iter()
                    .filter_map(|r| r.d_hat.map(|d| (r.t, d[channel])))
                    .collect(),
                SeriesStyle::Dashed,
            ));
            panel
        })
        .collect();
    Figure::grid(title, 3, panels)
}
