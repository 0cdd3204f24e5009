//! `cargo xtask track`: one controller on one scenario in closed loop, with its log, metrics
//! and figures.

use crate::cli;
use anyhow::Result;
use experiments::outputs::write_run;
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
    let model: Arc<dyn LiftedModel> = Arc::new(cli::load_model(args.model.as_deref())?);
    if !args.force && args.out.join("log.csv").exists() {
        anyhow::bail!(
            "{} exists; pass --force to overwrite it",
            args.out.join("log.csv").display()
        );
    }
    let log = tracking::run_scenario(&scenario, kind, &scenario.controller, model)?;
    let metrics = RunMetrics::from_log(&log);
    write_run(&args.out, &log, &metrics, args.force)?;
    for event in &log.events {
        eprintln!("note: {event}");
    }
    println!(
        "{} on {}: IAE {:.4} m s, ITAE {:.4} m s^2, {} solves in {} steps, solve median {:.0} us, p99 {:.0} us, max {:.0} us, total {:.2} ms; controller total {:.2} ms, worst step {:.0} us{}",
        kind.name(),
        scenario.name,
        metrics.iae,
        metrics.itae,
        metrics.solves,
        metrics.steps,
        metrics.solve_us_median,
        metrics.solve_us_p99,
        metrics.solve_us_max,
        metrics.solve_ms_total,
        metrics.controller_ms_total,
        metrics.step_us_max,
        metrics
            .observer_accuracy
            .map(|a| format!(", observer accuracy {:.2} %", 100.0 * a))
            .unwrap_or_default()
    );
    println!("wrote {}", args.out.display());
    Ok(())
}
