//! `cargo xtask track`: one controller on one scenario in closed loop, with its log, metrics
//! and figures.

use crate::cli;
use anyhow::Result;
use experiments::outputs::{RUN_OUTPUTS, metrics_line, refuse_to_overwrite, write_run};
use std::path::PathBuf;
use std::sync::Arc;
use tracking::metrics::RunMetrics;
use tracking::tracking_core::LiftedModel;
use tracking::{ControllerKind, Scenario};

/// Arguments of `cargo xtask track`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario file (TOML), e.g. fixtures/scenarios/line.toml.
    #[arg(long)]
    scenario: PathBuf,
    /// Controller: mpc, apet-mpc, rbf-mpc, rbf-apet-mpc, kf-mpc or kf-apet-mpc.
    #[arg(long)]
    controller: String,
    /// Koopman model file (.bin); default: the committed control model of the `car` preset.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Output folder for log.csv, metrics.json and the SVG figures.
    #[arg(long)]
    out: PathBuf,
    /// Overwrite existing outputs.
    #[arg(long)]
    force: bool,
}

/// Runs the command.
pub fn run(args: Args) -> Result<()> {
    let scenario = Scenario::from_file(&args.scenario)?;
    let kind = ControllerKind::by_name(&args.controller)?;
    let model = cli::load_model(args.model.as_deref())?;
    for warning in tracking::scenario::model_warnings(&scenario, &model) {
        eprintln!("warning: {warning}");
    }
    let model: Arc<dyn LiftedModel> = Arc::new(model);
    let outputs: Vec<_> = RUN_OUTPUTS.iter().map(|name| args.out.join(name)).collect();
    refuse_to_overwrite(outputs.iter().map(|path| path.as_path()), args.force)?;
    // A folder that cannot hold the files (a file of that name, a read-only place) is
    // named before the run, not after it.
    experiments::outputs::check_output_folder(&args.out)?;
    let log = tracking::run_scenario(&scenario, kind, &scenario.controller, model)?;
    if let Some(event) = log.stopped_by() {
        // Its IAE would cover only the steps before the stop: not a result to write.
        anyhow::bail!(
            "the run ended early, after {} steps: {event}; nothing written",
            log.records.len()
        );
    }
    let metrics = RunMetrics::from_log(&log);
    write_run(&args.out, &log, &metrics, args.force)?;
    for event in &log.events {
        eprintln!("note: {event}");
    }
    say!("{}", metrics_line(kind.name(), &scenario.name, &metrics));
    say!("wrote {}", args.out.display());
    Ok(())
}
