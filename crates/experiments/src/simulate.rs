//! One vehicle model integrated over a CSV of held inputs (`cargo xtask simulate`): the input
//! file's reader, the integration with the simulator's one RK4 routine, and the state CSV.

use crate::ExperimentsError;
use std::io::Read;
use tracking::dataset_csv::{DatasetCsvError, parse_finite_field};
use tracking::vehicle_sim::{State, VehicleError, VehicleModel, advance, undisturbed};

/// Rows of an input file `t,<inputs>`: each row's inputs are held until the next row's `t`;
/// the last row's `t` is the end time (its inputs may be empty, and are then NaN here).
#[derive(Debug, Clone, PartialEq)]
pub struct HeldInputs {
    /// Row times, s, strictly increasing.
    pub times: Vec<f64>,
    /// The inputs held from each row, in the model's input order.
    pub values: Vec<Vec<f64>>,
}

/// Reads an input file for a model whose inputs are `names`: the header must be exactly
/// `t,<names>`; every field of every row but the last must be a finite number.
///
/// # Errors
/// [`ExperimentsError::Parse`] for a wrong header; [`DatasetCsvError`] (wrapped) naming the line
/// and column for a malformed, missing or non-finite number, times that do not increase, a
/// malformed CSV, or fewer than two rows.
pub fn read_held_inputs(
    reader: impl Read,
    names: &'static [&'static str],
) -> Result<HeldInputs, ExperimentsError> {
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(reader);
    let csv_error = |error: csv::Error| DatasetCsvError::Csv {
        line: error.position().map_or(0, csv::Position::line),
        message: error.to_string(),
    };
    let header: Vec<String> = reader
        .headers()
        .map_err(csv_error)?
        .iter()
        .map(str::to_owned)
        .collect();
    let expected: Vec<&str> = std::iter::once("t").chain(names.iter().copied()).collect();
    if header != expected {
        return Err(ExperimentsError::Parse {
            what: "input file header",
            text: header.join(","),
            reason: format!("expected {}", expected.join(",")),
        });
    }
    let mut inputs = HeldInputs {
        times: Vec::new(),
        values: Vec::new(),
    };
    // An empty row of inputs is allowed on the last row only: remembered until the next row.
    let mut pending_empty: Option<(u64, &'static str)> = None;
    for record in reader.records() {
        let record = record.map_err(csv_error)?;
        let line = record.position().map_or(0, csv::Position::line);
        if let Some((line, column)) = pending_empty {
            return Err(DatasetCsvError::MissingValue { line, column }.into());
        }
        let field = |index: usize, column: &'static str| {
            parse_finite_field(record.get(index).unwrap_or(""), line, column)
        };
        let t = field(0, "t")?.ok_or(DatasetCsvError::MissingValue { line, column: "t" })?;
        if let Some(&previous) = inputs.times.last()
            && t <= previous
        {
            return Err(DatasetCsvError::TimeNotIncreasing {
                line,
                run: 0,
                t,
                previous,
            }
            .into());
        }
        let mut values = Vec::with_capacity(names.len());
        for (index, &name) in names.iter().enumerate() {
            match field(index + 1, name)? {
                Some(value) => values.push(value),
                None => {
                    pending_empty.get_or_insert((line, name));
                    values.push(f64::NAN);
                }
            }
        }
        inputs.times.push(t);
        inputs.values.push(values);
    }
    if inputs.times.len() < 2 {
        return Err(DatasetCsvError::ShortRun {
            run: 0,
            rows: inputs.times.len(),
        }
        .into());
    }
    Ok(inputs)
}

/// Parses an initial state `a,b,c,...` for a model whose state is `names`.
///
/// # Errors
/// [`ExperimentsError::Parse`] for a malformed or non-finite number or the wrong count.
pub fn parse_state(text: &str, names: &[&str]) -> Result<Vec<f64>, ExperimentsError> {
    let parse_error = |reason: String| ExperimentsError::Parse {
        what: "initial state",
        text: text.to_owned(),
        reason,
    };
    let values = text
        .split(',')
        .map(|part| {
            let part = part.trim();
            part.parse::<f64>()
                .ok()
                .filter(|value| value.is_finite())
                .ok_or_else(|| parse_error(format!("malformed or non-finite number {part:?}")))
        })
        .collect::<Result<Vec<f64>, ExperimentsError>>()?;
    if values.len() != names.len() {
        return Err(parse_error(format!(
            "{} values, the model's state ({}) has {}",
            values.len(),
            names.join(","),
            names.len()
        )));
    }
    Ok(values)
}

/// Integrates `model` from `x0` over each interval of `inputs` with the simulator's integrator:
/// sub-steps of at most the model's largest stable step, or `substeps` equal ones. Returns
/// the state at every row's time.
///
/// # Errors
/// The simulator's error; [`VehicleError::Diverged`] when the state becomes non-finite.
pub fn simulate_held_inputs(
    model: &dyn VehicleModel,
    x0: &[f64],
    inputs: &HeldInputs,
    substeps: Option<usize>,
) -> Result<Vec<State>, VehicleError> {
    let mut state = State::from_slice(x0)?;
    let mut states = Vec::with_capacity(inputs.times.len());
    states.push(state);
    for (times, values) in inputs.times.windows(2).zip(&inputs.values) {
        advance(
            model,
            values,
            &undisturbed,
            times[0],
            &mut state,
            times[1] - times[0],
            substeps,
        )?;
        states.push(state);
    }
    Ok(states)
}

/// The states as CSV text: header `t,<names>`, one row per time.
pub fn states_csv(names: &[&str], times: &[f64], states: &[State]) -> String {
    let mut text = String::from("t");
    for name in names {
        text.push(',');
        text.push_str(name);
    }
    text.push('\n');
    for (t, state) in times.iter().zip(states) {
        text.push_str(&t.to_string());
        for value in state.iter() {
            text.push(',');
            text.push_str(&value.to_string());
        }
        text.push('\n');
    }
    text
}

/// What `cargo xtask simulate` runs: `model` from the state written `x0` (comma-separated,
/// in the model's state order) over the held-input CSV at `inputs`; returns the states as
/// CSV text ([`states_csv`]) and their number of rows.
///
/// # Errors
/// A malformed state or input file (named), or [`ExperimentsError::Diverged`] when the state
/// becomes non-finite.
pub fn simulate_input_file(
    model: &dyn VehicleModel,
    x0: &str,
    inputs: &std::path::Path,
    substeps: Option<usize>,
) -> Result<(String, usize), ExperimentsError> {
    use crate::StepContext;
    let x0 = parse_state(x0, model.state_names())?;
    let file = std::fs::File::open(inputs).map_err(|source| ExperimentsError::CannotAccess {
        action: "open input file",
        path: inputs.to_owned(),
        source,
    })?;
    let held = read_held_inputs(std::io::BufReader::new(file), model.input_names())
        .step(|| format!("input file {}", inputs.display()))?;
    let states =
        simulate_held_inputs(model, &x0, &held, substeps).map_err(|error| match error {
            VehicleError::Diverged { t } => ExperimentsError::Diverged { t },
            other => other.into(),
        })?;
    Ok((
        states_csv(model.state_names(), &held.times, &states),
        states.len(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    const INPUTS: &[&str] = &["v", "delta"];

    #[test]
    fn held_inputs_parse_with_an_empty_last_row() {
        let inputs = read_held_inputs("t,v,delta\n0,1,0.1\n0.5,2,0\n1,,\n".as_bytes(), INPUTS)
            .expect("valid");
        assert_eq!(inputs.times, vec![0.0, 0.5, 1.0]);
        assert_eq!(inputs.values[1], vec![2.0, 0.0]);
        assert!(inputs.values[2].iter().all(|value| value.is_nan()));
    }

    #[test]
    fn bad_input_files_name_the_line_and_column() {
        let message = |text: &str| {
            read_held_inputs(text.as_bytes(), INPUTS)
                .expect_err("invalid")
                .to_string()
        };
        assert!(message("t,v\n0,1\n1,\n").contains("expected t,v,delta"));
        assert!(message("t,v,delta\n0,1,x\n1,,\n").contains("line 2, column delta"));
        assert!(message("t,v,delta\n0,1,NaN\n1,,\n").contains("non-finite"));
        assert!(message("t,v,delta\n0,1,0\n0,1,0\n").contains("does not increase"));
        assert!(message("t,v,delta\n0,,0\n1,1,0\n2,,\n").contains("line 2, column v"));
        assert!(message("t,v,delta\n0,1,0\n").contains("1 row(s)"));
        assert!(message("").contains("header"));
    }

    #[test]
    fn initial_states_are_checked() {
        assert_eq!(
            parse_state("1, 2,3", &["x", "y", "yaw"]).expect("valid"),
            vec![1.0, 2.0, 3.0]
        );
        assert!(parse_state("1,2", &["x", "y", "yaw"]).is_err());
        assert!(parse_state("1,inf,2", &["x", "y", "yaw"]).is_err());
    }
}
