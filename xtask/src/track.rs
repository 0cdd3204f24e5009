//! `cargo xtask track`: one controller on one scenario in closed loop, with its log, metrics
//! and figures.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tracking::metrics::RunMetrics;
use tracking::runner::RunLog;
use tracking::{ControllerKind, Scenario, figures, output, plot};
use tracking_core::LiftedModel;

/// The control model used when `--model` is not given (fitted by `cargo xtask fixtures`).
pub fn default_model() -> PathBuf {
    crate::workspace_root().join(tracking::fixtures::CONTROL_MODEL_PATH)
}

/// Arguments of `cargo xtask track`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario file (TOML), e.g. fixtures/scenarios/line.toml.
    #[arg(long)]
    scenario: PathBuf,
    /// Controller: mpc, apet-mpc, rbf-mpc or rbf-apet-mpc.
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

/// Writes the log, metrics and figures of one run into `dir`.
pub fn write_run(dir: &Path, log: &RunLog, metrics: &RunMetrics, force: bool) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    output::write_bytes(&dir.join("log.csv"), &output::log_to_csv(log)?, force)?;
    output::write_json(&dir.join("metrics.json"), metrics, force)?;
    let title = &log.controller;
    let mut figures_to_write = vec![
        ("path.svg", figures::path_figure(title, &[log])),
        ("errors.svg", figures::errors_figure(title, &[log])),
        ("inputs.svg", figures::inputs_figure(title, &[log])),
        ("triggers.svg", figures::triggers_figure(title, &[log])),
    ];
    if log.records.iter().any(|r| r.d_hat.is_some()) {
        figures_to_write.push(("disturbance.svg", figures::disturbance_figure(title, log)));
    }
    for (name, figure) in figures_to_write {
        let path = dir.join(name);
        if path.exists() && !force {
            anyhow::bail!("{} exists; pass --force to overwrite it", path.display());
        }
        plot::write_svg(&path, &figure)?;
    }
    Ok(())
}

/// Runs the command.
pub fn run(args: Args) -> Result<()> {
    let scenario = Scenario::from_file(&args.scenario)?;
    let kind = ControllerKind::by_name(&args.controller)?;
    let model_path = args.model.unwrap_or_else(default_model);
    let model: Arc<dyn LiftedModel> = Arc::new(crate::train::load_model(&model_path)?);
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
        "{} on {}: IAE {:.4} m s, ITAE {:.4} m s^2, {} solves in {} steps, solve median {:.0} us, p99 {:.0} us{}",
        kind.name(),
        scenario.name,
        metrics.iae,
        metrics.itae,
        metrics.solves,
        metrics.steps,
        metrics.solve_us_median,
        metrics.solve_us_p99,
        metrics
            .observer_accuracy
            .map(|a| format!(", observer accuracy {:.2} %", 100.0 * a))
            .unwrap_or_default()
    );
    println!("wrote {}", args.out.display());
    Ok(())
}
