//! `cargo xtask generate-data`: a training or test data set of a vehicle preset, written as
//! CSV `run,t,x,y,yaw,v,delta`.

use anyhow::Context;
use std::path::PathBuf;
use tracking::dataset_csv::write_dataset;
use tracking::vehicle_sim::{DataConfig, Preset, Profile, generate_run};
use tracking_core::Dataset;

/// Arguments of the command.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Vehicle preset: car, hunter or kinematic.
    #[arg(long, default_value = "car")]
    preset: String,
    /// Command profile: wide (the paper's protocol) or operation (near the operating point).
    #[arg(long, default_value = "wide")]
    profile: String,
    /// Number of runs.
    #[arg(long, allow_negative_numbers = true, default_value_t = 40)]
    runs: usize,
    /// Duration of each run, s.
    #[arg(long, allow_negative_numbers = true, default_value_t = 10.0)]
    duration: f64,
    /// Sample time, s.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0.02)]
    dt: f64,
    /// Seed of the random commands.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1)]
    seed: u64,
    /// Output CSV file.
    #[arg(long)]
    out: PathBuf,
    /// Overwrite the output file if it exists.
    #[arg(long)]
    force: bool,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let config = DataConfig {
        preset: Preset::by_name(&args.preset)?,
        profile: Profile::by_name(&args.profile)?,
        runs: args.runs,
        duration: args.duration,
        dt: args.dt,
        seed: args.seed,
        ..DataConfig::default()
    };
    config.validate()?;
    crate::cli::check_output_file(&args.out, args.force)?;
    let progress =
        crate::cli::progress_bar(config.runs as u64, "{msg} [{bar:40}] {pos}/{len} runs");
    progress.set_message(format!(
        "{} {}",
        config.preset.name(),
        config.profile.name()
    ));
    let mut runs = Vec::with_capacity(config.runs);
    for index in 0..config.runs {
        runs.push(generate_run(&config, index).with_context(|| format!("run {index}"))?);
        progress.inc(1);
    }
    progress.finish_and_clear();
    let data = Dataset { runs };
    write_dataset(&args.out, &data, args.force)?;
    eprintln!(
        "wrote {} runs, {} transitions to {}",
        data.runs.len(),
        data.transitions(),
        args.out.display()
    );
    Ok(())
}
