//! Run outputs on disk: the per-step log as CSV, metrics as JSON, written atomically.

use crate::dataset_csv::write_atomically;
use crate::error::TrackingError;
use crate::runner::RunLog;
use serde::Serialize;
use std::path::Path;

/// Columns of `log.csv`, one row per control step.
pub const LOG_COLUMNS: [&str; 28] = [
    "step",
    "t",
    "x",
    "y",
    "yaw",
    "x_measured",
    "y_measured",
    "yaw_measured",
    "x_ref",
    "y_ref",
    "yaw_ref",
    "v_ref",
    "delta_ref",
    "lateral_error",
    "heading_error",
    "position_error",
    "v",
    "delta",
    "solved",
    "reason",
    "horizon",
    "solve_us",
    "step_us",
    "cost",
    "d_hat_x",
    "d_hat_y",
    "d_true_x",
    "d_true_y",
];

/// The run log as CSV text (`LOG_COLUMNS`, then the yaw channels of the disturbance as
/// `d_hat_yaw,d_true_yaw,fallback`, then the disturbance's output-equivalent effect
/// `d_equivalent_x,d_equivalent_y,d_equivalent_yaw`, then the solve's method
/// `solve_method` (`direct`, `active_set` or `interior_point`) and its `solve_iterations`,
/// both empty without a successful solve).
///
/// # Errors
/// [`TrackingError::Csv`] if the CSV writer fails.
pub fn log_to_csv(log: &RunLog) -> Result<Vec<u8>, TrackingError> {
    let mut writer = csv::Writer::from_writer(Vec::new());
    let mut header: Vec<&str> = LOG_COLUMNS.to_vec();
    header.extend([
        "d_hat_yaw",
        "d_true_yaw",
        "fallback",
        "d_equivalent_x",
        "d_equivalent_y",
        "d_equivalent_yaw",
        "solve_method",
        "solve_iterations",
    ]);
    writer.write_record(&header)?;
    let number = |value: f64| value.to_string();
    let optional = |value: Option<f64>| value.map_or_else(String::new, |v| v.to_string());
    for r in &log.records {
        let d_hat = r.d_hat;
        let row = vec![
            r.step.to_string(),
            number(r.t),
            number(r.pose.x),
            number(r.pose.y),
            number(r.pose.yaw),
            number(r.measured.x),
            number(r.measured.y),
            number(r.measured.yaw),
            number(r.reference.x),
            number(r.reference.y),
            number(r.reference.yaw),
            number(r.reference_command.v),
            number(r.reference_command.delta),
            number(r.lateral_error),
            number(r.heading_error),
            number(r.position_error),
            number(r.command.v),
            number(r.command.delta),
            u8::from(r.solved).to_string(),
            r.reason
                .map(|reason| format!("{reason:?}").to_lowercase())
                .unwrap_or_default(),
            r.horizon.to_string(),
            number(r.solve_us),
            number(r.step_us),
            optional(r.cost),
            optional(d_hat.map(|d| d[0])),
            optional(d_hat.map(|d| d[1])),
            number(r.d_true[0]),
            number(r.d_true[1]),
            optional(d_hat.map(|d| d[2])),
            number(r.d_true[2]),
            r.fallback.clone().unwrap_or_default(),
            number(r.d_equivalent[0]),
            number(r.d_equivalent[1]),
            number(r.d_equivalent[2]),
            r.method.map(|m| m.name().to_owned()).unwrap_or_default(),
            r.method
                .map(|m| m.iterations().to_string())
                .unwrap_or_default(),
        ];
        writer.write_record(&row)?;
    }
    writer
        .into_inner()
        .map_err(|error| TrackingError::Csv(error.into_error().into()))
}

/// Writes `value` as pretty JSON to `path` atomically.
///
/// # Errors
/// [`TrackingError::Json`] or the error of [`write_atomically`].
pub fn write_json(
    path: &Path,
    value: &impl Serialize,
    overwrite: bool,
) -> Result<(), TrackingError> {
    let mut text = serde_json::to_string_pretty(value)?;
    text.push('\n');
    write_atomically(path, text.as_bytes(), overwrite)?;
    Ok(())
}

/// Writes bytes to `path` atomically.
///
/// # Errors
/// The error of [`write_atomically`].
pub fn write_bytes(path: &Path, bytes: &[u8], overwrite: bool) -> Result<(), TrackingError> {
    write_atomically(path, bytes, overwrite)?;
    Ok(())
}
