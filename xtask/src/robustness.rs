//! `cargo xtask robustness`: the robustness suite of [`experiments::robustness`] on the case
//! files of `fixtures/scenarios/robustness/`, on all cores, with shards and their merge; writes
//! the raw runs and the summary as JSON, the tables as Markdown and the IAE-ratio figure as SVG;
//! or compares two results (`--compare`).

use crate::cli;
use anyhow::Result;
use experiments::outputs::{
    RobustnessOutputs, check_output_folder, read_json_files, refuse_to_overwrite,
};
use experiments::robustness::{
    RobustnessReport, SuiteConfig, merge_runs, read_case_folder, run_suite,
};
use experiments::suite_comparison;
use experiments::sweep::Shard;
use std::path::PathBuf;
use std::sync::Arc;
use tracking::tracking_core::LiftedModel;

/// Arguments of `cargo xtask robustness`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Folder of case files (TOML); default: fixtures/scenarios/robustness.
    #[arg(long)]
    cases: Option<PathBuf>,
    /// Koopman model file (.bin); default: the committed control model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Number of Monte Carlo seeds (0..seeds), at most 1000000 over all shards (a run of more
    /// could not finish).
    #[arg(long, allow_negative_numbers = true, default_value_t = 20)]
    seeds: u64,
    /// This shard of the seeds, `I/N` with 0 <= I < N: seeds s with s % N == I.
    #[arg(long)]
    shard: Option<String>,
    /// Only these controllers (default: every controller of the registry).
    #[arg(long, num_args = 1..)]
    controller: Vec<String>,
    /// Merge these run files (the `runs-I-of-N.json` of earlier shards) instead of running.
    #[arg(long, num_args = 1..)]
    merge: Vec<PathBuf>,
    /// Compare two results instead of running: `REFERENCE OTHER` (their summary.json files,
    /// e.g. of runs with two models); prints each controller's IAE ratios other / reference
    /// over the cases.
    #[arg(long, num_args = 2, value_names = ["REFERENCE", "OTHER"], conflicts_with = "merge")]
    compare: Vec<PathBuf>,
    /// Output folder (runs.json, summary.json, robustness.md, robustness.svg).
    #[arg(long, default_value = "target/robustness")]
    out: PathBuf,
    /// Overwrite existing outputs.
    #[arg(long)]
    force: bool,
}

/// Runs the command.
pub fn run(args: Args) -> Result<()> {
    if let [reference, other] = args.compare.as_slice() {
        let reports = read_json_files::<RobustnessReport>(
            &[reference.clone(), other.clone()],
            "robustness summary file",
        )?;
        let rows = suite_comparison::compare(&reports[0].1, &reports[1].1)?;
        say!(
            "IAE of {} over IAE of {}, per case (median over seeds):",
            other.display(),
            reference.display()
        );
        say!(
            "{}",
            suite_comparison::markdown(&rows).trim_end_matches('\n')
        );
        return Ok(());
    }
    let shard = Shard::from_option(args.shard.as_deref())?;
    let outputs = RobustnessOutputs::new(&args.out, shard);
    check_output_folder(&args.out)?;
    refuse_to_overwrite(outputs.paths(), args.force)?;
    let runs = if args.merge.is_empty() {
        let config = SuiteConfig::new(args.seeds, shard)?.with_controllers(&args.controller)?;
        let folder = args
            .cases
            .clone()
            .unwrap_or_else(|| cli::workspace_root().join("fixtures/scenarios/robustness"));
        let cases = read_case_folder(&folder)?;
        let koopman = cli::load_model(args.model.as_deref())?;
        // Every setting is checked before the notes are printed and the runs start.
        config.check(&cases, &koopman)?;
        for case in &cases {
            for warning in tracking::scenario::model_warnings(&case.scenario, &koopman) {
                eprintln!("note: case {}: {warning}", case.name());
            }
        }
        let fingerprint = cli::model_fingerprint(&koopman)?;
        let model: Arc<dyn LiftedModel> = Arc::new(koopman);
        let config = config.with_model_fingerprint(fingerprint);
        eprintln!("{}", config.describe(cases.len()));
        run_suite(&cases, &model, &config)?
    } else {
        let parts = read_json_files(&args.merge, "robustness run file")?;
        merge_runs(parts)?
    };
    say!(
        "{}",
        outputs.write(&runs, args.force)?.trim_end_matches('\n')
    );
    for path in outputs.paths() {
        say!("wrote {}", path.display());
    }
    Ok(())
}
