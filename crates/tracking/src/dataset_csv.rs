//! Data set CSV files (`run,t,x,y,yaw,v,delta`): reading and writing.
//!
//! One row per sample; the input `(v, delta)` of a row is held from its `t` to the next row's
//! `t`, so the last row of each run has empty `v` and `delta`. Numbers are written with Rust's
//! shortest round-trip formatting, so a file is a deterministic function of the data.

use std::collections::HashSet;
use std::fs;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use tracking_core::{Dataset, Run};

/// The columns of a data-set file, in the order they are written.
pub const COLUMNS: [&str; 7] = ["run", "t", "x", "y", "yaw", "v", "delta"];

/// Errors reading or writing a data-set CSV file. Line numbers count from 1 (the header).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DatasetCsvError {
    /// The input file does not exist.
    #[error("data file {path:?} does not exist")]
    MissingFile {
        /// The path given.
        path: PathBuf,
    },
    /// The output file exists and overwriting was not asked for.
    #[error("output file {path:?} already exists (pass --force to overwrite)")]
    OutputExists {
        /// The path given.
        path: PathBuf,
    },
    /// Reading or writing failed.
    #[error("i/o error on {path:?}: {message}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The system's message.
        message: String,
    },
    /// The CSV itself is malformed (for example a row with the wrong number of fields).
    #[error("line {line}: malformed csv: {message}")]
    Csv {
        /// Line of the problem.
        line: u64,
        /// The parser's message.
        message: String,
    },
    /// The file (or stream) has no header, or no data rows.
    #[error("empty data file: {reason}")]
    Empty {
        /// What is missing.
        reason: &'static str,
    },
    /// A required column is missing from the header.
    #[error("missing column {column:?} (required: run,t,x,y,yaw,v,delta)")]
    MissingColumn {
        /// The missing column.
        column: &'static str,
    },
    /// The header names a column that is not part of the format, or names one twice.
    #[error("unknown or repeated column {column:?} (expected: run,t,x,y,yaw,v,delta)")]
    UnknownColumn {
        /// The offending column.
        column: String,
    },
    /// A field that should be a number is not.
    #[error("line {line}, column {column}: malformed number {value:?}")]
    MalformedNumber {
        /// Line of the problem.
        line: u64,
        /// The column.
        column: &'static str,
        /// The text found.
        value: String,
    },
    /// A required field is empty.
    #[error("line {line}, column {column}: missing value")]
    MissingValue {
        /// Line of the problem.
        line: u64,
        /// The column.
        column: &'static str,
    },
    /// A NaN or infinite number.
    #[error("line {line}, column {column}: non-finite value {value}")]
    NonFinite {
        /// Line of the problem.
        line: u64,
        /// The column.
        column: &'static str,
        /// The value.
        value: f64,
    },
    /// The time does not increase within a run.
    #[error("line {line}: run {run}: t = {t} does not increase (previous t = {previous})")]
    TimeNotIncreasing {
        /// Line of the problem.
        line: u64,
        /// The run id.
        run: u64,
        /// The time found.
        t: f64,
        /// The previous time.
        previous: f64,
    },
    /// The sample time differs within a run, or between runs.
    #[error(
        "line {line}: run {run}: time step {dt} differs from {expected} (to resample a recording with uneven stamps onto a uniform grid, use `cargo xtask import`)"
    )]
    NonUniformDt {
        /// Line of the problem.
        line: u64,
        /// The run id.
        run: u64,
        /// The step found, s.
        dt: f64,
        /// The step expected, s.
        expected: f64,
    },
    /// A run's rows are not contiguous (the run id reappears after another run).
    #[error("line {line}: run {run} appears again after another run")]
    RunNotContiguous {
        /// Line of the problem.
        line: u64,
        /// The run id.
        run: u64,
    },
    /// The yaw jumps by more than pi between two samples of a run: an angle wrapped to
    /// `[-pi, pi]` (as odometry and loggers write it), which the format does not take (its
    /// yaw is continuous, and a model fitted across the jump learns it as a turn).
    #[error(
        "line {line}: run {run}: yaw jumps by {jump:.3} rad from the previous sample, more than pi: a wrapped angle? the yaw must be continuous (unwrap it, or import the log with `cargo xtask import`, which does)"
    )]
    YawWrapped {
        /// Line of the problem.
        line: u64,
        /// The run id.
        run: u64,
        /// The jump, rad.
        jump: f64,
    },
    /// A run with fewer than two rows (no transition).
    #[error("run {run} has {rows} row(s); at least 2 are needed")]
    ShortRun {
        /// The run id.
        run: u64,
        /// Its number of rows.
        rows: usize,
    },
    /// The data set to write is not a pose/command data set (3 outputs, 2 inputs) or is invalid.
    #[error("cannot write data set: {reason}")]
    InvalidData {
        /// Why.
        reason: String,
    },
}

/// Tolerance on the sample time within and across runs: `1e-9 s + 1e-6 dt`.
fn dt_tolerance(dt: f64) -> f64 {
    1e-9 + 1e-6 * dt.abs()
}

/// Reads a data set from a file.
///
/// # Errors
/// [`DatasetCsvError::MissingFile`] if the file does not exist, [`DatasetCsvError::Io`], and
/// every error of [`read_dataset_from`].
pub fn read_dataset(path: &Path) -> Result<Dataset, DatasetCsvError> {
    let file = fs::File::open(path).map_err(|error| {
        if error.kind() == std::io::ErrorKind::NotFound {
            DatasetCsvError::MissingFile {
                path: path.to_owned(),
            }
        } else {
            DatasetCsvError::Io {
                path: path.to_owned(),
                message: error.to_string(),
            }
        }
    })?;
    read_dataset_from(std::io::BufReader::new(file))
}

struct Columns {
    index: [usize; 7],
}

fn parse_header(header: &csv::StringRecord) -> Result<Columns, DatasetCsvError> {
    if header.iter().all(|field| field.trim().is_empty()) {
        return Err(DatasetCsvError::Empty {
            reason: "no header",
        });
    }
    let mut seen = HashSet::new();
    let mut index = [usize::MAX; 7];
    for (position, name) in header.iter().enumerate() {
        let name = name.trim();
        match COLUMNS.iter().position(|c| *c == name) {
            Some(slot) if seen.insert(slot) => index[slot] = position,
            _ => {
                return Err(DatasetCsvError::UnknownColumn {
                    column: name.to_owned(),
                });
            }
        }
    }
    for (slot, column) in COLUMNS.iter().enumerate() {
        if index[slot] == usize::MAX {
            return Err(DatasetCsvError::MissingColumn { column });
        }
    }
    Ok(Columns { index })
}

/// A field parsed as a finite number, or `None` when it is empty.
fn number(
    record: &csv::StringRecord,
    columns: &Columns,
    slot: usize,
    line: u64,
) -> Result<Option<f64>, DatasetCsvError> {
    let text = record.get(columns.index[slot]).unwrap_or("");
    parse_finite_field(text, line, COLUMNS[slot])
}

/// The text of field `column` on line `line` as a finite number, or `None` when it is empty
/// (surrounding spaces ignored), for every CSV reader of the workspace.
///
/// # Errors
/// [`DatasetCsvError::MalformedNumber`] or [`DatasetCsvError::NonFinite`], naming the line and
/// column.
pub fn parse_finite_field(
    text: &str,
    line: u64,
    column: &'static str,
) -> Result<Option<f64>, DatasetCsvError> {
    let text = text.trim();
    if text.is_empty() {
        return Ok(None);
    }
    let value: f64 = text.parse().map_err(|_| DatasetCsvError::MalformedNumber {
        line,
        column,
        value: text.to_owned(),
    })?;
    if value.is_finite() {
        Ok(Some(value))
    } else {
        Err(DatasetCsvError::NonFinite {
            line,
            column,
            value,
        })
    }
}

fn required(
    record: &csv::StringRecord,
    columns: &Columns,
    slot: usize,
    line: u64,
) -> Result<f64, DatasetCsvError> {
    number(record, columns, slot, line)?.ok_or(DatasetCsvError::MissingValue {
        line,
        column: COLUMNS[slot],
    })
}

/// One row as read: line, time, pose, and the (optional) command.
struct Row {
    line: u64,
    t: f64,
    pose: [f64; 3],
    v: Option<f64>,
    delta: Option<f64>,
}

/// Reads a data set from any reader (header required; columns in any order).
///
/// # Errors
/// [`DatasetCsvError::Empty`], [`DatasetCsvError::MissingColumn`],
/// [`DatasetCsvError::UnknownColumn`], [`DatasetCsvError::Csv`],
/// [`DatasetCsvError::MalformedNumber`], [`DatasetCsvError::MissingValue`] (an input missing on
/// a row that is not the last of its run), [`DatasetCsvError::NonFinite`],
/// [`DatasetCsvError::TimeNotIncreasing`], [`DatasetCsvError::NonUniformDt`],
/// [`DatasetCsvError::RunNotContiguous`], [`DatasetCsvError::ShortRun`].
pub fn read_dataset_from(reader: impl Read) -> Result<Dataset, DatasetCsvError> {
    let mut csv_reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .trim(csv::Trim::All)
        .from_reader(reader);
    let csv_error = |error: csv::Error| DatasetCsvError::Csv {
        line: error.position().map_or(0, csv::Position::line),
        message: error.to_string(),
    };
    let header = csv_reader.headers().map_err(csv_error)?.clone();
    let columns = parse_header(&header)?;

    // Group rows by run, keeping file order.
    let mut groups: Vec<(u64, Vec<Row>)> = Vec::new();
    let mut finished = HashSet::new();
    for record in csv_reader.records() {
        let record = record.map_err(csv_error)?;
        let (run, row) = parse_row(&record, &columns)?;
        match groups.last_mut() {
            Some((id, rows)) if *id == run => rows.push(row),
            _ => {
                if let Some((id, _)) = groups.last() {
                    finished.insert(*id);
                }
                if finished.contains(&run) {
                    return Err(DatasetCsvError::RunNotContiguous {
                        line: row.line,
                        run,
                    });
                }
                groups.push((run, vec![row]));
            }
        }
    }
    if groups.is_empty() {
        return Err(DatasetCsvError::Empty {
            reason: "no data rows",
        });
    }

    let mut runs = Vec::with_capacity(groups.len());
    let mut common_dt: Option<f64> = None;
    for (run, rows) in groups {
        let dt = uniform_dt(run, &rows)?;
        match common_dt {
            Some(expected) if (dt - expected).abs() > dt_tolerance(expected) => {
                return Err(DatasetCsvError::NonUniformDt {
                    line: rows[0].line,
                    run,
                    dt,
                    expected,
                });
            }
            None => common_dt = Some(dt),
            _ => {}
        }
        check_continuous_yaw(run, &rows)?;
        runs.push(run_of_rows(dt, &rows)?);
    }
    Ok(Dataset { runs })
}

/// One data row: its run id and its values.
fn parse_row(record: &csv::StringRecord, columns: &Columns) -> Result<(u64, Row), DatasetCsvError> {
    let line = record.position().map_or(0, csv::Position::line);
    let run_text = record.get(columns.index[0]).unwrap_or("").trim();
    if run_text.is_empty() {
        return Err(DatasetCsvError::MissingValue {
            line,
            column: "run",
        });
    }
    let run: u64 = run_text
        .parse()
        .map_err(|_| DatasetCsvError::MalformedNumber {
            line,
            column: "run",
            value: run_text.to_owned(),
        })?;
    let t = required(record, columns, 1, line)?;
    let pose = [
        required(record, columns, 2, line)?,
        required(record, columns, 3, line)?,
        required(record, columns, 4, line)?,
    ];
    let v = number(record, columns, 5, line)?;
    let delta = number(record, columns, 6, line)?;
    Ok((
        run,
        Row {
            line,
            t,
            pose,
            v,
            delta,
        },
    ))
}

/// The sample time of one run, `(t_last - t_first) / steps`, after checking that it has two
/// rows at least and that its time steps increase and agree with the first to
/// [`dt_tolerance`].
fn uniform_dt(run: u64, rows: &[Row]) -> Result<f64, DatasetCsvError> {
    if rows.len() < 2 {
        return Err(DatasetCsvError::ShortRun {
            run,
            rows: rows.len(),
        });
    }
    let first_dt = rows[1].t - rows[0].t;
    for pair in rows.windows(2) {
        let step = pair[1].t - pair[0].t;
        if step <= 0.0 {
            return Err(DatasetCsvError::TimeNotIncreasing {
                line: pair[1].line,
                run,
                t: pair[1].t,
                previous: pair[0].t,
            });
        }
        if (step - first_dt).abs() > dt_tolerance(first_dt) {
            return Err(DatasetCsvError::NonUniformDt {
                line: pair[1].line,
                run,
                dt: step,
                expected: first_dt,
            });
        }
    }
    let last = rows.len() - 1;
    Ok((rows[last].t - rows[0].t) / last as f64)
}

/// Refuses a yaw that jumps by more than pi between two samples of `run`: no car turns half a
/// circle in one sample period, so such a jump is a wrap.
fn check_continuous_yaw(run: u64, rows: &[Row]) -> Result<(), DatasetCsvError> {
    for pair in rows.windows(2) {
        let jump = pair[1].pose[2] - pair[0].pose[2];
        if jump.abs() > std::f64::consts::PI {
            return Err(DatasetCsvError::YawWrapped {
                line: pair[1].line,
                run,
                jump,
            });
        }
    }
    Ok(())
}

/// The run of `rows`: every pose, and the command of every row but the last (which must be
/// there).
fn run_of_rows(dt: f64, rows: &[Row]) -> Result<Run, DatasetCsvError> {
    let last = rows.len() - 1;
    let mut inputs = Vec::with_capacity(last);
    for row in &rows[..last] {
        let missing = |column| DatasetCsvError::MissingValue {
            line: row.line,
            column,
        };
        let v = row.v.ok_or_else(|| missing("v"))?;
        let delta = row.delta.ok_or_else(|| missing("delta"))?;
        inputs.push(vec![v, delta]);
    }
    Ok(Run {
        dt,
        outputs: rows.iter().map(|row| row.pose.to_vec()).collect(),
        inputs,
    })
}

/// Writes a data set to any writer, with the header and one row per sample; run ids count
/// from 0 and `t = k dt`.
///
/// # Errors
/// [`DatasetCsvError::InvalidData`] unless the data set is valid with 3 outputs and 2 inputs;
/// [`DatasetCsvError::Io`] when writing fails (path shown as `-`).
pub fn write_dataset_to(writer: impl Write, data: &Dataset) -> Result<(), DatasetCsvError> {
    data.validate()
        .map_err(|error| DatasetCsvError::InvalidData {
            reason: error.to_string(),
        })?;
    if let Some(run) = data.runs.first() {
        if run.output_dim() != 3 || run.input_dim() != 2 {
            return Err(DatasetCsvError::InvalidData {
                reason: format!(
                    "expected 3 outputs (x, y, yaw) and 2 inputs (v, delta), got {} and {}",
                    run.output_dim(),
                    run.input_dim()
                ),
            });
        }
    }
    let io_error = |error: std::io::Error| DatasetCsvError::Io {
        path: PathBuf::from("-"),
        message: error.to_string(),
    };
    let mut writer = std::io::BufWriter::new(writer);
    writeln!(writer, "{}", COLUMNS.join(",")).map_err(io_error)?;
    for (id, run) in data.runs.iter().enumerate() {
        for (k, output) in run.outputs.iter().enumerate() {
            let t = k as f64 * run.dt;
            match run.inputs.get(k) {
                Some(input) => writeln!(
                    writer,
                    "{id},{t},{},{},{},{},{}",
                    output[0], output[1], output[2], input[0], input[1]
                ),
                None => writeln!(
                    writer,
                    "{id},{t},{},{},{},,",
                    output[0], output[1], output[2]
                ),
            }
            .map_err(io_error)?;
        }
    }
    writer.flush().map_err(io_error)
}

/// Writes a data set to `path` atomically: into a temporary file in the same folder, then
/// renamed, so no partial file is left behind.
///
/// # Errors
/// [`DatasetCsvError::OutputExists`] if `path` exists and `overwrite` is false; the errors of
/// [`write_dataset_to`]; [`DatasetCsvError::Io`].
pub fn write_dataset(path: &Path, data: &Dataset, overwrite: bool) -> Result<(), DatasetCsvError> {
    let mut bytes = Vec::new();
    write_dataset_to(&mut bytes, data)?;
    write_atomically(path, &bytes, overwrite)
}

/// Writes `bytes` to `path` through a temporary file in the same folder and a rename.
///
/// # Errors
/// [`DatasetCsvError::OutputExists`] if `path` exists and `overwrite` is false;
/// [`DatasetCsvError::Io`] when the folder is missing or writing fails.
pub fn write_atomically(path: &Path, bytes: &[u8], overwrite: bool) -> Result<(), DatasetCsvError> {
    if !overwrite && path.exists() {
        return Err(DatasetCsvError::OutputExists {
            path: path.to_owned(),
        });
    }
    let io_error = |error: std::io::Error| DatasetCsvError::Io {
        path: path.to_owned(),
        message: error.to_string(),
    };
    let folder = match path.parent() {
        Some(parent) if !parent.as_os_str().is_empty() => parent.to_owned(),
        _ => PathBuf::from("."),
    };
    let name = path
        .file_name()
        .ok_or_else(|| DatasetCsvError::Io {
            path: path.to_owned(),
            message: "not a file path".to_owned(),
        })?
        .to_string_lossy()
        .into_owned();
    let temporary = folder.join(format!(".{name}.{}.tmp", std::process::id()));
    let result = (|| {
        let mut file = fs::File::create(&temporary)?;
        file.write_all(bytes)?;
        file.sync_all()?;
        fs::rename(&temporary, path)
    })();
    if let Err(error) = result {
        let _ = fs::remove_file(&temporary);
        return Err(io_error(error));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_input_names_the_line() {
        let text = "run,t,x,y,yaw,v,delta\n0,0,0,0,0,,\n0,0.1,1,0,0,,\n";
        assert!(matches!(
            read_dataset_from(text.as_bytes()),
            Err(DatasetCsvError::MissingValue { line: 2, .. })
        ));
    }

    #[test]
    fn a_wrapped_yaw_is_refused_naming_its_line_and_a_turn_is_not() {
        // A left turn through pi at 1.0 rad a step: continuous, then wrapped to [-pi, pi].
        let yaws = [2.5_f64, 3.0, 3.5, 4.0];
        let row = |k: usize, yaw: f64| format!("0,{},{k},0,{yaw},1,0.1\n", k as f64 * 0.1);
        let mut continuous = String::from("run,t,x,y,yaw,v,delta\n");
        let mut wrapped = continuous.clone();
        for (k, yaw) in yaws.iter().enumerate() {
            continuous.push_str(&row(k, *yaw));
            let wrapped_yaw = (yaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            wrapped.push_str(&row(k, wrapped_yaw));
        }
        let data = read_dataset_from(continuous.as_bytes()).expect("a continuous yaw");
        assert_eq!(data.runs[0].outputs[3][2], 4.0);
        let error = read_dataset_from(wrapped.as_bytes()).expect_err("the wrap at 3.5 rad");
        match &error {
            // 3.5 - 2 pi - 3.0: the line of the third sample (the header is line 1).
            DatasetCsvError::YawWrapped {
                line: 4,
                run: 0,
                jump,
            } => {
                assert!(
                    (jump - (0.5 - std::f64::consts::TAU)).abs() < 1e-12,
                    "{jump}"
                );
            }
            other => panic!("{other:?}"),
        }
        let message = error.to_string();
        assert!(message.contains("cargo xtask import"), "{message}");
        assert!(!message.contains('\n'), "{message}");
    }
}
