//! `cargo xtask train`: fits a Koopman model to a CSV data set and writes `MODEL.bin` and
//! `MODEL.json`, printing the fit diagnostics; `--for-control` fits the controllers' model by
//! the control recipe (control lifting, mirror image, 0.1 s, `rho(A) <= 1`).

use crate::cli;
use experiments::models::{
    TrainRecipe, check_model_outputs, parse_stability, read_spec_file, save_model, train_by_recipe,
};
use std::path::PathBuf;
use tracking::koopman_edmd::{ModelSpec, Stability};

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
    /// (`--stability constrained_least_squares_optimum`, unless `--stability` says otherwise);
    /// the file carries the one-step residual covariance on the held-out runs (a fit to the
    /// others), the process noise of the `kf-*` controllers' filter.
    #[arg(long)]
    for_control: bool,
    /// Stability option overriding the spec's and the recipe's: `constrained_least_squares`
    /// (least squares of `[A B]` under gain constraints, to the first stable iterate),
    /// `constrained_least_squares_optimum` (continued to the optimum over the stable set),
    /// either with `_keep_inputs` (`A` alone constrained),
    /// `constrained_least_squares_optimum_clusters` (the optimum's descent with a second
    /// linearisation, clusters of two eigenvalues by trace and determinant; the better end
    /// kept), `constrained` (a Schur-form projection of `A`, then `B` refitted) or
    /// `unconstrained`.
    #[arg(long, value_parser = parse_stability)]
    stability: Option<Stability>,
    /// Ridge lambda, overriding the spec's.
    #[arg(long, allow_negative_numbers = true)]
    ridge: Option<f64>,
    /// Augment the data by this many extra rotations of the world, evenly spaced over 2 pi.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0)]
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
    /// Choose the stability option from the data among these (comma-separated names as for
    /// `--stability`): one fit per option on all but the validation runs (with their mirror
    /// image when the recipe adds it), scored by the mean skill of 2 s predictions of those;
    /// options whose fit has `rho(A) > 1` are not chosen.
    #[arg(long, value_delimiter = ',', value_parser = parse_stability)]
    select_stability: Vec<Stability>,
    /// Runs held out by `--select-rate-limit`, `--select-stability` and, with
    /// `--for-control`, the residual covariance (the last ones of the data set, before any
    /// augmentation); default a quarter of the runs. A data set of one run (a recording
    /// without gaps) is cut into 4 equal parts for the stability choice and the residual
    /// covariance, and the last part held out.
    #[arg(long, allow_negative_numbers = true)]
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
    // The choice would override the option in silence.
    if args.stability.is_some() && !args.select_stability.is_empty() {
        anyhow::bail!(
            "--stability fixes the option and --select-stability chooses it from the data: give \
             one of them"
        );
    }
    // Before the fit, so that a refused output costs nothing.
    check_model_outputs(&args.out, args.force)?;
    let inputs: Vec<&std::path::Path> = std::iter::once(args.data.as_path())
        .chain(args.lifting.as_deref())
        .collect();
    cli::refuse_input_as_output(&args.out, &inputs)?;
    cli::refuse_input_as_output(&args.out.with_extension("json"), &inputs)?;
    let mut spec = match (&args.lifting, args.for_control) {
        (None, true) => cli::built_in_spec(cli::CONTROL_LIFTING, "control")?,
        (Some(path), _) => read_spec_file(path)?,
        (None, false) => ModelSpec::car_default(),
    };
    if let Some(ridge) = args.ridge {
        spec.ridge = ridge;
        spec.validate()?;
    }
    let data = cli::read_data(&args.data)?;
    let recipe = TrainRecipe {
        for_control: args.for_control,
        stability: args.stability,
        rotations: args.rotations,
        mirror: args.mirror,
        select_rate_limit: args.select_rate_limit,
        validation_runs: args.validation_runs,
        select_stability: args.select_stability,
    };
    let (model, report) = train_by_recipe(data, spec, &recipe)?;
    let json = save_model(&model, &args.out, args.force)?;
    say!("{report}");
    say!("wrote {} and {}", args.out.display(), json.display());
    Ok(())
}
