//! `cargo xtask simulate`: integrates one vehicle model of the model registry (kinematic
//! bicycle, CommonRoad KS or ST) over a CSV of held inputs and writes the states at the input
//! rows' times.

use anyhow::{Context, bail};
use std::path::PathBuf;
use tracking::dataset_csv::write_atomically;
use tracking::vehicle_sim::{
    ModelOptions, ModelRegistry, State, VehicleError, VehicleModel, VehicleParameters, advance,
    undisturbed,
};

/// Arguments of the command.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Model: kinematic (state x,y,yaw; input v,delta), ks (x,y,delta,v,yaw) or st
    /// (x,y,delta,v,yaw,yaw_rate,slip_angle); ks and st take steering_rate,acceleration.
    #[arg(long)]
    model: String,
    /// CommonRoad vehicle for ks and st: ford_escort, bmw_320i or vw_vanagon.
    #[arg(long, default_value = "bmw_320i")]
    vehicle: String,
    /// Wheelbase of the kinematic model, m (default 2.6).
    #[arg(long)]
    wheelbase: Option<f64>,
    /// Initial state, comma-separated, in the model's state order.
    #[arg(long, allow_hyphen_values = true)]
    x0: String,
    /// Input CSV `t,<inputs>`: each row held until the next row's t; the last row's t is the
    /// end time (its inputs may be empty).
    #[arg(long)]
    inputs: PathBuf,
    /// RK4 steps per input interval (default: steps of at most 0.01 s, shortened below 2 m/s
    /// for st).
    #[arg(long)]
    substeps: Option<usize>,
    /// Output CSV `t,<states>`, one row per input row.
    #[arg(long)]
    out: PathBuf,
    /// Overwrite the output file if it exists.
    #[arg(long)]
    force: bool,
}

/// Rows of the input file: times and the inputs held from each.
struct Inputs {
    times: Vec<f64>,
    values: Vec<Vec<f64>>,
}

fn read_inputs(path: &PathBuf, names: &[&str]) -> anyhow::Result<Inputs> {
    if !path.exists() {
        bail!("input file {} does not exist", path.display());
    }
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_path(path)
        .with_context(|| format!("cannot open {}", path.display()))?;
    let header: Vec<String> = reader
        .headers()
        .with_context(|| format!("{}: cannot read the header", path.display()))?
        .iter()
        .map(str::to_owned)
        .collect();
    let expected: Vec<&str> = std::iter::once("t").chain(names.iter().copied()).collect();
    if header != expected {
        bail!(
            "{}: header is {:?}, expected {:?}",
            path.display(),
            header.join(","),
            expected.join(",")
        );
    }
    let mut inputs = Inputs {
        times: Vec::new(),
        values: Vec::new(),
    };
    let mut pending_empty: Option<u64> = None;
    for record in reader.records() {
        let record = record.with_context(|| format!("{}: malformed csv", path.display()))?;
        let line = record.position().map_or(0, csv::Position::line);
        if let Some(previous) = pending_empty {
            bail!("{}: line {previous}: missing input value", path.display());
        }
        let field = |index: usize, name: &str| -> anyhow::Result<Option<f64>> {
            let text = record.get(index).unwrap_or("");
            if text.is_empty() {
                return Ok(None);
            }
            let value: f64 = text.parse().map_err(|_| {
                anyhow::anyhow!(
                    "{}: line {line}, column {name}: malformed number {text:?}",
                    path.display()
                )
            })?;
            if !value.is_finite() {
                bail!(
                    "{}: line {line}, column {name}: non-finite value {value}",
                    path.display()
                );
            }
            Ok(Some(value))
        };
        let t = field(0, "t")?
            .ok_or_else(|| anyhow::anyhow!("{}: line {line}: missing t", path.display()))?;
        if let Some(previous) = inputs.times.last()
            && t <= *previous
        {
            bail!(
                "{}: line {line}: t = {t} does not increase (previous {previous})",
                path.display()
            );
        }
        let values = names
            .iter()
            .enumerate()
            .map(|(index, name)| field(index + 1, name))
            .collect::<anyhow::Result<Vec<Option<f64>>>>()?;
        inputs.times.push(t);
        if let Some(values) = values.iter().copied().collect::<Option<Vec<f64>>>() {
            inputs.values.push(values);
        } else {
            // Allowed on the last row only.
            pending_empty = Some(line);
            inputs.values.push(vec![f64::NAN; names.len()]);
        }
    }
    if inputs.times.len() < 2 {
        bail!(
            "{}: {} data row(s); at least 2 are needed (the last row's t is the end time)",
            path.display(),
            inputs.times.len()
        );
    }
    Ok(inputs)
}

fn parse_state(text: &str, dim: usize, names: &[&str]) -> anyhow::Result<Vec<f64>> {
    let values = text
        .split(',')
        .map(|part| {
            let part = part.trim();
            part.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| anyhow::anyhow!("--x0: malformed or non-finite number {part:?}"))
        })
        .collect::<anyhow::Result<Vec<f64>>>()?;
    if values.len() != dim {
        bail!(
            "--x0 has {} values, the model's state ({}) has {dim}",
            values.len(),
            names.join(",")
        );
    }
    Ok(values)
}

/// Integrates `model` over each interval with the crate's integrator: sub-steps of at most the
/// model's `max_step`, or `substeps` equal ones.
fn run_model(
    model: &dyn VehicleModel,
    x0: &[f64],
    inputs: &Inputs,
    substeps: Option<usize>,
) -> anyhow::Result<Vec<State>> {
    let mut state = State::from_slice(x0)?;
    let mut states = vec![state];
    for k in 0..inputs.times.len() - 1 {
        let duration = inputs.times[k + 1] - inputs.times[k];
        advance(
            model,
            &inputs.values[k],
            &undisturbed,
            inputs.times[k],
            &mut state,
            duration,
            substeps,
        )
        .map_err(|error| match error {
            VehicleError::Diverged { .. } => {
                anyhow::anyhow!("the state became non-finite at t = {}", inputs.times[k + 1])
            }
            other => other.into(),
        })?;
        states.push(state);
    }
    Ok(states)
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let options = ModelOptions {
        parameters: VehicleParameters::by_name(&args.vehicle)?,
        wheelbase: args.wheelbase,
    };
    let model = ModelRegistry::builtin().build(&args.model, &options)?;
    if args.out.exists() && !args.force {
        bail!(
            "output file {} already exists (pass --force to overwrite)",
            args.out.display()
        );
    }
    if args.substeps == Some(0) {
        bail!("--substeps must be at least 1");
    }
    let states_names = model.state_names();
    let x0 = parse_state(&args.x0, states_names.len(), states_names)?;
    let inputs = read_inputs(&args.inputs, model.input_names())?;
    let rows = run_model(&*model, &x0, &inputs, args.substeps)?;
    let mut text = String::new();
    text.push('t');
    for name in states_names {
        text.push(',');
        text.push_str(name);
    }
    text.push('\n');
    for (t, row) in inputs.times.iter().zip(&rows) {
        text.push_str(&t.to_string());
        for value in row.iter() {
            text.push(',');
            text.push_str(&value.to_string());
        }
        text.push('\n');
    }
    write_atomically(&args.out, text.as_bytes(), args.force)?;
    eprintln!("wrote {} rows to {}", rows.len(), args.out.display());
    Ok(())
}
