//! `cargo xtask train`: fits a Koopman model to a CSV data set and writes `MODEL.bin` and
//! `MODEL.json`, printing the fit diagnostics; `--for-control` fits the controllers' model by
//! the control recipe (control lifting, mirror image, 0.1 s, `rho(A) <= 1`).

use crate::cli;
use anyhow::Context;
use experiments::control_model::{CONTROL_DT, CONTROL_STABILITY, CONTROL_SYMMETRY, control_spec};
use experiments::models::{
    RateCandidates, SymmetryCopies, choose_rate_limit, save_model, train_model,
    with_symmetry_copies,
};
use std::path::PathBuf;
use tracking::koopman_edmd::Stability;

/// Arguments of the command.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Training data set (CSV `run,t,x,y,yaw,v,delta`).
    #[arg(long)]
    data: PathBuf,
    /// Model spec (TOML, e.g. `fixtures/liftings/control.toml`); without it the crate's
    /// default lifting (`fixtures/liftings/default.toml`), or with `--for-control` the control
    /// lifting (`fixtures/liftings/control.toml`).
    #[arg(long)]
    lifting: Option<PathBuf>,
    /// Fit the model the controllers use, by the control recipe: the control lifting (unless
    /// `--lifting` names another), the data brought to the 0.1 s control step by a stride
    /// (the data step must divide 0.1 s), the mirror image added, and `rho(A) <= 1`
    /// (`--stability constrained_least_squares`, unless `--stability` says otherwise).
    #[arg(long)]
    for_control: bool,
    /// Stability option overriding the spec's (and the recipe's): `constrained_least_squares`
    /// makes `rho(A) <= 1` by a least squares over the whole `[A B]` under gain constraints
    /// (constraint generation), `constrained` by a Schur-form projection of `A` (unstable
    /// eigenvalues and their split partners set to 1, then `B` refitted with `A` fixed),
    /// `unconstrained` is plain least squares.
    #[arg(long, value_parser = parse_stability)]
    stability: Option<Stability>,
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
    let mut spec = match (&args.lifting, args.for_control) {
        (None, true) => cli::built_in_spec(cli::CONTROL_LIFTING, "control")?,
        (lifting, _) => cli::load_spec(lifting.as_deref())?,
    };
    if let Some(ridge) = args.ridge {
        spec.ridge = ridge;
        spec.validate()?;
    }
    let data = cli::read_data(&args.data)?;
    if args.for_control {
        let data_dt = data.runs.first().map_or(CONTROL_DT, |run| run.dt);
        spec = control_spec(&spec, data_dt, CONTROL_STABILITY)?;
    }
    if let Some(stability) = args.stability {
        spec.stability = stability;
    }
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
        mirrored: args.mirror || (args.for_control && CONTROL_SYMMETRY.mirrored),
    };
    let data = with_symmetry_copies(data, copies)?;
    let (model, report) = train_model(&data, &spec)?;
    let json = save_model(&model, &args.out, args.force)?;
    print!("{selection_report}");
    println!("{report}");
    println!("wrote {} and {}", args.out.display(), json.display());
    Ok(())
}

/// Parses `--stability`.
fn parse_stability(text: &str) -> Result<Stability, String> {
    match text {
        "constrained" => Ok(Stability::Constrained),
        "unconstrained" => Ok(Stability::Unconstrained),
        "constrained_least_squares" => Ok(Stability::ConstrainedLeastSquares),
        other => Err(format!(
            "unknown stability option {other:?} (constrained, constrained_least_squares or \
             unconstrained)"
        )),
    }
}
