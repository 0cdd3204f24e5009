//! `cargo xtask simulate`: integrates one vehicle model of the model registry (kinematic
//! bicycle, CommonRoad KS or ST) over a CSV of held inputs and writes the states at the input
//! rows' times.

use anyhow::bail;
use experiments::simulate::simulate_input_file;
use std::path::PathBuf;
use tracking::dataset_csv::write_atomically;
use tracking::vehicle_sim::{ModelOptions, ModelRegistry, VehicleParameters};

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
    #[arg(long, allow_negative_numbers = true)]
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
    #[arg(long, allow_negative_numbers = true)]
    substeps: Option<usize>,
    /// Output CSV `t,<states>`, one row per input row.
    #[arg(long)]
    out: PathBuf,
    /// Overwrite the output file if it exists.
    #[arg(long)]
    force: bool,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let options = ModelOptions {
        parameters: VehicleParameters::by_name(&args.vehicle)?,
        wheelbase: args.wheelbase,
    };
    let model = ModelRegistry::builtin().build(&args.model, &options)?;
    crate::cli::check_output_file(&args.out, args.force)?;
    crate::cli::refuse_input_as_output(&args.out, &[&args.inputs])?;
    if args.substeps == Some(0) {
        bail!("--substeps must be at least 1");
    }
    // The integrator would clamp a larger count in silence.
    if let Some(substeps) = args
        .substeps
        .filter(|&n| n as f64 > tracking::vehicle_sim::MAX_SUBSTEPS)
    {
        bail!(
            "--substeps {substeps}: at most {} sub-steps per held input",
            tracking::vehicle_sim::MAX_SUBSTEPS
        );
    }
    let (text, rows) = simulate_input_file(&*model, &args.x0, &args.inputs, args.substeps)?;
    write_atomically(&args.out, text.as_bytes(), args.force)?;
    eprintln!("wrote {} rows to {}", rows, args.out.display());
    Ok(())
}
