//! CSV import for other loggers: a column mapping onto `t, x, y, yaw, v, delta`, extra columns
//! ignored, and the rows resampled like a bag's messages.

use crate::Import;
use crate::error::RecordingError;
use crate::report::{ImportReport, StampSource, StreamReport};
use crate::resample::{ResampleConfig, TimedCommand, TimedPose, resample};
use std::io::Read;

/// The quantities a logger's CSV provides, in the order of [`ColumnMapping::columns`].
pub const MAPPING_KEYS: [&str; 6] = ["t", "x", "y", "yaw", "v", "delta"];

/// Which CSV column holds each quantity: time (s), x, y (m), yaw (rad), speed (m/s) and
/// steering angle (rad).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ColumnMapping {
    /// Column names for `t, x, y, yaw, v, delta`.
    pub columns: [String; 6],
}

impl Default for ColumnMapping {
    /// Every quantity in the column of its own name.
    fn default() -> Self {
        Self {
            columns: MAPPING_KEYS.map(str::to_owned),
        }
    }
}

impl ColumnMapping {
    /// Parses `key=column` pairs separated by commas (`t=stamp,x=pos_x,yaw=heading`); a key
    /// not named keeps the column of its own name.
    ///
    /// # Errors
    /// [`RecordingError::UnknownMappingKey`] for a key outside `t, x, y, yaw, v, delta`;
    /// [`RecordingError::BadMapping`] for a pair without `=`, an empty column, a key given
    /// twice, or two keys on one column.
    pub fn parse(text: &str) -> Result<Self, RecordingError> {
        let mut mapping = Self::default();
        let mut given = [false; 6];
        for pair in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (key, column) = pair
                .split_once('=')
                .ok_or_else(|| RecordingError::BadMapping {
                    reason: format!("{pair:?} is not key=column"),
                })?;
            let (key, column) = (key.trim(), column.trim());
            let slot = MAPPING_KEYS.iter().position(|k| *k == key).ok_or_else(|| {
                RecordingError::UnknownMappingKey {
                    key: key.to_owned(),
                }
            })?;
            if column.is_empty() {
                return Err(RecordingError::BadMapping {
                    reason: format!("key {key} has an empty column name"),
                });
            }
            if given[slot] {
                return Err(RecordingError::BadMapping {
                    reason: format!("key {key} is given twice"),
                });
            }
            given[slot] = true;
            mapping.columns[slot] = column.to_owned();
        }
        for first in 0..6 {
            for second in first + 1..6 {
                if mapping.columns[first] == mapping.columns[second] {
                    return Err(RecordingError::BadMapping {
                        reason: format!(
                            "keys {} and {} both read column {:?}",
                            MAPPING_KEYS[first], MAPPING_KEYS[second], mapping.columns[first]
                        ),
                    });
                }
            }
        }
        Ok(mapping)
    }
}

/// The position in `header` of each mapped column, in [`MAPPING_KEYS`] order.
fn column_indices(
    header: &csv::StringRecord,
    mapping: &ColumnMapping,
) -> Result<[usize; 6], RecordingError> {
    let mut index = [0usize; 6];
    for (slot, column) in mapping.columns.iter().enumerate() {
        index[slot] = header
            .iter()
            .position(|name| name == column)
            .ok_or_else(|| RecordingError::MissingColumn {
                column: column.clone(),
                key: MAPPING_KEYS[slot],
            })?;
    }
    Ok(index)
}

/// The mapped columns of one row as numbers (`None` for an empty field).
fn row_values(
    record: &csv::StringRecord,
    index: &[usize; 6],
    mapping: &ColumnMapping,
    line: u64,
) -> Result<[Option<f64>; 6], RecordingError> {
    let mut values = [None; 6];
    for slot in 0..6 {
        let text = record.get(index[slot]).unwrap_or("");
        if text.is_empty() {
            continue;
        }
        let value: f64 = text.parse().map_err(|_| RecordingError::MalformedNumber {
            line,
            column: mapping.columns[slot].clone(),
            value: text.to_owned(),
        })?;
        values[slot] = Some(value);
    }
    Ok(values)
}

/// Reads a logger's CSV (header row, any columns, comma-separated) through a mapping and
/// resamples it. Each row is a pose sample; its `v` and `delta` (when both are present) are a
/// command sample at the same time. A row whose pose fields are empty gives only a command.
///
/// # Errors
/// [`RecordingError::Csv`] for malformed CSV or no header; [`RecordingError::MissingColumn`];
/// [`RecordingError::MalformedNumber`]; [`RecordingError::Empty`] for a file without data
/// rows; [`RecordingError::NonFinite`] and [`RecordingError::StampsBackwards`] (stream `csv`);
/// and every error of [`resample`].
pub fn import_csv(
    reader: impl Read,
    mapping: &ColumnMapping,
    config: &ResampleConfig,
) -> Result<Import, RecordingError> {
    config.validate()?;
    let mut csv_reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .trim(csv::Trim::All)
        .from_reader(reader);
    let csv_error = |error: csv::Error| RecordingError::Csv {
        line: error.position().map_or(0, csv::Position::line),
        reason: error.to_string(),
    };
    let header = csv_reader.headers().map_err(csv_error)?.clone();
    if header.iter().all(|field| field.is_empty()) {
        return Err(RecordingError::Empty {
            reason: "the csv has no header".to_owned(),
        });
    }
    let index = column_indices(&header, mapping)?;
    let mut poses = Vec::new();
    let mut commands = Vec::new();
    let mut rows = 0usize;
    for record in csv_reader.records() {
        let record = record.map_err(csv_error)?;
        let line = record.position().map_or(0, csv::Position::line);
        rows += 1;
        let values = row_values(&record, &index, mapping, line)?;
        let t = values[0].ok_or_else(|| RecordingError::Csv {
            line,
            reason: format!("empty time column {:?}", mapping.columns[0]),
        })?;
        if let [Some(x), Some(y), Some(yaw)] = [values[1], values[2], values[3]] {
            poses.push(TimedPose { t, x, y, yaw });
        }
        if let [Some(v), Some(delta)] = [values[4], values[5]] {
            commands.push(TimedCommand { t, v, delta });
        }
    }
    if rows == 0 {
        return Err(RecordingError::Empty {
            reason: "the csv has no data rows".to_owned(),
        });
    }
    let (dataset, summary) = resample("csv pose", &poses, "csv command", &commands, config)?;
    let name = |slots: &[usize]| {
        slots
            .iter()
            .map(|slot| mapping.columns[*slot].as_str())
            .collect::<Vec<_>>()
            .join(",")
    };
    let report = ImportReport {
        topics: Vec::new(),
        pose: StreamReport {
            name: name(&[1, 2, 3]),
            message_type: "csv".to_owned(),
            stamps: StampSource::Column,
            stats: summary.pose,
        },
        command: StreamReport {
            name: name(&[4, 5]),
            message_type: "csv".to_owned(),
            stamps: StampSource::Column,
            stats: summary.command,
        },
        resample: summary,
    };
    Ok(Import { dataset, report })
}
