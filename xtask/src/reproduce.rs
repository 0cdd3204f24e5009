//! `cargo xtask reproduce`: the paper's experiments end to end through
//! [`experiments::reproduce`], written with `REPORT.md` and `summary.json`, and compared with
//! the committed numbers in `docs/reproduction/`.

use crate::cli;
use anyhow::Result;
use experiments::outputs::{
    check_output_folder, copy_folder, holds_only_a_reproduction, write_reproduction,
};
use experiments::report::console_summary;
use experiments::reproduce::{
    ReproduceConfig, STAGES, TABLE1_RATE_CANDIDATES, check_seed, run_reporting,
};
use experiments::summary::compare_with_committed;
use std::path::PathBuf;

/// Where the committed copy of the report lives.
const DOCS_DIR: &str = "docs/reproduction";

/// Arguments of `cargo xtask reproduce`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output folder (default: `target/reproduce` in the workspace).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Seed of the training data (test data use seed + 1, control data seed + 2, control test
    /// data seed + 3), at most 18446744073709551612.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1)]
    seed: u64,
    /// Also copy REPORT.md, summary.json and the figures to docs/reproduction/.
    #[arg(long)]
    update_docs: bool,
    /// Fail when the numbers differ from the committed docs/reproduction/summary.json.
    #[arg(long)]
    check: bool,
    /// Write into an output folder that holds files other than a previous reproduction.
    #[arg(long)]
    force: bool,
}

fn config(seed: u64) -> Result<ReproduceConfig> {
    let robustness_cases = experiments::robustness::read_case_folder(
        &cli::workspace_root().join("fixtures/scenarios/robustness"),
    )?;
    Ok(ReproduceConfig {
        seed,
        table1_lifting: cli::built_in_spec(cli::TABLE1_LIFTING, "default")?,
        table1_rate_candidates: TABLE1_RATE_CANDIDATES.to_vec(),
        paper_lifting: cli::built_in_spec(cli::PAPER_LIFTING, "paper")?,
        control_lifting: cli::built_in_spec(cli::CONTROL_LIFTING, "control")?,
        scenarios: cli::built_in_scenarios(&[])?,
        robustness_cases,
    })
}

/// Runs the command.
pub fn run(args: Args) -> Result<()> {
    let out = &args
        .out
        .clone()
        .unwrap_or_else(|| cli::workspace_root().join("target/reproduce"));
    // Checked before the work, so that a refused setting or output costs nothing.
    check_seed(args.seed)?;
    check_output_folder(out)?;
    if !args.force && !holds_only_a_reproduction(out)? {
        anyhow::bail!(
            "{} holds files that are not a previous reproduction; pass --force to write there",
            out.display()
        );
    }
    let bar = cli::progress_bar(STAGES.len() as u64 + 1, "{bar:30} {pos}/{len} {msg}");
    let mut on_stage = |stage: &str| {
        if stage != STAGES[0] {
            bar.inc(1);
        }
        bar.set_message(stage.to_owned());
    };
    let mut reproduction = run_reporting(&config(args.seed)?, &mut on_stage)?;
    bar.inc(1);
    bar.set_message("figures and report");
    let summary = write_reproduction(out, &mut reproduction)?;
    bar.inc(1);
    bar.finish_and_clear();
    say!("{}", console_summary(&reproduction, &summary));
    say!(
        "wrote {} (REPORT.md, summary.json, {} figures) in {:.1} s",
        out.display(),
        reproduction.figures.len(),
        reproduction.seconds
    );

    // Compared before anything is copied, so that `--update-docs --check` fails on a change
    // instead of comparing the new numbers with themselves.
    let docs = &cli::workspace_root().join(DOCS_DIR);
    let committed = docs.join("summary.json");
    match compare_with_committed(&committed, &summary, args.check)? {
        Some(differences) => {
            for difference in &differences {
                eprintln!("differs from {}: {difference}", committed.display());
            }
            if differences.is_empty() {
                say!("the numbers match {} (timings aside)", committed.display());
            } else if args.check {
                anyhow::bail!(
                    "{} numbers differ from {} (nothing copied)",
                    differences.len(),
                    committed.display()
                );
            }
        }
        None if args.check => anyhow::bail!(
            "{} does not exist; run with --update-docs first",
            committed.display()
        ),
        None => {}
    }
    if args.update_docs {
        copy_folder(out, docs)?;
        say!("copied the report to {}", docs.display());
    }
    Ok(())
}
