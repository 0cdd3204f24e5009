//! The files experiments write: one closed-loop run's log, metrics and figures, and a whole
//! reproduction (figures, `summary.json`, `metrics.json`, `REPORT.md`).

use crate::ExperimentsError;
use crate::report;
use crate::reproduce::Reproduction;
use crate::reproduction_figures::write_figures;
use crate::summary::Summary;
use std::path::Path;
use tracking::metrics::RunMetrics;
use tracking::runner::RunLog;
use tracking::{TrackingError, figures, output, plot};

/// Writes the log, metrics and figures of one run into `dir`.
///
/// # Errors
/// When a file exists and `force` is not set, or cannot be written.
pub fn write_run(
    dir: &Path,
    log: &RunLog,
    metrics: &RunMetrics,
    force: bool,
) -> Result<(), ExperimentsError> {
    std::fs::create_dir_all(dir).map_err(|source| ExperimentsError::Io {
        path: dir.to_owned(),
        source,
    })?;
    output::write_bytes(&dir.join("log.csv"), &output::log_to_csv(log)?, force)?;
    output::write_json(&dir.join("metrics.json"), metrics, force)?;
    let title = &log.controller;
    let mut figures_to_write = vec![
        ("path.svg", figures::path_figure(title, &[log])),
        ("errors.svg", figures::errors_figure(title, &[log])),
        ("inputs.svg", figures::inputs_figure(title, &[log])),
        ("triggers.svg", figures::triggers_figure(title, &[log])),
    ];
    if log.records.iter().any(|r| r.d_hat.is_some()) {
        figures_to_write.push(("disturbance.svg", figures::disturbance_figure(title, log)));
    }
    for (name, figure) in figures_to_write {
        let path = dir.join(name);
        if path.exists() && !force {
            return Err(TrackingError::OutputExists { path }.into());
        }
        plot::write_svg(&path, &figure)?;
    }
    Ok(())
}

/// Whether `dir` holds only what a reproduction writes (or does not exist), so that writing
/// there overwrites nothing else.
///
/// # Errors
/// When the folder cannot be read.
pub fn holds_only_a_reproduction(dir: &Path) -> Result<bool, ExperimentsError> {
    if !dir.exists() {
        return Ok(true);
    }
    let entries = std::fs::read_dir(dir).map_err(|source| ExperimentsError::Io {
        path: dir.to_owned(),
        source,
    })?;
    Ok(!entries.filter_map(Result::ok).any(|entry| {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        !(name.ends_with(".svg")
            || name == "REPORT.md"
            || name == "summary.json"
            || name == "metrics.json")
    }))
}

/// Draws the figures into `dir` (recording them in `reproduction`), then writes
/// `summary.json`, `metrics.json` (Table 1's) and `REPORT.md`, overwriting earlier ones.
///
/// # Errors
/// When a figure cannot be drawn or a file cannot be written.
pub fn write_reproduction(
    dir: &Path,
    reproduction: &mut Reproduction,
) -> Result<Summary, ExperimentsError> {
    std::fs::create_dir_all(dir).map_err(|source| ExperimentsError::Io {
        path: dir.to_owned(),
        source,
    })?;
    reproduction.figures = write_figures(dir, reproduction)?;
    let summary = reproduction.summary();
    output::write_json(&dir.join("summary.json"), &summary, true)?;
    output::write_json(&dir.join("metrics.json"), &reproduction.table1, true)?;
    let text = report::markdown(reproduction, &summary);
    output::write_bytes(&dir.join("REPORT.md"), text.as_bytes(), true)?;
    Ok(summary)
}
