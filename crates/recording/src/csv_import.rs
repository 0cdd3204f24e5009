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
                header: header_as_read(header),
            })?;
        // A second column of the same name: which one the logger meant cannot be told.
        if header.iter().filter(|name| name == column).count() > 1 {
            return Err(RecordingError::RepeatedColumn {
                column: column.clone(),
                key: MAPPING_KEYS[slot],
            });
        }
    }
    Ok(index)
}

/// Fields of a header shown in an error, and characters of each: enough to recognise a
/// comment line or a foreign separator, short enough for one line.
const SHOWN_FIELDS: usize = 8;
const SHOWN_CHARS: usize = 40;

/// The header's fields as read, for an error that says a column is missing from it: the first
/// [`SHOWN_FIELDS`], each cut at [`SHOWN_CHARS`], and a hint when the one line read looks like
/// a comment or uses another separator (the two ways a good file reads as a bad header).
fn header_as_read(header: &csv::StringRecord) -> String {
    let cut = |field: &str| {
        if field.chars().count() > SHOWN_CHARS {
            format!(
                "{:?}...",
                field.chars().take(SHOWN_CHARS).collect::<String>()
            )
        } else {
            format!("{field:?}")
        }
    };
    let mut shown: Vec<String> = header.iter().take(SHOWN_FIELDS).map(cut).collect();
    if header.len() > SHOWN_FIELDS {
        shown.push(format!("and {} more", header.len() - SHOWN_FIELDS));
    }
    let plural = if header.len() == 1 { "" } else { "s" };
    let mut text = format!("{} field{plural}: {}", header.len(), shown.join(", "));
    let first = header.get(0).unwrap_or("");
    if first.starts_with('#') {
        text.push_str(" (a comment line? the header must be the file's first line)");
    } else if let Some(separator) = [';', '\t', '|']
        .into_iter()
        .find(|separator| header.len() == 1 && first.contains(*separator))
    {
        text.push_str(&format!(
            " (separated by {separator:?}? the fields must be separated by commas)"
        ));
    }
    text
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

/// Stream names of a CSV's samples for [`resample`], which its errors carry.
const POSE_STREAM: &str = "csv pose";
const COMMAND_STREAM: &str = "csv command";

/// The file line of every pose and command sample of a CSV, in stream order.
#[derive(Default)]
struct StreamLines {
    pose: Vec<u64>,
    command: Vec<u64>,
}

impl StreamLines {
    /// `error` of [`resample`] told in the file's terms: a sample's index becomes its line and
    /// field its column, and a grid the stamps cannot carry gets a hint when the time column
    /// looks like another unit than seconds.
    fn locate(
        &self,
        error: RecordingError,
        mapping: &ColumnMapping,
        stamps: &[f64],
        config: &ResampleConfig,
    ) -> RecordingError {
        let line_of = |stream: &str, index: usize| {
            let lines = match stream {
                POSE_STREAM => &self.pose,
                COMMAND_STREAM => &self.command,
                _ => return None,
            };
            lines.get(index).copied()
        };
        let column_of = |key: &str| {
            let slot = MAPPING_KEYS.iter().position(|k| *k == key).unwrap_or(0);
            mapping.columns[slot].clone()
        };
        match error {
            RecordingError::NonFinite {
                ref stream,
                index,
                field,
                value,
            } => match line_of(stream, index) {
                Some(line) => RecordingError::CsvNonFinite {
                    line,
                    column: column_of(field),
                    key: field,
                    value,
                },
                None => error,
            },
            RecordingError::StampsBackwards {
                ref stream,
                index,
                stamp,
                previous,
            } => match line_of(stream, index) {
                Some(line) => RecordingError::CsvStampsBackwards {
                    line,
                    column: column_of("t"),
                    stamp,
                    previous,
                },
                None => error,
            },
            RecordingError::InvalidSetting { name: "dt", .. } | RecordingError::NoRuns { .. } => {
                match time_unit_hint(stamps, config) {
                    Some(hint) => RecordingError::CsvTimeUnit {
                        error: Box::new(error),
                        hint,
                    },
                    None => error,
                }
            }
            other => other,
        }
    }
}

/// What unit the time column looks like when it is not seconds, for a file the grid refused.
///
/// In seconds a car-like robot's logger steps a fraction of a second, a fraction of a grid
/// step or a few; in milliseconds, microseconds or nanoseconds it is 1e3, 1e6 or 1e9 times
/// that. So a median step of a second or more that is also over 30 grid steps is read as the
/// unit whose factor brings it nearest one grid step, when the stamps so converted would not
/// be gaps. (The second is what keeps a seconds file with a very fine `dt` from the hint.)
/// Failing that, stamps beyond 1e17 are nanoseconds since the epoch (1.7e18 in 2025; seconds
/// are 1.7e9, milliseconds 1.7e12).
fn time_unit_hint(stamps: &[f64], config: &ResampleConfig) -> Option<String> {
    const UNITS: [(&str, f64); 3] = [
        ("milliseconds", 3.0),
        ("microseconds", 6.0),
        ("nanoseconds", 9.0),
    ];
    let mut steps: Vec<f64> = stamps
        .windows(2)
        .map(|pair| pair[1] - pair[0])
        .filter(|step| step.is_finite() && *step > 0.0)
        .collect();
    if !steps.is_empty() {
        let middle = steps.len() / 2;
        let median = *steps.select_nth_unstable_by(middle, f64::total_cmp).1;
        let steps_per_grid = median / config.dt;
        let exponent = steps_per_grid.log10();
        let (unit, unit_exponent) = UNITS
            .into_iter()
            .min_by(|a, b| (exponent - a.1).abs().total_cmp(&(exponent - b.1).abs()))
            .unwrap_or(UNITS[0]);
        if median >= 1.0
            && (1.5..=12.0).contains(&exponent)
            && median / 10f64.powf(unit_exponent) <= config.gap_limit()
        {
            return Some(format!(
                "the time column's median step is {}, {} grid steps: are the stamps {unit}? \
                 the time column must be in seconds",
                two_digits(median),
                two_digits(steps_per_grid)
            ));
        }
    }
    let largest = stamps
        .iter()
        .filter(|t| t.is_finite())
        .fold(0.0, |largest: f64, t| largest.max(t.abs()));
    (largest > 1e17).then(|| {
        format!(
            "the stamps reach {}: are they nanoseconds since the epoch? the time column must \
             be in seconds",
            two_digits(largest)
        )
    })
}

/// `value` to two significant digits, as a message shows it (`20`, `2e7`): the hint's figures
/// are orders of magnitude, and a stamp's digits would hide that.
fn two_digits(value: f64) -> tracking_core::ReadableNumber {
    let rounded = format!("{value:.1e}").parse().unwrap_or(value);
    tracking_core::ReadableNumber(rounded)
}

/// Reads a logger's CSV (header row, any columns, comma-separated) through a mapping and
/// resamples it. Each row is a pose sample; its `v` and `delta` (when both are present) are a
/// command sample at the same time. A row whose pose fields are empty gives only a command.
///
/// # Errors
/// [`RecordingError::Csv`] for malformed CSV or no header; [`RecordingError::MissingColumn`];
/// [`RecordingError::RepeatedColumn`] for a mapped name the header holds twice;
/// [`RecordingError::MalformedNumber`]; [`RecordingError::Empty`] for a file without data
/// rows; [`RecordingError::CsvNonFinite`] and [`RecordingError::CsvStampsBackwards`] naming the
/// file line; every other error of [`resample`], a grid the stamps cannot carry or no run
/// left as [`RecordingError::CsvTimeUnit`] when the time column looks like milliseconds,
/// microseconds or nanoseconds.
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
    // The file line of each pose and command, so that an error of the grid names the line.
    let mut lines = StreamLines::default();
    let mut stamps = Vec::new();
    for record in csv_reader.records() {
        let record = record.map_err(csv_error)?;
        let line = record.position().map_or(0, csv::Position::line);
        let values = row_values(&record, &index, mapping, line)?;
        let t = values[0].ok_or_else(|| RecordingError::Csv {
            line,
            reason: format!("empty time column {:?}", mapping.columns[0]),
        })?;
        stamps.push(t);
        if let [Some(x), Some(y), Some(yaw)] = [values[1], values[2], values[3]] {
            poses.push(TimedPose { t, x, y, yaw });
            lines.pose.push(line);
        }
        if let [Some(v), Some(delta)] = [values[4], values[5]] {
            commands.push(TimedCommand { t, v, delta });
            lines.command.push(line);
        }
    }
    if stamps.is_empty() {
        return Err(RecordingError::Empty {
            reason: "the csv has no data rows".to_owned(),
        });
    }
    let (dataset, summary) = resample(POSE_STREAM, &poses, COMMAND_STREAM, &commands, config)
        .map_err(|error| lines.locate(error, mapping, &stamps, config))?;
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
