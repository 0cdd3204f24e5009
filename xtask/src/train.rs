//! `cargo xtask train`: fits a Koopman model to a CSV data set and writes `MODEL.bin` and
//! `MODEL.json`, printing the fit diagnostics.

use crate::cli;
use anyhow::Context;
use experiments::models::{
    RateCandidates, SymmetryCopies, choose_rate_limit, save_model, train_model,
    with_symmetry_copies,
};
use std::path::PathBuf;

/// Arguments of the command.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Training data set (CSV `run,t,x,y,yaw,v,delta`).
    #[arg(long)]
    data: PathBuf,
    /// Model spec (TOML, e.g. `fixtures/liftings/control.toml`); without it the crate's
    /// default lifting (`fixtures/liftings/default.toml`).
    #[arg(long)]
    lifting: Option<PathBuf>,
    /// Ridge lambda, overriding the spec's.
    #[arg(long)]
    ridge: Option<f64>,
    /// Augment the data by this many extra rotations of the world, evenly spaced over 2 pi.
    #[arg(long, default_value_t = 0)]
    rotations: usize,
    /// Augment the data by its mirror image (y -> -y, yaw -> -yaw, delta -> -delta).
    #[arg(long)]
    mirror: bool,
    /// Choose the rate limit of one command component from the data, `INPUT:RATE,RATE,...`
    /// (e.g. `1:0.2,0.3,0.4,0.5` for the steering, rad/s): one fit per candidate (and one
    /// without a limit) on all but the validation runs, scored by the mean skill of 2 s
    /// predictions of those; the best goes into the spec for the final fit on all the data.
    #[arg(long, value_name = "INPUT:RATES")]
    select_rate_limit: Option<String>,
    /// Runs held out by `--select-rate-limit` (the last ones of the data set, before any
    /// augmentation); default a quarter of the runs.
    #[arg(long)]
    validation_runs: Option<usize>,
    /// Output model file (`.bin`); the JSON form is written next to it (`.json`).
    #[arg(long)]
    out: PathBuf,
    /// Overwrite existing output files.
    #[arg(long)]
    force: bool,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut spec = cli::load_spec(args.lifting.as_deref())?;
    if let Some(ridge) = args.ridge {
        spec.ridge = ridge;
        spec.validate()?;
    }
    let data = cli::read_data(&args.data)?;
    let mut selection_report = String::new();
    if let Some(text) = &args.select_rate_limit {
        let candidates: RateCandidates = text.parse().context("--select-rate-limit")?;
        (spec, selection_report) = choose_rate_limit(
            &data,
            &spec,
            candidates.input,
            candidates.rates,
            args.validation_runs,
        )?;
    }
    let copies = SymmetryCopies {
        rotations: args.rotations,
        mirrored: args.mirror,
    };
    let data = with_symmetry_copies(data, copies)?;
    let (model, report) = train_model(&data, &spec)?;
    let json = save_model(&model, &args.out, args.force)?;
    print!("{selection_report}");
    println!("{report}");
    println!("wrote {} and {}", args.out.display(), json.display());
    Ok(())
}
