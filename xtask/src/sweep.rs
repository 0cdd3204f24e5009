//! `cargo xtask sweep`: Monte Carlo over disturbance seeds and initial offsets on all cores
//! through [`experiments::sweep`], with shards for cluster job arrays and a merge step.

use crate::cli;
use anyhow::{Context, Result};
use experiments::outputs::{check_output_file_folder, read_json_files};
use experiments::sweep::{Shard, ShardSetup, SweepConfig, markdown, merge};
use std::path::PathBuf;
use std::sync::Arc;
use tracking::tracking_core::LiftedModel;
use tracking::{ControllerKind, Scenario, output};

/// Arguments of `cargo xtask sweep`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario file (TOML).
    #[arg(long, required_unless_present = "merge")]
    scenario: Option<PathBuf>,
    /// Controller: mpc, apet-mpc, rbf-mpc, rbf-apet-mpc, kf-mpc or kf-apet-mpc.
    #[arg(long, required_unless_present = "merge")]
    controller: Option<String>,
    /// Koopman model file (.bin); default: the committed control model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Number of Monte Carlo seeds (0..seeds), at most 1000000 over all shards (a run of more
    /// could not finish).
    #[arg(long, allow_negative_numbers = true, default_value_t = 100)]
    seeds: u64,
    /// This shard of the seeds, `I/N` with 0 <= I < N: seeds s with s % N == I.
    #[arg(long)]
    shard: Option<String>,
    /// Standard deviation of the initial lateral offset, m.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0.5)]
    offset_std: f64,
    /// Standard deviation of the initial heading offset, rad.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0.05)]
    heading_std: f64,
    /// Merge these shard files (JSON written by earlier sweeps) instead of running.
    #[arg(long, num_args = 1..)]
    merge: Vec<PathBuf>,
    /// Output JSON file (per-seed metrics and the statistics).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Overwrite an existing output.
    #[arg(long)]
    force: bool,
}

/// Runs the command.
pub fn run(args: Args) -> Result<()> {
    // Before the work, a run or a merge alike: a refused output costs nothing.
    if let Some(out) = &args.out {
        cli::check_output_file(out, args.force)?;
        check_output_file_folder(out)?;
    }
    let file = if args.merge.is_empty() {
        let base = Scenario::from_file(&args.scenario.context("--scenario is required")?)?;
        let kind = ControllerKind::by_name(args.controller.as_deref().unwrap_or_default())?;
        let shard = Shard::from_option(args.shard.as_deref())?;
        let seeds = shard.seeds(args.seeds)?;
        let koopman = cli::load_model(args.model.as_deref())?;
        let mut config = SweepConfig {
            seeds,
            offset_std: args.offset_std,
            heading_std: args.heading_std,
            setup: None,
        };
        // Every setting is checked before the warnings are printed and the runs start.
        config.check(&base, &koopman)?;
        for warning in tracking::scenario::model_warnings(&base, &koopman) {
            eprintln!("warning: {warning}");
        }
        config.setup = Some(ShardSetup {
            model: cli::model_fingerprint(&koopman)?,
            seeds: args.seeds,
            shard,
            settings: format!(
                "offset-std {}, heading-std {}",
                args.offset_std, args.heading_std
            ),
        });
        let model: Arc<dyn LiftedModel> = Arc::new(koopman);
        experiments::sweep::run(&base, kind, &model, &config)?
    } else {
        merge(read_json_files(&args.merge, "sweep file")?)?
    };
    say!("{}", markdown(&file).trim_end_matches('\n'));
    if let Some(path) = &args.out {
        output::write_json(path, &file, args.force)?;
        say!("wrote {}", path.display());
    }
    Ok(())
}
