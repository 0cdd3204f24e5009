//! `cargo xtask robustness`: the robustness suite of [`experiments::robustness`] on the case
//! files of `fixtures/scenarios/robustness/`, on all cores, with shards and their merge; writes
//! the raw runs and the summary as JSON, the tables as Markdown and the IAE-ratio figure as SVG.

use crate::cli;
use anyhow::{Context, Result};
use experiments::robustness::{
    SuiteConfig, SuiteRuns, figure, markdown, merge_runs, read_case_folder, report, run_suite,
};
use experiments::sweep::Shard;
use std::path::PathBuf;
use std::sync::Arc;
use tracking::tracking_core::LiftedModel;
use tracking::{ControllerKind, output, plot};

/// Arguments of `cargo xtask robustness`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Folder of case files (TOML); default: fixtures/scenarios/robustness.
    #[arg(long)]
    cases: Option<PathBuf>,
    /// Koopman model file (.bin); default: the committed control model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Number of Monte Carlo seeds (0..seeds).
    #[arg(long, default_value_t = 20)]
    seeds: u64,
    /// This shard of the seeds, `I/N` with 0 <= I < N: seeds s with s % N == I.
    #[arg(long)]
    shard: Option<String>,
    /// Only these controllers (default: every controller of the registry).
    #[arg(long, num_args = 1..)]
    controller: Vec<String>,
    /// Merge these run files (runs.json of earlier shards) instead of running.
    #[arg(long, num_args = 1..)]
    merge: Vec<PathBuf>,
    /// Output folder (runs.json, summary.json, robustness.md, robustness.svg).
    #[arg(long, default_value = "target/robustness")]
    out: PathBuf,
    /// Overwrite existing outputs.
    #[arg(long)]
    force: bool,
}

fn read_runs(paths: &[PathBuf]) -> Result<Vec<SuiteRuns>> {
    paths
        .iter()
        .map(|path| {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            serde_json::from_str(&text)
                .with_context(|| format!("{} is not a robustness run file", path.display()))
        })
        .collect()
}

/// Runs the command.
pub fn run(args: Args) -> Result<()> {
    let shard = match &args.shard {
        Some(text) => text.parse::<Shard>().context("--shard")?,
        None => Shard::ALL,
    };
    let runs_name = if shard == Shard::ALL {
        "runs.json".to_owned()
    } else {
        format!("runs-{}-of-{}.json", shard.index, shard.count)
    };
    let outputs = [
        args.out.join(&runs_name),
        args.out.join("summary.json"),
        args.out.join("robustness.md"),
        args.out.join("robustness.svg"),
    ];
    if let Some(path) = outputs.iter().find(|path| path.exists() && !args.force) {
        anyhow::bail!("{} exists; pass --force to overwrite it", path.display());
    }
    let runs = if args.merge.is_empty() {
        let folder = args
            .cases
            .clone()
            .unwrap_or_else(|| cli::workspace_root().join("fixtures/scenarios/robustness"));
        let cases = read_case_folder(&folder)?;
        let model: Arc<dyn LiftedModel> = Arc::new(cli::load_model(args.model.as_deref())?);
        let mut config = SuiteConfig::new(args.seeds, shard);
        if !args.controller.is_empty() {
            config.controllers = args
                .controller
                .iter()
                .map(|name| ControllerKind::by_name(name))
                .collect::<Result<_, _>>()?;
        }
        eprintln!(
            "{} cases x {} controllers x {} seeds on {} threads",
            cases.len(),
            config.controllers.len(),
            config.seeds.len(),
            rayon_threads()
        );
        run_suite(&cases, &model, &config)?
    } else {
        merge_runs(read_runs(&args.merge)?)?
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    output::write_json(&outputs[0], &runs, args.force)?;
    let summary = report(&runs);
    output::write_json(&outputs[1], &summary, args.force)?;
    let text = markdown(&summary);
    output::write_bytes(&outputs[2], text.as_bytes(), args.force)?;
    plot::write_svg(&outputs[3], &figure(&summary))?;
    print!("{text}");
    for path in &outputs {
        println!("wrote {}", path.display());
    }
    Ok(())
}

fn rayon_threads() -> usize {
    std::thread::available_parallelism().map_or(1, usize::from)
}
