//! `cargo xtask evaluate`: Table 1 of the paper and more, through
//! [`experiments::evaluation::evaluate_models`]: h-step errors of a model, the local
//! linearization and persistence, and the input-response errors.

use crate::cli;
use experiments::evaluation::{ComparisonConfig, at_model_rate, evaluate_models};
use experiments::outputs::{check_output_folder, refuse_to_overwrite, write_json_into};
use experiments::report::model_comparison_tables;
use std::path::PathBuf;
use tracking::tracking_core::Model;
use tracking::vehicle_sim::Preset;

/// Arguments of the command.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Model file (`.bin` or `.json`).
    #[arg(long)]
    model: PathBuf,
    /// Test data set (CSV), resampled to the model's sample time when it is finer.
    #[arg(long)]
    data: PathBuf,
    /// Horizons in model steps, each at most 10000; the 2 s horizon of the input response is
    /// always added.
    #[arg(long, value_delimiter = ',', default_value = "2,5,10")]
    horizons: Vec<usize>,
    /// Vehicle preset of the truth for the input response and of the baseline's wheelbase
    /// (name the one nearest your robot: the default is the paper's car).
    #[arg(long, default_value = "car")]
    preset: String,
    /// Number of input-response experiments, 1 to 10000.
    #[arg(long, allow_negative_numbers = true, default_value_t = 20)]
    response_cases: usize,
    /// Seed of the input-response experiments.
    #[arg(long, allow_negative_numbers = true, default_value_t = 7)]
    seed: u64,
    /// Directory for `metrics.json`.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Overwrite an existing `metrics.json` in `--out`.
    #[arg(long)]
    force: bool,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let config = ComparisonConfig {
        horizons: args.horizons,
        preset: Preset::by_name(&args.preset)?,
        response_cases: args.response_cases,
        seed: args.seed,
        ..ComparisonConfig::default()
    };
    config.validate()?;
    // Checked before the work, so that a refused output costs nothing and leaves nothing.
    if let Some(dir) = &args.out {
        check_output_folder(dir)?;
        refuse_to_overwrite([dir.join("metrics.json").as_path()], args.force)?;
    }
    let model = cli::load_model(Some(&args.model))?;
    let test = at_model_rate(cli::read_data(&args.data)?, model.sample_time())?;
    let metrics = evaluate_models(&model, None, &test, &config)?;
    let horizons: Vec<String> = metrics.horizons.iter().map(usize::to_string).collect();
    let horizons: Vec<&str> = horizons.iter().map(String::as_str).collect();
    say!(
        "dt = {} s; the local linearization and the input response's truth are the `{}` \
         preset's (--preset)",
        metrics.dt,
        args.preset
    );
    say!("{}", model_comparison_tables(&metrics, &horizons));
    if let Some(dir) = args.out {
        let path = write_json_into(&dir, "metrics.json", &metrics)?;
        say!("wrote {}", path.display());
    }
    Ok(())
}
